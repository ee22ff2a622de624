"""The recursive-Lagrangian arm as a Drake LeafSystem."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.dynamics import PointForce
from limb_mpc.systems.body.joint_stops import JointStops, passive_moment
from limb_mpc.systems.body.strength import Strength
from limb_mpc.systems.codegen.kernels import DiagramKernels, ForwardDynamicsEvaluator
from limb_mpc.systems.plant.fatigue_system import fresh_strength

__all__ = ["RecursiveLagrangianArm"]


class RecursiveLagrangianArm(LeafSystem):
    """The plant: continuous state ``[q, v]`` whose time derivative is exactly
    ``[v, forward_dynamics(params, q, v, actuation, J^T F + generalized_force)]``.

    .. code-block:: text

                              ┌────────────────────────┐
        actuation ───────────►│                        ├──► state
        applied_force ───────►│ RecursiveLagrangianArm │
        generalized_force ───►│                        ├──► end_effector_position
                              └────────────────────────┘

    * ``actuation`` (n): joint torques, N m.
    * ``applied_force`` (abstract, ``list[PointForce]``): world-frame point forces on the links,
      the way MultibodyPlant takes ``applied_spatial_force``; unconnected means none.
    * ``generalized_force`` (n): an extra generalised joint force; unconnected means zero.

    * ``state`` (2n): ``[q, v]``. ``end_effector_position`` (3): world position of the origin of
      the last DH frame.

    ``kernels`` are the compiled evaluators of ``params`` (:func:`limb_mpc.systems.codegen.kernels.
    compile_for`, which ``build_diagram`` calls): its forward dynamics and the Jacobians of the
    links pushes act on. Without them the same recursion runs in numpy; the system never
    compiles anything itself.

    ``joint_stops`` (:class:`~limb_mpc.systems.body.joint_stops.JointStops`, or None for none) adds
    the passive moments of the joint stops past each limit to the generalised force
    (systems.body.joint_stops); inside the range they are exactly zero and cost one comparison.
    Without stops a trajectory past a joint limit is integrated as it is and reported by the
    run's metrics, never clipped here.

    ``strength_limited`` makes the muscles the actuators: the applied torque is the demanded
    ``actuation`` clipped to what they can give at the current state, the fresh maximum
    (systems.plant.fatigue_system.fresh_strength: the surfaces of ``strength``, else the torque box)
    times the residual capacity of each direction read from the extra input ``capacity`` (2n,
    positive-direction pools then negative ones), which must then be connected (a constant 1
    for fresh muscles).

    ``pushes`` (a function of time, or None) gives more forces of the kind ``applied_force``
    takes, acting after the port's: a diagram whose pushes are functions of time alone
    (:meth:`~limb_mpc.systems.plant.disturbances.DisturbanceSource.applied_forces`, which
    ``build_diagram`` passes) hands them over here, because the integrator evaluates the
    derivatives at every stage and an abstract port's evaluation is a large share of each call
    (docs/performance.md, "Measured for a design choice").
    """

    def __init__(self, params: ArmParameters, initial_state=None,
                 kernels: DiagramKernels | None = None, joint_stops: JointStops | None = None,
                 strength_limited: bool = False, strength: Strength | None = None,
                 pushes: Callable[[float], Sequence[PointForce]] | None = None):
        super().__init__()
        self.params = params
        self._pushes = pushes
        self.joint_stops = joint_stops
        self.strength = strength
        # A push on a link without a Jacobian kernel is mapped by dynamics.generalized_force.
        self._forward_dynamics = (kernels.forward_dynamics if kernels is not None
                                  else ForwardDynamicsEvaluator(params, backend="numpy"))
        self._point_jacobians = dict(kernels.point_jacobians) if kernels is not None else {}
        n = self._num_joints = params.num_joints
        initial_state = np.zeros(2 * n) if initial_state is None else np.asarray(initial_state)
        if initial_state.shape != (2 * n,):
            raise ValueError(f"initial_state: must have {2 * n} entries [q, v], "
                             f"got shape {initial_state.shape}")
        self._state_index = self.DeclareContinuousState(BasicVector(initial_state), n, n, 0)
        self.actuation_port = self.DeclareVectorInputPort("actuation", n)
        self.applied_force_port = self.DeclareAbstractInputPort(
            "applied_force", AbstractValue.Make([]))
        self.generalized_force_port = self.DeclareVectorInputPort("generalized_force", n)
        self.capacity_port = (self.DeclareVectorInputPort("capacity", 2 * n)
                              if strength_limited else None)
        self.state_port = self.DeclareStateOutputPort("state", self._state_index)
        self.end_effector_port = self.DeclareVectorOutputPort(
            "end_effector_position", 3, self._calc_end_effector, {self.all_state_ticket()})

    def _split_state(self, context) -> tuple[np.ndarray, np.ndarray]:
        x = context.get_continuous_state_vector().CopyToVector()
        n = self.params.num_joints
        return x[:n], x[n:]

    def DoCalcTimeDerivatives(self, context, derivatives):
        # Called at every integrator stage (dozens per controller step): one state copy,
        # reused in place for [v, vdot], and each optional port evaluated only if it has a value.
        x = context.get_continuous_state_vector().CopyToVector()
        n = self._num_joints
        q, v = x[:n], x[n:]
        force = self.actuation_port.Eval(context)
        if self.capacity_port is not None:
            force = self.applied_torque(q, v, force, self.capacity_port.Eval(context))
        if self.generalized_force_port.HasValue(context):
            force = force + self.generalized_force_port.Eval(context)
        point_forces = (self.applied_force_port.Eval(context)
                        if self.applied_force_port.HasValue(context) else [])
        if self._pushes is not None:
            pushes = self._pushes(context.get_time())
            point_forces = point_forces + pushes if point_forces else pushes
        unexpected = []
        for point_force in point_forces:
            jacobian = self._point_jacobians.get(point_force.link)
            if jacobian is None:
                unexpected.append(point_force)
            else:
                # ndarray.dot: the same product as @ with less dispatch (docs/performance.md).
                force = force + jacobian(q, point_force.point).T.dot(point_force.force)
        if unexpected:
            force = force + dynamics.generalized_force(self.params, q, unexpected)
        stops = self.joint_stops
        if stops is not None and not stops.inside(q):
            force = force + passive_moment(stops, q, v)
        x[:n], x[n:] = v, self._forward_dynamics(q, v, force)
        derivatives.SetFromVector(x)

    def applied_torque(self, q, v, demanded, capacity=None) -> np.ndarray:
        """The demanded torque clipped to the available strength: the fresh maximum in each
        direction times its residual capacity (2n; None: fresh)."""
        n = self.params.num_joints
        lower, upper = fresh_strength(self.params, q, v, self.strength)
        if capacity is not None:
            lower, upper = lower * capacity[n:], upper * capacity[:n]
        # np.minimum/np.maximum: np.clip's checks cost more than the clipping on n entries.
        return np.minimum(np.maximum(demanded, lower), upper)

    def _calc_end_effector(self, context, output):
        q, _ = self._split_state(context)
        output.SetFromVector(dynamics.end_effector_position(self.params, q))

    def set_state(self, context, q, v) -> None:
        """Write [q, v] into this system's (sub)context."""
        context.get_mutable_continuous_state_vector().SetFromVector(
            np.concatenate([np.asarray(q, float), np.asarray(v, float)]))
