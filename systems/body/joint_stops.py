"""Passive joint moments at the end of range: the joint stops of a human arm.

Past a joint limit the capsule, ligaments and stretched antagonists resist with a moment that
rises steeply with the overshoot. The moment of joint i, with ``d_u = q - q_upper`` and
``d_l = q_lower - q`` the overshoots past its upper and lower limits (negative inside the range),

    P(q, v) = - K s(d_u / b) d_u - D s(d_u / b) v  +  K s(d_l / b) d_l - D s(d_l / b) v

    s(x) = 0 (x <= 0),   10 x^3 - 15 x^4 + 6 x^5 (0 < x < 1),   1 (x >= 1)

is OpenSim's ``CoordinateLimitForce`` (Delp et al. 2007): a stiffness ``K`` and a damping ``D``
that are both switched on by the one step ``s`` over a transition band ``b`` past the limit,
``s`` being Simbody's quintic step (``SimTK::Function::Step``) that the class uses, so a
``CoordinateLimitForce`` with the same stiffness, damping and transition gives the same moment
(tests/systems/test_opensim_stops.py). OpenSim states a rotational coordinate's parameters in
degrees: its stiffness is ``K pi / 180`` N m/deg, its damping ``D pi / 180`` N m/(deg/s), its
transition ``b 180 / pi`` deg. The moment is exactly zero inside the range, and its value, slope
and curvature are continuous at the limit and at the band's end (s' and s'' vanish at x = 0 and
x = 1: no kink for the integrator to hunt). The stiffness part is conservative, with the
potential, per overshoot ``d`` and ``x = d / b``,

    U(d) = K b^2 (2 x^5 - 5 x^6 / 2 + 6 x^7 / 7)     (0 <= d <= b)
    U(d) = K (5 b^2 / 14 + (d^2 - b^2) / 2)          (d > b)

the same as OpenSim's ``computePotentialEnergy``; the damping part only dissipates
(``-D s v^2 <= 0``).

Parameters. No physiological set of end-of-range moments for the shoulder, elbow and wrist was
found that could be confirmed from two independent copies (Riener & Edrich 1999 covers the hip,
knee and ankle; OpenSim's ``CoordinateLimitForce`` defaults are placeholders), so the defaults
are a stated assumption (docs/human.md, "Joint stops"): the stop holds the joint's own strongest
torque (the larger of ``|tau_lower|``, ``|tau_upper|``) ``reach = 0.1`` rad past the limit,
``K = max|tau| / reach``, the band is 0.05 rad, and the damping is critical for the joint's own
inertia at mid-range, ``D = 2 sqrt(K M_ii(q_mid))``. A scenario may give its own.
"""


import math
from dataclasses import dataclass, field

import numpy as np

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters

__all__ = ["JointStops", "JointStopsConfig", "passive_moment", "passive_moment_derivatives",
           "stop_potential_energy", "DEFAULT_BAND", "DEFAULT_REACH"]

DEFAULT_BAND = 0.05  # rad
DEFAULT_REACH = 0.1  # rad past the limit where the default stop holds the joint's strongest torque


