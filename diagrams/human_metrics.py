"""Metrics of a human arm's muscles, pure functions over a run's arrays (diagrams.metrics adds
them to a variant's ``metrics.json`` entry when the run has fatigue's arrays).

The available torque at a sample is the fresh strength in the direction of the demanded torque
times that direction's residual capacity (systems.plant.fatigue_system); the strength used is the
demanded torque over it.
"""

import numpy as np

__all__ = ["available_torque", "strength_used", "endurance_time", "time_above",
           "human_metrics"]

USED_THRESHOLD = 0.9  # time_above_90pct


def available_torque(tau, strength_lower, strength_upper, capacity) -> np.ndarray:
    """(N, n) N m, >= 0: what the muscles can give in the direction of each demanded torque."""
    tau = np.asarray(tau, float)
    n = tau.shape[1]
    capacity = np.asarray(capacity, float)
    return np.where(tau >= 0, np.asarray(strength_upper) * capacity[:, :n],
                    -np.asarray(strength_lower) * capacity[:, n:])


def strength_used(tau, strength_lower, strength_upper, capacity) -> np.ndarray:
    """(N, n): |demanded torque| / available torque (> 1: more than the muscles can give; inf
    when they can give nothing and something is asked)."""
    available = available_torque(tau, strength_lower, strength_upper, capacity)
    demanded = np.abs(np.asarray(tau, float))
    with np.errstate(divide="ignore", invalid="ignore"):
        used = np.where(demanded > 0, demanded / available, 0.0)
    return used


def endurance_time(t, used) -> list:
    """Per joint, the first time (s) the demanded torque exceeds the available one (used > 1),
    None if never."""
    t = np.asarray(t, float)
    result = []
    for column in np.asarray(used).T:
        beyond = np.flatnonzero(column > 1.0 + 1e-9)
        result.append(float(t[beyond[0]]) if beyond.size else None)
    return result


def time_above(t, used, threshold: float = USED_THRESHOLD) -> np.ndarray:
    """Per joint, the time (s) spent above ``threshold`` of the available torque (each sample
    counts for the interval to the next)."""
    t = np.asarray(t, float)
    durations = np.diff(t, append=t[-1])
    return ((np.asarray(used) > threshold) * durations[:, None]).sum(axis=0)


def human_metrics(arrays: dict) -> dict:
    """``strength_used_peak``, ``strength_used_mean`` (per joint, fractions of the available
    torque; capped at 10, an ask of nothing from nothing counting 0), ``time_above_90pct``
    (per joint, s), ``endurance_time`` (per joint, s or None) and ``capacity_at_end`` (per joint,
    the lower of its two directions' residual capacity at the last sample); {} without fatigue's
    arrays."""
    if "capacity" not in arrays:
        return {}
    t, tau, capacity = arrays["t"], arrays["tau"], arrays["capacity"]
    used = strength_used(tau, arrays["strength_lower"], arrays["strength_upper"], capacity)
    capped = np.minimum(used, 10.0)
    n = np.shape(tau)[1]
    weights = np.diff(np.asarray(t, float), append=t[-1])
    mean = (capped * weights[:, None]).sum(axis=0) / max(float(weights.sum()), 1e-12)
    end = np.minimum(capacity[-1, :n], capacity[-1, n:])
    return {
        "strength_used_peak": [float(x) for x in capped.max(axis=0)],
        "strength_used_mean": [float(x) for x in mean],
        "time_above_90pct": [float(x) for x in time_above(t, used)],
        "endurance_time": endurance_time(t, used),
        "capacity_at_end": [float(x) for x in end],
    }
