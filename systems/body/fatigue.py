"""Muscle fatigue: Xia & Frey-Law's (2008) three-compartment model, per joint and direction.

Each joint's flexors and extensors (the positive and negative torque directions) are two motor-unit
pools, each split into active ``MA``, resting ``MR`` and fatigued ``MF`` fractions,
``MA + MR + MF = 1`` (Xia & Frey-Law 2008, J. Biomech. 41(14), 3046-3052; restated in the appendix
of Frey-Law, Looft & Heitsman 2012, J. Biomech. 45(10), 1803-1808):

    dMA/dt = C(t) - F MA
    dMR/dt = -C(t) + R_eff MF
    dMF/dt = F MA - R_eff MF

driven by the target load ``TL`` (the demanded torque as a fraction of the fresh maximum) through
the controller

    C(t) = LD (TL - MA)     if MA < TL and MR > TL - MA
    C(t) = LD MR            if MA < TL and MR <= TL - MA
    C(t) = LR (TL - MA)     if MA >= TL

with ``F`` and ``R`` the fatigue and recovery rates (1/s) and ``LD``, ``LR`` the activation and
relaxation gains (Frey-Law et al. 2012 use ``LD = LR = L = 10``). ``C`` is continuous across the
switches, so the right-hand side is Lipschitz and an error-controlled integrator needs no event.
``R_eff = r R`` while the target is zero (rest) and ``R`` otherwise: the recovery multiplier
``r`` of Looft, Herkert & Frey-Law (2018, J. Biomech. 77, 16-25); ``r = 1`` is the 2012 model.

The residual capacity ``1 - MF = MA + MR`` is the fraction of the fresh maximum torque the pool can
still produce; the task fails (the endurance time) when the target exceeds it,
``MA + MR < TL`` (Frey-Law et al. 2012).

Parameters (:data:`FREY_LAW_2012`): their Table 1, joint-specific optimal ``F`` and ``R`` for
sustained isometric tasks, with two copies checked (docs/human.md, "Fatigue").
"""


import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["FREY_LAW_2012", "FREY_LAW_AVIN_2010", "FatigueConfig", "FatigueParameters",
           "AWARENESS", "compartment_derivatives", "endurance_time", "power_model_endurance",
           "default_joint_groups"]

# Frey-Law, Looft & Heitsman (2012), Table 1: (F, R) per joint region, 1/s. Second copies: the
# shoulder in MyoSuite, the elbow in bioptim and MyoSuite, the hand/grip in several public models
# citing Table 1 (docs/human.md, "Fatigue", names them).
FREY_LAW_2012 = {
    "shoulder": (0.01820, 0.00168),
    "elbow": (0.00912, 0.00094),
    "hand": (0.00980, 0.00064),
}
# Frey-Law & Avin (2010), Ergonomics 53(1), 109-129, Table 2: the power model of the maximum
# endurance time of a sustained isometric task, ET = b0 f^b1 (s, f the fraction of maximum),
# PMC2891087; the same b0, b1 in a public model's transcription of the full text's Table 2, and
# the shoulder's in a third (docs/human.md, "Validation").
FREY_LAW_AVIN_2010 = {
    "shoulder": (14.86, -1.83),
    "elbow": (17.98, -2.21),
    "hand": (33.55, -1.61),
}
AWARENESS = ("unaware", "aware")
DEFAULT_GAIN = 10.0  # 1/s, L of Frey-Law et al. 2012


def default_joint_groups(num_joints: int) -> list[str] | None:
    """The body region of each joint of the bundled arms: the planar limb's shoulder, elbow and
    wrist (the hand/grip region stands for the wrist); the 7-joint arm's three shoulder joints,
    elbow, forearm rotation (elbow region) and two wrist joints. None for another arm."""
    if num_joints == 3:
        return ["shoulder", "elbow", "hand"]
    if num_joints == 7:
        return ["shoulder", "shoulder", "shoulder", "elbow", "elbow", "hand", "hand"]
    return None


