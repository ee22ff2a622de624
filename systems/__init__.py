"""The leaf systems and the numerics they share, one room (subpackage) per thing modelled:

=========================================  ====================================================
:mod:`~limb_mpc.systems.body`              the arm's parameters and the numerics of its motion:
                                           dynamics, joint stops, strength, fatigue, posture
:mod:`~limb_mpc.systems.codegen`           the dynamics generated as C, compiled and cached
:mod:`~limb_mpc.systems.plant`             the arm, its fatigue, the pushes on it and the
                                           desired state as LeafSystems
:mod:`~limb_mpc.systems.estimation`        the sensed state and the disturbance observer
:mod:`~limb_mpc.systems.control`           the MPC, its problem, settings and solvers
=========================================  ====================================================

Each room's ``__init__`` says which other rooms it may import, in that order (body <- codegen
<- plant, estimation <- control); nothing here imports :mod:`limb_mpc.scenarios` or
:mod:`limb_mpc.diagrams` (tests/product/test_layering.py checks both).

Beside the rooms, below all of them: ``field_doc`` (how a configuration field documents its unit,
allowed values and meaning). It imports no limb_mpc module, and every room may import it."""

if not __name__.startswith("limb_mpc."):
    raise ImportError(f"import limb_mpc.systems, not {__name__}: the checkout's folders are the "
                      "installed package limb_mpc's (pip install -e .)")
