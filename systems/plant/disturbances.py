"""External force disturbances on the arm (thesis 2.4, Table 6; docs/formulation.md).

A :class:`Disturbance` is a world-frame force of signed value ``f(t)`` along a fixed unit
direction, applied at a point fixed on link ``link``, acting for ``start <= t < end``:

* ``constant``:   ``f(t) = magnitude``
* ``sinusoidal``: ``f(t) = magnitude * sin(2 pi frequency_hz t + phase)``, with ``t`` the
  simulation time, not the time since onset (the thesis says neither; Table 6's Case 2 starts at
  0.4 s, a whole number of 10 Hz periods, so the two readings agree there).

The direction is ``direction_deg`` (degrees from world +x, in the x-y plane, the planar limb's
convention) or ``direction``, a world-frame 3-vector that is normalised; the point is ``distance``
(m along the link's DH x axis from its proximal joint, the thesis's "distance link") or ``point``,
the point's coordinates in the link's DH frame (m), which reaches the links whose length a
spatial arm carries in ``d`` (the 7-joint arm's humerus and forearm). A point must lie within
:data:`LINK_RADIUS` of the link's segment (:func:`link_segment`).

Its ``kind`` says what the controller may know of it (``unknown``, ``measured``, ``known``; see
docs/formulation.md, "What each kind of disturbance gives the model"). :class:`DisturbanceSource`
is the LeafSystem that plays the disturbances into a diagram; the numerics are the plain functions
:func:`force_magnitude`, :func:`force_vector` and :func:`mean_force_vector`, usable without Drake's
framework.

Why a step mean exists
----------------------
The controller re-plans every dt = 0.05 s and, for a ``known`` disturbance, previews the force at
each predicted step. Previewing the *point value* at a step's start samples the force at 20 Hz,
and the thesis's Case 2 sinusoid (10 Hz) sits exactly at that sampling's Nyquist frequency, so
what the samples show depends entirely on the phase. Over one step the arm responds to the
impulse of the force (to first order in dt its momentum changes by the integral of the force), so
:func:`mean_force_vector`, the constant force with the same impulse over the step, is the
physically meaningful preview. For a sinusoid of amplitude M sampled at ``t_k = 0.05 k`` (10 Hz,
so a step is half a period), the point value is ``M sin(pi k + phase)`` while the step mean is
``(2 M / pi) cos(pi k + phase)``; the two are in quadrature and neither is zero for every phase
(checked numerically in ``tests/systems/test_disturbances.py``):

* phase 0 (the thesis gives no phase): every point value is 0, so a point-value preview sees no
  disturbance at all, while the step means alternate +-2M/pi (+-2.55 N for M = 4 N): each
  half-period is one whole hump of the sine, pushing one way for a step, then the other.
* phase pi/2: the point values alternate +-M (the peaks), while every step mean is 0: the
  half-period from peak to trough averages out.

The mean over a whole number of periods is zero for every phase (two steps here), so a
controller that averages over its whole 0.1 s window (k = 2) sees nothing either way; the mean
helps only when previewed per step.
"""

import bisect
import dataclasses
import math
import numbers
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.dynamics import PointForce, point_at_distance

__all__ = [
    "PROFILES",
    "KINDS",
    "LINK_RADIUS",
    "Disturbance",
    "link_segment",
    "force_magnitude",
    "force_vector",
    "mean_force_vector",
    "point_force",
    "DisturbanceSource",
]

PROFILES = ("constant", "sinusoidal")
KINDS = ("unknown", "measured", "known")

_FLOAT_FIELDS = ("magnitude", "frequency_hz", "phase", "direction_deg", "distance", "start",
                 "end")
_OPTIONAL_FIELDS = ("direction_deg", "distance")  # None: not given (see Disturbance)

# How far (m) a ``point`` may lie from its link's segment: the limb's segments are a few
# centimetres thick (the 7-joint arm models the upper arm as a cylinder of radius 4.5 cm and the
# forearm of 3.5 cm), so 6 cm takes in a push on the skin of any of them, clothing included,
# while a point a link's length away, a typo or a point given in the wrong frame, is refused.
LINK_RADIUS = 0.06
# The direction when neither direction nor direction_deg is given: straight up, +y.
_DEFAULT_DIRECTION_DEG = 90.0