@dataclass
class FatigueConfig:
    """Fatigue of a scenario's arm (``arm.fatigue``; ``null``, the default: none). ``joints``
    names each joint's region (a key of :data:`FREY_LAW_2012`; null: :func:`default_joint_groups`),
    ``fatigue_rate`` and ``recovery_rate`` override its F and R (1 or one per joint, 1/s).
    ``awareness`` is what the controller knows: ``unaware`` plans with fresh strength, ``aware``
    with today's capacity. Each field's metadata ``doc`` is its (unit, allowed values,
    meaning) for the scenario reference."""

    joints: list[str] | None = field(default=None, metadata={"doc": (
        "", "one per joint: `shoulder`, `elbow`, `hand`; null: the bundled arms' regions",
        "the body region whose fatigue and recovery rates each joint takes (Frey-Law et al. "
        "2012, Table 1)")})
    fatigue_rate: list[float] | None = field(default=None, metadata={"doc": (
        "1/s", "1 or one per joint, 0..10, or null", "F, overriding the region's")})
    recovery_rate: list[float] | None = field(default=None, metadata={"doc": (
        "1/s", "1 or one per joint, 0..10, or null", "R, overriding the region's")})
    activation_gain: float = field(default=DEFAULT_GAIN, metadata={"doc": (
        "1/s", "0.001..1000", "LD, how fast resting units are recruited")})
    relaxation_gain: float = field(default=DEFAULT_GAIN, metadata={"doc": (
        "1/s", "0.001..1000", "LR, how fast active units relax")})
    rest_recovery: float = field(default=1.0, metadata={"doc": (
        "", "0..1000", "r, the recovery multiplier at rest (Looft et al. 2018); 1: the 2012 "
                       "model")})
    awareness: str = field(default="unaware", metadata={"doc": (
        "", "`unaware`, `aware`", "what the controller knows: fresh strength, or today's "
                                  "capacity")})

    def validate(self, num_joints: int, where: str = "arm.fatigue") -> None:
        """Raise ValueError naming the key path and the allowed range."""
        if self.awareness not in AWARENESS:
            raise ValueError(f"{where}.awareness: must be one of {', '.join(AWARENESS)}, "
                             f"got {self.awareness!r}")
        joints = self.joints
        if joints is None:
            if default_joint_groups(num_joints) is None:
                raise ValueError(f"{where}.joints: must be given for an arm of {num_joints} "
                                 f"joints (one of {', '.join(FREY_LAW_2012)} per joint), got null")
        else:
            if len(joints) != num_joints:
                raise ValueError(f"{where}.joints: must have {num_joints} entries, "
                                 f"got {len(joints)}: {list(joints)}")
            for j, name in enumerate(joints):
                if name not in FREY_LAW_2012:
                    raise ValueError(f"{where}.joints[{j}]: must be one of "
                                     f"{', '.join(FREY_LAW_2012)}, got {name!r}")
        for name in ("fatigue_rate", "recovery_rate"):
            values = getattr(self, name)
            if values is None:
                continue
            if len(values) not in (1, num_joints):
                raise ValueError(f"{where}.{name}: must have 1 or {num_joints} entries, "
                                 f"got {len(values)}: {list(values)}")
            for j, value in enumerate(values):
                _check_number(f"{where}.{name}[{j}]", value, "1/s", 0.0, 10.0)
        for name, low, high, unit in (("activation_gain", 1e-3, 1e3, "1/s"),
                                      ("relaxation_gain", 1e-3, 1e3, "1/s"),
                                      ("rest_recovery", 0.0, 1e3, "")):
            _check_number(f"{where}.{name}", getattr(self, name), unit, low, high)

    def resolve(self, num_joints: int) -> "FatigueParameters":
        """The per-joint parameters, validated, the defaults filled in."""
        self.validate(num_joints)
        joints = self.joints or default_joint_groups(num_joints)
        table = np.array([FREY_LAW_2012[name] for name in joints])
        rates = []
        for name, column in (("fatigue_rate", 0), ("recovery_rate", 1)):
            given = getattr(self, name)
            rates.append(table[:, column].copy() if given is None
                         else np.broadcast_to(np.asarray(given, float), (num_joints,)).copy())
        return FatigueParameters(rates[0], rates[1], float(self.activation_gain),
                                 float(self.relaxation_gain), float(self.rest_recovery),
                                 self.awareness == "aware", list(joints))


