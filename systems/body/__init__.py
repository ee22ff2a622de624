"""The body: an arm's parameters (its DH table, inertias and limits) and the numerics of its
motion, as plain functions and dataclasses without Drake's framework: the recursive-Lagrangian
dynamics, the joint stops' passive moments, the muscles' strength surfaces and fatigue model,
posture prediction from a hand target, and Drake's MultibodyPlant built from the same DH table,
the independent oracle the tests check the dynamics against.

May import: no other room of limb_mpc.systems (numpy, pydrake and the standard library only).
"""
