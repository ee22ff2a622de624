"""The three-compartment fatigue model (systems.body.fatigue) as continuous states of a Drake
system."""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.fatigue import FatigueParameters, compartment_derivatives
from limb_mpc.systems.body.strength import Strength

__all__ = ["MuscleFatigue", "fresh_strength", "target_loads", "hold_beyond_strength"]


def fresh_strength(arm: ArmParameters, q, v, strength: Strength | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The fresh (unfatigued) maximum torques (lower (n,) <= 0, upper (n,) >= 0), N m, at the
    state (q, v): the strength surfaces (systems.body.strength) when given, else the arm's torque
    limits, the thesis's constant box."""
    if strength is not None:
        return strength.limits(q, v)
    return arm.tau_lower, arm.tau_upper


def target_loads(torque, lower, upper) -> np.ndarray:
    """TL (2n,): the demanded torque as a fraction of the fresh maximum in its direction, for the
    positive-direction pools then the negative-direction ones, each clipped to [0, 1]."""
    torque = np.asarray(torque, float)
    positive = np.clip(np.maximum(torque, 0.0) / upper, 0.0, 1.0)
    negative = np.clip(np.maximum(-torque, 0.0) / -lower, 0.0, 1.0)
    return np.concatenate([positive, negative])


def hold_beyond_strength(arm: ArmParameters, q, point_forces=(), strength=None
                         ) -> list[tuple[int, float, float, float]]:
    """The joints (0-based) whose torque to hold the posture ``q`` still, against gravity and
    the point forces, exceeds the fresh strength there: (joint, that torque, the strength's
    lower and upper limits there), N m."""
    q = np.asarray(q, float)
    needed = dynamics.gravity(arm, q) - dynamics.generalized_force(arm, q, list(point_forces))
    lower, upper = fresh_strength(arm, q, np.zeros_like(q), strength)
    return [(j, float(needed[j]), float(lower[j]), float(upper[j])) for j in range(len(q))
            if not lower[j] <= needed[j] <= upper[j]]


class MuscleFatigue(LeafSystem):
    """Each joint's two motor-unit pools (positive and negative torque), driven by the demanded
    torque as a fraction of the fresh maximum (Xia & Frey-Law 2008, systems.body.fatigue).

    .. code-block:: text

                        ┌───────────────┐
        actuation ─────►│               ├──► capacity
        state ─────────►│ MuscleFatigue │
                        │               ├──► compartments
                        └───────────────┘

    * ``actuation`` (n): the torque demanded of the muscles, N m.
    * ``state`` (2n): the arm's ``[q, v]`` (where the fresh maximum is taken).
    * ``capacity`` (2n): the residual capacity ``1 - MF`` of the positive pools then the negative
      ones, the fraction of the fresh maximum each can still produce. It depends on the state
      only, so the loop through the plant has no algebraic part.
    * ``compartments`` (4n): ``[MA+, MA-, MF+, MF-]``, the continuous state.

    Every pool starts rested (``MA = MF = 0``). ``strength`` (systems.body.strength, None: the arm's
    torque box) is the fresh strength the target loads are fractions of.
    """

    def __init__(self, arm: ArmParameters, parameters: FatigueParameters,
                 strength: Strength | None = None):
        super().__init__()
        n = arm.num_joints
        self.arm, self.parameters, self.n, self.strength = arm, parameters, n, strength
        # Both directions of a joint share its region's F and R.
        self._fatigue_rate = np.tile(parameters.fatigue_rate, 2)
        self._recovery_rate = np.tile(parameters.recovery_rate, 2)
        lower, upper = fresh_strength(arm, np.zeros(n), np.zeros(n))
        self._per_upper, self._per_lower = 1.0 / upper, -1.0 / lower
        self._state_index = self.DeclareContinuousState(BasicVector(np.zeros(4 * n)), 0, 0, 4 * n)
        self.actuation_port = self.DeclareVectorInputPort("actuation", n)
        self.state_port = self.DeclareVectorInputPort("state", 2 * n)
        self.capacity_port = self.DeclareVectorOutputPort(
            "capacity", 2 * n, self._calc_capacity, {self.all_state_ticket()})
        self.compartments_port = self.DeclareStateOutputPort("compartments", self._state_index)

    def _calc_capacity(self, context, output) -> None:
        x = context.get_continuous_state_vector().CopyToVector()
        output.SetFromVector(1.0 - x[2 * self.n:])

    def DoCalcTimeDerivatives(self, context, derivatives):
        # Called every integrator stage: with the constant box the target loads are the torque
        # times precomputed reciprocals (target_loads, inlined).
        n, p = self.n, self.parameters
        x = context.get_continuous_state_vector().CopyToVector()
        torque = self.actuation_port.Eval(context)
        if self.strength is None:
            target = np.minimum(np.concatenate([np.maximum(torque, 0.0) * self._per_upper,
                                                np.maximum(-torque, 0.0) * self._per_lower]),
                                1.0)
        else:
            state = self.state_port.Eval(context)
            target = target_loads(torque, *self.strength.limits(state[:n], state[n:]))
        d_active, d_fatigued = compartment_derivatives(
            x[:2 * n], x[2 * n:], target, self._fatigue_rate, self._recovery_rate,
            p.activation_gain, p.relaxation_gain, p.rest_recovery)
        x[:2 * n], x[2 * n:] = d_active, d_fatigued
        derivatives.SetFromVector(x)
