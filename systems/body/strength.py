"""Strength that depends on posture and speed: biorbd's ``Gauss3p`` joint torque generator.

The largest torque a joint's muscles can produce in one direction at angle ``q`` and speed ``v``
is (biorbd, ``ActuatorGauss3p::torqueMax``, after M. I. Jackson's 2010 thesis), in degrees and
degrees per second, ``p = (q - zero) 180/pi`` the angle in the source's convention and
``w = s v 180/pi`` the shortening speed (``s = +1`` for the positive direction, ``-1`` for the
negative one, so that ``w > 0`` is concentric):

    T(q, v)  = Tw(w) A(w) Ta(p)
    Tw(w)    = C / (wc + w) - Tc                       (w >= 0, concentric; Tc = T0 wc / wmax,
                                                         C = Tc (wmax + wc))
    Tw(w)    = E / (we - w) + Tmax                     (w < 0, eccentric; we = (Tmax - T0) wmax wc
                                                         / (k T0 (wmax + wc)), E = -(Tmax - T0) we,
                                                         k = 4.3)
    A(w)     = amin + (1 - amin) / (1 + exp(-(w - w1) / wr))
    Ta(p)    = exp(-(qopt - p)^2 / (2 r^2))

so ``Tw(0) = T0``, ``Tw(wmax) = 0`` and ``Tw -> Tmax`` eccentrically; the torque is not negative
(past ``wmax`` it is zero). The positive direction's strength is ``T+``, the negative one's
``-T-``: the available torques are ``-T-(q, v) <= tau <= T+(q, v)``.

Parameters: one preset, ``frey_law_2012_men`` (:data:`PRESETS`): the elbow of Frey-Law et al.
(2012), "Knee and elbow 3D strength surfaces: peak torque-angle-velocity relationships", J Appl
Biomech 28(6), 726-737 (PMC7050840), 30 men, as a Gauss3p fit to their published mean torques
(:data:`FREY_LAW_2012_ELBOW_MEN`); the shoulder and wrist keep the arm's torque box, for no
upper-limb shoulder or wrist set was found in two independent copies (docs/human.md, "Strength").
The source's angle is ``sign (q - zero) 180/pi``: the elbow's flexion angle is ``-q`` on this
project's arms (their elbow ranges are negative), so the preset's elbow has ``sign = -1``.
"""

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Gauss3p", "JointStrength", "StrengthConfig", "Strength", "gauss3p_torque",
           "gauss3p_torque_derivatives", "FREY_LAW_2012_ELBOW_MEN", "PRESETS"]

K_ECCENTRIC = 4.3  # biorbd's k, the ratio of the eccentric and concentric slopes at w = 0
DEGREES = 180.0 / math.pi


@dataclass
class Gauss3p:
    """One direction's Gauss3p parameters, in the source's units: N m, deg/s, deg."""

    T0: float = field(default=0.0, metadata={"doc": (
        "N m", "> 0", "the isometric torque at the optimal angle")})
    Tmax: float = field(default=0.0, metadata={"doc": ("N m", "> `T0`", "the eccentric plateau")})
    wmax: float = field(default=0.0, metadata={"doc": (
        "deg/s", "> 0", "the speed at which no torque is left")})
    wc: float = field(default=0.0, metadata={"doc": (
        "deg/s", "> 0", "the concentric hyperbola's asymptote")})
    amin: float = field(default=1.0, metadata={"doc": ("", "0..1", "the activation's low plateau")})
    wr: float = field(default=40.0, metadata={"doc": (
        "deg/s", "> 0", "the activation's transition width")})
    w1: float = field(default=0.0, metadata={"doc": (
        "deg/s", "finite", "the activation's mid point")})
    r: float = field(default=0.0, metadata={"doc": (
        "deg", "> 0", "the width of the torque-angle Gaussian")})
    qopt: float = field(default=0.0, metadata={"doc": ("deg", "finite", "the optimal angle")})


@dataclass
class JointStrength:
    """A joint's two directions and the map from its DH angle to the source's: the source's
    angle is ``sign (q - zero) 180/pi`` degrees."""

    positive: Gauss3p = field(default_factory=Gauss3p, metadata={"doc": (
        "", "Gauss3p parameters, below", "the positive-torque muscles' curve")})
    negative: Gauss3p = field(default_factory=Gauss3p, metadata={"doc": (
        "", "Gauss3p parameters, below", "the negative-torque muscles' curve")})
    zero: float = field(default=0.0, metadata={"doc": (
        "rad", "finite", "the DH angle where the source's angle is 0")})
    sign: float = field(default=1.0, metadata={"doc": (
        "", "+1 or -1", "+1 when the source's angle grows with the DH angle, -1 against it")})


