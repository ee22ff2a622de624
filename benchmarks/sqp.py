"""The SQP path (``controller.solver: sqp``): its QP solvers side by side, the whole process, and
the measures the speed targets are stated in, measured in one run.

    python benchmarks/sqp.py [--runs 3] [--updates 40] [--quick]

1. QP solvers. On the recorded states of benchmarks/mpc.py's configurations (the thesis arm in
   Case 1 ``unknown`` at k = 2, 10, 20, the 7-joint arm at k = 5), stepped in turn state by state
   as there: :class:`~limb_mpc.systems.control.mpc_problem.MpcProblem` with the SQP and each of its
   QP solvers (DAQP, quadprog, Drake's Clarabel on a program updated in place; with DAQP the
   iteration is one generated kernel where the window has at most 30 accelerations, and the
   row "generic iteration" is DAQP without it), with SNOPT, and
   CasADi's sqpmethod + qpOASES built from the problem's description (benchmarks/mpc.py's
   peer). Per-update median and p95 (load and solve, ms), SQP iterations, failures, and the
   largest first-torque difference to IPOPT solved to 1e-10 on the same states (not SNOPT: at
   1e-10 it stops a few 1e-8 rad outside joint 2's active limit, which moves the torque by
   ~5e-3 N m along the cost's flat directions; docs/formulation.md).
2. The whole process: ``limb-mpc run case1 --variant unknown --jobs 1`` with SNOPT and with the
   SQP, with figures and with ``--no-figures``, median wall time of ``--runs`` subprocesses.
3. A summary: the measures the speed targets are stated in (the targets live with the issue).

Prints the tables and writes benchmarks/results/sqp.json (``--quick``: sqp_quick.json, one run
of six states: a smoke test, not a measurement; ``--record``: docs/measurements/sqp.json, where
the docs' numbers come from).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

# benchmarks/common.py: the script's own folder is on sys.path
from common import add_record_options, machine, print_table, results_path, write_results
from mpc import (CasadiPeer, Ours, c_stdout_silenced, configurations, interleaved,
                 real_time_factor, recorded_states)
from limb_mpc.diagrams.simulation import UnreachableTargetWarning
from limb_mpc.systems.control import sqp
from limb_mpc.systems.control.mpc_problem import MpcProblem
from limb_mpc.systems.control.mpc_settings import MpcSettings
from limb_mpc.systems.control.mpc_solvers import SqpSolver, make_solver


class Sqp(Ours):
    """:class:`mpc.Ours` with the SQP and the QP solver ``qp``; counts its iterations. With
    DAQP the iteration is one generated kernel where the window allows
    (systems.control.condensed_step), unless ``condensed_kernel`` is False; the other QP solvers run
    the generic iteration."""

    def __init__(self, c: dict, qp: str, condensed_kernel: bool = True):
        super().__init__(c, "sqp")
        self.solver = SqpSolver(self.problem, qp, condensed=condensed_kernel)
        self.iterations: list[float] = []
        solve = self.solver.solve

        def counted(update, guess, relax_limits=False, multipliers=None):
            outcome = solve(update, guess, relax_limits, multipliers)
            self.iterations.append(outcome.iterations)
            return outcome

        self.solver.solve = counted


class Reference(Ours):
    """:class:`mpc.Ours` with IPOPT at 1e-10."""

    def __init__(self, c: dict):
        super().__init__(c)
        self.problem = MpcProblem(c["arm"], MpcSettings(window_steps=c["k"], solver="ipopt",
                                                         tolerance=1e-10))
        self.solver = make_solver(self.problem)


def replay(c: dict, states) -> list[dict]:
    steppers = {f"sqp+{qp}": Sqp(c, qp) for qp in sqp.QP_SOLVERS}
    steppers["sqp+daqp, generic iteration"] = Sqp(c, "daqp", condensed_kernel=False)
    steppers["snopt"] = Ours(c)
    steppers["casadi sqpmethod+qpoases"] = CasadiPeer(c, "sqpmethod")
    names = list(steppers)
    times, torques = interleaved(steppers, states)
    reference = Reference(c)
    with c_stdout_silenced():
        expected = [reference.step(x)[1] for x in states]
    rows = []
    for name in names:
        differences = [float(np.max(np.abs(a - b))) for a, b in zip(torques[name], expected)
                       if a is not None and b is not None]
        iterations = np.asarray(getattr(steppers[name], "iterations", [np.nan]), float)
        finite = iterations[np.isfinite(iterations)]
        rows.append({"configuration": c["name"], "solver": name, "states": len(states),
                     "median_ms": float(np.median(times[name])),
                     "p95_ms": float(np.percentile(times[name], 95)),
                     "failed": sum(t is None for t in torques[name]),
                     "iterations_median": float(np.median(finite)) if len(finite) else None,
                     "iterations_max": float(np.max(finite)) if len(finite) else None,
                     "torque_max_abs_diff_vs_ipopt_1e-10": max(differences,
                                                               default=float("nan"))})
    return rows


def whole_process(solver: str, figures: bool, runs: int) -> float:
    command = [str(Path(sys.executable).with_name("limb-mpc")), "run", "case1", "--variant",
               "unknown", "--jobs", "1", "--set", f"controller.solver={solver}"]
    if not figures:
        command.append("--no-figures")
    times = []
    for _ in range(runs):
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            subprocess.run(command + ["--out", str(Path(folder) / "run")], check=True,
                           capture_output=True)
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description="The SQP path: QP solvers, whole process, summary.")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--updates", type=int, default=40)
    parser.add_argument("--quick", action="store_true")
    add_record_options(parser)
    options = parser.parse_args()
    warnings.simplefilter("ignore", UnreachableTargetWarning)
    runs, count = (1, 6) if options.quick else (options.runs, options.updates)
    out = {"machine": machine(options.conditions), "runs": runs, "updates": count}

    rows = []
    for c in configurations():
        states = recorded_states(c, count)
        per_run = [replay(c, states) for _ in range(runs)]
        for i, row in enumerate(per_run[0]):
            merged = dict(row)
            for key in ("median_ms", "p95_ms"):
                merged[key] = float(np.median([r[i][key] for r in per_run]))
            rows.append(merged)
    out["per_update"] = rows
    print_table(f"1. One update (load and solve, ms), {count} recorded states, median of {runs} "
                "runs", ["configuration", "solver", "median", "p95", "iterations", "failed",
                         "max |tau - ipopt(1e-10)| N m"],
                [[r["configuration"], r["solver"], f"{r['median_ms']:.3f}", f"{r['p95_ms']:.3f}",
                  "-" if r["iterations_median"] is None
                  else f"{r['iterations_median']:.0f} / {r['iterations_max']:.0f}",
                  r["failed"], f"{r['torque_max_abs_diff_vs_ipopt_1e-10']:.1e}"] for r in rows])

    process = {f"{solver}{'' if figures else ' --no-figures'}": whole_process(solver, figures,
                                                                              runs)
               for solver in ("snopt", "sqp") for figures in (True, False)}
    out["whole_process_s"] = process
    print_table("2. limb-mpc run case1 --variant unknown --jobs 1, whole process",
                ["run", "median wall s"], [[name, f"{s:.2f}"] for name, s in process.items()])

    loop = real_time_factor(runs, "sqp")
    out["case1_unknown_closed_loop_sqp"] = loop
    real_time = loop["real_time_factor"]

    def find(configuration, solver):
        return next(r for r in rows if r["configuration"] == configuration
                    and r["solver"] == solver)

    k2, peer = find("thesis arm k = 2", "sqp+daqp"), find("thesis arm k = 2",
                                                          "casadi sqpmethod+qpoases")
    spatial = find("7-joint arm k = 5", "sqp+daqp")
    # The measures issue-style target tables quote; the targets themselves live with the issue
    # and the notes, not here.
    summary = [
        ("thesis k = 2, ours (sqp) / CasADi sqpmethod+qpOASES, median",
         k2["median_ms"] / peer["median_ms"]),
        ("thesis k = 10 median ms", find("thesis arm k = 10", "sqp+daqp")["median_ms"]),
        ("thesis k = 20 median ms", find("thesis arm k = 20", "sqp+daqp")["median_ms"]),
        ("7-joint k = 5 median ms", spatial["median_ms"]),
        ("7-joint k = 5 p95 ms", spatial["p95_ms"]),
        ("Case 1 unknown real-time factor (sqp), median", real_time),
        ("Case 1 unknown real-time factor (sqp), best", loop["real_time_factor_best"]),
        ("Case 1 unknown real-time factor (sqp), first run of the process",
         loop["real_time_factor_first"]),
        ("whole process (sqp, figures) s", process["sqp"]),
    ]
    table = [[name, f"{value:.3f}"] for name, value in summary]
    out["summary"] = [dict(zip(("measure", "value"), row)) for row in table]
    print_table("3. Summary", ["measure", "measured"], table)
    write_results(out, results_path("sqp_quick.json" if options.quick else "sqp.json",
                                    options.record))


if __name__ == "__main__":
    main()
