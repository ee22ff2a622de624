"""The controller: the nonlinear MPC as a Drake LeafSystem, its settings, the optimal-control
problem it solves every update (apart from any Drake system), the solvers that solve it and the
retry policy and status record of an update, the SQP and its condensed step as one compiled
call.

May import: :mod:`limb_mpc.systems.body`, :mod:`limb_mpc.systems.codegen`,
:mod:`limb_mpc.systems.plant` and :mod:`limb_mpc.systems.estimation` (the plant for the force
law of a push the controller knows, estimation for the sensing settings it checks).
"""
