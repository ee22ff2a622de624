"""Case 1 ``unknown`` as a CasADi user would write it: the peer of ``limb-mpc run case1 --variant
unknown`` in benchmarks/whole_process.py.

    python benchmarks/casadi_closed_loop.py [--out DIR] [--no-figures]

Self-contained on purpose (CasADi, numpy and, for the figures, Matplotlib; nothing from
limb-mpc), so that its whole process costs what such a script costs. The same closed loop as the
bundled ``case1`` scenario's ``unknown`` variant:

* the plant: the thesis's planar 50th-percentile limb (Sheth 2010, Tables 3-4; link i's centre
  of mass half way along it, its moment of inertia about the plane's normal as printed), its
  equation of motion ``M(q) a + bias(q, v) + gravity(q) = tau + J_e(q)^T F`` by Lagrange's
  equations on CasADi SX (``M`` the Hessian of the kinetic energy in v, ``bias`` from its mixed
  derivatives, ``gravity`` the gradient of the potential energy); ``F`` a 4 N push straight up
  at the elbow (the end of link 1) for 0.4 <= t < 4.5 s, unknown to the controller; 5 s from
  the thesis's q0 at rest toward qd = 0;
* the controller: every 50 ms, over a window of k = 2 steps, the thesis's cost (W1 = 3282.806,
  W2 = 10, W3 = 0.1 on every joint, one torque held over the window and penalised k times), the
  Taylor prediction ``q_{y+1} = q_y + dt v_y + dt^2/2 a_y``, ``v_{y+1} = v_y + dt a_y`` (eq 3.8),
  the dynamics as equalities in the accelerations and the torque, the joint-angle limits on
  q_1..q_k and the torque limits: ``casadi.nlpsol`` with ``sqpmethod`` and qpOASES (exact
  Hessian, tolerance 1e-6, at most 500 iterations), warm-started from its last solution shifted
  one step and its multipliers; the first update starts from the model's rollout under 1 N m
  (Table 5), a joint that would cross a limit stopped there; a failed solve is solved once more
  without the angle limits (limb-mpc's ``infeasible_limits: relax``); the first torque, clipped
  to the limits, held until the next update;
* the plant integrated by fixed-step Runge-Kutta 4 at 2.5 ms (limb-mpc: Drake's error-controlled
  Runge-Kutta 3 at accuracy 1e-6), the state logged every 10 ms.

It writes ``timeseries.npz`` (t, q, v, tau, force, solver_t and each update's solve time,
success and whether the limits were relaxed) and, unless ``--no-figures``, ``angle_error.png``
and ``torque.png``: limb-mpc's two Case 1 figures for one variant (one subplot per joint, the
disturbance shaded, the limits dashed where they fit or named above the axes, a detail inset
from 0.3 s, the legend below; the same size, fixed layout, 130 dpi and PNG compression level 1).

What it leaves out of what ``limb-mpc run`` does: the scenario file, its validation and the
resolved scenario written back, ``metrics.json`` and the printed table of metrics, the retry
restarts (gravity torque, zero torque) and the held torque after three failures (Case 1 needs
none), the per-update status columns beyond those above, the progress line, and the
off-scale-limit logic for a limit whose side changes (fixed here to Case 1's).
"""

import argparse
import time
from pathlib import Path

import casadi as ca
import numpy as np

# Sheth (2010), Tables 3-4: the 50th-percentile limb (arm, forearm, hand).
LENGTH = np.array([0.29827, 0.247374, 0.1717])   # m
MASS = np.array([2.8, 0.6, 0.1])                  # kg
INERTIA = np.array([0.233, 0.00305, 0.0002])      # kg m^2 about each centre of mass, plane normal
Q_LOWER, Q_UPPER = np.array([-0.401, -2.58, -0.9861]), np.array([2.155, -0.218, 1.2042])  # rad
TAU_LOWER, TAU_UPPER = np.array([-47.0, -58.7, -6.0]), np.array([66.0, 60.3, 12.2])      # N m
GRAVITY = 9.81                                    # m/s^2, along -y

# Table 5 and Tables 7-8, row 1.
Q0, QD = np.array([1.39623, -0.6108, 0.26179]), np.zeros(3)
DT, K = 0.05, 2
W1, W2, W3 = 3282.806, 10.0, 0.1
INITIAL_TORQUE = 1.0
DURATION, LOG_PERIOD, SUBSTEPS = 5.0, 0.01, 4

