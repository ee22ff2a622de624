"""The desired state of a reaching task: a sequence of postures, each active from its time on."""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

__all__ = ["DesiredStateSchedule"]


class DesiredStateSchedule(LeafSystem):
    """A piecewise-constant desired state: posture ``postures[k]`` (rad) with velocities
    ``velocities`` (rad/s, zeros by default) from ``times[k]`` (s) until the next time.

    .. code-block:: text

        DesiredStateSchedule -> desired_state (2n: q_d, v_d)

    The output is a function of time alone (no state), so the controller reads the posture
    active at each of its updates; a change between two updates is seen at the next one.
    Before ``times[0]`` (which reaching tasks set to 0) the first posture is held.
    """

    def __init__(self, times, postures, velocities=None):
        super().__init__()
        times = np.asarray(times, dtype=float).reshape(-1)
        postures = np.atleast_2d(np.asarray(postures, dtype=float))
        if postures.shape[0] != times.size or times.size == 0:
            raise ValueError(f"postures: must have one row per time ({times.size}), got shape "
                             f"{postures.shape}")
        if np.any(np.diff(times) <= 0):
            raise ValueError(f"times: must be increasing, got {times.tolist()}")
        n = postures.shape[1]
        velocities = (np.zeros(n) if velocities is None
                      else np.asarray(velocities, dtype=float).reshape(n))
        self.times = times
        self.states = np.hstack([postures, np.tile(velocities, (times.size, 1))])
        self.desired_state_port = self.DeclareVectorOutputPort(
            "desired_state", BasicVector(2 * n), self._calc_desired_state)

    def active_index(self, t: float) -> int:
        """The index of the posture active at time ``t``."""
        return max(int(np.searchsorted(self.times, t, side="right")) - 1, 0)

    def _calc_desired_state(self, context, output) -> None:
        output.SetFromVector(self.states[self.active_index(context.get_time())])
