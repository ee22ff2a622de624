"""Microseconds per call of the recursive Lagrangian (systems/body/dynamics.py) beside Drake's
MultibodyPlant called from Python, measured in the same run.

    /work/venv/bin/python benchmarks/dynamics.py

Each figure is the median over REPEATS timeit loops of the per-call time; the loop length is chosen
by ``Timer.autorange`` (>= 0.2 s a loop). MultibodyPlant's figures include what a Python caller
must do per call: set the state in the context, then compute (forward dynamics: M, C, tau_g and a
numpy solve). Also, informational: the same functions on AutoDiffXd (derivatives with respect to
q, v and the third argument) and the one-off cost of building them symbolically. The table is
printed and written to benchmarks/results/dynamics.json.
"""

from __future__ import annotations

import json
import platform
import statistics
import sys
import time
import timeit
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import numpy as np  # noqa: E402
from pydrake.autodiffutils import InitializeAutoDiff  # noqa: E402
from pydrake.multibody.tree import MultibodyForces  # noqa: E402
from pydrake.symbolic import Variable  # noqa: E402

from limb_mpc.systems.body import dynamics  # noqa: E402
from limb_mpc.systems.body.arm_parameters import ArmParameters  # noqa: E402
from limb_mpc.systems.body.multibody_reference import build_multibody_plant  # noqa: E402
from common import print_table  # noqa: E402  (run as a script, benchmarks/ is on sys.path)

REPEATS = 7
RESULTS = ROOT / "benchmarks" / "results" / "dynamics.json"
ARMS = (ArmParameters.upper_limb_50th, ArmParameters.spatial_arm_7dof)


def microseconds_per_call(function) -> float:
    timer = timeit.Timer(function)
    number, _ = timer.autorange()
    return statistics.median(timer.repeat(repeat=REPEATS, number=number)) / number * 1e6


def sample_state(params: ArmParameters, seed: int = 0):
    rng = np.random.default_rng(seed)
    n = params.num_joints
    q = rng.uniform(params.q_lower, params.q_upper)
    return q, rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)


def plant_functions(params: ArmParameters, q, v, vdot, tau):
    plant = build_multibody_plant(params)
    context = plant.CreateDefaultContext()
    x = np.concatenate([q, v])
    forces = MultibodyForces(plant)

    def inverse():
        plant.SetPositionsAndVelocities(context, x)
        plant.CalcForceElementsContribution(context, forces)  # gravity
        return plant.CalcInverseDynamics(context, vdot, forces)

    def mass():
        plant.SetPositions(context, q)
        return plant.CalcMassMatrix(context)

    def forward():
        plant.SetPositionsAndVelocities(context, x)
        M = plant.CalcMassMatrix(context)
        rhs = (tau - plant.CalcBiasTerm(context)
               + plant.CalcGravityGeneralizedForces(context))
        return np.linalg.solve(M, rhs)

    return {"inverse_dynamics": inverse, "mass_matrix": mass, "forward_dynamics": forward}


def our_functions(params: ArmParameters, q, v, vdot, tau):
    return {
        "inverse_dynamics": lambda: dynamics.inverse_dynamics(params, q, v, vdot),
        "mass_matrix": lambda: dynamics.mass_matrix(params, q),
        "forward_dynamics": lambda: dynamics.forward_dynamics(params, q, v, tau),
    }


def check_agreement(ours, theirs) -> None:
    for name in ours:
        difference = np.abs(np.asarray(ours[name]()) - np.asarray(theirs[name]())).max()
        if difference > 1e-9:
            raise AssertionError(f"{name}: ours and MultibodyPlant differ by {difference:.2e}")


def float_rows() -> list[dict]:
    rows = []
    for make in ARMS:
        params = make()
        state = sample_state(params)
        ours, theirs = our_functions(params, *state), plant_functions(params, *state)
        check_agreement(ours, theirs)
        for name in ours:
            ours_us = microseconds_per_call(ours[name])
            plant_us = microseconds_per_call(theirs[name])
            rows.append({"function": name, "n": params.num_joints, "arm": params.name,
                         "ours_us": ours_us, "multibody_plant_us": plant_us,
                         "ratio": ours_us / plant_us})
    return rows


def autodiff_rows(float_results: list[dict]) -> list[dict]:
    """Ours on AutoDiffXd, 3n derivatives (q, v and vdot or tau), beside ours on floats."""
    float_us = {(r["function"], r["n"]): r["ours_us"] for r in float_results}
    rows = []
    for make in ARMS:
        params = make()
        n = params.num_joints
        q, v, vdot, _ = sample_state(params)
        ad = InitializeAutoDiff(np.concatenate([q, v, vdot])).flatten()
        aq, av, aw = ad[:n], ad[n:2 * n], ad[2 * n:]
        functions = {
            "inverse_dynamics": lambda: dynamics.inverse_dynamics(params, aq, av, aw),
            "mass_matrix": lambda: dynamics.mass_matrix(params, aq),
            "forward_dynamics": lambda: dynamics.forward_dynamics(params, aq, av, aw),
        }
        for name, function in functions.items():
            rows.append({"function": name, "n": n, "derivatives": 3 * n,
                         "autodiff_us": microseconds_per_call(function),
                         "float_us": float_us[(name, n)]})
    return rows


def symbolic_rows() -> list[dict]:
    """One-off cost of building each function as symbolic Expressions of q, v, vdot (or tau)."""
    rows = []
    for make in ARMS:
        params = make()
        n = params.num_joints
        q, v, w = (np.array([Variable(f"{s}{i}") for i in range(n)]) for s in ("q", "v", "w"))
        builds = {
            "inverse_dynamics": lambda: dynamics.inverse_dynamics(params, q, v, w),
            "mass_matrix": lambda: dynamics.mass_matrix(params, q),
            "forward_dynamics": lambda: dynamics.forward_dynamics(params, q, v, w),
        }
        for name, build in builds.items():
            start = time.perf_counter()
            build()
            rows.append({"function": name, "n": n,
                         "build_ms": (time.perf_counter() - start) * 1e3})
    return rows


def main() -> None:
    results = {
        "environment": {"python": platform.python_version(), "drake": metadata.version("drake"),
                        "numpy": np.__version__, "machine": platform.machine(),
                        "repeats": REPEATS, "statistic": "median us per call"},
        "float": float_rows(),
        "symbolic_build": symbolic_rows(),
    }
    results["autodiff"] = autodiff_rows(results["float"])
    print_table("float64: ours vs MultibodyPlant from Python (us per call, median)",
                ["function", "n", "ours us", "MBP us", "ratio"],
                [[r["function"], r["n"], f"{r['ours_us']:.1f}", f"{r['multibody_plant_us']:.1f}",
                  f"{r['ratio']:.2f}"] for r in results["float"]])
    print_table("AutoDiffXd, ours (informational)",
                ["function", "n", "derivatives", "autodiff us", "float us", "slowdown"],
                [[r["function"], r["n"], r["derivatives"], f"{r['autodiff_us']:.0f}",
                  f"{r['float_us']:.1f}", f"{r['autodiff_us'] / r['float_us']:.0f}x"]
                 for r in results["autodiff"]])
    print_table("symbolic Expression build, ours, once (informational)",
                ["function", "n", "build ms"],
                [[r["function"], r["n"], f"{r['build_ms']:.1f}"]
                 for r in results["symbolic_build"]])
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"\nwritten {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
