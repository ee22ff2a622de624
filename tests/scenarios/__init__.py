"""Tests of limb_mpc.scenarios: the scenario files, their checks, errors and reference."""
