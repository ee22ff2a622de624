"""Metrics of one run, as plain functions over the logged numpy arrays (no Drake).

Conventions shared by every function:

* ``t`` (N,) are sample times in s, non-decreasing; ``q`` (N, n) joint angles in rad; ``qd`` (n,)
  the desired joint angles in rad, or (N, n) their value at each sample (a reaching task, whose
  desired posture changes: :func:`desired_at_samples`); ``tau`` (N, n) joint torques in N m.
* The joint-angle error is ``q - qd`` (rad), signed, so a positive error means the joint is past
  its target in the positive sense.
* Time integrals use the trapezoidal rule over ``t``, so a non-uniform log (or one cut short by a
  divergence) is weighted by time, not by sample count.
* The torque is a zero-order hold of the controller's output, so for "fraction of time at a limit"
  each torque sample stands for the interval up to the next sample (see
  :func:`torque_limit_fraction`).

:func:`variant_metrics` assembles the per-variant dictionary written to ``metrics.json``; everything
it returns is JSON-serialisable (python floats, lists, ints and ``None`` for undefined values; never
NaN).
"""

import math

import numpy as np

from limb_mpc.diagrams.human_metrics import human_metrics
from limb_mpc.systems.control.mpc_status import Attempt, SolverStatus

__all__ = [
    "rms_angle_error",
    "final_angle_error",
    "max_abs_angle_error",
    "peak_abs_torque",
    "torque_limit_fraction",
    "integral_sq_angle_error",
    "integral_sq_torque",
    "cumulative_sq_angle_error",
    "cumulative_sq_torque",
    "settling_time",
    "desired_at_samples",
    "hand_position_error",
    "rms_hand_error",
    "final_hand_error",
    "steady_offset",
    "estimate_rise_time",
    "solver_statistics",
    "variant_metrics",
    "METRIC_NOTES",
    "metric_label",
]

DEFAULT_SETTLING_TOLERANCE = 0.02  # rad

# What each metric of variant_metrics is, in words, and its unit: the axis labels of the sweep
# figures and the metrics' columns read from here. A per-joint metric's columns name_j1..name_jn
# take its words with the joint's number.
METRIC_NOTES = {
    "rms_angle_error": ("RMS joint-angle error", "rad"),
    "final_angle_error": ("final joint-angle error", "rad"),
    "max_abs_angle_error": ("largest joint-angle error", "rad"),
    "peak_abs_torque": ("peak joint torque", "N m"),
    "torque_limit_fraction": ("time at a torque limit", "fraction"),
    "integral_sq_angle_error": ("integral of the squared angle error", "rad² s"),
    "integral_sq_torque": ("integral of the squared torque", "N² m² s"),
    "settling_time": ("settling time", "s"),
    "solver_failures": ("solver failures", "updates"),
    "solve_time_ms_median": ("median solve time", "ms"),
    "solve_time_ms_p95": ("95th-percentile solve time", "ms"),
    "wall_time_s": ("wall time", "s"),
    "final_hand_error": ("final hand distance from the target", "m"),
    "rms_hand_error": ("RMS hand distance from the target", "m"),
    "steady_offset": ("steady offset under the push", "rad"),
    "estimate_rise_time": ("observer estimate rise time", "s"),
    "diverged_at": ("time of divergence", "s"),
}


def metric_label(column: str) -> str:
    """Axis text of a metric column: ``integral of the squared angle error (rad² s)``; a
    per-joint column ``rms_angle_error_j2`` reads ``RMS joint-angle error, joint 2 (rad)``; a
    column not in :data:`METRIC_NOTES` is its own name."""
    import re

    name, joint = column, None
    match = re.fullmatch(r"(.+)_j(\d+)", column)
    if match and match.group(1) in METRIC_NOTES:
        name, joint = match.group(1), match.group(2)
    if name not in METRIC_NOTES:
        return column
    words, unit = METRIC_NOTES[name]
    return f"{words}{f', joint {joint}' if joint else ''} ({unit})"


def _times(t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"t: must be a non-empty 1-D array of times, got shape {t.shape}")
    if np.any(np.diff(t) < 0):
        raise ValueError("t: sample times must be non-decreasing")
    return t