@dataclass
class JointStopsConfig:
    """The joint stops of a scenario's arm (``arm.joint_stops``; ``null`` turns them off).
    Each list holds one value for every joint or one per joint; ``null`` derives the default
    of the module docstring from the arm. Each field's metadata ``doc`` is its (unit, allowed
    values, meaning) for the scenario reference."""

    stiffness: list[float] | None = field(default=None, metadata={"doc": (
        "N m/rad", "1 or one per joint, finite, >= 0, or null",
        "the stop's stiffness past the band; null: the joint's strongest torque limit over "
        "0.1 rad")})
    damping: list[float] | None = field(default=None, metadata={"doc": (
        "N m s/rad", "1 or one per joint, finite, >= 0, or null",
        "the stop's damping past the band; null: critical for the joint's inertia at "
        "mid-range")})
    band: list[float] = field(default_factory=lambda: [DEFAULT_BAND], metadata={"doc": (
        "rad", "1 or one per joint, finite, > 0",
        "the transition band past the limit over which stiffness and damping rise from zero")})

    def validate(self, num_joints: int, where: str = "arm.joint_stops") -> None:
        """Raise ValueError naming the key path and the allowed range."""
        for name, low, unit in (("stiffness", 0.0, "N m/rad"), ("damping", 0.0, "N m s/rad"),
                                ("band", None, "rad")):
            values = getattr(self, name)
            if values is None:
                continue
            if isinstance(values, (int, float)):
                values = [values]
            if len(values) not in (1, num_joints):
                raise ValueError(f"{where}.{name}: must have 1 or {num_joints} entries, "
                                 f"got {len(values)}: {list(values)}")
            for j, value in enumerate(values):
                if isinstance(value, bool) or not isinstance(value, (int, float)) \
                        or not math.isfinite(value):
                    raise ValueError(f"{where}.{name}[{j}]: must be a finite number, got {value!r}")
                if low is not None and value < low:
                    raise ValueError(f"{where}.{name}[{j}]: must be >= {low:g} {unit}, got {value}")
                if low is None and not value > 0:
                    raise ValueError(f"{where}.{name}[{j}]: must be > 0 {unit}, got {value}")

    def resolve(self, arm: ArmParameters) -> "JointStops":
        """The stops of ``arm`` (its limits), the defaults filled in."""
        n = arm.num_joints
        self.validate(n)
        strongest = np.maximum(np.abs(arm.tau_lower), np.abs(arm.tau_upper))
        stiffness = (strongest / DEFAULT_REACH if self.stiffness is None
                     else _per_joint(self.stiffness, n))
        if self.damping is None:
            middle = 0.5 * (arm.q_lower + arm.q_upper)
            damping = 2.0 * np.sqrt(stiffness * np.diag(dynamics.mass_matrix(arm, middle)))
        else:
            damping = _per_joint(self.damping, n)
        return JointStops(np.array(arm.q_lower), np.array(arm.q_upper), stiffness, damping,
                          _per_joint(self.band, n))


def _per_joint(values, n: int) -> np.ndarray:
    values = np.atleast_1d(np.asarray(values, dtype=float))
    return np.broadcast_to(values, (n,)).copy()


@dataclass(frozen=True)
class JointStops:
    """Resolved stops, (n,) arrays: the limits where each stop begins, its stiffness ``K``
    (N m/rad), damping ``D`` (N m s/rad) and transition band ``b`` (rad)."""

    q_lower: np.ndarray
    q_upper: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    band: np.ndarray

    def __post_init__(self):
        # Plain floats for the test the plant runs at every integrator stage: a loop over a few
        # joints in Python is cheaper than numpy's reductions on arrays this small
        # (docs/performance.md, "Measured for a design choice").
        object.__setattr__(self, "_limits", list(zip(np.asarray(self.q_lower, float).tolist(),
                                                     np.asarray(self.q_upper, float).tolist())))

    def inside(self, q) -> bool:
        """Whether every joint is within its limits, where no stop acts: q (n,) or (k, n)."""
        if np.ndim(q) == 1:
            for angle, (lower, upper) in zip(q.tolist(), self._limits):
                if angle < lower or angle > upper:
                    return False
            return True
        return not (np.any(q > self.q_upper) or np.any(q < self.q_lower))


def _smooth_step(x):
    """s(x) and ds/dx of the module docstring."""
    x = np.clip(x, 0.0, 1.0)
    return x ** 3 * (10.0 + x * (6.0 * x - 15.0)), 30.0 * (x * (1.0 - x)) ** 2


