"""Per-update solve time of the controller's problem beside CasADi peers of the same problem,
and the closed loop's real-time factor, measured in one run.

    python benchmarks/mpc.py [--runs 3] [--updates 40] [--quick]

1. Recorded states. One closed loop per configuration (``limb_mpc.diagrams.simulation.simulate``
   at the default settings but the window): the thesis arm in Case 1 ``unknown`` (a 4 N push up
   at the elbow from 0.4 s, from the thesis's q0 toward qd = 0) at k = 2, 10, 20, and the
   7-joint arm reaching with a 10 N push on the forearm at k = 5 (``spatial7_push``'s ``unknown``
   set-up). The state logged at each update instant is what that update measured; the first
   ``--updates`` are replayed, so every solver sees the same states.
2. Replay, interleaved. On each state, in an order rotated state by state so machine load
   hits all alike: ours (:class:`limb_mpc.systems.control.mpc_problem.MpcProblem` with SNOPT, and
   with the SQP of ``limb_mpc.systems.control.sqp``: its ``load``, its ``shifted_guess`` of its own
   last solution, its ``solve``; the time includes the load), and CasADi ``nlpsol`` peers (sqpmethod + qpOASES, IPOPT) built from the problem's
   own :class:`~limb_mpc.systems.control.mpc_problem.ProblemDescription` (its cost matrices, state
   maps, limit rows and bounds) with the residual of ``kernels.dynamics_residual`` on CasADi SX; each
   peer gets the loaded cost terms and bounds as parameters and starts from our
   ``shifted_guess`` of its own last solution. Every solver gets one more solve without the
   angle limits when a solve fails (the controller's relaxation). Each run builds fresh
   solvers; the table gives the median over runs of each run's median and p95, and of the
   per-run ratios ours (SNOPT) / this and ours (SQP) / this.
3. Case 1 ``unknown``, 5 s, the bundled default settings, with SNOPT and with the SQP: the
   real-time factor = 5 s / wall time of ``simulate()``, median of ``--runs``.

Prints a table and writes benchmarks/results/mpc.json (``--quick``: mpc_quick.json, one run of
fewer states: a smoke test, not a measurement; ``--record``: docs/measurements/mpc.json, where the
docs' numbers come from).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import subprocess
import sys
import time
import warnings
from importlib import metadata
from pathlib import Path

import casadi
import numpy as np

from limb_mpc.diagrams.simulation import UnreachableTargetWarning, simulate
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.codegen import kernels
from limb_mpc.systems.control.mpc import MpcSettings
from limb_mpc.systems.control.mpc_problem import MpcProblem
from limb_mpc.systems.control.mpc_policy import solve_with_retries
from limb_mpc.systems.control.mpc_solvers import make_solver
from limb_mpc.systems.plant.disturbances import Disturbance
# benchmarks/common.py: the script's own folder is on sys.path
from common import add_record_options, machine, print_table, results_path, write_results

THESIS_Q0 = np.array([1.39623, -0.6108, 0.26179])
SPATIAL_Q0 = np.array([0.2, 0.2, 0.0, -0.5, 0.0, 0.0, 0.0])
SPATIAL_QD = np.array([0.6, 0.3, 0.2, -1.2, 0.1, 0.2, 0.0])
PEERS = {"casadi sqpmethod+qpoases": "sqpmethod", "casadi ipopt": "ipopt"}


def configurations() -> list[dict]:
    thesis, spatial = ArmParameters.upper_limb_50th(), ArmParameters.spatial_arm_7dof()
    case1 = Disturbance(profile="constant", magnitude=4.0, direction_deg=90.0, link=1,
                        distance=0.29827, start=0.4, end=4.5, kind="unknown")
    forearm = Disturbance(profile="constant", magnitude=10.0, direction=[0.0, 0.8, 0.6], link=5,
                          point=[0.0, -0.123687, 0.0], start=1.0, end=2.0, kind="unknown")
    rows = [dict(name=f"thesis arm k = {k}", arm=thesis, q0=THESIS_Q0, qd=np.zeros(3), k=k,
                 push=case1, duration=5.0) for k in (2, 10, 20)]
    rows.append(dict(name="7-joint arm k = 5", arm=spatial, q0=SPATIAL_Q0, qd=SPATIAL_QD, k=5,
                     push=forearm, duration=3.0))
    return rows


@contextlib.contextmanager
def c_stdout_silenced():
    """qpOASES prints from C on every QP: send the process's stdout to /dev/null meanwhile."""
    libc = ctypes.CDLL(None)
    libc.fflush(None)
    saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        yield
    finally:
        libc.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def recorded_states(c: dict, count: int) -> list[np.ndarray]:
    """The states the closed loop's first ``count`` updates measured, [q, v] each."""
    settings = MpcSettings(window_steps=c["k"])
    result = simulate(c["arm"], c["q0"], np.zeros(len(c["q0"])), c["qd"],
                      min(c["duration"], settings.dt * count), disturbances=[c["push"]],
                      settings=settings, log_period=settings.dt / 5)
    rows = [int(np.argmin(np.abs(result.t - t))) for t in result.solver_t[:count]]
    return [np.concatenate([result.q[i], result.v[i]]) for i in rows]