# Table 6, Case 1: 4 N straight up at the elbow, unknown to the controller.
PUSH, PUSH_START, PUSH_END = 4.0, 0.4, 4.5


def arm_dynamics():
    """``residual(q, v, a, tau, f)`` = M a + bias + gravity - J_e^T [0, f] - tau and
    ``forward(q, v, tau, f)`` = the acceleration, by Lagrange's equations of the planar chain."""
    q, v, a = ca.SX.sym("q", 3), ca.SX.sym("v", 3), ca.SX.sym("a", 3)
    tau, f = ca.SX.sym("tau", 3), ca.SX.sym("f")
    kinetic, potential, joint, heading = 0, 0, ca.SX.zeros(2), 0
    elbow = None
    for i in range(3):
        heading = heading + q[i]
        along = ca.vertcat(ca.cos(heading), ca.sin(heading))
        centre = joint + LENGTH[i] / 2 * along
        speed = ca.mtimes(ca.jacobian(centre, q), v)
        kinetic += 0.5 * MASS[i] * ca.dot(speed, speed) + 0.5 * INERTIA[i] * ca.sum1(v[:i + 1]) ** 2
        potential += MASS[i] * GRAVITY * centre[1]
        joint = joint + LENGTH[i] * along
        if i == 0:
            elbow = joint
    mass_matrix, momentum = ca.hessian(kinetic, v)[0], ca.gradient(kinetic, v)
    bias = ca.mtimes(ca.jacobian(momentum, q), v) - ca.gradient(kinetic, q)
    push = ca.mtimes(ca.jacobian(elbow, q).T, ca.vertcat(0, f))
    free = bias + ca.gradient(potential, q) - push
    residual = ca.Function("residual", [q, v, a, tau, f], [ca.mtimes(mass_matrix, a) + free - tau])
    forward = ca.Function("forward", [q, v, tau, f], [ca.solve(mass_matrix, tau - free)])
    return residual, forward


def plant_step(forward):
    """One log period of the plant, fixed-step RK4: (x, tau, f) -> x after LOG_PERIOD."""
    x, tau, f = ca.SX.sym("x", 6), ca.SX.sym("tau", 3), ca.SX.sym("f")

    def rate(state):
        return ca.vertcat(state[3:], forward(state[:3], state[3:], tau, f))

    h, state = LOG_PERIOD / SUBSTEPS, x
    for _ in range(SUBSTEPS):
        k1 = rate(state)
        k2 = rate(state + h / 2 * k1)
        k3 = rate(state + h / 2 * k2)
        k4 = rate(state + h * k3)
        state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("plant_step", [x, tau, f], [state])


def mpc_solver(residual):
    """The window's NLP over [a_0, a_1, tau] with the measured state as parameter."""
    a, tau, x0 = ca.SX.sym("a", 3 * K), ca.SX.sym("tau", 3), ca.SX.sym("x0", 6)
    q, v = x0[:3], x0[3:]
    cost, dynamics, angles = 0, [], []
    for y in range(K):
        a_y = a[3 * y:3 * y + 3]
        dynamics.append(residual(q, v, a_y, tau, 0))  # the push is unknown to the model
        q, v = q + DT * v + DT ** 2 / 2 * a_y, v + DT * a_y
        angles.append(q)
        cost += W1 * ca.sumsqr(QD - q) + W2 * ca.sumsqr(v) + W3 * ca.sumsqr(tau)
    nlp = {"x": ca.vertcat(a, tau), "p": x0, "f": cost,
           "g": ca.vertcat(*dynamics, *angles)}
    options = {"qpsol": "qpoases", "print_time": False, "print_header": False,
               "print_iteration": False, "print_status": False, "tol_pr": 1e-6, "tol_du": 1e-6,
               "max_iter": 500, "error_on_fail": False,
               "qpsol_options": {"printLevel": "none", "error_on_fail": False,
                                 "enableEqualities": True}}
    return ca.nlpsol("mpc", "sqpmethod", nlp, options)


def rollout_guess(forward, x0) -> np.ndarray:
    """The model's accelerations along its Taylor rollout under the initial torque."""
    torque = np.clip(np.full(3, INITIAL_TORQUE), TAU_LOWER, TAU_UPPER)
    q, v, guess = x0[:3].copy(), x0[3:].copy(), []
    for _ in range(K):
        a = np.array(forward(q, v, torque, 0)).ravel()
        q_next = q + DT * v + DT ** 2 / 2 * a
        stopped = (q_next < Q_LOWER) | (q_next > Q_UPPER)
        a[stopped] = -v[stopped] / DT
        guess.append(a)
        q, v = q + DT * v + DT ** 2 / 2 * a, v + DT * a
    return np.concatenate(guess + [torque])


