"""Synthetic run folders, written through limb_mpc.diagrams.run_folder as ``limb-mpc run`` writes
them, for the tests of the figures and the animation (no simulation needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from limb_mpc.diagrams import metrics
from limb_mpc.diagrams.run_folder import write_run
from limb_mpc.systems.body.arm_parameters import ArmParameters

THESIS_Q0 = np.array([1.39623, -0.6108, 0.26179])
# A reach posture of the 7-joint arm, inside its joint limits.
SPATIAL_Q0 = np.array([0.9, 0.5, -0.3, -1.2, 0.4, 0.2, -0.1])
SOLVER_STATUS_COLUMNS = ("success", "solve_time_s", "objective", "iterations", "attempt",
                         "solver_code", "failed_attempts", "time")
_ARM_FIELDS = ("a", "d", "alpha", "theta_offset", "mass", "com", "inertia", "q_lower",
               "q_upper", "tau_lower", "tau_upper", "gravity", "name")


def synthetic_variant(kind_offset: float, duration: float = 2.0, log_period: float = 0.01,
                      window=(0.4, 1.5), arm: ArmParameters | None = None) -> dict:
    """One variant's arrays, shaped as the CLI saves them. On the thesis's limb (the default) the
    arm decays from the thesis's q0 toward qd = 0 and is pushed off by ``kind_offset`` rad while
    a 4 N force acts up at the elbow; on the 7-joint arm it decays from a reach posture toward
    qd = 0 while a 3-D 10 N push acts mid-forearm."""
    spatial = arm is not None and arm.num_joints == 7
    arm = arm or ArmParameters.upper_limb_50th()
    n = arm.num_joints
    t = np.round(np.arange(0.0, duration + 1e-9, log_period), 10)
    active = (t >= window[0]) & (t < window[1])
    q0 = SPATIAL_Q0 if spatial else THESIS_Q0
    pattern = np.resize([1.0, -0.5, 0.2], n)
    q = q0 * np.exp(-6 * t)[:, None] + kind_offset * active[:, None] * pattern
    tau = np.column_stack([40 * np.exp(-5 * t) + 6, 3 * np.exp(-5 * t) + 1, np.full_like(t, 0.1)]
                          + [np.exp(-4 * t) * (j + 1) for j in range(n - 3)])
    tau[:5, 0] = arm.tau_upper[0]  # at the torque limit for the first samples
    force = np.zeros((t.size, 3))
    if spatial:
        force[active] = 10.0 * np.array([0.0, 0.6, 0.8])
        link, point = 5, [0.0, -0.12, 0.0]
    else:
        force[active, 1] = 4.0
        link, point = 1, [0.0, 0.0, 0.0]  # the elbow: distance 0.29827 along link 1
    solver_t = np.round(np.arange(0.0, duration + 1e-9, 0.05), 10)
    solver_status = np.column_stack([
        np.ones_like(solver_t), np.full_like(solver_t, 0.004), np.ones_like(solver_t),
        np.full_like(solver_t, np.nan), np.zeros_like(solver_t), np.ones_like(solver_t),
        np.zeros_like(solver_t), solver_t])
    solver_status[0] = np.nan
    return {
        "t": t, "q": q, "v": np.gradient(q, t, axis=0), "tau": tau, "force": force,
        "solver_t": solver_t, "solver_status": solver_status,
        "solver_status_columns": np.array(SOLVER_STATUS_COLUMNS), "qd": np.zeros(n),
        "tau_lower": np.array(arm.tau_lower), "tau_upper": np.array(arm.tau_upper),
        "q_lower": np.array(arm.q_lower), "q_upper": np.array(arm.q_upper),
        "disturbance_windows": np.array([list(window)]),
        "disturbance_kinds": np.array(["unknown"]),
        "disturbance_links": np.array([link]),
        "disturbance_points": np.array([point]),
        "link_lengths": np.array(arm.a),
    }


def arm_data(arm: ArmParameters) -> dict:
    """The arm as the resolved scenario spells it: every field, as plain lists."""
    def plain(value):
        return value.tolist() if isinstance(value, np.ndarray) else value
    return {name: plain(getattr(arm, name)) for name in _ARM_FIELDS}


def make_run_folder(run_dir: Path, variant_names=("unknown", "measured", "known"),
                    scenario: str = "synthetic_case", arm: ArmParameters | None = None,
                    **variant_options) -> Path:
    """A run folder with ``timeseries.npz``, ``metrics.json`` and ``scenario.yaml`` (the
    scenario's name and its arm in full), written by the run-folder module's writer."""
    run_dir.mkdir(parents=True, exist_ok=True)
    variants = {name: synthetic_variant(0.05 * (len(variant_names) - i), arm=arm,
                                        **variant_options)
                for i, name in enumerate(variant_names)}
    run_metrics = {"scenario": scenario,
                   "variants": {name: metrics.variant_metrics(arrays, 0.1)
                                for name, arrays in variants.items()}}
    document = {"name": scenario, "arm": arm_data(arm or ArmParameters.upper_limb_50th())}
    write_run(run_dir, run_metrics, variants, yaml.safe_dump(document, sort_keys=False))
    return run_dir
