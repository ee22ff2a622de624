"""What the controller sees of the plant, as Drake LeafSystems: the sensed state (seeded noise and
a delay of whole update periods) and the generalised-momentum disturbance observer.

May import: :mod:`limb_mpc.systems.body` and :mod:`limb_mpc.systems.codegen` (the body's
numerics and the compiled kernels).
"""