def shifted(solution: np.ndarray) -> np.ndarray:
    """The last solution one step earlier: a_0 <- a_1 (the last step and the torque kept)."""
    guess = solution.copy()
    guess[:3 * (K - 1)] = solution[3:3 * K]
    return guess


def simulate():
    residual, forward = arm_dynamics()
    step, solver = plant_step(forward), mpc_solver(residual)
    limits = (np.concatenate([np.zeros(3 * K), np.tile(Q_LOWER, K)]),
              np.concatenate([np.zeros(3 * K), np.tile(Q_UPPER, K)]))
    relaxed = (np.concatenate([np.zeros(3 * K), np.full(3 * K, -np.inf)]),
               np.concatenate([np.zeros(3 * K), np.full(3 * K, np.inf)]))
    lbx = np.concatenate([np.full(3 * K, -np.inf), TAU_LOWER])
    ubx = np.concatenate([np.full(3 * K, np.inf), TAU_UPPER])
    updates, per_update = round(DURATION / DT), round(DT / LOG_PERIOD)
    x = np.concatenate([Q0, np.zeros(3)])
    log_x, log_tau, log_f = [x], [], []
    solve_ms, success, relax = [], [], []
    last, multipliers = None, {}
    for update in range(updates):
        t = update * DT
        guess = rollout_guess(forward, x) if last is None else shifted(last)
        start = time.perf_counter()
        for lower, upper in (limits, relaxed):
            solution = solver(x0=guess, p=x, lbx=lbx, ubx=ubx, lbg=lower, ubg=upper,
                              **multipliers)
            if solver.stats()["success"]:
                break
        solve_ms.append((time.perf_counter() - start) * 1e3)
        success.append(solver.stats()["success"])
        relax.append(lower is relaxed[0])
        if success[-1]:
            last = np.array(solution["x"]).ravel()
            multipliers = {"lam_x0": shifted(np.array(solution["lam_x"]).ravel()),
                           "lam_g0": np.array(solution["lam_g"]).ravel()}
        torque = np.clip(last[3 * K:] if last is not None else guess[3 * K:], TAU_LOWER,
                         TAU_UPPER)
        force = PUSH if PUSH_START <= t < PUSH_END else 0.0
        for _ in range(per_update):
            x = np.array(step(x, torque, force)).ravel()
            log_x.append(x)
            log_tau.append(torque)
            log_f.append(force)
    log_x = np.array(log_x)
    return {"t": np.arange(len(log_x)) * LOG_PERIOD, "q": log_x[:, :3], "v": log_x[:, 3:],
            # the torque and force held over each log period, the last one repeated at the end
            "tau": np.array(log_tau + log_tau[-1:]),
            "force": np.array([[0.0, f, 0.0] for f in log_f + log_f[-1:]]),
            "solver_t": np.arange(updates) * DT, "solve_ms": np.array(solve_ms),
            "success": np.array(success), "relaxed": np.array(relax)}