class Ours:
    """An update as the controller makes it: describe, warm start, the package's retry policy
    (``solve_with_retries``: restarts, then relaxed limits)."""

    def __init__(self, c: dict, solver: str = "snopt"):
        self.problem = MpcProblem(c["arm"], MpcSettings(window_steps=c["k"], solver=solver))
        self.solver = make_solver(self.problem)
        self.qd, self.n, self.last, self.multipliers = c["qd"], len(c["qd"]), None, None
        self.torque = None
        self.initial = np.clip(np.ones(self.n), c["arm"].tau_lower, c["arm"].tau_upper)

    def step(self, x) -> tuple[float, np.ndarray | None]:
        p, n = self.problem, self.n
        start = time.perf_counter()
        d = p.describe(x[:n], x[n:], self.qd, np.zeros(n), p.modelled_forces(0.0))
        if self.last is None:
            guess, multipliers = d.rollout_guess(self.initial), None
        else:
            guess = p.shifted_guess(self.last)
            multipliers = p.shifted_multipliers(self.multipliers)
        held = d.gravity_torque() if self.last is None else self.torque
        outcome = solve_with_retries(self.solver, d, guess, held, relax=True,
                                     warm_multipliers=multipliers)
        elapsed = (time.perf_counter() - start) * 1e3
        if not outcome.success:
            return elapsed, None
        self.last, self.multipliers, self.torque = (outcome.solution, outcome.multipliers,
                                                    outcome.torque)
        return elapsed, outcome.torque


