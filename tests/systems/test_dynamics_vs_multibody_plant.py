"""The recursive Lagrangian (systems/body/dynamics.py) against Drake's MultibodyPlant built from the
same DH table (limb_mpc.systems.body.multibody_reference), the independent oracle of
docs/formulation.md ("The equation of motion and the recursion").

Every quantity is compared at the same random states (one seeded generator, ``random_states``),
for the thesis's planar limb, the 7-joint spatial arm and a generic random DH arm, with the
relative error
``|ours - reference| / max(|reference|, 1)`` (absolute near zero, relative for large values).
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.dynamics import PointForce
from tests.arms import ARMS, random_states, relative_error
from limb_mpc.systems.body.multibody_reference import PlantOracle, build_multibody_plant

TOLERANCE = 1e-10


@pytest.fixture(scope="module", params=list(ARMS))
def arm(request):
    params = ARMS[request.param]()
    return params, PlantOracle(params), random_states(params)


def assert_all_agree(ours_and_reference, what: str) -> None:
    errors = [relative_error(ours, reference) for ours, reference in ours_and_reference]
    worst = int(np.argmax(errors))
    assert errors[worst] <= TOLERANCE, (
        f"{what}: worst relative error {errors[worst]:.3e} at state {worst} "
        f"(ours {np.asarray(ours_and_reference[worst][0]).tolist()}, "
        f"MultibodyPlant {np.asarray(ours_and_reference[worst][1]).tolist()})")


def test_random_states_cover_joint_range_and_beyond(arm):
    params, _, states = arm
    q = np.array([state.q for state in states])
    assert len(states) >= 100
    assert (q.min(axis=0) < params.q_lower).all() and (q.max(axis=0) > params.q_upper).all()


def test_mass_matrix_matches_multibody_plant(arm):
    params, plant, states = arm
    assert_all_agree([(dynamics.mass_matrix(params, x.q), plant.mass_matrix(x.q))
                      for x in states], "mass matrix")


def test_bias_matches_multibody_plant(arm):
    params, plant, states = arm
    assert_all_agree([(dynamics.bias(params, x.q, x.v), plant.bias(x.q, x.v))
                      for x in states], "bias")


def test_gravity_matches_negated_multibody_plant_gravity_forces(arm):
    params, plant, states = arm
    assert_all_agree([(dynamics.gravity(params, x.q), plant.gravity(x.q))
                      for x in states], "gravity")


def test_inverse_dynamics_matches_multibody_plant(arm):
    params, plant, states = arm
    assert_all_agree([(dynamics.inverse_dynamics(params, x.q, x.v, x.vdot),
                       plant.inverse_dynamics(x.q, x.v, x.vdot)) for x in states],
                     "inverse dynamics")


def test_inverse_dynamics_without_gravity_matches_multibody_plant(arm):
    params, plant, states = arm
    assert_all_agree(
        [(dynamics.inverse_dynamics(params, x.q, x.v, x.vdot, include_gravity=False),
          plant.inverse_dynamics(x.q, x.v, x.vdot) - plant.gravity(x.q)) for x in states],
        "inverse dynamics without gravity")


def test_forward_dynamics_matches_multibody_plant(arm):
    params, plant, states = arm
    assert_all_agree([(dynamics.forward_dynamics(params, x.q, x.v, x.tau),
                       plant.forward_dynamics(x.q, x.v, x.tau)) for x in states],
                     "forward dynamics")


def test_forward_dynamics_with_point_forces_matches_multibody_plant(arm):
    params, plant, states = arm
    pairs = []
    for x in states:
        external = plant.generalized_force(x.q, x.forces)
        pairs.append((dynamics.forward_dynamics(
            params, x.q, x.v, x.tau, dynamics.generalized_force(params, x.q, x.forces)),
            plant.forward_dynamics(x.q, x.v, x.tau + external)))
    assert_all_agree(pairs, "forward dynamics with point forces")


def test_forward_dynamics_with_point_forces_argument_matches_multibody_plant(arm):
    params, plant, states = arm
    assert_all_agree(
        [(dynamics.forward_dynamics(params, x.q, x.v, x.tau, point_forces=x.forces),
          plant.forward_dynamics(x.q, x.v, x.tau + plant.generalized_force(x.q, x.forces)))
         for x in states], "forward dynamics with point_forces")


def test_end_effector_position_matches_multibody_plant(arm):
    params, plant, states = arm
    assert_all_agree([(dynamics.end_effector_position(params, x.q),
                       plant.end_effector_position(x.q)) for x in states],
                     "end-effector position")


def test_link_poses_match_multibody_plant_body_poses(arm):
    params, plant, states = arm
    pairs = []
    for x in states:
        poses = dynamics.link_poses(params, x.q)
        plant.set_state(x.q)
        for pose, body in zip(poses, plant.bodies):
            pairs.append((pose, plant.plant.EvalBodyPoseInWorld(
                plant.context, body).GetAsMatrix4()))
    assert_all_agree(pairs, "link poses")


def test_point_positions_match_multibody_plant(arm):
    params, plant, states = arm
    assert_all_agree([(dynamics.point_position(params, x.q, f.link, f.point),
                       plant.point_position(x.q, f.link, f.point))
                      for x in states for f in x.forces], "point position")


def test_point_jacobians_match_multibody_plant(arm):
    params, plant, states = arm
    assert_all_agree([(dynamics.point_jacobian(params, x.q, f.link, f.point),
                       plant.point_jacobian(x.q, f.link, f.point))
                      for x in states for f in x.forces], "point Jacobian")


def test_point_jacobian_of_every_link_matches_multibody_plant(arm):
    params, plant, states = arm
    n = params.num_joints
    point = (0.1, -0.04, 0.03)
    assert_all_agree([(dynamics.point_jacobian(params, x.q, link, point),
                       plant.point_jacobian(x.q, link, point))
                      for x in states[:20] for link in range(1, n + 1)],
                     "point Jacobian, every link")


def test_generalized_force_matches_spatial_force_applied_in_multibody_plant(arm):
    params, plant, states = arm
    assert_all_agree([(dynamics.generalized_force(params, x.q, x.forces),
                       plant.generalized_force(x.q, x.forces)) for x in states],
                     "generalized force")


def test_generalized_force_of_single_force_matches_plant_jacobian_transpose(arm):
    params, plant, states = arm
    pairs = []
    for x in states:
        f = x.forces[0]
        pairs.append((dynamics.generalized_force(params, x.q, [f]),
                      plant.point_jacobian(x.q, f.link, f.point).T @ np.asarray(f.force)))
    assert_all_agree(pairs, "J^T F of one force")


def test_no_point_forces_give_zero_generalized_force(arm):
    params, _, states = arm
    assert np.array_equal(dynamics.generalized_force(params, states[0].q, []),
                          np.zeros(params.num_joints))


def test_push_at_a_point_on_the_spatial_arms_forearm_matches_multibody_plant():
    """A disturbance given by ``point`` and a 3-D ``direction`` on the 7-joint arm's forearm
    (whose length is d_5, so no ``distance`` reaches between its ends): the J^T F the plant
    applies equals MultibodyPlant's and the finite-difference virtual work of the force."""
    from limb_mpc.systems.plant.disturbances import Disturbance, force_vector, point_force

    params = ArmParameters.spatial_arm_7dof()
    plant = PlantOracle(params)
    push = Disturbance(magnitude=10.0, direction=[0.3, -0.5, 0.8], link=5,
                       point=[0.01, -0.12, 0.02], start=1.0, end=2.0)
    push.validate(params)
    force = point_force(push, params, force_vector(push, 1.5))
    assert np.linalg.norm(force.force) == pytest.approx(10.0, rel=1e-15)
    step = 1e-6
    ours, references, differences = [], [], []
    for x in random_states(params, count=20, seed=9):
        generalized = dynamics.generalized_force(params, x.q, [force])
        ours.append(generalized)
        references.append(plant.generalized_force(x.q, [force]))
        # (J^T F)_j = d/dq_j (F . p(q)): the virtual work of the fixed force.
        work = [np.dot(force.force, dynamics.point_position(params, x.q + dq, 5, force.point)
                       - dynamics.point_position(params, x.q - dq, 5, force.point)) / (2 * step)
                for dq in step * np.eye(params.num_joints)]
        differences.append((generalized, np.array(work)))
        assert np.array_equal(generalized[5:], np.zeros(2))  # the wrist is beyond the forearm
        assert np.linalg.norm(generalized[:5]) > 0.1
    assert_all_agree(list(zip(ours, references)), "J^T F of a forearm push")
    worst = max(relative_error(a, b) for a, b in differences)
    assert worst < 1e-8, f"J^T F against central differences: {worst:.3e}"
