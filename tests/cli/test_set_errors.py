"""Specification of ``--set`` errors: whatever a command-line value breaks (its YAML, its type,
its range, a rule between fields, a required key, the work caps), the error names the
``--set`` argument as typed, never the scenario file, whose own values are fine."""

import pytest

import limb_mpc.diagrams.runner
from limb_mpc.cli import main


@pytest.fixture(autouse=True)
def no_simulation(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("bad input reached the simulation")

    monkeypatch.setattr(limb_mpc.diagrams.runner, "simulate", refuse)


@pytest.mark.parametrize("argument, problem", [
    ("duration=", "duration: must be a number, not null, got null"),
    ("duration= ", "duration: must be a number, not null, got null"),
    ("disturbances[0].start=", "disturbances[0].start: must be a number, not null, got null"),
    ("disturbances[0].distance=", "disturbances[0].distance: must be given, or point (it has "
                                  "no default), got nothing"),
    ("log_period=0.2", "log_period: must be <= controller.dt = 0.05 s, the controller's update "
                       "period, got 0.2"),
    ("name=..", "name: must be a plain file name: 1 to 100 letters, digits and _ . + -, not "
                "starting with a dot, got '..'"),
])
def test_an_error_a_set_value_causes_names_the_set_argument(argument, problem, tmp_path,
                                                           capsys):
    code = main(["run", "case1", "--set", argument, "--out", str(tmp_path / "out")])
    assert code == 2
    assert capsys.readouterr().err == f"error: --set {argument.strip()}: {problem}\n"


def test_a_set_value_that_is_no_yaml_names_the_set_key(tmp_path, capsys):
    code = main(["run", "case1", "--set", "duration=[1,", "--out", str(tmp_path / "out")])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --set duration: not a YAML value (") and "case1" not in err


def test_a_set_that_clashes_with_one_variant_names_that_variant_too(tmp_path, capsys):
    """A sensing delay is fine on case1's base but not beside variant ``estimated``'s observer:
    the error names both, so the user sees why a valid-looking value is refused."""
    code = main(["run", "case1", "--set", "controller.sensing.delay=1",
                 "--out", str(tmp_path / "out")])
    assert code == 2
    assert capsys.readouterr().err == (
        "error: --set controller.sensing.delay=1 (with variant estimated): "
        "controller.sensing.delay: must be 0 with an observer (controller.observer), got 1\n")
    assert main(["run", "case1", "--variant", "unknown", "--set", "controller.sensing.delay=1",
                 "--set", "duration=-1", "--out", str(tmp_path / "out")]) == 2
    assert "(with" not in capsys.readouterr().err
