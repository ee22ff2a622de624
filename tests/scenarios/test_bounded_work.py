"""Specification of bounded work: no value makes a run take unbounded time or memory without
saying so first. The work a scenario asks for is estimated from the resolved scenario and
refused past the documented caps of limb_mpc.scenarios.work (``--force`` runs it anyway); a
YAML document may expand to at most MAX_YAML_VALUES values; an error shows the start of a huge
value, never the whole.
"""

import time

import pytest

import limb_mpc.diagrams.runner
from limb_mpc.cli import main
from limb_mpc.scenarios.errors import ScenarioError, show
from limb_mpc.scenarios.loading import load_and_validate
from limb_mpc.scenarios.work import CAPS
from limb_mpc.scenarios.yaml_io import MAX_YAML_VALUES, parse_yaml_value, read_scenario_file
from tests.synthetic_runs import make_run_folder

FORCE = "rerun with --force to run it anyway"


class Simulated(Exception):
    """The simulation was reached (raised instead of running it)."""


@pytest.fixture
def no_simulation(monkeypatch):
    def refuse(*args, **kwargs):
        raise Simulated("reached the simulation")

    monkeypatch.setattr(limb_mpc.diagrams.runner, "simulate", refuse)


def run(capsys, *argv) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("sets, message", [
    (["duration=1e9"], "--set duration=1e9: duration: 2e+10 controller updates at "
                       "controller.dt = 0.05 s, past the cap of 200000"),
    # The error appears only once both are written, so the last one is named (loading.py).
    (["controller.dt=1e-6", "log_period=1e-6"],
     "--set log_period=1e-6 (with --set controller.dt=1e-6): controller.dt: "
     "5e+06 controller updates in duration = 5.0 s, past the cap of 200000"),
    (["log_period=1e-9"], "--set log_period=1e-9: log_period: 5e+09 logged samples in "
                          "duration = 5.0 s, past the cap of 1000000"),
    (["simulator.max_step_size=1e-12"],
     "--set simulator.max_step_size=1e-12: simulator.max_step_size: 5e+12 integrator steps or "
     "more in duration = 5.0 s, past the cap of 1000000"),
    (["max_speed=1e7", "initial_v=[1e6, 0, 0]"],
     "--set max_speed=1e7: max_speed: a joint this fast takes the integrator ever smaller "
     "steps, past the cap of 1000 rad/s"),
    (["simulator.target_realtime_rate=1e-9"],
     "--set simulator.target_realtime_rate=1e-9: simulator.target_realtime_rate: paced to take "
     "5e+09 s of wall time for duration = 5.0 s, past the cap of 86400 s"),
])
def test_work_past_a_cap_is_refused_naming_the_field_and_the_cap(sets, message, tmp_path,
                                                                 capsys, no_simulation):
    argv = ["run", "case1", "--out", tmp_path / "out"]
    for item in sets:
        argv += ["--set", item]
    started = time.monotonic()
    code, err = run(capsys, *argv)
    assert code == 2
    assert err.splitlines()[-1].startswith(f"error: {message} ({FORCE}), got "), err
    assert time.monotonic() - started < 10  # refused from the estimate, not by trying
    assert not (tmp_path / "out").exists()


def test_force_lifts_the_caps(tmp_path, capsys, no_simulation):
    code, err = run(capsys, "run", "case1", "--set", "duration=1e9", "--force", "--jobs", "1",
                    "--out", tmp_path / "out")
    assert code == 1 and "reached the simulation" in err  # past the check, into the run


@pytest.mark.slow
def test_the_caps_leave_every_bundled_scenario_room():
    from limb_mpc.scenarios import bundled_scenarios

    for name in bundled_scenarios():
        for _, scenario, _ in load_and_validate(name)[2]:
            assert scenario.duration / scenario.controller.dt < CAPS.controller_updates / 100
            assert scenario.duration / scenario.log_period < CAPS.logged_samples / 100


def _bomb(levels: int) -> str:
    """A document of ``levels`` + 2 lines whose aliases expand to 10^(levels+1) numbers."""
    lines = ["_l0: &l0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for level in range(1, levels + 1):
        lines.append(f"_l{level}: &l{level} [" + ", ".join([f"*l{level - 1}"] * 10) + "]")
    lines.append(f"initial_q: *l{levels}")
    return "\n".join(lines) + "\n"


def test_a_yaml_alias_bomb_is_refused_before_it_is_expanded(tmp_path):
    path = tmp_path / "bomb.yaml"
    path.write_text(_bomb(8))  # 10 lines, 10^9 numbers
    started = time.monotonic()
    with pytest.raises(ScenarioError) as error:
        read_scenario_file(path)
    assert time.monotonic() - started < 5
    assert str(error.value) == (f"{path}: line 1, column 1: YAML syntax error: more than "
                                f"{MAX_YAML_VALUES} values once its aliases are expanded")
    flow = "{" + ", ".join(  # the same on one line, as --set reads it
        f"k{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10 if i else ["1"] * 10) + "]"
        for i in range(7)) + "}"
    with pytest.raises(ScenarioError, match=f"more than {MAX_YAML_VALUES} values"):
        parse_yaml_value(flow, where="--set initial_q")


def test_aliases_within_the_cap_still_read(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text(_bomb(3))  # 10^4 numbers: a big scenario, but not past the cap
    assert len(read_scenario_file(path)["initial_q"]) == 10


def test_a_recursive_alias_is_refused(tmp_path):
    path = tmp_path / "loop.yaml"
    path.write_text("_loop: &loop [1, *loop]\n")
    with pytest.raises(ScenarioError, match="an alias inside the value it names"):
        read_scenario_file(path)


def test_an_integer_too_long_to_read_is_a_yaml_error_not_a_crash(tmp_path, capsys):
    path = tmp_path / "long.yaml"
    path.write_text("duration: " + "9" * 5000 + "\n")
    code, err = run(capsys, "run", path)
    assert code == 2
    assert err == (f"error: {path}: line 1, column 11: YAML syntax error: an integer of 5000 "
                   f"characters, too long to read\n")


def test_an_error_shows_the_start_of_a_huge_value_and_costs_little():
    huge = [0.5] * 10_000_000
    started = time.monotonic()
    text = show(huge)
    assert time.monotonic() - started < 0.5
    assert text.startswith("[0.5, 0.5, ") and text.endswith("...") and len(text) == 80
    assert show(10 ** 10_000) == "an integer of about 10001 digits"  # repr() refuses it
    assert show("x" * 10**7) == "'" + "x" * 76 + "..."


def test_an_animation_past_the_frame_cap_is_refused_before_drawing(tmp_path, capsys):
    run_dir = make_run_folder(tmp_path / "run", duration=2.0)
    code, err = run(capsys, "animate", run_dir, "--fps", "100000")
    assert code == 2
    assert err == (f"error: {run_dir}: --fps: 2e+05 frames for the run's 2 s, past the cap of "
                   f"10000 frames ({FORCE}), got 100000\n")
    assert not (tmp_path / "run.animations").exists()


@pytest.mark.slow
@pytest.mark.parametrize("depth", [60, 3000])
def test_a_value_nested_too_deep_is_refused_not_a_crash(depth, tmp_path):
    path = tmp_path / "deep.yaml"
    path.write_text("initial_q: " + "[" * depth + "]" * depth + "\n")
    with pytest.raises(ScenarioError, match=r"deep.yaml: line 1, column \d+: YAML syntax error: "
                                            r"nested more than 50 deep$"):
        read_scenario_file(path)