def _check_number(path: str, value, unit: str, low: float, high: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{path}: must be a finite number, got {value!r}")
    if not low <= value <= high:
        raise ValueError(f"{path}: must be within {low:g}..{high:g} {unit}".rstrip()
                         + f", got {value}")


@dataclass(frozen=True)
class FatigueParameters:
    """Resolved fatigue parameters: F and R (n,) 1/s, the gains LD, LR (1/s), the rest recovery
    multiplier r, whether the controller plans with today's capacity, and the joints' regions."""

    fatigue_rate: np.ndarray
    recovery_rate: np.ndarray
    activation_gain: float = DEFAULT_GAIN
    relaxation_gain: float = DEFAULT_GAIN
    rest_recovery: float = 1.0
    aware: bool = False
    joints: list = field(default_factory=list)


def compartment_derivatives(active, fatigued, target, fatigue_rate, recovery_rate,
                            activation_gain=DEFAULT_GAIN, relaxation_gain=DEFAULT_GAIN,
                            rest_recovery=1.0):
    """(dMA/dt, dMF/dt) of the module docstring, elementwise over arrays of pools; ``MR`` is
    ``1 - MA - MF``. ``target`` is TL, clipped to [0, 1] by the caller."""
    resting = 1.0 - active - fatigued
    below = active < target
    command = np.where(
        below,
        activation_gain * np.minimum(target - active, resting),
        relaxation_gain * (target - active))
    recovery = np.where(target > 0, recovery_rate, rest_recovery * recovery_rate)
    return command - fatigue_rate * active, fatigue_rate * active - recovery * fatigued


def endurance_time(fatigue_rate, recovery_rate, intensity, gain=DEFAULT_GAIN, step=0.05,
                   horizon=20000.0) -> np.ndarray:
    """The maximum endurance time (s) of a sustained isometric task at each ``intensity``
    (fraction of the fresh maximum) from rest: the first time ``MA + MR < TL`` (Frey-Law et al.
    2012), integrated by classical Runge-Kutta with ``step`` s; ``inf`` if not within ``horizon``.
    The crossing is interpolated linearly within the last step."""
    target = np.atleast_1d(np.asarray(intensity, float))
    active, fatigued = np.zeros_like(target), np.zeros_like(target)
    result = np.full_like(target, np.inf)
    running = np.ones(target.shape, bool)
    t = 0.0

    def rates(a, f):
        return compartment_derivatives(a, f, target, fatigue_rate, recovery_rate, gain, gain)

    while running.any() and t < horizon:
        k1 = rates(active, fatigued)
        k2 = rates(active + 0.5 * step * k1[0], fatigued + 0.5 * step * k1[1])
        k3 = rates(active + 0.5 * step * k2[0], fatigued + 0.5 * step * k2[1])
        k4 = rates(active + step * k3[0], fatigued + step * k3[1])
        new_fatigued = fatigued + step / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        active = active + step / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        # Capacity 1 - MF falls below the target: interpolate the crossing in this step.
        crossed = running & (1.0 - new_fatigued < target)
        if crossed.any():
            before = 1.0 - fatigued[crossed] - target[crossed]
            after = 1.0 - new_fatigued[crossed] - target[crossed]
            result[crossed] = t + step * before / (before - after)
            running &= ~crossed
        fatigued = new_fatigued
        t += step
    return result


def power_model_endurance(region: str, intensity) -> np.ndarray:
    """Frey-Law & Avin's (2010) power model, ET = b0 f^b1 (s), for ``region``."""
    b0, b1 = FREY_LAW_AVIN_2010[region]
    return b0 * np.asarray(intensity, float) ** b1