@dataclass
class Disturbance:
    """One force disturbance; see the module docstring for the force law.

    Plain fields with defaults so that a scenario can load it with
    ``pydrake.common.yaml.yaml_load_typed`` and override only what differs.

    Two pairs of fields are alternatives, of which at most one may be given (``None`` is "not
    given"): the direction is ``direction_deg`` or ``direction`` (straight up, 90 deg, if
    neither), the point of application ``distance`` or ``point`` (the proximal joint,
    ``distance = 0``, if neither). ``distance`` is measured along the link's DH x axis from its
    proximal joint and must lie in ``0..|a_link|``, the DH link length, so on a link whose length
    is carried by ``d`` (the spatial arm's humerus and forearm) only ``point`` can place a push
    between its ends. :meth:`local_point` and :meth:`unit_direction` resolve either form.

    Each field's metadata ``doc`` is its (unit, allowed values, meaning), which the scenario
    reference (``limb-mpc schema``, docs/scenarios.md) prints.
    """

    profile: str = field(default="constant", metadata={"doc": (
        "", "`constant`, `sinusoidal`",
        "f(t) = magnitude, or magnitude sin(2 pi frequency_hz t + phase)")})
    magnitude: float = field(default=0.0, metadata={"doc": (
        "N", ">= 0, finite", "the force's size")})
    frequency_hz: float = field(default=0.0, metadata={"doc": (
        "Hz", ">= 0, finite (above the controller's Nyquist rate 1/(2 dt): a warning)",
        "frequency of a sinusoidal profile, which must give it")})
    phase: float = field(default=0.0, metadata={"doc": (
        "rad", "finite", "phase of a sinusoidal profile")})
    direction_deg: float | None = field(default=None, metadata={"doc": (
        "deg", "finite (beyond +-360: a warning)",
        "direction from world +x in the x-y plane; null with `direction` null: 90, straight up")})
    direction: list[float] | None = field(default=None, metadata={"doc": (
        "", "[x, y, z], finite, non-zero (normalised); not with `direction_deg`",
        "a 3-D world direction")})
    link: int = field(default=1, metadata={"doc": (
        "", "1..number of joints", "the link pushed (1-based; see the segments)")})
    distance: float | None = field(default=None, metadata={"doc": (
        "m", "0..abs(a_link); not with `point`",
        "point along the link's DH x axis from its joint")})
    point: list[float] | None = field(default=None, metadata={"doc": (
        "m", "[x, y, z] within the link's extent; not with `distance`",
        "point in the link's DH frame")})
    start: float = field(default=0.0, metadata={"doc": (
        "s", ">= 0 (a window wholly outside the run: a warning)", "the push acts from `start`")})
    end: float = field(default=0.0, metadata={"doc": ("s", ">= `start`", "... until `end`")})
    kind: str = field(default="unknown", metadata={"doc": (
        "", "`unknown`, `measured`, `known`",
        "what the controller knows: nothing, the current value, the future values")})

    def __setattr__(self, name, value):
        # The enumerations are checked on every assignment rather than in __post_init__:
        # yaml_load_typed builds the default object and then sets each field from the YAML, so a
        # __post_init__ would only ever see the defaults and a typo such as "sinusiodal" would slip
        # through until validate().
        if name == "profile":
            _check_choice("profile", value, PROFILES)
        elif name == "kind":
            _check_choice("kind", value, KINDS)
        super().__setattr__(name, value)

    def validate(self, params: ArmParameters, where: str = "disturbance") -> None:
        """Raise ``ValueError`` naming the first bad field (prefixed by ``where``), its allowed
        range and its value. Link and point depend on the arm, hence ``params``."""
        _check_choice(f"{where}.profile", self.profile, PROFILES)
        _check_choice(f"{where}.kind", self.kind, KINDS)
        for name in _FLOAT_FIELDS:
            value = getattr(self, name)
            if value is None and name in _OPTIONAL_FIELDS:
                continue
            if not _is_finite_number(value):
                raise ValueError(f"{where}.{name}: must be a finite number, got {value!r}")
        for vector, alternative in (("direction", "direction_deg"), ("point", "distance")):
            if getattr(self, vector) is not None and getattr(self, alternative) is not None:
                raise ValueError(
                    f"{where}.{vector}: give {vector} or {alternative}, not both (set the other "
                    f"to null), got {vector} = {getattr(self, vector)!r} and {alternative} = "
                    f"{getattr(self, alternative)!r}")
        if self.direction is not None:
            if not _is_vector(self.direction) or math.hypot(*self.direction) == 0:
                raise ValueError(f"{where}.direction: must be 3 finite numbers [x, y, z], not all "
                                 f"zero (a world-frame direction), got {self.direction!r}")
        n = params.num_joints
        if isinstance(self.link, bool) or not isinstance(self.link, numbers.Integral) \
                or not 1 <= self.link <= n:
            raise ValueError(f"{where}.link: must be 1..{n}, got {self.link!r}")
        if self.magnitude < 0:
            raise ValueError(f"{where}.magnitude: must be >= 0 N, got {self.magnitude}")
        if self.frequency_hz < 0:
            raise ValueError(f"{where}.frequency_hz: must be >= 0 Hz, got {self.frequency_hz}")
        if self.point is not None:
            _check_point(self.point, params, self.link, where)
        elif self.distance is not None:
            length = abs(float(params.a[self.link - 1]))
            if not 0 <= self.distance <= length:
                hint = (" (a link whose length is in d takes its push as point)"
                        if length == 0 else "")
                raise ValueError(
                    f"{where}.distance: must be 0..{length} m (|a_{self.link}|, the DH length of "
                    f"link {self.link}), got {self.distance}{hint}")
        if self.start < 0:
            raise ValueError(f"{where}.start: must be >= 0 s, got {self.start}")
        if self.end < self.start:
            raise ValueError(f"{where}.end: must be >= start = {self.start} s, got {self.end}")

    def local_point(self, params: ArmParameters) -> np.ndarray:
        """Where the force acts, (3,) m in DH frame ``link``: ``point``, or the point at
        ``distance`` (0 if neither is given) along the link's DH x axis."""
        if self.point is not None:
            return np.array(self.point, dtype=float)
        distance = 0.0 if self.distance is None else self.distance
        return point_at_distance(params, int(self.link), distance)

    def unit_direction(self) -> np.ndarray:
        """The world-frame unit vector (3,) the force acts along: ``direction`` normalised, or
        (cos phi, sin phi, 0) for phi = ``direction_deg`` (90 deg if neither is given)."""
        if self.direction is not None:
            vector = np.array(self.direction, dtype=float)
            return vector / np.linalg.norm(vector)
        degrees = _DEFAULT_DIRECTION_DEG if self.direction_deg is None else self.direction_deg
        phi = math.radians(degrees)
        return np.array([math.cos(phi), math.sin(phi), 0.0])


