"""Tests of limb_mpc.diagrams: the closed loop, runs and sweeps, what they write, and the figures,
animations and tables made from it."""
