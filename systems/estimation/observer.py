"""The generalised-momentum disturbance observer (De Luca and Mattone 2003; Haddadin, De Luca and
Albu-Schaeffer 2017, section IV) as a Drake LeafSystem.

With p = M(q) v the generalised momentum, the equation of motion gives
dp/dt = tau + tau_ext + C(q, v)^T v - gravity(q) (Mdot = C + C^T), so the residual

    r(t) = K (p(t) - z(t)),    dz/dt = tau + C^T v - gravity(q) + r,    z(0) = p(0)

obeys dr/dt = K (tau_ext - r): a first-order filter of the external joint torque with gain K
(1/s), using only the measured state and the applied torque, no acceleration. ``tau_ext`` is
everything the observer's model does not explain: unknown pushes (J^T F) and model mismatch
alike. The model terms come from ``systems.codegen.kernels.momentum_terms``, the plant's own
recursion.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.joint_stops import JointStops, passive_moment
from limb_mpc.systems.codegen.kernels import MomentumEvaluator

__all__ = ["DisturbanceObserver"]


class DisturbanceObserver(LeafSystem):
    """Estimates the external joint torque from the state and the torque applied.

    .. code-block:: text

                             ┌─────────────────────┐
        estimated_state ────►│                     │
                             │ DisturbanceObserver ├──► external_torque_estimate
        actuation ──────────►│                     │
                             └─────────────────────┘

    * ``estimated_state`` (2n): ``[q, v]`` as the controller sees it.
    * ``actuation`` (n): the torque actually applied.
    * ``external_torque_estimate`` (n): r, N m, the estimate of tau_ext.

    ``model`` is the arm the observer believes in (the controller's); ``gain`` is K, 1/s, one
    value or one per joint; ``initial_state`` the state at t = 0, so that r(0) = 0. ``momentum``
    is the model's compiled :class:`~limb_mpc.systems.codegen.kernels.MomentumEvaluator`
    (``build_diagram`` compiles it); without, the same terms run in numpy.
    ``joint_stops`` are the stops the model holds (the controller's): their passive moment is
    part of the model's rate, so it is not estimated as an external torque the controller
    would counter twice.
    """

    def __init__(self, model: ArmParameters, gain, initial_state,
                 momentum: MomentumEvaluator | None = None,
                 joint_stops: JointStops | None = None):
        super().__init__()
        n = model.num_joints
        self.model = model
        self.joint_stops = joint_stops
        self.gain = np.broadcast_to(np.asarray(gain, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(self.gain)) or np.any(self.gain <= 0):
            raise ValueError(f"observer.gain: must be > 0 1/s and finite, got {gain}")
        self._terms = momentum if momentum is not None else MomentumEvaluator(model, "numpy")
        initial_state = np.asarray(initial_state, dtype=float)
        momentum, _ = self._terms(initial_state[:n], initial_state[n:])
        self._z_index = self.DeclareContinuousState(BasicVector(momentum))
        self.estimated_state_port = self.DeclareVectorInputPort("estimated_state", 2 * n)
        self.actuation_port = self.DeclareVectorInputPort("actuation", n)
        self.estimate_port = self.DeclareVectorOutputPort(
            "external_torque_estimate", n, self._calc_estimate,
            {self.all_state_ticket(), self.estimated_state_port.ticket()})

    def _estimate(self, context) -> tuple[np.ndarray, np.ndarray]:
        x = self.estimated_state_port.Eval(context)
        n = len(x) // 2
        momentum, known_rate = self._terms(x[:n], x[n:])
        stops = self.joint_stops
        if stops is not None and not stops.inside(x[:n]):
            known_rate = known_rate + passive_moment(stops, x[:n], x[n:])
        z = context.get_continuous_state_vector().CopyToVector()
        return self.gain * (momentum - z), known_rate

    def _calc_estimate(self, context, output) -> None:
        output.SetFromVector(self._estimate(context)[0])

    def DoCalcTimeDerivatives(self, context, derivatives):
        r, known_rate = self._estimate(context)
        derivatives.SetFromVector(self.actuation_port.Eval(context) + known_rate + r)