@dataclass
class StrengthConfig:
    """``arm.strength``: one :class:`JointStrength` per joint, or a bundled ``preset``
    (``null``, the default: the arm's constant torque box, ``tau_lower``..``tau_upper``)."""

    joints: list[JointStrength] = field(default_factory=list, metadata={"doc": (
        "", "one per joint: {positive, negative, zero, sign}",
        "each joint's two Gauss3p curves and its angle map")})
    preset: str = field(default="", metadata={"doc": (
        "", "'' or " + ", ".join(f"`{name}`" for name in ("frey_law_2012_men",)),
        "a bundled set instead of `joints` (docs/human.md); joints it has no data for keep "
        "the torque box")})

    def validate(self, q_lower, q_upper, where: str = "arm.strength") -> None:
        """Raise ValueError naming the key path and the allowed range: every parameter finite
        and in range, and every curve positive over the joint's range at rest."""
        n = len(q_lower)
        if self.preset:
            if self.preset not in PRESETS:
                raise ValueError(f"{where}.preset: must be one of {sorted(PRESETS)}, got "
                                 f"{self.preset!r}")
            if self.joints:
                raise ValueError(f"{where}.joints: must be empty with a preset (give one or "
                                 f"the other), got {len(self.joints)} entries")
            if n not in PRESET_ELBOW:
                raise ValueError(f"{where}.preset: {self.preset} fits the planar 3-joint and "
                                 f"the 7-joint arms, this arm has {n} joints")
            StrengthConfig(joints=[j for j in _preset_joints(self.preset, n) if j is not None]
                           ).validate(*(np.asarray(b)[[PRESET_ELBOW[n]]]
                                        for b in (q_lower, q_upper)), where=f"{where}.preset")
            return
        if len(self.joints) != n:
            raise ValueError(f"{where}.joints: must have {n} entries (one per joint), "
                             f"got {len(self.joints)}")
        for j, joint in enumerate(self.joints):
            _check(f"{where}.joints[{j}].zero", joint.zero, None, None, "rad")
            if joint.sign not in (1.0, -1.0) or isinstance(joint.sign, bool):
                raise ValueError(f"{where}.joints[{j}].sign: must be +1 or -1, got "
                                 f"{joint.sign!r}")
            for name in ("positive", "negative"):
                path = f"{where}.joints[{j}].{name}"
                g = getattr(joint, name)
                for key, low, high, unit in (("T0", 0.0, 1e4, "N m"), ("Tmax", 0.0, 1e4, "N m"),
                                             ("wmax", 0.0, 1e5, "deg/s"),
                                             ("wc", 0.0, 1e5, "deg/s"), ("amin", 0.0, 1.0, ""),
                                             ("wr", 0.0, 1e4, "deg/s"),
                                             ("w1", -1e5, 1e5, "deg/s"),
                                             ("r", 0.0, 1e4, "deg"), ("qopt", -1e4, 1e4, "deg")):
                    _check(f"{path}.{key}", getattr(g, key), low, high, unit,
                           strict=key in ("T0", "wmax", "wc", "wr", "r"))
                if not g.Tmax > g.T0:
                    raise ValueError(f"{path}.Tmax: must be > T0 = {g.T0} N m (the eccentric "
                                     f"plateau), got {g.Tmax}")
                angles = np.linspace(q_lower[j], q_upper[j], 50)
                curve = gauss3p_torque(g, joint.sign * (angles - joint.zero) * DEGREES, 0.0)
                if not np.all(curve > 1e-9):
                    raise ValueError(f"{path}: the isometric strength must be positive over the "
                                     f"joint's range [{q_lower[j]}, {q_upper[j]}] rad, got "
                                     f"{float(curve.min()):.3g} N m")

    def resolve(self, arm) -> "Strength":
        self.validate(np.asarray(arm.q_lower), np.asarray(arm.q_upper))
        joints = (_preset_joints(self.preset, arm.num_joints) if self.preset
                  else list(self.joints))
        return Strength(joints, np.asarray(arm.tau_lower, float),
                        np.asarray(arm.tau_upper, float))