def link_segment(params: ArmParameters, link: int) -> tuple[np.ndarray, np.ndarray]:
    """The segment a link spans, as its two ends (3,) m in DH frame ``link``: frame link-1's
    origin (its proximal joint's frame) and frame ``link``'s origin, (0, 0, 0).

    Frame link-1's origin is K_link^-1 (0, 0, 0, 1) for K = Tz(d) Tx(a) Rx(alpha) of eq 2.2,
    the same for every joint angle (the joint turns about an axis through it)."""
    if not 1 <= link <= params.num_joints:
        raise ValueError(f"link: must be 1..{params.num_joints}, got {link}")
    K = params.fixed_transforms[link - 1]
    return -K[:3, :3].T @ K[:3, 3], np.zeros(3)


def _distance_to_segment(point: np.ndarray, start: np.ndarray, end: np.ndarray) -> float:
    along = end - start
    squared_length = float(along @ along)
    fraction = 0.0 if squared_length == 0 else float(
        np.clip((point - start) @ along / squared_length, 0.0, 1.0))
    return float(np.linalg.norm(point - (start + fraction * along)))


def _check_point(point, params: ArmParameters, link: int, where: str) -> None:
    if not _is_vector(point):
        raise ValueError(f"{where}.point: must be 3 finite numbers [x, y, z] (m, in DH frame "
                         f"{link}), got {point!r}")
    start, end = link_segment(params, link)
    away = _distance_to_segment(np.array(point, dtype=float), start, end)
    if away > LINK_RADIUS:
        ends = ", ".join(f"{round(x, 9) + 0.0:.6g}" for x in start)  # no -0 or 1e-17
        raise ValueError(
            f"{where}.point: must lie within {LINK_RADIUS} m of link {link}'s segment, from "
            f"frame {link - 1}'s origin [{ends}] to frame {link}'s origin [0, 0, 0] (m, in DH "
            f"frame {link}), got {list(point)!r}, {away:.3g} m from it")


def _is_finite_number(value) -> bool:
    return (not isinstance(value, bool) and isinstance(value, numbers.Real)
            and math.isfinite(value))


def _is_vector(value) -> bool:
    return (isinstance(value, (list, tuple, np.ndarray)) and len(value) == 3
            and all(_is_finite_number(x) for x in value))


