"""The simulated body and its world as Drake LeafSystems: the arm, its muscles' fatigue as
continuous states, the pushes on it (the force law of a disturbance and the source that plays
them into a diagram) and the desired state's schedule of a reaching task.

May import: :mod:`limb_mpc.systems.body` and :mod:`limb_mpc.systems.codegen` (the body's
numerics and the compiled kernels).
"""
