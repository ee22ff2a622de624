"""Specification of scenarios that are well typed but mean nothing: refused, or warned of,
before anything runs.

* A disturbance must say how hard (``magnitude``), where (``link`` and ``distance`` or
  ``point``) and when (``start``, ``end``) it pushes, and a sinusoid how fast
  (``frequency_hz``): their defaults would push with no force, for no time, at 0 Hz or through
  the joint. The direction keeps its default, straight up (the thesis's every push).
* A push that cannot act as written is warned of, on the command line and in metrics.json: a
  window wholly after the run or of no length, no force, a vibration above the controller's
  Nyquist rate 1/(2 dt), a direction beyond +-360 deg; so is a controller period longer than
  the run.
* Rules between fields are checked with the other fields (exit 2), never found mid-run:
  ``log_period`` no longer than ``controller.dt``.
"""

import json

import pytest

import limb_mpc.diagrams.runner
from limb_mpc.cli import main
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.loading import load_and_validate
from limb_mpc.scenarios.yaml_io import dump_yaml

PUSH = {"profile": "constant", "magnitude": 4.0, "link": 1, "distance": 0.2, "start": 0.1,
        "end": 0.2}


def _file(tmp_path, push: dict, **top) -> str:
    path = tmp_path / "s.yaml"
    # A reachable desired posture: the default's joint 2 is past its limit, which warns.
    path.write_text(dump_yaml({"duration": 0.3, "desired_q": [0.0, -0.5, 0.0], **top,
                               "disturbances": [push]}))
    return str(path)


def _warnings(tmp_path, push: dict, **top) -> list[str]:
    (_, _, warnings), = load_and_validate(_file(tmp_path, push, **top))[2]
    return warnings


@pytest.fixture
def no_simulation(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("bad input reached the simulation")

    monkeypatch.setattr(limb_mpc.diagrams.runner, "simulate", refuse)


@pytest.mark.parametrize("left_out, message", [
    (["magnitude"], "disturbances[0].magnitude: must be given (it has no default)"),
    (["link"], "disturbances[0].link: must be given (it has no default)"),
    (["start"], "disturbances[0].start: must be given (it has no default)"),
    (["end"], "disturbances[0].end: must be given (it has no default)"),
    (["start", "end"], "disturbances[0].start: must be given (it has no default)"),
    (["distance"], "disturbances[0].distance: must be given, or point (it has no default)"),
])
def test_a_disturbance_must_say_how_hard_where_and_when_it_pushes(left_out, message,
                                                                   tmp_path):
    push = {key: value for key, value in PUSH.items() if key not in left_out}
    path = _file(tmp_path, push)
    with pytest.raises(ScenarioError) as error:
        load_and_validate(path)
    assert str(error.value) == f"{path}: {message}, got nothing"


def test_a_null_alternative_counts_as_not_given(tmp_path):
    path = _file(tmp_path, {**PUSH, "distance": None, "point": None})
    with pytest.raises(ScenarioError, match=r"distance: must be given, or point .*got nothing"):
        load_and_validate(path)


def test_a_push_given_by_its_point_needs_no_distance(tmp_path):
    push = {key: value for key, value in PUSH.items() if key != "distance"}
    assert _warnings(tmp_path, {**push, "point": [-0.1, 0.0, 0.0]}) == []


def test_a_sinusoid_must_give_its_frequency_and_a_constant_push_need_not(tmp_path):
    path = _file(tmp_path, {**PUSH, "profile": "sinusoidal"})
    with pytest.raises(ScenarioError) as error:
        load_and_validate(path)
    assert str(error.value) == (f"{path}: disturbances[0].frequency_hz: must be given for a "
                                f"sinusoidal profile (it has no default), got nothing")
    assert _warnings(tmp_path, PUSH) == []


def test_a_disturbance_added_from_the_command_line_must_be_complete(tmp_path, capsys,
                                                                   no_simulation):
    code = main(["run", "case1", "--set", "disturbances[1].kind=known", "--out",
                 str(tmp_path / "o")])
    assert code == 2
    assert capsys.readouterr().err == (
        "error: --set disturbances[1].kind=known: disturbances[1].magnitude: must be given (it "
        "has no default), got nothing\n")


@pytest.mark.parametrize("change, warning", [
    ({"start": 0.3, "end": 0.5}, "disturbances[0].start: at or after the end of the run "
                                 "(duration 0.3 s), so it never acts, got 0.3"),
    ({"start": 0.1, "end": 0.1}, "disturbances[0].end: equal to start, so the push acts for no "
                                 "time, got 0.1"),
    ({"magnitude": 0.0}, "disturbances[0].magnitude: 0 N, so it never pushes, got 0"),
    ({"profile": "sinusoidal", "frequency_hz": 1000.0},
     "disturbances[0].frequency_hz: above the controller's Nyquist rate 1/(2 dt) = 10 Hz "
     "(controller.dt = 0.05 s), so its updates see the vibration aliased, got 1000.0"),
    ({"direction_deg": 450.0}, "disturbances[0].direction_deg: beyond +-360 deg, more than a "
                               "full turn (kept as given, the same as 90 deg), got 450.0"),
    ({"direction_deg": -720.5}, "disturbances[0].direction_deg: beyond +-360 deg, more than a "
                                "full turn (kept as given, the same as -0.5 deg), got -720.5"),
])
def test_a_push_that_cannot_act_as_written_is_warned_of(change, warning, tmp_path):
    path = _file(tmp_path, {**PUSH, **change})
    assert _warnings(tmp_path, {**PUSH, **change}) == [f"{path}: {warning}"]


@pytest.mark.parametrize("change", [{"profile": "sinusoidal", "frequency_hz": 10.0},
                                    {"direction_deg": 360.0}, {"direction_deg": -360.0},
                                    {"start": 0.0, "end": 0.3}])
def test_a_push_at_the_edge_of_each_warning_is_not_warned_of(change, tmp_path):
    assert _warnings(tmp_path, {**PUSH, **change}) == []


def test_a_controller_period_longer_than_the_run_is_warned_of(tmp_path):
    path = _file(tmp_path, PUSH, controller={"dt": 0.5})
    assert _warnings(tmp_path, PUSH, controller={"dt": 0.5}) == [
        f"{path}: controller.dt: longer than the run (duration 0.3 s), so the controller solves "
        f"once, at t = 0, got 0.5"]


def test_a_log_period_longer_than_the_controller_period_is_bad_input(tmp_path, capsys,
                                                                    no_simulation):
    code = main(["run", "case1", "--set", "log_period=0.06", "--out", str(tmp_path / "o")])
    assert code == 2
    assert capsys.readouterr().err == (
        "error: --set log_period=0.06: log_period: must be <= controller.dt = 0.05 s, the "
        "controller's update period, got 0.06\n")


@pytest.mark.slow
def test_the_warnings_reach_the_command_line_and_metrics_json(tmp_path, capsys):
    path = _file(tmp_path, {**PUSH, "direction_deg": 450.0}, duration=0.1)
    out = tmp_path / "out"
    assert main(["run", path, "--jobs", "1", "--out", str(out)]) == 0
    warning = (f"{path}: disturbances[0].direction_deg: beyond +-360 deg, more than a full "
               f"turn (kept as given, the same as 90 deg), got 450.0")
    assert f"warning: {warning}\n" in capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert warning in metrics["warnings"]
    assert warning in metrics["variants"]["base"]["warnings"]
