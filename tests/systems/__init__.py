"""Tests of limb_mpc.systems: the arm, its dynamics and kernels, the disturbances, the controller
and its solvers, the human models."""