def draw_figures(series: dict, out: Path) -> None:
    # Imported here: a run without figures does not pay for Matplotlib.
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    plt.rcParams.update({"font.size": 10, "axes.labelsize": 10, "legend.fontsize": 9,
                         "xtick.labelsize": 9, "ytick.labelsize": 9, "axes.grid": True,
                         "grid.alpha": 0.3})
    shade = dict(color="tab:orange", alpha=0.13, linewidth=0)
    dashed = dict(color="0.35", linestyle="--", linewidth=1.0)
    t = series["t"]
    figures = (("angle_error.png", "joint angle error", "rad", series["q"] - QD, Q_LOWER - QD,
                Q_UPPER - QD, "joint limit", "default"),
               ("torque.png", "joint torque", "N m", series["tau"], TAU_LOWER, TAU_UPPER,
                "torque limit", "steps-post"))
    for name, quantity, unit, values, lower, upper, limit_label, drawstyle in figures:
        # limb-mpc's fixed layout, in inches: 0.8 left, 0.15 right, 0.55 on top for the title,
        # 0.87 below for the time label and the legend, 0.42 between the axes.
        width, height, gap = 8.0, 7.8, 0.42
        figure, axes = plt.subplots(3, 1, sharex=True, figsize=(width, height))
        axes_height = (height - 0.55 - 0.87 - 2 * gap) / 3
        figure.subplots_adjust(left=0.8 / width, right=1 - 0.15 / width, top=1 - 0.55 / height,
                               bottom=0.87 / height, hspace=gap / axes_height)
        figure.suptitle(f"case1: {quantity}", fontweight="bold", y=1 - 0.12 / height, va="top")
        drawn_limit = False
        for joint, ax in enumerate(axes):
            y = values[:, joint]
            ax.axvspan(PUSH_START, PUSH_END, **shade)
            ax.plot(t, y, color="tab:red", linewidth=1.4, label="unknown", drawstyle=drawstyle)
            ax.axhline(0.0, color="black", linewidth=0.6)
            low, high = float(y.min()), float(y.max())
            span, off_scale = max(high - low, 1e-9), []
            for limit in (lower[joint], upper[joint]):
                if max(high, limit) - min(low, limit) <= 1.5 * span:
                    low, high = min(low, limit), max(high, limit)
                    ax.axhline(limit, **dashed)
                    drawn_limit = True
                else:
                    off_scale.append(f"{limit:g}")
            margin = 0.08 * (high - low)
            ax.set_ylim(low - margin, high + margin)
            if off_scale:
                ax.set_title(f"limit{'s' if len(off_scale) > 1 else ''} {', '.join(off_scale)} "
                             f"{unit} off scale", loc="right", fontsize=8, color="0.35")
            ax.set_ylabel(f"joint {joint + 1} {quantity[6:]} ({unit})")
            detail = y[t >= PUSH_START - 0.1]
            d_low, d_high = float(detail.min()), float(detail.max())
            full_low, full_high = ax.get_ylim()
            if 1e-9 < d_high - d_low <= 0.25 * (full_high - full_low):
                d_margin = max(0.12 * (d_high - d_low), 1e-3 * max(abs(d_low), abs(d_high), 1))
                level = (0.5 * (d_low + d_high) - full_low) / (full_high - full_low)
                inset = ax.inset_axes((0.36, 0.15 if level > 0.5 else 0.5, 0.62, 0.42))
                inset.axvspan(PUSH_START, PUSH_END, **shade)
                inset.plot(t, y, color="tab:red", linewidth=1.2, drawstyle=drawstyle)
                for limit in (lower[joint], upper[joint]):
                    if d_low - d_margin <= limit <= d_high + d_margin:
                        inset.axhline(limit, **dashed)
                inset.set_xlim(PUSH_START - 0.1, t[-1])
                inset.set_ylim(d_low - d_margin, d_high + d_margin)
                inset.tick_params(labelsize=7)
                inset.set_title(f"detail from {PUSH_START - 0.1:g} s", fontsize=7, loc="left",
                                pad=2)
                ax.indicate_inset_zoom(inset, edgecolor="0.4", alpha=0.6)
        axes[-1].set_xlabel("time (s)")
        axes[-1].set_xlim(0.0, t[-1])
        handles = [axes[0].lines[0], Patch(label="disturbance active", **shade)]
        if drawn_limit:
            handles.append(axes[0].plot([], [], label=limit_label, **dashed)[0])
        figure.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False,
                      bbox_to_anchor=(0.5, 0.02))
        figure.savefig(out / name, dpi=130, pil_kwargs={"compress_level": 1})
        plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description="Case 1 unknown in CasADi (sqpmethod + qpOASES).")
    parser.add_argument("--out", type=Path, default=Path("runs/casadi_case1"))
    parser.add_argument("--no-figures", action="store_true")
    options = parser.parse_args()
    start = time.perf_counter()
    series = simulate()
    simulated = time.perf_counter() - start
    options.out.mkdir(parents=True, exist_ok=True)
    np.savez(options.out / "timeseries.npz", **series)
    if not options.no_figures:
        draw_figures(series, options.out)
    print(f"case1 unknown (CasADi sqpmethod + qpOASES): simulated 5 s in {simulated:.2f} s, "
          f"{int(np.sum(~series['success']))} failed updates, {int(np.sum(series['relaxed']))} "
          f"relaxed; median solve {np.median(series['solve_ms']):.2f} ms; wrote {options.out}/")


if __name__ == "__main__":
    main()