class CasadiPeer:
    """The same problem in ``casadi.nlpsol``, built from the problem's description only.

    Decision vector: the problem's. Parameters: q0, v0, the loaded linear and constant cost
    terms, the modelled forces and the observer's torque. Cost 1/2 x^T H x + g^T x + c; the
    constraints the residual of each step and the limit rows, with the description's bounds."""

    def __init__(self, c: dict, method: str):
        start = time.perf_counter()
        self.loader = Ours(c)
        problem = self.loader.problem
        n = problem.n
        d = problem.describe(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
                             problem.modelled_forces(0.0))
        model, n, k, size = problem.model, problem.n, problem.k, len(d.cost_linear)
        modelled = problem.measured + problem.known
        x = casadi.SX.sym("x", size)
        q0, v0, g = casadi.SX.sym("q0", n), casadi.SX.sym("v0", n), casadi.SX.sym("g", size)
        constant, offset = casadi.SX.sym("c"), casadi.SX.sym("offset", n)
        forces = casadi.SX.sym("forces", max(1, d.forces.size))
        residuals = []
        for y in range(k):
            q = q0 + y * problem.dt * v0 + casadi.mtimes(casadi.DM(d.angle_map[y]), x)
            v = v0 + casadi.mtimes(casadi.DM(d.speed_map[y]), x)
            step_forces = [forces[(p * k + y) * 3:(p * k + y) * 3 + 3] for p in range(len(modelled))]
            a = x[d.layout.a[y][0]:d.layout.a[y][-1] + 1]
            tau_indices = d.layout.tau[min(y, len(d.layout.tau) - 1)]
            residual = kernels.dynamics_residual(
                model, [q[i] for i in range(n)], [v[i] for i in range(n)], [a[i] for i in range(n)],
                step_forces, [dd.link for dd in modelled], [dd.local_point(model) for dd in modelled])
            residuals.append(casadi.vertcat(*residual) - x[tau_indices[0]:tau_indices[-1] + 1]
                             - offset)
        cost = 0.5 * casadi.mtimes([x.T, casadi.DM(d.cost_hessian), x]) + casadi.dot(g, x) + constant
        nlp = {"x": x, "p": casadi.vertcat(q0, v0, g, constant, forces, offset), "f": cost,
               "g": casadi.vertcat(*residuals, casadi.mtimes(casadi.DM(d.limit_matrix), x))}
        tol, cap = d.tolerance, d.max_iterations
        if method == "ipopt":
            options = {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": tol,
                                                      "constr_viol_tol": tol, "max_iter": cap}}
        else:
            # qpOASES needs enableEqualities (equality rows always in the working set): without
            # it its first factorisation fails on these QPs from k = 10 on.
            options = {"qpsol": "qpoases", "print_time": False, "print_header": False,
                       "print_iteration": False, "print_status": False, "tol_pr": tol,
                       "tol_du": tol, "max_iter": cap, "error_on_fail": False,
                       "qpsol_options": {"printLevel": "none", "error_on_fail": False,
                                         "enableEqualities": True}}
        with c_stdout_silenced():
            self.solver = casadi.nlpsol("peer", method, nlp, options)
        self.method, self.k, self.n, self.last, self.multipliers = method, k, n, None, None
        self.build_s = time.perf_counter() - start

    def step(self, x) -> tuple[float, np.ndarray | None]:
        loader, n = self.loader, self.n
        p = loader.problem
        # The update's numbers, handed over as parameters (not timed).
        d = p.describe(x[:n], x[n:], loader.qd, np.zeros(n), p.modelled_forces(0.0))
        start = time.perf_counter()
        guess = d.rollout_guess(loader.initial) if self.last is None else p.shifted_guess(self.last)
        parameters = np.concatenate([x[:n], x[n:], d.cost_linear, [d.cost_constant],
                                     d.forces.ravel() if d.forces.size else [0.0],
                                     d.torque_offset])
        zeros, unlimited = np.zeros(self.k * n), np.full(self.k * n, np.inf)
        solution = None
        for lower, upper in ((d.limit_lower, d.limit_upper), (-unlimited, unlimited)):
            arguments = dict(x0=guess, p=parameters, lbx=d.variable_lower, ubx=d.variable_upper,
                             lbg=np.concatenate([zeros, lower]), ubg=np.concatenate([zeros, upper]))
            if self.method != "ipopt" and self.multipliers is not None:
                arguments["lam_x0"], arguments["lam_g0"] = self.multipliers
            try:
                solution = self.solver(**arguments)
                if self.solver.stats()["success"]:
                    break
            except RuntimeError:  # an internal solver error is a failed solve
                pass
            solution = None
        elapsed = (time.perf_counter() - start) * 1e3
        if solution is None:
            return elapsed, None
        self.last = np.array(solution["x"]).ravel()
        self.multipliers = (p.shifted_guess(np.array(solution["lam_x"]).ravel()),
                            np.array(solution["lam_g"]).ravel())
        return elapsed, np.clip(self.last[d.layout.tau[0]], d.variable_lower[d.layout.tau[0]],
                                d.variable_upper[d.layout.tau[0]])


def interleaved(steppers: dict, states: list[np.ndarray]) -> tuple[dict, dict]:
    """Every stepper's (ms, torque) on every state, stepped in turn, the order rotating from
    state to state so that no solver always runs first (or right after another)."""
    names = list(steppers)
    times = {name: [] for name in names}
    torques = {name: [] for name in names}
    with c_stdout_silenced():
        for index, x in enumerate(states):
            for name in names[index % len(names):] + names[:index % len(names)]:
                ms, torque = steppers[name].step(x)
                times[name].append(ms)
                torques[name].append(torque)
    return times, torques


def replay(c: dict, states: list[np.ndarray]) -> dict:
    """One run: fresh solvers stepped in turn on every state."""
    steppers = ({"ours (snopt)": Ours(c), "ours (sqp)": Ours(c, "sqp")}
                | {name: CasadiPeer(c, m) for name, m in PEERS.items()})
    names = list(steppers)
    times, torques = interleaved(steppers, states)
    run = {}
    for name in names:
        differences = [float(np.max(np.abs(a - b))) for a, b in
                       zip(torques[name], torques["ours (snopt)"]) if a is not None and b is not None]
        run[name] = {"median_ms": float(np.median(times[name])),
                     "p95_ms": float(np.percentile(times[name], 95)),
                     "failed": sum(t is None for t in torques[name]),
                     "torque_max_abs_diff_vs_ours": max(differences, default=float("nan"))}
    return run


def closed_loop_walls(runs: int, solver: str) -> list[float]:
    """Case 1 ``unknown``'s 5 s closed loop ``runs`` times in this process: simulate()'s
    wall_time_s (Initialize and AdvanceTo, the diagram's build aside) of each."""
    c = configurations()[0]
    return [simulate(c["arm"], c["q0"], np.zeros(3), c["qd"], 5.0, disturbances=[c["push"]],
                     settings=MpcSettings(solver=solver)).wall_time_s for _ in range(runs)]


