"""Posture prediction (systems/body/posture.py): the hand at the target by Drake's MultibodyPlant's
kinematics of the same DH arm (limb_mpc.systems.body.multibody_reference), not by our own recursion;
the joint limits; the objective's terms; the several starts; the clean error of a target out of
reach."""

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.multibody_reference import PlantOracle
from limb_mpc.systems.body.posture import (DISCOMFORT_G, PostureWeights, TargetOutOfReachError,
                                           TargetOutOfReachWarning, hand_position, neutral_posture,
                                           objective_terms, predict_posture)

HAND_TOLERANCE = 1e-6  # m, the "hand at the target"


@pytest.fixture(scope="module")
def spatial_arm() -> ArmParameters:
    return ArmParameters.spatial_arm_7dof()


@pytest.fixture(scope="module")
def oracles(limb, spatial_arm) -> dict:
    return {arm.name: PlantOracle(arm) for arm in (limb, spatial_arm)}


def _in_limits(arm, q) -> bool:
    return bool(np.all(q >= arm.q_lower) and np.all(q <= arm.q_upper))


def _reach(arm) -> float:
    """An upper bound on the distance of any hand position from the shoulder (m)."""
    return float(np.sum(np.abs(arm.a)) + np.sum(np.abs(arm.d)))


@pytest.mark.parametrize("arm_name, posture, hand_point", [
    ("limb", [0.8, -1.2, 0.3], (0.0, 0.0, 0.0)),
    ("limb", [1.5, -0.6, -0.4], (-0.05, 0.0, 0.0)),
    ("spatial_arm", [0.6, 0.3, 0.2, -1.2, 0.1, 0.2, 0.0], (0.0, 0.0, 0.0)),
    ("spatial_arm", [1.8, -0.4, 0.7, -0.5, -0.6, 0.3, 0.2], (-0.08, 0.01, 0.0)),
])
def test_predicted_hand_is_at_the_target_by_multibody_plant(request, oracles, arm_name, posture,
                                                            hand_point):
    arm = request.getfixturevalue(arm_name)
    target = hand_position(arm, np.array(posture), hand_point)
    if arm.num_joints == 3:
        target = target[:2]  # the planar arm's target in its plane
    result = predict_posture(arm, target, hand_point=hand_point)
    assert result.success and not result.nearest
    plant_hand = oracles[arm.name].point_position(result.q, arm.num_joints, hand_point)
    assert np.linalg.norm(plant_hand[:target.size] - target) <= HAND_TOLERANCE
    assert result.distance <= HAND_TOLERANCE
    assert _in_limits(arm, result.q)


@pytest.mark.slow
def test_all_weight_on_joint_displacement_returns_the_neutral_posture(limb, spatial_arm):
    weights = PostureWeights(joint_displacement=1.0, discomfort=0.0, potential_energy=0.0)
    for arm, neutral in ((limb, np.array([1.1, -1.0, 0.2])),
                         (spatial_arm, np.array([0.9, 0.2, 0.1, -1.0, 0.2, 0.1, 0.1]))):
        target = hand_position(arm, neutral)[:2 if arm.num_joints == 3 else 3]
        result = predict_posture(arm, target, neutral=neutral, weights=weights)
        assert result.success
        np.testing.assert_allclose(result.q, neutral, atol=1e-6)
        assert result.terms["joint_displacement"] < 1e-12


def test_posture_keeps_every_joint_within_its_limits_when_the_target_asks_for_a_limit(limb):
    # The hand reached with joint 2 at its upper limit (the elbow as straight as it goes): the
    # program must not pass the limit to reach it, nor to lower the objective.
    at_limit = np.array([0.6, limb.q_upper[1], 0.0])
    target = hand_position(limb, at_limit)[:2]
    result = predict_posture(limb, target)
    assert result.success
    assert _in_limits(limb, result.q)


def test_discomfort_penalty_is_one_per_joint_at_a_limit_and_negligible_in_the_middle(limb):
    neutral = neutral_posture(limb)
    middle = objective_terms(limb, neutral, neutral)["discomfort"]
    assert middle < 1e-20
    at_upper = np.array([neutral[0], neutral[1], limb.q_upper[2]])
    # G QU = G at the limit, divided by G: 1 (to the 1e-6 by which Marler et al.'s 1.571
    # misses pi / 2, raised to the 100th power); the displacement term adds (1/2)^2 / G.
    assert objective_terms(limb, at_upper, neutral)["discomfort"] == pytest.approx(
        1.0 + 0.25 / DISCOMFORT_G, abs=2e-6)
    tenth_in = at_upper.copy()
    tenth_in[2] -= 0.1 * (limb.q_upper[2] - limb.q_lower[2])
    assert objective_terms(limb, tenth_in, neutral)["discomfort"] < 2e-3


@pytest.mark.slow
def test_several_starts_find_a_better_minimum_than_the_neutral_start_alone(spatial_arm):
    # A far reach of the 7-joint arm, where SNOPT from the neutral posture alone stops in a
    # local minimum that a random start improves on.
    posture = np.array([1.93, -0.8, -0.92, -1.69, -1.22, 1.04, -0.13])
    target = hand_position(spatial_arm, posture)
    alone = predict_posture(spatial_arm, target, starts=1)
    several = predict_posture(spatial_arm, target, starts=8, seed=0)
    assert alone.success and several.success
    assert several.objective < alone.objective - 0.1
    again = predict_posture(spatial_arm, target, starts=8, seed=0)
    np.testing.assert_array_equal(again.q, several.q)  # seeded: the same starts, the same q