def passive_moment(stops: JointStops, q, v) -> np.ndarray:
    """P(q, v) (n,) N m, the stops' moment on each joint (module docstring); q, v (n,) or
    (k, n)."""
    if np.ndim(q) != 1:
        return passive_moment_derivatives(stops, q, v)[0]
    # The plant's path, at every integrator stage past a limit: plain floats, joint by joint.
    moment = np.zeros(len(q))
    for i, (angle, speed) in enumerate(zip(np.asarray(q, float).tolist(),
                                           np.asarray(v, float).tolist())):
        lower, upper = stops._limits[i]
        if lower <= angle <= upper:
            continue
        overshoot, sign = (angle - upper, -1.0) if angle > upper else (lower - angle, 1.0)
        x = min(overshoot / float(stops.band[i]), 1.0)
        ramp = x * x * x * (10.0 + x * (6.0 * x - 15.0))
        moment[i] = (sign * float(stops.stiffness[i]) * overshoot
                     - float(stops.damping[i]) * speed) * ramp
    return moment


def passive_moment_derivatives(stops: JointStops, q, v):
    """(P, dP/dq, dP/dv), (n,) each: the moment and its exact derivatives, which are diagonal
    (each stop acts on its own joint). Zero inside the range."""
    q, v = np.asarray(q, float), np.asarray(v, float)
    K, D, b = stops.stiffness, stops.damping, stops.band
    moment, by_angle, by_speed = np.zeros_like(q), np.zeros_like(q), np.zeros_like(q)
    for overshoot, sign in ((q - stops.q_upper, -1.0), (stops.q_lower - q, 1.0)):
        past = overshoot > 0
        if not past.any():
            continue
        s, ds = _smooth_step(np.where(past, overshoot, 0.0) / b)
        d = np.where(past, overshoot, 0.0)
        # sign * K s d - D s v; d(overshoot)/dq = -sign.
        moment += sign * K * s * d - D * s * v
        by_angle += -sign * (sign * K * (ds / b * d + s) - D * ds / b * v)
        by_speed += -D * s
    return moment, by_angle, by_speed


def passive_moment_curvature(stops: JointStops, q, v):
    """(d2P/dq2, d2P/dq dv), (n,) or (k, n) each: the moment's second derivatives (d2P/dv2 is
    zero, P being linear in v), each joint's own. With d the overshoot, x = d / b, s(x) the
    smooth step and g = sign K d - D v, P = s g, so d2P/dq2 = s'' g / b^2 + 2 sign K s' / b and
    d2P/dq dv = sign D s' / b (dd/dq = -sign), with s' = 30 x^2 (1 - x)^2 and
    s'' = 60 x (1 - x) (1 - 2 x) inside the band and every derivative of s zero past it."""
    q, v = np.asarray(q, float), np.asarray(v, float)
    K, D, b = stops.stiffness, stops.damping, stops.band
    by_angle, across = np.zeros_like(q), np.zeros_like(q)
    for overshoot, sign in ((q - stops.q_upper, -1.0), (stops.q_lower - q, 1.0)):
        past = overshoot > 0
        if not past.any():
            continue
        d = np.where(past, overshoot, 0.0)
        x = d / b
        within = past & (x < 1.0)
        ds = np.where(within, 30.0 * (x * (1.0 - x)) ** 2, 0.0)
        d2s = np.where(within, 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x), 0.0)
        by_angle += d2s * (sign * K * d - D * v) / b ** 2 + 2.0 * sign * K * ds / b
        across += sign * D * ds / b
    return by_angle, across


def stop_potential_energy(stops: JointStops, q) -> float:
    """sum_i U(d_i) over both stops of every joint (J): the stiffness part's potential, so that
    kinetic + gravitational + this energy is conserved when the damping is zero."""
    q = np.asarray(q, float)
    K, b = stops.stiffness, stops.band
    total = 0.0
    for overshoot in (q - stops.q_upper, stops.q_lower - q):
        d = np.maximum(overshoot, 0.0)
        x = np.minimum(d / b, 1.0)
        within = K * b ** 2 * x ** 5 * (2.0 - 2.5 * x + 6.0 / 7.0 * x ** 2)
        beyond = K * (5.0 / 14.0 * b ** 2 + 0.5 * (d ** 2 - b ** 2))
        total += float(np.sum(np.where(d <= b, within, beyond)))
    return total