def _check(path, value, low, high, unit, strict=False) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{path}: must be a finite number, got {value!r}")
    if low is not None and (value <= low if strict else value < low):
        raise ValueError(f"{path}: must be {'>' if strict else '>='} {low:g} {unit}".rstrip()
                         + f", got {value}")
    if high is not None and value > high:
        raise ValueError(f"{path}: must be <= {high:g} {unit}".rstrip() + f", got {value}")


def _hyperbola_constants(g: Gauss3p):
    """tc, c (concentric) and we, e (eccentric) of the torque-velocity hyperbolas."""
    tc = g.T0 * g.wc / g.wmax
    c = tc * (g.wmax + g.wc)
    we = (g.Tmax - g.T0) * g.wmax * g.wc / (K_ECCENTRIC * g.T0 * (g.wmax + g.wc))
    e = -(g.Tmax - g.T0) * we
    return tc, c, we, e


def gauss3p_torque(g: Gauss3p, angle_deg, speed_deg):
    """T (N m, >= 0) of the module docstring at the source's angle (deg) and shortening speed
    (deg/s); arrays broadcast."""
    angle_deg = np.asarray(angle_deg, float)
    w = np.asarray(speed_deg, float)
    tc, c, we, e = _hyperbola_constants(g)
    velocity = np.where(w >= 0, c / (g.wc + np.maximum(w, 0.0)) - tc,
                        e / (we - np.minimum(w, 0.0)) + g.Tmax)
    # The exponent is capped where exp would overflow: A is amin to the last digit there.
    activation = g.amin + (1.0 - g.amin) / (1.0 + np.exp(np.minimum(-(w - g.w1) / g.wr, 700.0)))
    angle = np.exp(-(g.qopt - angle_deg) ** 2 / (2.0 * g.r ** 2))
    return np.maximum(velocity * activation * angle, 0.0)


def gauss3p_torque_derivatives(g: Gauss3p, angle_deg, speed_deg):
    """(T, dT/d angle, dT/d speed) of :func:`gauss3p_torque`, per degree and per deg/s; zero
    derivatives where T is clamped at zero."""
    angle_deg = np.asarray(angle_deg, float)
    w = np.asarray(speed_deg, float)
    tc, c, we, e = _hyperbola_constants(g)
    concentric = w >= 0
    wp, wn = np.maximum(w, 0.0), np.minimum(w, 0.0)
    velocity = np.where(concentric, c / (g.wc + wp) - tc, e / (we - wn) + g.Tmax)
    d_velocity = np.where(concentric, -c / (g.wc + wp) ** 2, e / (we - wn) ** 2)
    exponential = np.exp(np.minimum(-(w - g.w1) / g.wr, 700.0))
    activation = g.amin + (1.0 - g.amin) / (1.0 + exponential)
    d_activation = (1.0 - g.amin) * exponential / (g.wr * (1.0 + exponential) ** 2)
    angle = np.exp(-(g.qopt - angle_deg) ** 2 / (2.0 * g.r ** 2))
    d_angle = angle * (g.qopt - angle_deg) / g.r ** 2
    torque = velocity * activation * angle
    positive = torque > 0
    return (np.where(positive, torque, 0.0),
            np.where(positive, velocity * activation * d_angle, 0.0),
            np.where(positive, (d_velocity * activation + velocity * d_activation) * angle, 0.0))