def _check_choice(name: str, value, choices: tuple[str, ...]) -> None:
    if value not in choices:
        allowed = ", ".join(repr(c) for c in choices)
        raise ValueError(f"{name}: must be one of {allowed}, got {value!r}")


def force_magnitude(d: Disturbance, t: float) -> float:
    """The signed force value f(t) (N) along the disturbance's direction; 0 outside
    ``start <= t < end``."""
    if not d.start <= t < d.end:
        return 0.0
    if d.profile == "constant":
        return float(d.magnitude)
    return d.magnitude * math.sin(2 * math.pi * d.frequency_hz * t + d.phase)


def force_vector(d: Disturbance, t: float) -> np.ndarray:
    """The world-frame force (3,) at time t: f(t) times the unit direction."""
    return force_magnitude(d, t) * d.unit_direction()


def mean_force_vector(d: Disturbance, t0: float, t1: float) -> np.ndarray:
    """The exact mean (3,) of :func:`force_vector` over [t0, t1], in closed form.

    The interval is clipped to the active window [start, end] and the force integrated there; the
    integral is divided by the whole length t1 - t0, so a step that the window only partly covers
    gets a proportionally smaller mean. For t1 == t0 the mean is the point value at t0.
    """
    if t1 < t0:
        raise ValueError(f"mean_force_vector: t1 must be >= t0 = {t0}, got {t1}")
    if t1 == t0:
        return force_vector(d, t0)
    a, b = max(t0, d.start), min(t1, d.end)
    if b <= a:
        return np.zeros(3)
    width = b - a
    if d.profile == "constant":
        impulse = d.magnitude * width
    else:
        # integral of M sin(w t + phase) over [a, b]
        #   = M/w (cos(w a + phase) - cos(w b + phase))
        #   = M width sin(w (a + b)/2 + phase) sinc(w width / 2),
        # the product form, which avoids cancellation for short steps and is exact at w = 0.
        omega = 2 * math.pi * d.frequency_hz
        midpoint = 0.5 * (a + b)
        impulse = (d.magnitude * width * math.sin(omega * midpoint + d.phase)
                   * float(np.sinc(d.frequency_hz * width)))  # np.sinc(x) = sin(pi x)/(pi x)
    return impulse / (t1 - t0) * d.unit_direction()


def point_force(d: Disturbance, params: ArmParameters, force: Sequence[float]) -> PointForce:
    """The disturbance's point of application on ``params`` with the given world force (3,), as
    the arm's dynamics take it."""
    return PointForce(int(d.link), d.local_point(params), tuple(float(x) for x in force))