def real_time_factor(runs: int, solver: str = "snopt") -> dict:
    """The real-time factor of Case 1 ``unknown`` (5 s / the median wall time), from one fresh
    interpreter running the loop 1 + 3 ``runs`` times: the first run (the process's first
    closed loop: kernels loaded, caches cold) is reported apart and left out of the median, and
    the fresh process keeps what a benchmark ran before (CasADi's and IPOPT's solvers, their
    threads) out of the measurement. On this 2-core VM a single 5 s loop varies by up to 1.8x
    from run to run on a quiet machine, hence the many runs and the minimum beside the median."""
    result = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--closed-loop",
                             solver, "--runs", str(1 + 3 * runs)], check=True,
                            capture_output=True, text=True)
    walls = json.loads(result.stdout.strip().splitlines()[-1])
    first, rest = walls[0], walls[1:]
    return {"solver": solver, "first_wall_s": first, "wall_s": rest,
            "real_time_factor": 5.0 / float(np.median(rest)),
            "real_time_factor_best": 5.0 / float(np.min(rest)),
            "real_time_factor_first": 5.0 / first}


def main() -> None:
    parser = argparse.ArgumentParser(description="The controller's problem beside CasADi peers.")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--updates", type=int, default=40)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--closed-loop", metavar="SOLVER",
                        help="only print Case 1's closed-loop wall times as JSON (real_time_factor"
                             "'s child process)")
    add_record_options(parser)
    options = parser.parse_args()
    # The thesis's qd = 0 lies beyond joint 2's limit on purpose (docs/formulation.md).
    warnings.simplefilter("ignore", UnreachableTargetWarning)
    if options.closed_loop:
        print(json.dumps(closed_loop_walls(options.runs, options.closed_loop)))
        return
    runs, count = (1, 6) if options.quick else (options.runs, options.updates)
    out = {"machine": {**machine(options.conditions), "drake": metadata.version("drake"),
                       "casadi": metadata.version("casadi")}, "runs": runs, "updates": count}
    rows, table = [], []
    for c in configurations():
        states = recorded_states(c, count)
        per_run = [replay(c, states) for _ in range(runs)]
        ours = "ours (snopt)"
        for name in per_run[0]:
            def median_of(key):
                return float(np.median([r[name][key] for r in per_run]))
            ratio = float(np.median([r[ours]["median_ms"] / r[name]["median_ms"] for r in per_run]))
            sqp_ratio = float(np.median([r["ours (sqp)"]["median_ms"] / r[name]["median_ms"]
                                         for r in per_run]))
            row = {"configuration": c["name"], "solver": name, "states": len(states),
                   "runs": runs, "median_ms": median_of("median_ms"), "p95_ms": median_of("p95_ms"),
                   "ours_over_this": ratio, "sqp_over_this": sqp_ratio, "failed": max(r[name]["failed"] for r in per_run),
                   "torque_max_abs_diff_vs_ours": max(r[name]["torque_max_abs_diff_vs_ours"]
                                                      for r in per_run)}
            rows.append(row)
            table.append([c["name"], name, f"{row['median_ms']:.2f}", f"{row['p95_ms']:.2f}",
                          f"{ratio:.2f}", f"{sqp_ratio:.2f}", row["failed"],
                          f"{row['torque_max_abs_diff_vs_ours']:.1e}"])
    print_table(f"Per-update solve time, {count} recorded states, median of {runs} runs",
                ["configuration", "solver", "median ms", "p95 ms", "ours (snopt) / this",
                 "ours (sqp) / this", "failed", "max |tau - ours (snopt)| N m"], table)
    loops = {solver: real_time_factor(runs, solver) for solver in ("snopt", "sqp")}
    loop = loops["snopt"]
    print_table("Case 1 unknown, 5 s closed loop, a fresh process (first run apart)",
                ["solver", "median wall s", "real-time factor", "best", "first run"],
                [[solver, f"{np.median(r['wall_s']):.3f}", f"{r['real_time_factor']:.1f}",
                  f"{r['real_time_factor_best']:.1f}", f"{r['real_time_factor_first']:.1f}"]
                 for solver, r in loops.items()])
    out.update({"per_update": rows, "case1_unknown_closed_loop": loop,
                "case1_unknown_closed_loop_sqp": loops["sqp"]})
    write_results(out, results_path("mpc_quick.json" if options.quick else "mpc.json",
                                    options.record))


if __name__ == "__main__":
    main()
