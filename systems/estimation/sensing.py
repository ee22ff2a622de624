"""Imperfect sensing: the state the controller (and its observer) see, with seeded Gaussian noise
and a delay of whole update periods, as a Drake LeafSystem."""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

__all__ = ["SensingSettings", "SensedState", "check_joint_gains"]


def check_joint_gains(where: str, values, num_joints: int) -> None:
    """One value for every joint or one per joint, each a finite number >= 0 (a standard
    deviation, a gain): else a ValueError naming ``where`` and the entry."""
    values = [values] if np.isscalar(values) else list(values)
    if len(values) not in (1, num_joints):
        raise ValueError(f"{where}: must have 1 or {num_joints} entries, got {len(values)}: "
                         f"{values}")
    for j, value in enumerate(values):
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not np.isfinite(value) or value < 0:
            raise ValueError(f"{where}[{j}]: must be a finite number >= 0, got {value}")


@dataclass
class SensingSettings:
    """Noise and delay of the sensed state. ``angle_std`` (rad) and ``speed_std`` (rad/s) are the
    standard deviations of independent Gaussian noise on each joint's angle and speed, one value
    or one per joint, drawn anew at every controller update and held until the next; ``delay``
    is in whole update periods (0: the current state); ``seed`` makes the noise reproducible.
    Each field's metadata ``doc`` is its (unit, allowed values, meaning) for the scenario
    reference."""

    angle_std: list[float] = field(default_factory=lambda: [0.0], metadata={"doc": (
        "rad", "1 or one per joint, finite, >= 0",
        "standard deviation of the Gaussian noise on each sensed joint angle, drawn anew every "
        "update period and held over it")})
    speed_std: list[float] = field(default_factory=lambda: [0.0], metadata={"doc": (
        "rad/s", "1 or one per joint, finite, >= 0", "likewise on each sensed joint speed")})
    delay: int = field(default=0, metadata={"doc": (
        "", "integer 0..100 (0 with an observer)",
        "whole update periods between sensing and acting; the controller rolls its model "
        "forward over it with the torques it has set since")})
    seed: int = field(default=0, metadata={"doc": (
        "", "integer >= 0", "the noise's seed: the same seed, the same noise")})

    def validate(self, num_joints: int, where: str = "controller.sensing") -> None:
        for name in ("angle_std", "speed_std"):
            check_joint_gains(f"{where}.{name}", getattr(self, name), num_joints)
        for name, upper in (("delay", 100), ("seed", 2 ** 63 - 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or not 0 <= value <= upper:
                raise ValueError(f"{where}.{name}: must be an integer in 0..{upper}, got {value}")


class SensedState(LeafSystem):
    """The arm's state as sensed: delayed by whole periods and noisy.

    .. code-block:: text

                    ┌─────────────┐
        state ─────►│ SensedState ├──► sensed_state
                    └─────────────┘

    The noise of period k (t in [k dt, (k + 1) dt)) is drawn from a generator seeded with
    ``(seed, k)``, so it depends on nothing but the seed and the time: runs are reproducible and
    a run's noise does not change with the integrator. With ``delay`` d >= 1 the state is
    sampled every ``dt`` into a queue and the sample of d periods ago is sensed (before the
    first d samples exist, the initial state).
    """

    def __init__(self, settings: SensingSettings, num_joints: int, dt: float, initial_state):
        super().__init__()
        settings.validate(num_joints)
        n = num_joints
        self.dt, self.delay, self.seed = float(dt), int(settings.delay), int(settings.seed)
        self._std = np.concatenate([
            np.broadcast_to(np.asarray(settings.angle_std, float), (n,)),
            np.broadcast_to(np.asarray(settings.speed_std, float), (n,))])
        self._noisy = bool(np.any(self._std))
        self._draws: dict[int, np.ndarray] = {}  # noise()'s last two periods' draws
        self.state_port = self.DeclareVectorInputPort("state", 2 * n)
        prerequisites = {self.time_ticket()}
        if self.delay:
            initial = np.tile(np.asarray(initial_state, float), self.delay)
            self._queue_index = self.DeclareDiscreteState(BasicVector(initial))
            self.DeclarePeriodicDiscreteUpdateEvent(self.dt, 0.0, self._sample)
            prerequisites.add(self.xd_ticket())
        else:
            prerequisites.add(self.state_port.ticket())
        self.sensed_state_port = self.DeclareVectorOutputPort(
            "sensed_state", 2 * n, self._calc_sensed, prerequisites)

    def noise(self, t: float) -> np.ndarray:
        """The noise held over the update period that contains ``t``."""
        period = math.floor(t / self.dt + 1e-9)
        if not self._noisy:
            return np.zeros_like(self._std)
        draw = self._draws.get(period)
        if draw is None:
            # A function of the period alone, kept for the last two periods: an observer reads
            # the sensed state at every integrator stage, whose steps go back and forth across
            # a period's end (a rejected step, the update at the end), and seeding a generator
            # costs more than its draws (docs/performance.md, "Measured for a design choice").
            if len(self._draws) == 2:
                del self._draws[next(iter(self._draws))]
            draw = self._draws[period] = (
                np.random.default_rng([self.seed, period]).normal(size=len(self._std))
                * self._std)
        return draw.copy()

    def _sample(self, context, discrete_state) -> None:
        queue = context.get_discrete_state(self._queue_index).get_value()
        size = len(self._std)
        # Newest first: the sample taken now, then the older ones.
        discrete_state.set_value(self._queue_index,
                                 np.concatenate([self.state_port.Eval(context), queue[:-size]]))

    def _calc_sensed(self, context, output) -> None:
        if self.delay:
            # Read before this instant's sample is taken: entry d - 1 is from d periods ago.
            queue = context.get_discrete_state(self._queue_index).get_value()
            size = len(self._std)
            x = queue[(self.delay - 1) * size:self.delay * size]
        else:
            x = self.state_port.Eval(context)
        output.SetFromVector(x + self.noise(context.get_time()))