class DisturbanceSource(LeafSystem):
    """Plays a list of disturbances into a diagram as functions of time.

    .. pydrake_system::

        name: DisturbanceSource
        output_ports:
        - applied_force
        - measured_disturbance
        - forces

    * ``applied_force`` (abstract, ``list[PointForce]``): for the arm's ``applied_force`` input,
      the disturbances of every kind whose window ``start <= t < end`` contains t, in their order
      of appearance. Inactive ones are left out rather than sent as zero so that the arm does no
      Jacobian work for them; a sinusoid passing through zero inside its window is still listed.
    * ``measured_disturbance`` (vector, 3 m): the world forces of the m ``measured`` disturbances,
      stacked in their order of appearance, zero outside their windows; size 0 if there are none.
      Their points of application are in :attr:`measured_disturbances`.
    * ``forces`` (vector, 3 N): the world forces of all N disturbances in order, for logging.

    The source has no state: every output is a function of the context's time alone, and is
    declared to depend on time only, so Drake caches it per time. ``known`` disturbances reach the
    controller as the disturbances themselves, not through a port, because their preview needs
    future times that no port at the current time can carry: the controller previews them
    (``MpcProblem.modelled_forces`` in :mod:`limb_mpc.systems.control.mpc_problem`).
    """

    def __init__(self, disturbances: Sequence[Disturbance], params: ArmParameters):
        super().__init__()
        for i, d in enumerate(disturbances):
            d.validate(params, where=f"disturbances[{i}]")
        # Copies, so that editing a scenario's objects later cannot bypass the validation above.
        self._disturbances = tuple(dataclasses.replace(d) for d in disturbances)
        # What every applied_force output needs of a disturbance, resolved once: the arm calls
        # for it at every integrator stage. A constant push's PointForce is the same object for
        # its whole window, which also lets the arm's Jacobian kernel keep its point loaded.
        self._pushes = [
            _Push(d.start, d.end, d,
                  point_force(d, params, force_vector(d, d.start))
                  if d.profile == "constant" else None,
                  int(d.link), tuple(d.local_point(params).tolist()), d.unit_direction())
            for d in self._disturbances]
        # Every window's start and end, sorted: the times where the active pushes change.
        self._window_edges = sorted({push.start for push in self._pushes}
                                   | {push.end for push in self._pushes})
        # The last applied_forces list and forces vector, each with the interval it holds for.
        self._reused_forces = self._reused_stack = _Reused(math.inf, -math.inf, None)
        self._measured = [d for d in self._disturbances if d.kind == "measured"]
        self._known = [d for d in self._disturbances if d.kind == "known"]
        depends_on_time = {self.time_ticket()}
        self.applied_force_port = self.DeclareAbstractOutputPort(
            "applied_force", alloc=lambda: AbstractValue.Make([]),
            calc=self._calc_applied_force, prerequisites_of_calc=depends_on_time)
        self.measured_disturbance_port = self.DeclareVectorOutputPort(
            "measured_disturbance", 3 * len(self._measured), self._calc_measured_disturbance,
            prerequisites_of_calc=depends_on_time)
        self.forces_port = self.DeclareVectorOutputPort(
            "forces", 3 * len(self._disturbances), self._calc_forces,
            prerequisites_of_calc=depends_on_time)

    @property
    def disturbances(self) -> list[Disturbance]:
        """All disturbances, in the order of the ``forces`` port."""
        return list(self._disturbances)

    @property
    def measured_disturbances(self) -> list[Disturbance]:
        """The ``measured`` disturbances, in the order of the ``measured_disturbance`` port."""
        return list(self._measured)

    @property
    def known_disturbances(self) -> list[Disturbance]:
        """The ``known`` disturbances, in order, for the controller to preview."""
        return list(self._known)

    def applied_forces(self, t: float) -> list[PointForce]:
        """What the ``applied_force`` port gives at time ``t``: the disturbances whose window
        contains ``t``, in order, as PointForces. The arm of :func:`~limb_mpc.diagrams.
        simulation.build_diagram` calls this at every integrator stage instead of evaluating
        the port (``RecursiveLagrangianArm``'s ``pushes``); the list may be the one returned
        before, so it must not be changed."""
        reused = self._reused_forces
        if reused.start <= t < reused.end:
            return reused.value
        active = [push for push in self._pushes if push.start <= t < push.end]
        forces = [push.constant if push.constant is not None
                  else PointForce(push.link, push.point,
                                  tuple((force_magnitude(push.disturbance, t)
                                         * push.direction).tolist()))
                  for push in active]
        self._reused_forces = self._steady_interval(t, active, forces)
        return forces

    def _steady_interval(self, t: float, active, value) -> "_Reused":
        """``value`` (a function of time alone) kept for the interval between the two window
        ends around ``t``, where the same pushes act: while all of them are constant it is the
        same there (most calls: outside every window nothing acts). With a sinusoid acting,
        kept for ``t`` alone."""
        if any(push.constant is None for push in active):
            return _Reused(t, t, value)
        index = bisect.bisect_right(self._window_edges, t)
        start = self._window_edges[index - 1] if index else -math.inf
        end = self._window_edges[index] if index < len(self._window_edges) else math.inf
        return _Reused(start, end, value)

    def _calc_applied_force(self, context, output) -> None:
        output.set_value(self.applied_forces(context.get_time()))

    def _calc_measured_disturbance(self, context, output) -> None:
        output.SetFromVector(_stacked_forces(self._measured, context.get_time()))

    def _calc_forces(self, context, output) -> None:
        t = context.get_time()
        reused = self._reused_stack
        if not reused.start <= t < reused.end:
            reused = self._reused_stack = self._steady_interval(
                t, [push for push in self._pushes if push.start <= t < push.end],
                _stacked_forces(self._disturbances, t))
        output.SetFromVector(reused.value)


@dataclass(frozen=True)
class _Push:
    """A disturbance as :class:`DisturbanceSource` plays it: its window, its PointForce if the
    force is constant, else its link, point (floats) and unit direction."""

    start: float
    end: float
    disturbance: Disturbance
    constant: PointForce | None
    link: int
    point: tuple[float, float, float]
    direction: np.ndarray


@dataclass(frozen=True)
class _Reused:
    """A value of :class:`DisturbanceSource` that holds for ``start <= t < end``."""

    start: float
    end: float
    value: object


def _stacked_forces(disturbances: Sequence[Disturbance], t: float) -> np.ndarray:
    if not disturbances:
        return np.zeros(0)
    return np.concatenate([force_vector(d, t) for d in disturbances])
