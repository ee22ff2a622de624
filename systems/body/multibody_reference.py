"""Drake's MultibodyPlant built from an ArmParameters DH table: the independent physics oracle.

Each link i is a rigid body whose body frame is DH frame i. Joint i is a revolute joint about
z_{i-1}: X_{i-1,i}(q) = Rz(theta_offset_i) Rz(q_i) K_i with K_i = Tz(d_i) Tx(a_i) Rx(alpha_i).
In MultibodyPlant terms X_PC = X_PF X_FM(q) X_MC, so the joint's parent frame F is Rz(offset) on
link i-1 (or the world) and its child frame M sits at X_CM = K_i^-1 on link i.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    JacobianWrtVariable,
    MultibodyForces,
    RevoluteJoint,
    RotationalInertia,
    SpatialInertia,
)

from limb_mpc.systems.body.arm_parameters import ArmParameters


def build_multibody_plant(params: ArmParameters) -> MultibodyPlant:
    plant = MultibodyPlant(time_step=0.0)
    parent = plant.world_frame()
    for i in range(params.num_joints):
        I = params.inertia[i]
        spatial_inertia = SpatialInertia.MakeFromCentralInertia(
            params.mass[i], params.com[i],
            RotationalInertia(I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]))
        body = plant.AddRigidBody(f"link{i + 1}", spatial_inertia)
        K = (RigidTransform([0.0, 0.0, params.d[i]])
             @ RigidTransform([params.a[i], 0.0, 0.0])
             @ RigidTransform(RotationMatrix.MakeXRotation(params.alpha[i])))
        frame_on_parent = plant.AddFrame(FixedOffsetFrame(
            f"joint{i + 1}_parent", parent,
            RigidTransform(RotationMatrix.MakeZRotation(params.theta_offset[i]))))
        frame_on_child = plant.AddFrame(FixedOffsetFrame(
            f"joint{i + 1}_child", body.body_frame(), K.inverse()))
        plant.AddJoint(RevoluteJoint(
            f"joint{i + 1}", frame_on_parent, frame_on_child, [0.0, 0.0, 1.0], damping=0.0))
        parent = body.body_frame()
    plant.mutable_gravity_field().set_gravity_vector(params.gravity)
    plant.Finalize()
    return plant


class PlantOracle:
    """MultibodyPlant's answers for an ArmParameters, one state at a time."""

    def __init__(self, params: ArmParameters):
        self.params = params
        self.plant = build_multibody_plant(params)
        self.context = self.plant.CreateDefaultContext()
        self.bodies = [self.plant.GetBodyByName(f"link{i + 1}")
                       for i in range(params.num_joints)]
        self.world = self.plant.world_frame()

    def set_state(self, q, v=None) -> None:
        v = np.zeros(self.params.num_joints) if v is None else v
        self.plant.SetPositionsAndVelocities(self.context, np.concatenate([q, v]))

    def mass_matrix(self, q):
        self.set_state(q)
        return self.plant.CalcMassMatrix(self.context)

    def bias(self, q, v):
        self.set_state(q, v)
        return self.plant.CalcBiasTerm(self.context)

    def gravity(self, q):
        # Drake's tau_g is the generalised force *of* gravity; ours is the torque that holds
        # the arm against it.
        self.set_state(q)
        return -self.plant.CalcGravityGeneralizedForces(self.context)

    def inverse_dynamics(self, q, v, vdot):
        """Drake's own recursive Newton-Euler, CalcInverseDynamics, with gravity supplied as the
        force elements' contribution: M vdot + C v - tau_g."""
        self.set_state(q, v)
        forces = MultibodyForces(self.plant)
        self.plant.CalcForceElementsContribution(self.context, forces)
        return self.plant.CalcInverseDynamics(self.context, vdot, forces)

    def forward_dynamics(self, q, v, tau):
        self.set_state(q, v)
        M = self.plant.CalcMassMatrix(self.context)
        rhs = (tau - self.plant.CalcBiasTerm(self.context)
               + self.plant.CalcGravityGeneralizedForces(self.context))
        return np.linalg.solve(M, rhs)

    def point_position(self, q, link, point):
        """The world position of ``point`` of the link's body frame (= DH frame ``link``)."""
        self.set_state(q)
        frame = self.bodies[link - 1].body_frame()
        return self.plant.CalcPointsPositions(
            self.context, frame, np.asarray(point, float), self.world)[:, 0]

    def end_effector_position(self, q):
        self.set_state(q)
        return self.plant.EvalBodyPoseInWorld(self.context, self.bodies[-1]).translation()

    def point_jacobian(self, q, link, point):
        self.set_state(q)
        frame = self.bodies[link - 1].body_frame()
        return self.plant.CalcJacobianTranslationalVelocity(
            self.context, JacobianWrtVariable.kV, frame, np.asarray(point, float),
            self.world, self.world)

    def generalized_force(self, q, point_forces):
        """Each force applied to its body at its point as a spatial force (no moment), then
        mapped to joint space by the plant: the plant's own J^T F."""
        self.set_state(q)
        forces = MultibodyForces(self.plant)
        for point_force in point_forces:
            body = self.bodies[point_force.link - 1]
            R_WB = self.plant.EvalBodyPoseInWorld(self.context, body).rotation()
            force_in_body = R_WB.inverse() @ np.asarray(point_force.force)
            body.AddInForce(self.context, np.asarray(point_force.point),
                            SpatialForce(np.zeros(3), force_in_body), body.body_frame(), forces)
        return self.plant.CalcGeneralizedForces(self.context, forces)