def _per_joint(name: str, values, num_samples: int | None = None) -> np.ndarray:
    """``values`` as an (N, n) array; a 1-D series is read as a single joint."""
    values = np.asarray(values, dtype=float)
    if values.ndim == 1:
        values = values[:, None]
    if values.ndim != 2 or values.shape[0] == 0:
        raise ValueError(f"{name}: must be a non-empty (N, n) array, got shape {values.shape}")
    if num_samples is not None and values.shape[0] != num_samples:
        raise ValueError(f"{name}: has {values.shape[0]} samples, t has {num_samples}")
    return values


def _angle_error(q, qd, num_samples: int | None = None) -> np.ndarray:
    q = _per_joint("q", q, num_samples)
    qd = np.asarray(qd, dtype=float)
    if qd.ndim == 2 and qd.shape == q.shape:
        return q - qd  # the desired posture at each sample
    qd = qd.reshape(-1)
    if qd.shape != (q.shape[1],):
        raise ValueError(f"qd: must have one angle per joint ({q.shape[1]}) or one row per "
                         f"sample {q.shape}, got {qd.shape}")
    return q - qd


def _cumulative_trapezoid(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Running trapezoidal integral of y (N,) over t (N,), starting at 0 (N,): the partial sums
    of ``np.trapezoid``'s terms (numpy has no cumulative form)."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])


def rms_angle_error(t, q, qd) -> np.ndarray:
    """Time-weighted RMS joint-angle error per joint (n,), rad:
    ``sqrt( (1/T) integral (q_i - qd_i)^2 dt )`` over the logged span T = t[-1] - t[0].

    A single sample (T = 0) has no span to average over; its RMS is that sample's |error|.
    """
    t = _times(t)
    error = _angle_error(q, qd, t.size)
    span = t[-1] - t[0]
    if span == 0:
        return np.abs(error[-1])
    return np.sqrt(np.trapezoid(error ** 2, t, axis=0) / span)


def final_angle_error(q, qd) -> np.ndarray:
    """Signed joint-angle error ``q - qd`` at the last sample, per joint (n,), rad."""
    return _angle_error(q, qd)[-1]


def max_abs_angle_error(q, qd) -> np.ndarray:
    """Largest |q - qd| over the run, per joint (n,), rad. It includes the initial error, which
    in the thesis cases (from rest at q0 toward qd = 0) is the largest."""
    return np.max(np.abs(_angle_error(q, qd)), axis=0)


def peak_abs_torque(tau) -> np.ndarray:
    """Largest |tau| over the run, per joint (n,), N m."""
    return np.max(np.abs(_per_joint("tau", tau)), axis=0)


def torque_limit_fraction(t, tau, lower, upper, rtol: float = 1e-6) -> np.ndarray:
    """Fraction of the run's time (0..1) each joint's torque spends at a torque limit, (n,).

    A torque counts as at a limit when it is within ``rtol * (upper - lower)`` of ``lower`` or
    ``upper`` (or beyond them). The torque is a zero-order hold, so sample k stands for
    ``[t_k, t_{k+1})`` and the last sample, which holds over no logged time, carries no weight;
    a single-sample log is judged by that sample alone.
    """
    t = _times(t)
    tau = _per_joint("tau", tau, t.size)
    lower = np.broadcast_to(np.asarray(lower, dtype=float), (tau.shape[1],))
    upper = np.broadcast_to(np.asarray(upper, dtype=float), (tau.shape[1],))
    band = rtol * (upper - lower)
    at_limit = (tau >= upper - band) | (tau <= lower + band)
    span = t[-1] - t[0]
    if span == 0:
        return at_limit[-1].astype(float)
    held_for = np.diff(t)
    return (held_for @ at_limit[:-1]) / span


def integral_sq_angle_error(t, q, qd) -> float:
    """``integral sum_i (q_i - qd_i)^2 dt`` over the run, rad^2 s (the thesis's "sum of angle
    error square", Figure 15, at its final time)."""
    t = _times(t)
    error = _angle_error(q, qd, t.size)
    return float(np.trapezoid(np.sum(error ** 2, axis=1), t))


def integral_sq_torque(t, tau) -> float:
    """``integral sum_i tau_i^2 dt`` over the run, N^2 m^2 s (Figure 16 at its final time)."""
    t = _times(t)
    tau = _per_joint("tau", tau, t.size)
    return float(np.trapezoid(np.sum(tau ** 2, axis=1), t))


def cumulative_sq_angle_error(t, q, qd) -> np.ndarray:
    """Running ``integral_0^t sum_i (q_i - qd_i)^2 dt'`` at every sample (N,), rad^2 s; the
    curves of the thesis's Figure 15."""
    t = _times(t)
    error = _angle_error(q, qd, t.size)
    return _cumulative_trapezoid(t, np.sum(error ** 2, axis=1))


def cumulative_sq_torque(t, tau) -> np.ndarray:
    """Running ``integral_0^t sum_i tau_i^2 dt'`` at every sample (N,), N^2 m^2 s; the curves of
    the thesis's Figure 16."""
    t = _times(t)
    tau = _per_joint("tau", tau, t.size)
    return _cumulative_trapezoid(t, np.sum(tau ** 2, axis=1))


def settling_time(t, q, qd, tolerance: float = DEFAULT_SETTLING_TOLERANCE,
                  after: float = 0.0) -> float | None:
    """The earliest sample time (s), no earlier than ``after``, from which every joint stays
    within ``tolerance`` (rad) of ``qd`` until the end of the run.

    ``None`` if the arm never settles, including when it is outside the band at the last sample
    (a run that ends while pushed away has not settled, however briefly it was inside before), or
    when no sample lies at or after ``after``. Resolution is one log sample; no crossing is
    interpolated.
    """
    t = _times(t)
    error = _angle_error(q, qd, t.size)
    considered = t >= after
    if not np.any(considered):
        return None
    t, error = t[considered], error[considered]
    inside = np.all(np.abs(error) <= tolerance, axis=1)
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    first_settled = 0 if outside.size == 0 else outside[-1] + 1
    return float(t[first_settled])


def desired_at_samples(t, times, values) -> np.ndarray:
    """The desired value active at each sample time: ``values[k]`` (K, ...) from ``times[k]``
    (K,) s on, the first one before ``times[0]``; (N, ...)."""
    t = _times(t)
    times = np.asarray(times, dtype=float).reshape(-1)
    values = np.asarray(values, dtype=float)
    if values.shape[0] != times.size or times.size == 0:
        raise ValueError(f"values: must have one row per time ({times.size}), got shape "
                         f"{values.shape}")
    index = np.maximum(np.searchsorted(times, t, side="right") - 1, 0)
    return values[index]


def hand_position_error(hand, hand_target) -> np.ndarray:
    """The hand's distance from its target at each sample (N,), m, from the hand's world
    positions (N, 3) and the target active at each sample (N, 3) or one target (3,)."""
    hand = _per_joint("hand", hand)
    return np.linalg.norm(hand - np.asarray(hand_target, dtype=float), axis=1)


def rms_hand_error(t, hand, hand_target) -> float:
    """Time-weighted RMS of the hand's distance from its target, m:
    ``sqrt( (1/T) integral |p_hand - p_target|^2 dt )`` (a single sample: its distance)."""
    t = _times(t)
    error = hand_position_error(hand, hand_target)
    if error.size != t.size:
        raise ValueError(f"hand: has {error.size} samples, t has {t.size}")
    span = t[-1] - t[0]
    if span == 0:
        return float(error[-1])
    return float(np.sqrt(np.trapezoid(error ** 2, t) / span))


def steady_offset(t, q, qd, window, span: float = 0.25) -> np.ndarray | None:
    """Per joint, the mean of q - qd over the last ``span`` s of a push's ``window`` (start,
    end): how far the pushed arm is held from its target once the push is steady; None for a
    window shorter than twice ``span`` or outside the run."""
    t, q = _times(t), np.asarray(q, float)
    start, end = float(window[0]), min(float(window[1]), float(t[-1]))
    if end - start < 2 * span:
        return None
    held = (t >= end - span) & (t < end)
    qd = np.broadcast_to(np.asarray(qd, float), q.shape)  # one posture, or one per sample
    return np.mean(q[held] - qd[held], axis=0)


def estimate_rise_time(t, estimate, external, onset: float, fraction: float = 0.95):
    """Seconds from ``onset`` until the observer's estimate first holds ``fraction`` of the
    external joint torque on the joint that torque loads most; None if it never does."""
    t = _times(t)
    estimate, external = np.asarray(estimate, float), np.asarray(external, float)
    after = t >= onset
    if not after.any() or not np.any(external[after]):
        return None
    joint = int(np.argmax(np.abs(external[after]).max(axis=0)))
    reached = after & (np.abs(external[:, joint]) > 0) & (
        np.sign(estimate[:, joint]) == np.sign(external[:, joint])) & (
        np.abs(estimate[:, joint]) >= fraction * np.abs(external[:, joint]))
    return float(t[np.argmax(reached)] - onset) if reached.any() else None


def final_hand_error(hand, hand_target) -> float:
    """The hand's distance from its target at the last sample, m."""
    return float(hand_position_error(hand, hand_target)[-1])


def solver_statistics(solver_status) -> dict:
    """Summary of the controller's solver log: (K, 8) rows, columns
    ``limb_mpc.systems.control.mpc_status.SolverStatus``.

    Rows whose success flag is NaN (the state before the first update) are not updates and are
    ignored. Returns:

    * ``updates``: the number of updates counted;
    * ``solver_failures``: updates where no attempt succeeded (success == 0);
    * ``failed_attempts``: failed solver attempts summed over all updates, including those that
      a restart then rescued;
    * ``solve_time_ms_median``, ``solve_time_ms_p95``: wall-clock time in the solver per update,
      ms (``None`` with no timed update);
    * ``held_updates``: updates that held the last torque (attempt == 3).
    """
    status = np.asarray(solver_status, dtype=float)
    if status.size == 0:
        status = status.reshape(0, 8)
    if status.ndim != 2 or status.shape[1] < 7:  # the time column (8th) is not needed here
        raise ValueError(f"solver_status: must be a (K, 8) array, got shape {status.shape}")
    updates = status[np.isfinite(status[:, SolverStatus.SUCCESS])]
    solve_ms = updates[:, SolverStatus.SOLVE_TIME] * 1e3
    solve_ms = solve_ms[np.isfinite(solve_ms)]
    timed = solve_ms.size > 0
    return {
        "updates": int(updates.shape[0]),
        "solver_failures": int(np.sum(updates[:, SolverStatus.SUCCESS] == 0)),
        "failed_attempts": int(np.nansum(updates[:, SolverStatus.FAILURES])),
        "solve_time_ms_median": float(np.median(solve_ms)) if timed else None,
        "solve_time_ms_p95": float(np.percentile(solve_ms, 95)) if timed else None,
        "held_updates": int(np.sum(updates[:, SolverStatus.ATTEMPT] == Attempt.HELD)),
    }


def _json_number(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _json_time(value) -> float | None:
    """A time (s) as written: rounded to the nanosecond, far below any log period, so that the
    sample k * 0.01 s reads 0.57 rather than the binary sum's 0.5700000000000001."""
    return None if value is None else round(float(value), 9)


def _json_list(values) -> list:
    return [_json_number(v) for v in np.asarray(values, dtype=float).reshape(-1)]


def variant_metrics(arrays: dict, wall_time_s: float) -> dict:
    """The ``metrics.json`` entry of one variant, from its arrays (the run's ``timeseries.npz``
    keys without the ``V/`` prefix: ``t``, ``q``, ``qd``, ``tau``, ``tau_lower``, ``tau_upper``,
    ``solver_status``) and the wall-clock time of its simulation (s).

    Per-joint lists: ``rms_angle_error``, ``final_angle_error``, ``max_abs_angle_error`` (rad),
    ``peak_abs_torque`` (N m), ``torque_limit_fraction`` (0..1). Scalars:
    ``integral_sq_angle_error`` (rad^2 s), ``integral_sq_torque`` (N^2 m^2 s), ``settling_time``
    (s, ``None`` if never), ``solver_failures``, ``solve_time_ms_median``,
    ``solve_time_ms_p95`` (ms), ``wall_time_s`` (s). Undefined values are ``None``, never NaN.

    With the desired-state arrays of a run (``desired_times``, ``desired_postures``,
    ``desired_targets``, ``hand``; limb_mpc.diagrams.runner.variant_arrays) the angle errors
    are taken against the posture active at each sample (a reaching task's changes), settling is
    looked for after the last change, and two scalars are added: ``final_hand_error`` and
    ``rms_hand_error`` (m), the hand's distance from its target at the end and its RMS.

    With a disturbance lasting at least 0.5 s, ``steady_offset`` (per joint, rad) is the mean of
    q - qd over the last 0.25 s of the longest one; with a disturbance observer's arrays
    (``disturbance_estimate``, ``external_torque``), ``estimate_rise_time`` (s) is the time from
    the first onset until the estimate holds 95% of the external torque on its main joint.
    With fatigue's arrays, the muscles' metrics of :func:`limb_mpc.diagrams.human_metrics.
    human_metrics`.

    ``settling_time`` is the classic control one: the time after which every joint stays within
    0.02 rad of where it comes to rest (its mean over the run's last 0.25 s), a log sample's
    time rounded to the nanosecond; an arm still
    swinging by more than the band at the end has not settled (``None``). Against qd itself it would be undefined for every
    thesis case: qd_2 = 0 lies beyond joint 2's limit, and the torque penalty W3 leaves joint 1
    short of qd_1 = 0 even undisturbed (docs/reproduction.md); the angle errors above show
    those offsets.
    """
    t, q, qd, tau = arrays["t"], arrays["q"], arrays["qd"], arrays["tau"]
    solver = solver_statistics(arrays["solver_status"])
    changes = arrays.get("desired_times")
    last_change = 0.0
    if changes is not None and np.asarray(changes).size > 1:
        qd = desired_at_samples(t, changes, arrays["desired_postures"])
        last_change = float(np.asarray(changes)[-1])
    rest = np.mean(q[t >= t[-1] - 0.25], axis=0)
    settled = settling_time(t, q, rest, after=last_change)
    hand = {}
    if "hand" in arrays and changes is not None:
        targets = desired_at_samples(t, changes, arrays["desired_targets"])
        hand = {"final_hand_error": _json_number(final_hand_error(arrays["hand"], targets)),
                "rms_hand_error": _json_number(rms_hand_error(t, arrays["hand"], targets))}
    return {
        "rms_angle_error": _json_list(rms_angle_error(t, q, qd)),
        "final_angle_error": _json_list(final_angle_error(q, qd)),
        "max_abs_angle_error": _json_list(max_abs_angle_error(q, qd)),
        "peak_abs_torque": _json_list(peak_abs_torque(tau)),
        "torque_limit_fraction": _json_list(torque_limit_fraction(
            t, tau, arrays["tau_lower"], arrays["tau_upper"])),
        "integral_sq_angle_error": _json_number(integral_sq_angle_error(t, q, qd)),
        "integral_sq_torque": _json_number(integral_sq_torque(t, tau)),
        "settling_time": _json_time(settled),
        "solver_failures": solver["solver_failures"],
        "solve_time_ms_median": solver["solve_time_ms_median"],
        "solve_time_ms_p95": solver["solve_time_ms_p95"],
        "wall_time_s": _json_number(wall_time_s),
        **hand,
        **_push_metrics(arrays, t, q, qd),
        **human_metrics(arrays),
    }


def _push_metrics(arrays: dict, t, q, qd) -> dict:
    """``steady_offset`` (per joint, rad, of the longest push) when the run has a push long
    enough; ``estimate_rise_time`` (s) with a disturbance observer's arrays."""
    windows = np.asarray(arrays.get("disturbance_windows", np.zeros((0, 2))), float).reshape(-1, 2)
    if not len(windows):
        return {}
    longest = windows[int(np.argmax(windows[:, 1] - windows[:, 0]))]
    offset = steady_offset(t, q, qd, longest)
    result = {"steady_offset": None if offset is None else _json_list(offset)}
    if "disturbance_estimate" in arrays:
        rise = estimate_rise_time(t, arrays["disturbance_estimate"], arrays["external_torque"],
                                  float(windows[:, 0].min()))
        result["estimate_rise_time"] = None if rise is None else _json_number(rise)
    return result
