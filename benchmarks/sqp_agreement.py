"""The SQP path's closed loops beside SNOPT's and IPOPT's solved to 1e-10, on every variant of
every bundled scenario the SQP accepts, and the two references beside each other.

    python benchmarks/sqp_agreement.py [--only case1,spatial7_push] [--duration S]

Each variant runs three times from the package's own loader (``prepare_run`` with ``--set``
style overrides, then ``simulate_scenario``): ``controller.solver=sqp`` at the scenario's own
tolerance, and SNOPT and IPOPT with ``controller.tolerance=1e-10``. The table gives the largest
joint-angle difference over the run, when it first passes 1e-6 rad, and the updates each
solver relaxed (attempt 4) or held. Where the two references are further apart than the bar,
the scenario's loop amplifies solver round-off (a joint resting on its limit, a push that
drives the arm to its limits) and no solver can be held to the bar there.

Scenarios the SQP refuses (``arm.strength``: the strength surfaces are a second nonlinear
constraint) are skipped and listed. Writes benchmarks/results/sqp_agreement.json. A slow study
(minutes: IPOPT at 1e-10 on the 7-joint arm), not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np

from common import print_table  # benchmarks/common.py: the script's own folder is on sys.path
from limb_mpc.diagrams.runner import prepare_run, simulate_scenario
from limb_mpc.diagrams.simulation import UnreachableTargetWarning
from limb_mpc.scenarios import bundled_scenarios
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.systems.control.mpc_status import Attempt, SolverStatus

RESULTS = Path(__file__).resolve().parent / "results" / "sqp_agreement.json"
BAR_RAD = 1e-5
REFERENCE_TOLERANCE = 1e-10
SOLVERS = {"sqp": [("controller.solver", "sqp")],
           "snopt": [("controller.solver", "snopt"),
                     ("controller.tolerance", REFERENCE_TOLERANCE)],
           "ipopt": [("controller.solver", "ipopt"),
                     ("controller.tolerance", REFERENCE_TOLERANCE)]}


def closed_loops(name: str, extra_sets: list) -> dict[str, dict[str, dict]]:
    """{variant: {solver: arrays}} of one bundled scenario."""
    loops: dict[str, dict[str, dict]] = {}
    for solver, sets in SOLVERS.items():
        prepared = prepare_run(name, sets=sets + extra_sets, force=True)
        for variant, scenario in prepared.variants:
            loops.setdefault(variant, {})[solver] = simulate_scenario(scenario, variant).arrays
    return loops


def apart(a: dict, b: dict) -> tuple[float, float | None]:
    """The largest angle difference (rad) and the first time it passes 1e-6 rad (None)."""
    gaps = np.max(np.abs(a["q"] - b["q"]), axis=1)
    past = np.flatnonzero(gaps > 1e-6)
    return float(gaps.max()), float(a["t"][past[0]]) if len(past) else None


def count(arrays: dict, attempt: Attempt) -> int:
    return int(np.sum(arrays["solver_status"][:, SolverStatus.ATTEMPT] == attempt))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="comma-separated scenario names (default: all bundled)")
    parser.add_argument("--duration", type=float, help="override every scenario's duration, s")
    options = parser.parse_args()
    warnings.simplefilter("ignore", UnreachableTargetWarning)
    names = options.only.split(",") if options.only else list(bundled_scenarios())
    extra = [("duration", options.duration)] if options.duration else []
    rows, skipped = [], {}
    start = time.perf_counter()
    for name in names:
        try:
            loops = closed_loops(name, extra)
        except ScenarioError as error:
            skipped[name] = str(error).splitlines()[0]
            continue
        for variant, by_solver in loops.items():
            row = {"scenario": name, "variant": variant}
            for a, b in (("sqp", "snopt"), ("sqp", "ipopt"), ("snopt", "ipopt")):
                row[f"{a}_vs_{b}_rad"], row[f"{a}_vs_{b}_from_s"] = apart(by_solver[a],
                                                                          by_solver[b])
            for solver, arrays in by_solver.items():
                row[f"{solver}_relaxed"] = count(arrays, Attempt.RELAXED)
                row[f"{solver}_held"] = count(arrays, Attempt.HELD)
            within = [ref for ref in ("snopt", "ipopt") if row[f"sqp_vs_{ref}_rad"] < BAR_RAD]
            row["within_bar_of"] = within
            row["references_within_bar"] = row["snopt_vs_ipopt_rad"] < BAR_RAD
            rows.append(row)
            print(f"{name}/{variant}: sqp-snopt {row['sqp_vs_snopt_rad']:.1e}, sqp-ipopt "
                  f"{row['sqp_vs_ipopt_rad']:.1e}, snopt-ipopt {row['snopt_vs_ipopt_rad']:.1e}",
                  flush=True)

    def when(value):
        return "-" if value is None else f"{value:.2f}"

    print_table(f"SQP closed loops against SNOPT and IPOPT at {REFERENCE_TOLERANCE:g} (max |dq| "
                "rad, from: first time past 1e-6 rad; relaxed/held updates sqp, snopt, ipopt)",
                ["scenario/variant", "sqp-snopt", "from", "sqp-ipopt", "from", "snopt-ipopt",
                 "relaxed", "held", f"sqp < {BAR_RAD:g} of"],
                [[f"{r['scenario']}/{r['variant']}", f"{r['sqp_vs_snopt_rad']:.1e}",
                  when(r["sqp_vs_snopt_from_s"]), f"{r['sqp_vs_ipopt_rad']:.1e}",
                  when(r["sqp_vs_ipopt_from_s"]), f"{r['snopt_vs_ipopt_rad']:.1e}",
                  f"{r['sqp_relaxed']}/{r['snopt_relaxed']}/{r['ipopt_relaxed']}",
                  f"{r['sqp_held']}/{r['snopt_held']}/{r['ipopt_held']}",
                  (" and ".join(r["within_bar_of"]) or "neither")
                  + ("" if r["references_within_bar"] else " (references apart)")]
                 for r in rows])
    for name, reason in skipped.items():
        print(f"skipped {name}: {reason}")
    agreeing = [r for r in rows if r["references_within_bar"]]
    print(f"\nThe SQP within {BAR_RAD:g} rad of both references on "
          f"{sum(len(r['within_bar_of']) == 2 for r in rows)} of {len(rows)} variants, of at "
          f"least one on {sum(bool(r['within_bar_of']) for r in rows)}; the references within "
          f"it of each other on {len(agreeing)}, where the SQP is within it of both on "
          f"{sum(len(r['within_bar_of']) == 2 for r in agreeing)}; "
          f"{time.perf_counter() - start:.0f} s")
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "bar_rad": BAR_RAD, "reference_tolerance": REFERENCE_TOLERANCE,
        "rows": rows, "skipped": skipped}, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
