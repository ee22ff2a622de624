"""Scenarios that speak targets (scenarios/targets.py): ``desired: {target: ...}`` resolved into
the predicted posture, recorded in the resolved scenario, refused next to ``desired_q``; the hand
error metrics (diagrams/metrics.py); a short run end to end."""

import json

import numpy as np
import pytest
import yaml

from limb_mpc.diagrams import metrics
from limb_mpc.diagrams.run_folder import load_run
from limb_mpc.diagrams.runner import run_scenario
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.loading import load_and_validate, resolve
from limb_mpc.scenarios.writing import scenario_data
from limb_mpc.systems.body.multibody_reference import PlantOracle
from limb_mpc.systems.body.posture import TargetOutOfReachError, hand_position, predict_posture

TARGET = [0.45, 0.35]  # m, in reach of the thesis limb


def _write(tmp_path, text: str, name: str = "reach.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _load(tmp_path, text: str):
    _, _, [(_, scenario, warnings)] = load_and_validate(_write(tmp_path, text))
    return scenario, warnings


def test_a_target_resolves_into_the_posture_that_puts_the_hand_there(tmp_path, limb):
    scenario, warnings = _load(tmp_path, f"desired: {{target: {TARGET}}}\n")
    assert warnings == []
    q = np.array(scenario.desired_q)
    assert scenario.desired.predicted_q == list(q)
    hand = PlantOracle(limb).end_effector_position(q)
    assert np.linalg.norm(hand[:2] - TARGET) <= 1e-6
    assert np.all(q >= limb.q_lower) and np.all(q <= limb.q_upper)


def test_the_resolved_scenario_records_the_posture_and_loads_back_to_it(tmp_path):
    scenario, _ = _load(tmp_path, f"desired: {{target: {TARGET}}}\n")
    data = scenario_data(scenario)
    assert "desired_q" not in data  # the posture is the target's, recorded with it
    assert data["desired"]["target"] == TARGET
    assert data["desired"]["predicted_q"] == scenario.desired_q
    again = resolve(yaml.safe_load(yaml.safe_dump(data)))
    assert again.desired_q == scenario.desired_q


def test_desired_q_and_desired_together_are_an_error_naming_both(tmp_path):
    with pytest.raises(ScenarioError, match=r"reach.yaml: desired: not with desired_q"):
        _load(tmp_path, f"desired_q: [0.0, -1.0, 0.0]\ndesired: {{target: {TARGET}}}\n")


def test_a_target_out_of_reach_names_the_key_and_the_distance(tmp_path):
    with pytest.raises(ScenarioError, match=r"desired.target: \[2.0, 0.0\] m is out of reach "
                                            r"of upper_limb_50th: 1.2\d+ m from the nearest"):
        _load(tmp_path, "desired: {target: [2.0, 0.0]}\n")


@pytest.mark.slow
def test_nearest_takes_the_nearest_posture_with_a_warning(tmp_path, limb):
    scenario, warnings = _load(tmp_path, "desired: {target: [2.0, 0.0], nearest: true}\n")
    assert len(warnings) == 1 and "desired.target" in warnings[0] and "out of reach" in warnings[0]
    hand = hand_position(limb, np.array(scenario.desired_q))
    with pytest.raises(TargetOutOfReachError) as caught:
        predict_posture(limb, [2.0, 0.0])
    assert np.linalg.norm(hand - caught.value.nearest_hand) <= 1e-5


@pytest.mark.parametrize("options, message", [
    ("tolerance: 0.0", r"desired.tolerance: must be a finite number > 0 m, got 0.0"),
    ("solver: cplex", r"desired.solver: must be one of snopt, ipopt, got 'cplex'"),
    ("starts: 0", r"desired.starts: must be an integer 1..100, got 0"),
    ("joint_weights: [1.0, 2.0]", r"desired.joint_weights: must be 1 or one per joint \(3\)"),
    ("neutral_q: [0.0]", r"desired.neutral_q: must be one finite angle per joint \(3, rad\)"),
    ("joint_displacement: 0.0, discomfort: 0.0", r"desired.joint_displacement: must not be 0"),
])
def test_bad_posture_options_name_their_key(tmp_path, options, message):
    with pytest.raises(ScenarioError, match=message):
        _load(tmp_path, f"desired: {{target: {TARGET}, {options}}}\n")


def test_a_bad_target_names_its_key(tmp_path):
    with pytest.raises(ScenarioError, match=r"desired.target: must be \[x, y\] or \[x, y, z\]"):
        _load(tmp_path, "desired: {target: [0.4]}\n")
    with pytest.raises(ScenarioError, match=r"desired.target: .*give \[x, y, z\]"):
        _load(tmp_path, "arm: {preset: spatial_arm_7dof}\n"
                        "initial_q: [0.2, 0.2, 0.0, -0.5, 0.0, 0.0, 0.0]\n"
                        "desired: {target: [0.3, 0.1]}\n")


def test_the_seven_joint_arm_takes_a_target_without_a_desired_q(tmp_path):
    arm_posture = np.array([0.6, 0.3, 0.2, -1.2, 0.1, 0.2, 0.0])
    from limb_mpc.systems.body.arm_parameters import ArmParameters

    spatial = ArmParameters.spatial_arm_7dof()
    target = hand_position(spatial, arm_posture).tolist()
    scenario, _ = _load(tmp_path, "arm: {preset: spatial_arm_7dof}\n"
                                  "initial_q: [0.2, 0.2, 0.0, -0.5, 0.0, 0.0, 0.0]\n"
                                  f"desired: {{target: {target}}}\n")
    hand = PlantOracle(spatial).end_effector_position(np.array(scenario.desired_q))
    assert np.linalg.norm(hand - target) <= 1e-6


def test_hand_error_metrics_are_the_distance_to_the_active_target():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    hand = np.zeros((4, 3))
    targets = metrics.desired_at_samples(t, [0.0, 2.0], [[0.3, 0.4, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(targets[:, 0], [0.3, 0.3, 0.0, 0.0])  # the change at t = 2
    np.testing.assert_allclose(metrics.hand_position_error(hand, targets), [0.5, 0.5, 0, 0])
    assert metrics.final_hand_error(hand, targets) == 0.0
    # (0.25 * 1 + (0.25 + 0) / 2 * 1 + 0) / 3 = 0.125: trapezoids over [0, 3].
    assert metrics.rms_hand_error(t, hand, targets) == pytest.approx(np.sqrt(0.125))
    assert metrics.rms_hand_error(t, hand, [0.0, 0.0, 0.5]) == pytest.approx(0.5)


def test_angle_errors_follow_the_posture_active_at_each_sample():
    t = np.array([0.0, 1.0, 2.0])
    q = np.array([[0.0], [1.0], [1.0]])
    qd = metrics.desired_at_samples(t, [0.0, 1.0], [[0.0], [1.0]])
    np.testing.assert_array_equal(metrics.final_angle_error(q, qd), [0.0])
    assert metrics.integral_sq_angle_error(t, q, qd) == 0.0
    assert metrics.integral_sq_angle_error(t, q, [0.0]) == pytest.approx(1.5)


def test_a_target_run_reports_the_hand_error_and_reruns_from_its_resolved_file(tmp_path, limb):
    path = _write(tmp_path, f"desired: {{target: {TARGET}}}\nduration: 0.3\n")
    summary = run_scenario(path, out=tmp_path / "run", jobs=1, plots=False)
    entry = summary.metrics["variants"]["base"]
    saved = load_run(tmp_path / "run")
    arrays = saved.variants["base"]
    np.testing.assert_allclose(arrays["desired_targets"][0, :2], TARGET)
    expected = np.linalg.norm(arrays["hand"][-1, :2] - TARGET)
    assert entry["final_hand_error"] == pytest.approx(expected, rel=1e-12)
    assert 0 < entry["final_hand_error"] < entry["rms_hand_error"]  # closing in on the target
    assert saved.scenario["desired"]["predicted_q"] == list(arrays["qd"])
    run_scenario(tmp_path / "run" / "scenario.yaml", out=tmp_path / "rerun", jobs=1,
                 plots=False)
    again = load_run(tmp_path / "rerun").variants["base"]
    for key in ("q", "tau", "hand", "qd"):
        np.testing.assert_array_equal(again[key], arrays[key])
    assert json.loads((tmp_path / "rerun" / "metrics.json").read_text())["variants"]["base"][
        "final_hand_error"] == entry["final_hand_error"]
