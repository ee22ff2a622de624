"""limb-mpc: a Drake simulator of an adaptive digital-human upper limb.

The names a script needs are here, each loaded on first use (PEP 562), so ``import limb_mpc``
costs no Drake import::

    import limb_mpc

    summary = limb_mpc.run_scenario("case1", out="runs/case1", sets=[("duration", 2.0)],
                                    jobs=1)  # jobs > 1 from a script: under a __main__ guard
    run = limb_mpc.load_run("runs/case1")        # pandas DataFrames (limb-mpc[analysis])
    run.variants["known"][["t", "q1", "tau1"]]

==================  =========================================================================
``load_scenario``   read and resolve a scenario's variants (:mod:`limb_mpc.scenarios.loading`)
``run_scenario``    validate, simulate every variant and write a run folder; ``run`` is the
                    same function (:mod:`limb_mpc.diagrams.runner`)
``simulate``        one closed loop from a ``ClosedLoop`` or Python objects
                    (:mod:`limb_mpc.diagrams.simulation`)
``ClosedLoop``      everything a closed loop is built from; ``closed_loop(scenario)`` resolves
                    one from a scenario (:mod:`limb_mpc.scenarios.closed_loop`)
``ArmParameters``   an arm's DH table, inertias and limits
                    (:mod:`limb_mpc.systems.body.arm_parameters`)
``Disturbance``     a push on the arm (:mod:`limb_mpc.systems.plant.disturbances`)
``MpcSettings``     the controller's settings (:mod:`limb_mpc.systems.control.mpc_settings`)
``sweep``           run a sweep file into a folder (:func:`limb_mpc.diagrams.sweep.run_sweep`)
``load_run``        a run folder as DataFrames (:mod:`limb_mpc.diagrams.tables`)
``load_sweep``      a sweep folder's ``results.csv`` as a typed DataFrame
==================  =========================================================================

The subpackages are :mod:`limb_mpc.systems` (the arm, its dynamics, the disturbances, the
controller), :mod:`limb_mpc.diagrams` (the closed loop, runs, sweeps and what they write) and
:mod:`limb_mpc.scenarios` (the scenario format and the bundled scenarios); the command line is
:mod:`limb_mpc.cli`.
"""

import importlib

# name -> (module, attribute): what the front door lends, imported when first asked for.
_EXPORTS = {
    "load_scenario": ("limb_mpc.scenarios.loading", "load_scenario"),
    "run_scenario": ("limb_mpc.diagrams.runner", "run_scenario"),
    "run": ("limb_mpc.diagrams.runner", "run_scenario"),
    "simulate": ("limb_mpc.diagrams.simulation", "simulate"),
    "ClosedLoop": ("limb_mpc.scenarios.closed_loop", "ClosedLoop"),
    "closed_loop": ("limb_mpc.scenarios.closed_loop", "closed_loop"),
    "ArmParameters": ("limb_mpc.systems.body.arm_parameters", "ArmParameters"),
    "Disturbance": ("limb_mpc.systems.plant.disturbances", "Disturbance"),
    "MpcSettings": ("limb_mpc.systems.control.mpc_settings", "MpcSettings"),
    "sweep": ("limb_mpc.diagrams.sweep", "run_sweep"),
    "load_run": ("limb_mpc.diagrams.tables", "load_run"),
    "load_sweep": ("limb_mpc.diagrams.tables", "load_sweep"),
}

__all__ = ["__version__", *_EXPORTS]


def _version() -> str:
    """The installed package's version; read on first use, as ``importlib.metadata`` alone
    costs more than the rest of ``limb-mpc list``."""
    from importlib import metadata

    try:
        return metadata.version("limb-mpc")
    except metadata.PackageNotFoundError:  # a checkout that was never installed
        return "0+unknown"


def __getattr__(name: str):
    if name == "__version__":
        globals()[name] = value = _version()
        return value
    try:
        module, attribute = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'limb_mpc' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