def test_ipopt_finds_the_posture_snopt_finds(limb):
    target = hand_position(limb, np.array([0.8, -1.2, 0.3]))[:2]
    snopt = predict_posture(limb, target, solver="snopt")
    ipopt = predict_posture(limb, target, solver="ipopt")
    assert ipopt.success
    np.testing.assert_allclose(ipopt.q, snopt.q, atol=1e-6)


def test_potential_energy_term_lowers_the_raised_segments(limb):
    target = hand_position(limb, np.array([1.2, -1.0, 0.3]))[:2]
    plain = predict_posture(limb, target)
    heavy = predict_posture(limb, target, weights=PostureWeights(potential_energy=10.0))
    assert heavy.success
    assert heavy.terms["potential_energy"] < plain.terms["potential_energy"]


def test_out_of_reach_target_names_its_distance_to_the_reachable_set(limb):
    target = [2.0, 0.0]
    with pytest.raises(TargetOutOfReachError, match=r"target: \[2.0, 0.0\] m is out of reach "
                                                    r"of upper_limb_50th: \d\.\d+ m") as caught:
        predict_posture(limb, target)
    error = caught.value
    # The nearest reachable point lies on the workspace boundary, at most the arm's length out.
    assert error.distance >= 2.0 - _reach(limb)
    assert error.distance == pytest.approx(np.linalg.norm(error.nearest_hand[:2] - target))


@pytest.mark.slow
def test_a_target_within_the_arms_length_but_beyond_the_joint_limits_is_out_of_reach(limb):
    # Straight below the shoulder, 0.5 m: within the outstretched arm's 0.72 m, but the shoulder
    # cannot turn the arm down that far (q1 >= -0.401 rad).
    target = np.array([0.0, -0.5])
    assert np.linalg.norm(target) < np.sum(limb.a)
    with pytest.raises(TargetOutOfReachError, match="out of reach") as caught:
        predict_posture(limb, target)
    error = caught.value
    assert 0.01 < error.distance < 0.5
    assert error.distance == pytest.approx(np.linalg.norm(error.nearest_hand[:2] - target))


def test_nearest_returns_the_posture_at_the_nearest_reachable_point_with_a_warning(limb,
                                                                                    oracles):
    target = np.array([0.0, 1.5])
    with pytest.warns(TargetOutOfReachWarning, match="out of reach"):
        result = predict_posture(limb, target, nearest=True)
    assert result.nearest and not result.success
    with pytest.raises(TargetOutOfReachError) as caught:
        predict_posture(limb, target)
    plant_hand = oracles[limb.name].end_effector_position(result.q)
    assert np.linalg.norm(plant_hand[:2] - caught.value.nearest_hand[:2]) <= 1e-5
    assert result.distance == pytest.approx(caught.value.distance, abs=1e-5)
    assert _in_limits(limb, result.q)


@pytest.mark.parametrize("bad, message", [
    ({"target": [1.0]}, r"target: must be \[x, y\] or \[x, y, z\]"),
    ({"target": [0.3, float("nan")]}, "target: must be finite"),
    ({"solver": "cplex"}, "solver: must be one of snopt, ipopt"),
    ({"tolerance": 0.0}, "tolerance: must be a finite number > 0"),
    ({"neutral": [0.0, 0.0]}, "neutral: must be 3 finite joint angles"),
    ({"weights": PostureWeights(joint=(1.0, 2.0))}, r"weights.joint: must be 1 or one per joint"),
    ({"weights": PostureWeights(0.0, 0.0, 0.0)}, "must not all be 0"),
    ({"hand_point": (0.0, 0.0)}, r"hand_point: must be \[x, y, z\]"),
])
def test_bad_arguments_name_the_argument(limb, bad, message):
    arguments = {"target": [0.5, 0.1], **bad}
    with pytest.raises(ValueError, match=message):
        predict_posture(limb, arguments.pop("target"), **arguments)


def test_a_planar_target_on_the_spatial_arm_asks_for_three_coordinates(spatial_arm):
    with pytest.raises(ValueError, match=r"give \[x, y, z\]"):
        predict_posture(spatial_arm, [0.3, 0.1])


_postures = st.lists(st.floats(0.02, 0.98), min_size=3, max_size=3)


@pytest.mark.slow
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fractions=_postures)
def test_random_reachable_targets_always_succeed(limb, fractions):
    q = limb.q_lower + np.array(fractions) * (limb.q_upper - limb.q_lower)
    target = hand_position(limb, q)[:2]
    result = predict_posture(limb, target)
    assert result.success
    assert result.distance <= HAND_TOLERANCE and _in_limits(limb, result.q)


@pytest.mark.slow
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(angle=st.floats(-np.pi, np.pi), radius=st.floats(0.8, 10.0))
def test_random_unreachable_targets_always_give_the_clean_error(limb, angle, radius):
    # Beyond the outstretched arm (0.72 m): out of reach whatever the limits.
    target = radius * np.array([np.cos(angle), np.sin(angle)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no solver noise on the way to the error
        with pytest.raises(TargetOutOfReachError, match="out of reach") as caught:
            predict_posture(limb, target)
    assert caught.value.distance >= radius - _reach(limb) - 1e-9
