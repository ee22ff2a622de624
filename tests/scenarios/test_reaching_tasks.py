"""Reaching tasks: a desired state that changes over time (systems/plant/desired_state.py, a
scenario's ``desired.reaches``), the bundled ``reach_sequence`` and ``percentiles_reach``, and the figures
that mark each target."""

import numpy as np
import pytest

from limb_mpc.diagrams.animation import animate_run
from limb_mpc.diagrams.run_folder import load_run
from limb_mpc.diagrams.runner import run_scenario
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.loading import load_and_validate
from limb_mpc.systems.body.multibody_reference import PlantOracle
from limb_mpc.systems.body.posture import hand_position
from limb_mpc.systems.plant.desired_state import DesiredStateSchedule


def test_the_schedule_outputs_the_posture_active_at_each_time():
    schedule = DesiredStateSchedule([0.0, 1.0, 2.5], [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])
    context = schedule.CreateDefaultContext()
    port = schedule.get_output_port()
    for t, expected in ((0.0, [0.1, 0.2]), (0.999, [0.1, 0.2]), (1.0, [0.3, 0.4]),
                        (2.4, [0.3, 0.4]), (2.5, [0.5, 0.6]), (9.0, [0.5, 0.6])):
        context.SetTime(t)
        np.testing.assert_array_equal(port.Eval(context), expected + [0.0, 0.0])
    assert port.get_name() == "desired_state"
    with pytest.raises(ValueError, match="times: must be increasing"):
        DesiredStateSchedule([0.0, 0.0], [[0.1], [0.2]])


def _error(tmp_path, reaches: str) -> str:
    path = tmp_path / "task.yaml"
    path.write_text(f"desired:\n  reaches: {reaches}\n")
    with pytest.raises(ScenarioError) as caught:
        load_and_validate(path)
    return str(caught.value)


def test_bad_reaching_tasks_name_the_step(tmp_path):
    assert "desired.reaches[0].start: must be 0 s" in _error(
        tmp_path, "[{start: 0.5, target: [0.4, 0.3]}]")
    assert "desired.reaches[2].start: must be after the previous reach's start 1.0 s" in _error(
        tmp_path, "[{start: 0.0, target: [0.4, 0.3]}, {start: 1.0, target: [0.4, 0.3]}, "
                  "{start: 1.0, q: [1.0, -1.0, 0.0]}]")
    assert "desired.reaches[0]: must give a target (m) or a posture q (rad), one of them" in \
        _error(tmp_path, "[{start: 0.0, target: [0.4, 0.3], q: [1.0, -1.0, 0.0]}]")
    assert "desired.reaches[1].target: [3.0, 0.0] m is out of reach" in _error(
        tmp_path, "[{start: 0.0, target: [0.4, 0.3]}, {start: 1.0, target: [3.0, 0.0]}]")
    assert "desired.reaches[0].q: must be one finite angle per joint (3, rad)" in _error(
        tmp_path, "[{start: 0.0, q: [1.0]}]")


@pytest.mark.slow
def test_reach_sequence_predicts_a_posture_per_target_and_steers_to_each_in_turn(tmp_path,
                                                                                  limb):
    _, _, checked = load_and_validate("reach_sequence")
    scenario = checked[0][1]
    times, postures = scenario.desired_schedule()
    assert times == [0.0, 2.0, 4.0]
    oracle = PlantOracle(limb)
    for reach, posture in zip(scenario.desired.reaches, postures):
        hand = oracle.end_effector_position(np.array(posture))
        assert np.linalg.norm(hand[:2] - reach.target) <= 1e-6
    assert 2.0 < scenario.disturbances[0].start < scenario.disturbances[0].end < 4.0

    out = tmp_path / "reach"
    run_scenario("reach_sequence", out=out, variants=["known"], sets=[("duration", 2.6)],
                 jobs=1)
    saved = load_run(out)
    arrays = saved.variants["known"]
    t, hand = arrays["t"], arrays["hand"]
    first, second = (np.array(r.target) for r in scenario.desired.reaches[:2])
    before_change = np.searchsorted(t, 1.95)
    assert np.linalg.norm(hand[before_change, :2] - first) < 0.01  # the first target reached
    # After the change at 2 s the arm heads for the second target.
    at_change, later = np.searchsorted(t, 2.0), np.searchsorted(t, 2.45)
    assert (np.linalg.norm(hand[later, :2] - second)
            < 0.5 * np.linalg.norm(hand[at_change, :2] - second))
    np.testing.assert_array_equal(arrays["desired_times"], [0.0, 2.0, 4.0])
    assert {"hand_error.png", "hand_path.png"} <= {p.name for p in out.iterdir()}
    entry = saved.metrics["variants"]["known"]
    assert entry["final_hand_error"] == pytest.approx(
        np.linalg.norm(hand[-1, :2] - second), rel=1e-12)
    gif = animate_run(out, variant="known", out=tmp_path / "known.gif", fps=4)
    assert gif.stat().st_size > 0  # the ghost follows the task's postures


def test_percentiles_reach_gives_each_body_its_own_posture_for_the_one_target():
    _, _, checked = load_and_validate("percentiles_reach")
    assert [name for name, _, _ in checked] == ["female_5th", "male_50th", "male_95th"]
    lengths, postures = [], []
    for _, scenario, warnings in checked:
        assert warnings == []
        plant = scenario.plant()
        hand = PlantOracle(plant).end_effector_position(np.array(scenario.desired_q))
        assert np.linalg.norm(hand[:2] - scenario.desired.target) <= 1e-6
        lengths.append(plant.a.sum())
        postures.append(scenario.desired_q)
    assert lengths[0] < lengths[1] < lengths[2]  # a longer arm for each larger body
    assert not np.allclose(postures[0], postures[2], atol=1e-3)


def test_push17n_reach_is_push17n_steering_to_a_predicted_posture_within_the_limits(limb):
    _, _, checked_thesis = load_and_validate("push17n", variants=["unknown"])
    pushed = checked_thesis[0][1]
    _, _, checked = load_and_validate("push17n_reach")
    for name, scenario, warnings in checked:
        assert warnings == []  # unlike push17n's qd2 = 0, the posture is within every limit
        q = np.array(scenario.desired_q)
        assert np.all(q >= limb.q_lower) and np.all(q <= limb.q_upper)
        hand = PlantOracle(limb).end_effector_position(q)
        assert np.linalg.norm(hand[:2] - scenario.desired.target) <= 1e-6
        push, thesis_push = scenario.disturbances[0], pushed.disturbances[0]
        assert (push.magnitude, push.link, push.distance, push.start, push.end) == (
            thesis_push.magnitude, thesis_push.link, thesis_push.distance, thesis_push.start,
            thesis_push.end)
        assert push.kind == name
        assert scenario.initial_q == pushed.initial_q