@dataclass(frozen=True)
class Strength:
    """Resolved strength surfaces: :meth:`limits` gives the available torques at a state. A
    joint whose entry is None keeps the torque box ``box_lower``..``box_upper``."""

    joints: list
    box_lower: np.ndarray | None = None
    box_upper: np.ndarray | None = None

    def limits(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """(lower (n,) <= 0, upper (n,) >= 0) N m: ``-T-(q, v)`` and ``T+(q, v)``."""
        q, v = np.asarray(q, float), np.asarray(v, float)
        lower, upper = np.empty(len(q)), np.empty(len(q))
        for i, joint in enumerate(self.joints):
            if joint is None:
                lower[i], upper[i] = self.box_lower[i], self.box_upper[i]
                continue
            angle = joint.sign * (q[i] - joint.zero) * DEGREES
            upper[i] = gauss3p_torque(joint.positive, angle, v[i] * DEGREES)
            lower[i] = -gauss3p_torque(joint.negative, angle, -v[i] * DEGREES)
        return lower, upper

    def limits_derivatives(self, q, v):
        """(lower, d lower/dq, d lower/dv, upper, d upper/dq, d upper/dv) at states q, v of
        shape (..., n), each of that shape: the limits and their exact (diagonal) derivatives
        in rad and rad/s."""
        q, v = np.asarray(q, float), np.asarray(v, float)
        out = [np.zeros_like(q) for _ in range(6)]
        for i, joint in enumerate(self.joints):
            if joint is None:
                out[0][..., i], out[3][..., i] = self.box_lower[i], self.box_upper[i]
                continue
            angle = joint.sign * (q[..., i] - joint.zero) * DEGREES
            t, d_angle, d_speed = gauss3p_torque_derivatives(joint.positive, angle,
                                                             v[..., i] * DEGREES)
            out[3][..., i], out[4][..., i], out[5][..., i] = (
                t, joint.sign * d_angle * DEGREES, d_speed * DEGREES)
            t, d_angle, d_speed = gauss3p_torque_derivatives(joint.negative, angle,
                                                             -v[..., i] * DEGREES)
            # lower = -T-(angle, -v): d/dv = +dT-/dw DEGREES.
            out[0][..., i], out[1][..., i], out[2][..., i] = (
                -t, -joint.sign * d_angle * DEGREES, d_speed * DEGREES)
        return tuple(out)


# Frey-Law et al. (2012), elbow, 30 men (24.2 +- 5.1 y, 81.5 +- 9.2 kg), mean peak torques in N m;
# angles in deg of elbow flexion (0 = full extension), speeds in deg/s, concentric. Isometric:
# their Tables 4 (flexion) and 5 (extension); concentric: the torque at each speed's best angle.
# Checked against two independent public transcriptions of the article's tables (in two
# unrelated simulation projects): both carry the isometric rows and the 300 deg/s torques, one
# alone the 60-240 deg/s ones, which so rest on a single copy (docs/human.md, "Strength").
FREY_LAW_2012_ELBOW_MEN = {
    "angles": (15.0, 40.0, 65.0, 90.0, 110.0),
    "speeds": (60.0, 120.0, 180.0, 240.0, 300.0),
    "flexion_isometric": (56.4, 62.9, 63.0, 60.3, 56.4),
    "extension_isometric": (40.2, 50.5, 52.8, 50.7, 45.4),
    "flexion_concentric": (44.7, 38.7, 33.9, 30.0, 25.7),
    "extension_concentric": (39.6, 35.6, 33.0, 28.5, 26.7),
}

# Gauss3p fits to FREY_LAW_2012_ELBOW_MEN: Ta from a least-squares parabola through the log of
# the isometric torques (a Gaussian's log is one); Tw the hyperbola whose largest relative error
# over 60-300 deg/s is least, with A = 1 (amin = 1). That error falls as wmax grows (the drop
# from isometric to 60 deg/s is steep, the one from 60 to 300 shallow), so wmax is set at
# 5000 deg/s: nothing above 300 deg/s was measured. The eccentric plateau Tmax = 1.4 T0 is an
# assumption, the ratio of Kentel, King & Mitchell's (2011) elbow generators (Table 2), for
# Frey-Law et al. report no eccentric torques.
_FREY_LAW_2012_ELBOW_FLEXION = Gauss3p(T0=63.4441, Tmax=1.4 * 63.4441, wmax=5000.0, wc=202.0,
                                       amin=1.0, wr=40.0, w1=0.0, r=98.0764, qopt=61.2834)
_FREY_LAW_2012_ELBOW_EXTENSION = Gauss3p(T0=53.4663, Tmax=1.4 * 53.4663, wmax=5000.0, wc=277.0,
                                         amin=1.0, wr=40.0, w1=0.0, r=71.6131, qopt=68.2776)

# Flexion turns the elbow toward negative q on this project's arms, so the flexors are the
# negative-torque muscles and the source's flexion angle is -q (sign = -1, zero = 0).
_FREY_LAW_2012_ELBOW = JointStrength(positive=_FREY_LAW_2012_ELBOW_EXTENSION,
                                     negative=_FREY_LAW_2012_ELBOW_FLEXION, zero=0.0, sign=-1.0)

PRESETS = {"frey_law_2012_men": {"elbow": _FREY_LAW_2012_ELBOW}}
# The elbow's joint index per arm size: the planar limbs' joint 2, the 7-joint arm's joint 4.
PRESET_ELBOW = {3: 1, 7: 3}


def _preset_joints(name: str, n: int) -> list:
    """One entry per joint: the preset's curves at the elbow, None (the torque box) elsewhere."""
    joints: list = [None] * n
    joints[PRESET_ELBOW[n]] = PRESETS[name]["elbow"]
    return joints
