"""Specification of bad input: a bad scenario is refused before anything runs, on one line that
names the file (or the ``--set`` argument that causes the problem), the key path and the value,
by the command line (exit 2, ``error: ...``) and by the Python API (a ``ValueError`` with the
very same message; the API names a ``--set`` pair by its value written as YAML, which is what
the cases here type).

The explicit cases are those tests/scenarios/test_scenarios.py does not already cover (it covers
unknown keys in the controller, a disturbance and the root, the wrong types of its list, a missing
file, an unknown scenario name, a YAML syntax error, an empty file, a duplicate key, link 4, a
distance past the link, five NaN/inf cases, a negative mass, an initial angle past joint 2's limit,
a state list of the wrong length, duration 0, window_steps 0, an unknown integration scheme,
variant errors and the desired-posture warning; tests/cli/test_cli.py covers the warning in
metrics.json). Then hypothesis: random bad values at random key paths of Case 1, and random
unknown keys at random depths, through the validation that ``limb-mpc run`` does before it runs.
"""

import contextlib
import copy
import io
import json
import math
import re
from pathlib import Path
from unittest import mock

import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

import limb_mpc.diagrams.runner
from limb_mpc.cli import main
from limb_mpc.diagrams.runner import run_scenario
from limb_mpc.scenarios import bundled_scenarios
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.key_paths import format_key_path
from limb_mpc.scenarios.loading import load_and_validate, load_scenario
from limb_mpc.scenarios.schema import ArmConfig, Scenario
from limb_mpc.scenarios.writing import scenario_data
from limb_mpc.scenarios.yaml_io import dump_yaml, parse_yaml_value, read_scenario_file
from limb_mpc.systems.control.mpc import MpcSettings
from limb_mpc.systems.plant.disturbances import Disturbance

CASE1 = bundled_scenarios()["case1"]
CASE1_TEXT = CASE1.read_text(encoding="utf-8")
KEY_PATH = r"[A-Za-z_][A-Za-z0-9_]*(?:\[\d+\])*(?:\.[A-Za-z_][A-Za-z0-9_]*(?:\[\d+\])*)*"


class Simulated(AssertionError):
    """Raised if a test that feeds bad input reaches the simulation."""


def _no_simulation(*args, **kwargs):
    raise Simulated("bad input reached the simulation")


@pytest.fixture
def no_simulation(monkeypatch):
    """Bad input must never be simulated: fail loudly (exit 1 / RunError) if it were."""
    monkeypatch.setattr(limb_mpc.diagrams.runner, "simulate", _no_simulation)


def write_case1(folder: Path, edits=(), text=None, name="case.yaml") -> Path:
    """case1.yaml with each (old, new) edit made once, or a file of the given text."""
    if text is None:
        text = CASE1_TEXT
        for old, new in edits:
            assert text.count(old) == 1, old
            text = text.replace(old, new)
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def cli_error(capsys, argv) -> str:
    """Run the command line, check that it refused the input on one line, return that line's
    message (without ``error: ``)."""
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    assert code == 2, captured.err
    assert captured.out == ""
    assert "Traceback" not in captured.err
    assert captured.err.startswith("error: ") and captured.err.count("\n") == 1, captured.err
    return captured.err[len("error: "):-1]


def api_error(scenario, out, sets=(), variants=None) -> str:
    """What a script meets: run_scenario raises a one-line ValueError, nothing is written."""
    with pytest.raises(ValueError) as caught:
        run_scenario(scenario, out=out, variants=variants, sets=sets, jobs=1, plots=False)
    assert isinstance(caught.value, ScenarioError)
    message = str(caught.value)
    assert "\n" not in message
    assert not out.exists()
    return message


def bad(id, edits=(), sets=(), key_path="", problem="", value=""):
    """A bad-input case: the message must read ``<source>: <key_path>: <problem>, got <value>``
    with ``source`` the edited file's path, or ``--set <the argument>`` for a case made by one
    ``--set`` (whichever key path the error is at: the value given there causes it)."""
    assert not (edits and sets), "a case is one file edit or one --set"
    assert len(sets) <= 1, "a case is one file edit or one --set"
    return pytest.param(list(edits), list(sets), key_path, problem, value,
                        "--set" if sets else "file", id=id)


BOX = "[[1, 0, 0], [0, 1, 0], [0, 0, 1]]"  # a valid inertia (a cube's, 1 kg m^2)
INERTIA_LINE = "{inertia: [%s, " + BOX + ", " + BOX + "]}"

CASES = [
    # --------------------------------------------------------------------- unknown keys
    bad("unknown key in the simulator", [("  accuracy: 1.0e-6", "  acuracy: 1.0e-6")],
        key_path="simulator.acuracy", problem="unknown key (did you mean 'accuracy'?)",
        value="1e-06"),
    bad("unknown key in the arm", [("arm: {joint_stops: null}", "arm: {masses: [2.8, 0.6, 0.1]}")],
        key_path="arm.masses", problem="unknown key (did you mean 'mass'?)",
        value="[2.8, 0.6, 0.1]"),
    bad("unknown key in controller_arm", [("arm: {joint_stops: null}", "arm: {}\ncontroller_arm: {mas: [1]}")],
        key_path="controller_arm.mas", problem="unknown key (did you mean 'mass'?)",
        value="[1]"),
    # ---------------------------------------------------------------------- wrong types
    bad("boolean for a number", [("    magnitude: 4.0 ", "    magnitude: true ")],
        key_path="disturbances[0].magnitude", problem="must be a number", value="true"),
    bad("quoted number", [("duration: 5.0", "duration: '5.0'")],
        key_path="duration", problem="must be a number", value="'5.0'"),
    bad("text for an integer", [("  window_steps: 2 ", "  window_steps: two ")],
        key_path="controller.window_steps", problem="must be an integer", value="'two'"),
    bad("mapping for a list", [("initial_v: [0.0, 0.0, 0.0]", "initial_v: {q1: 0.0}")],
        key_path="initial_v", problem="must be a list of numbers", value="a mapping {q1}"),
    bad("list for a mapping", [("arm: {joint_stops: null}", "arm: [2.8, 0.6, 0.1]")],
        key_path="arm", problem="must be a mapping of ArmConfig fields", value="[2.8, 0.6, 0.1]"),
    bad("number for the disturbance list", [("disturbances:\n", "disturbances: 4.0\nold:\n")],
        key_path="disturbances", problem="must be a list of mappings of Disturbance fields",
        value="4.0"),
    bad("integer too large for a number", sets=["duration=1" + "0" * 400],
        key_path="duration", problem="must be a number of magnitude below 1.8e308",
        value="1" + "0" * 76 + "..."),
    # ------------------------------------------------------------ missing required fields
    bad("null for a number", [("duration: 5.0", "duration:")],
        key_path="duration", problem="must be a number, not null", value="null"),
    bad("null for a mapping", [("controller:\n", "controller:\nold:\n")],
        key_path="controller", problem="must be a mapping of MpcSettings fields, not null",
        value="null"),
    bad("variant name misspelt", [("  - name: measured\n", "  - nam: measured\n")],
        key_path="variants[1].nam", problem="unknown key (known keys: name, overrides)",
        value="'measured'"),
    bad("variant name missing", [("  - name: measured\n    overrides:\n"
                                  "      disturbances[0].kind: measured\n", "  - {}\n")],
        key_path="variants[1].name",
        problem="must be a plain file name: 1 to 100 letters, digits and _ . + -, not starting "
                "with a dot",
        value="null"),
    bad("arm of another size without its per-joint fields",
        [("arm: {joint_stops: null}", "arm: {a: [0.3, 0.2]}")], key_path="arm.d",
        problem="must be given for an arm of 2 joints (the length of a; the base arm has 3); "
                "so must alpha, theta_offset, mass, com, inertia, q_lower, q_upper, tau_lower, "
                "tau_upper", value="nothing"),
    bad("controller_arm of another size", [("arm: {joint_stops: null}", "arm: {}\ncontroller_arm: {a: [0.3]}")],
        key_path="controller_arm.a", problem="must have the plant's 3 joints", value="[0.3]"),
    # ----------------------------------------------------------------- NaN and infinity
    bad("inf in an inertia",
        [("arm: {joint_stops: null}", "arm: " + INERTIA_LINE % "[[.inf, 0, 0], [0, 1, 0], [0, 0, 1]]")],
        key_path="arm.inertia[0][0][0]", problem="must be finite", value="inf"),
    bad("NaN in a centre of mass",
        [("arm: {joint_stops: null}", "arm: {com: [[0, 0, 0], [0, .nan, 0], [0, 0, 0]]}")],
        key_path="arm.com[1][1]", problem="must be finite", value="nan"),
    bad("-inf in gravity", [("arm: {joint_stops: null}", "arm: {gravity: [0, -.inf, 0]}")],
        key_path="arm.gravity[1]", problem="must be finite", value="-inf"),
    bad("inf in a joint limit", [("arm: {joint_stops: null}", "arm: {q_upper: [.inf, -0.218, 1.2042]}")],
        key_path="arm.q_upper[0]", problem="must be finite", value="inf"),
    bad("NaN dt", [("  dt: 0.05", "  dt: .nan")],
        key_path="controller.dt", problem="must be finite", value="nan"),
    bad("inf initial torque", [("  initial_torque: [1.0]", "  initial_torque: [.inf]")],
        key_path="controller.initial_torque[0]", problem="must be finite", value="inf"),
    bad("NaN tolerance by --set", sets=["controller.tolerance=.nan"],
        key_path="controller.tolerance", problem="must be finite", value="nan"),
    bad("-inf disturbance start", [("    start: 0.4 ", "    start: -.inf ")],
        key_path="disturbances[0].start", problem="must be a finite number", value="-inf"),
    bad("NaN phase", [("    phase: 0.0 ", "    phase: .nan ")],
        key_path="disturbances[0].phase", problem="must be a finite number", value="nan"),
    bad("inf direction", [("    direction_deg: 90.0 ", "    direction_deg: .inf ")],
        key_path="disturbances[0].direction_deg", problem="must be a finite number",
        value="inf"),
    bad("NaN desired velocity", [("desired_v: [0.0, 0.0, 0.0]", "desired_v: [0.0, 0.0, .nan]")],
        key_path="desired_v[2]", problem="must be a finite number (rad/s)", value="nan"),
    bad("-inf desired angle", [("desired_q: [0.0, 0.0, 0.0]", "desired_q: [-.inf, 0.0, 0.0]")],
        key_path="desired_q[0]", problem="must be a finite number (rad)", value="-inf"),
    bad("inf initial velocity", [("initial_v: [0.0, 0.0, 0.0]", "initial_v: [0.0, .inf, 0.0]")],
        key_path="initial_v[1]", problem="must be a finite number (rad/s)", value="inf"),
    bad("inf max step", [("  max_step_size: 0.01 ", "  max_step_size: .inf ")],
        key_path="simulator.max_step_size", problem="must be a finite number > 0 s",
        value="inf"),
    bad("NaN realtime rate", [("  target_realtime_rate: 0.0 ", "  target_realtime_rate: .nan ")],
        key_path="simulator.target_realtime_rate", problem="must be a finite number >= 0",
        value="nan"),
    bad("NaN log period", [("log_period: 0.01 ", "log_period: .nan ")],
        key_path="log_period", problem="must be a finite number > 0 s", value="nan"),
    bad("inf max speed", sets=["max_speed=.inf"],
        key_path="max_speed", problem="must be a finite number > 0 rad/s", value="inf"),
    # -------------------------------------------------------------------------- the arm
    bad("zero mass", [("arm: {joint_stops: null}", "arm: {mass: [2.8, 0.6, 0.0]}")],
        key_path="arm.mass[2]", problem="must be > 0 kg", value="0.0"),
    bad("zero mass in controller_arm",
        [("arm: {joint_stops: null}", "arm: {}\ncontroller_arm: {mass: [0, 0.6, 0.1]}")],
        key_path="controller_arm.mass[0]", problem="must be > 0 kg", value="0.0"),
    bad("inertia not positive definite",
        [("arm: {joint_stops: null}", "arm: " + INERTIA_LINE % "[[1, 0, 0], [0, 1, 0], [0, 0, -1]]")],
        key_path="arm.inertia[0]",
        problem="must be positive definite (principal moments > 0 kg m^2)",
        value="principal moments [-1.0, 1.0, 1.0]"),
    bad("inertia against the triangle inequality",
        [("arm: {joint_stops: null}", "arm: " + INERTIA_LINE % "[[1, 0, 0], [0, 1, 0], [0, 0, 3]]")],
        key_path="arm.inertia[0]",
        problem="principal moments must obey the triangle inequality I1 + I2 >= I3",
        value="[1.0, 1.0, 3.0]"),
    bad("joint lower limit equal to the upper",
        [("arm: {joint_stops: null}", "arm: {q_lower: [-0.401, -0.218, -0.9861]}")],
        key_path="arm.q_lower[1]", problem="must be < q_upper[1] = -0.218 rad", value="-0.218"),
    bad("joint lower limit above the upper", sets=["arm.q_lower=[3.0, -2.58, -0.9861]"],
        key_path="arm.q_lower[0]", problem="must be < q_upper[0] = 2.155 rad", value="3.0"),
    bad("torque lower limit above the upper", [("arm: {joint_stops: null}", "arm: {tau_lower: [-47, -58.7, 13]}")],
        key_path="arm.tau_lower[2]", problem="must be < tau_upper[2] = 12.2 N m", value="13.0"),
    # ------------------------------------------------------------------- the controller
    bad("dt zero", [("  dt: 0.05", "  dt: 0.0")],
        key_path="controller.dt", problem="must be > 0 s", value="0.0"),
    bad("dt negative", sets=["controller.dt=-0.05"],
        key_path="controller.dt", problem="must be > 0 s", value="-0.05"),
    bad("window_steps negative", [("  window_steps: 2 ", "  window_steps: -1 ")],
        key_path="controller.window_steps", problem="must be an integer in 1..200", value="-1"),
    # An integer past a float's range (found by the random cases below: math.isfinite of it
    # raised OverflowError, an internal error).
    bad("window_steps past a float",
        [("  window_steps: 2 ", "  window_steps: 1" + "0" * 400 + " ")],
        key_path="controller.window_steps", problem="must be an integer in 1..200",
        value="1" + "0" * 400),
    bad("weight negative", [("  w2: [10.0]", "  w2: [10.0, -1.0, 10.0]")],
        key_path="controller.w2[1]", problem="must be >= 0", value="-1.0"),
    bad("weights all zero", [("  w1: [3282.806]", "  w1: [0.0]"), ("  w2: [10.0]", "  w2: [0]"),
                             ("  w3: [0.1]", "  w3: [0.0, 0.0, 0.0]")],
        key_path="controller.w1", problem="the weights w1, w2, w3 must not all be zero",
        value="w1 = [0.0], w2 = [0.0], w3 = [0.0, 0.0, 0.0]"),
    bad("weights of the wrong length", sets=["controller.w3=[0.1, 0.1]"],
        key_path="controller.w3", problem="must have 1 or 3 entries", value="2: [0.1, 0.1]"),
    bad("unknown solver", [("  solver: snopt", "  solver: gurobi")],
        key_path="controller.solver", problem="must be one of snopt, ipopt, sqp", value="'gurobi'"),
    bad("unknown torque mode", sets=["controller.torque_mode=per-step"],
        key_path="controller.torque_mode", problem="must be one of constant, per_step",
        value="'per-step'"),
    bad("max_iterations zero", [("  max_iterations: 500", "  max_iterations: 0")],
        key_path="controller.max_iterations", problem="must be an integer >= 1", value="0"),
    # ------------------------------------------------------------------- disturbances
    bad("link 0", [("    link: 1 ", "    link: 0 ")],
        key_path="disturbances[0].link", problem="must be 1..3", value="0"),
    bad("link not an integer", [("    link: 1 ", "    link: 1.5 ")],
        key_path="disturbances[0].link", problem="must be an integer", value="1.5"),
    bad("negative distance", [("    distance: 0.29827 ", "    distance: -0.01 ")],
        key_path="disturbances[0].distance",
        problem="must be 0..0.29827 m (|a_1|, the DH length of link 1)", value="-0.01"),
    bad("distance past the hand", sets=["disturbances[0].link=3"],
        key_path="disturbances[0].distance",
        problem="must be 0..0.1717 m (|a_3|, the DH length of link 3)", value="0.29827"),
    bad("end before start", [("    end: 4.5 ", "    end: 0.3 ")],
        key_path="disturbances[0].end", problem="must be >= start = 0.4 s", value="0.3"),
    bad("negative start", sets=["disturbances[0].start=-1"],
        key_path="disturbances[0].start", problem="must be >= 0 s", value="-1.0"),
    bad("negative magnitude", [("    magnitude: 4.0 ", "    magnitude: -4.0 ")],
        key_path="disturbances[0].magnitude", problem="must be >= 0 N", value="-4.0"),
    bad("negative frequency", [("    frequency_hz: 0.0 ", "    frequency_hz: -10.0 ")],
        key_path="disturbances[0].frequency_hz", problem="must be >= 0 Hz", value="-10.0"),
    bad("unknown kind in the base", [("    kind: unknown ", "    kind: psychic ")],
        key_path="disturbances[0].kind", problem="must be one of 'unknown', 'measured', 'known'",
        value="'psychic'"),
    bad("unknown profile by --set", sets=["disturbances[0].profile=square"],
        key_path="disturbances[0].profile", problem="must be one of 'constant', 'sinusoidal'",
        value="'square'"),
    # ---------------------------------------------------------------- state and timing
    bad("initial angle below joint 3's limit", sets=["initial_q=[1.39623, -0.6108, -1.0]"],
        key_path="initial_q[2]",
        problem="must be within joint 3's limits [-0.9861, 1.2042] rad (arm.q_lower, arm.q_upper)",
        value="-1.0"),
    bad("initial angle outside a narrowed limit",
        [("arm: {joint_stops: null}", "arm: {q_upper: [1.0, -0.218, 1.2042]}")],
        key_path="initial_q[0]",
        problem="must be within joint 1's limits [-0.401, 1.0] rad (arm.q_lower, arm.q_upper)",
        value="1.39623"),
    bad("initial speed above max_speed", sets=["initial_v=[0, 150, 0]"],
        key_path="initial_v[1]", problem="must be within max_speed = 100.0 rad/s", value="150.0"),
    bad("duration negative", sets=["duration=-5"],
        key_path="duration", problem="must be a finite number > 0 s", value="-5.0"),
    bad("log period longer than the run", sets=["duration=0.005"],
        key_path="log_period", problem="must be <= duration = 0.005 s", value="0.01"),
    bad("simulator start time", [("  start_time: 0.0", "  start_time: 1.0")],
        key_path="simulator.start_time", problem="must be 0 (every run starts at t = 0)",
        value="1.0"),
    # ------------------------------------------------- --set paths that do not exist
    bad("--set of an unknown key", sets=["controller.windw_steps=3"],
        key_path="controller.windw_steps", problem="unknown key (did you mean 'window_steps'?)",
        value="3"),
    bad("--set of an unknown disturbance key", sets=["disturbances[0].force=3"],
        key_path="disturbances[0].force",
        problem="unknown key (known keys: profile, magnitude, frequency_hz, phase, "
                "direction_deg, direction, link, distance, point, start, end, kind)",
        value="3"),
    bad("--set of an index past the end", sets=["initial_q[5]=0.0"],
        key_path="initial_q[5]", problem="index past the end of a list of 3 (index 3 appends)",
        value="5"),
    bad("--set of a disturbance that does not exist", sets=["disturbances[2].link=1"],
        key_path="disturbances[2]",
        problem="index past the end of a list of 1 (index 1 appends)", value="2"),
    bad("--set of a key below a number", sets=["duration.seconds=3"],
        key_path="duration.seconds", problem="duration has no keys", value="3"),
    bad("--set of an index into a mapping", sets=["controller[0]=3"],
        key_path="controller[0]", problem="controller is not a list", value="3"),
    bad("--set of a key path with a typo in its syntax", sets=["controller..dt=3"],
        key_path="controller..dt",
        problem="not a key path like controller.window_steps or disturbances[0].kind",
        value="'controller..dt'"),
    bad("--set of the variants", sets=["variants[0].name=x"],
        key_path="variants[0].name",
        problem="variants cannot be overridden (choose them with --variant)", value="'x'"),
]


@pytest.mark.parametrize("edits, sets, key_path, problem, value, source", CASES)
def test_bad_input_is_refused_on_one_line_by_the_cli_and_as_value_error_by_python(
        edits, sets, key_path, problem, value, source, tmp_path, capsys, no_simulation):
    path = write_case1(tmp_path, edits) if edits else CASE1
    where = str(path) if source == "file" else f"--set {sets[0]}"
    expected = f"{where}: {key_path}: {problem}, got {value}"
    argv = ["run", path, "--jobs", 1, "--out", tmp_path / "out"]
    for text in sets:
        argv += ["--set", text]
    message = cli_error(capsys, argv)
    assert message == expected
    assert key_path in message and message.endswith(f"got {value}")
    api_sets = [(text.partition("=")[0], parse_yaml_value(text.partition("=")[2]))
                for text in sets]
    assert api_error(path, tmp_path / "out", api_sets) == message
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------- file-level problems
@pytest.mark.parametrize("make, expected", [
    pytest.param(lambda folder: folder, "{path}: cannot read the scenario file: is a directory",
                 id="a folder without scenario.yaml"),
    pytest.param(lambda folder: write_case1(folder, text=""),
                 "{path}: empty scenario file, got no YAML mapping", id="zero bytes"),
    pytest.param(lambda folder: write_case1(folder, text="\n   \n\n"),
                 "{path}: empty scenario file, got no YAML mapping", id="white space only"),
])
def test_a_file_that_cannot_be_read_is_refused(make, expected, tmp_path, capsys, no_simulation):
    path = make(tmp_path)
    arg = f"{path}/" if path == tmp_path else path
    message = cli_error(capsys, ["run", arg, "--jobs", 1, "--out", tmp_path / "out"])
    assert message == expected.format(path=Path(str(arg)))
    assert api_error(arg, tmp_path / "out") == message


def test_a_binary_file_is_refused_as_not_text(tmp_path, capsys, no_simulation):
    path = tmp_path / "case.yaml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    message = cli_error(capsys, ["run", path, "--jobs", 1, "--out", tmp_path / "out"])
    assert message.startswith(f"{path}: not a text file: ")
    assert api_error(path, tmp_path / "out") == message


@pytest.mark.parametrize("old, new", [
    pytest.param("  w3: [0.1]", "  w3: [0.1", id="an unclosed list"),
    pytest.param("  solver: snopt", "\tsolver: snopt", id="a tab for indentation"),
    pytest.param("duration: 5.0", "duration: 5.0: 4.0", id="a colon in a value"),
    pytest.param("arm: {joint_stops: null}", "arm: {[a]: 1}", id="a list as a key"),
])
def test_a_yaml_syntax_error_names_the_line_of_the_mistake(old, new, tmp_path, capsys,
                                                           no_simulation):
    path = write_case1(tmp_path, [(old, new)])
    line = CASE1_TEXT[:CASE1_TEXT.index(old)].count("\n") + 1
    message = cli_error(capsys, ["run", path, "--jobs", 1, "--out", tmp_path / "out"])
    assert re.fullmatch(rf"{re.escape(str(path))}: line \d+, column \d+: YAML syntax error: .+",
                        message), message
    # The mistake's own line: where the error is, or where the unclosed [ or ' was opened.
    assert re.search(rf"\bline {line}, column \d+", message), message
    assert api_error(path, tmp_path / "out") == message


def test_a_bad_set_value_names_the_set(tmp_path, capsys, no_simulation):
    message = cli_error(capsys, ["run", CASE1, "--set", "controller.w1=[1", "--jobs", 1,
                                 "--out", tmp_path / "out"])
    assert message.startswith("--set controller.w1: not a YAML value (line 1, column ")
    assert message.endswith("got '[1'")
    message = cli_error(capsys, ["run", CASE1, "--set", "duration", "--out", tmp_path / "out"])
    assert message == "--set: must be key.path=value, got 'duration'"


@pytest.mark.parametrize("make_out, expected", [
    pytest.param(lambda folder: write_case1(folder, text="x", name="file.txt"),
                 "{out}: --out: exists and is not a folder, got a file", id="a file"),
    pytest.param(lambda folder: write_case1(folder, text="x", name="file.txt") / "run",
                 "{out}: --out: cannot make a folder inside {parent}, which is a file, "
                 "got '{out}'", id="a folder inside a file"),
    pytest.param(lambda folder: write_case1(folder, text="x", name="notes.txt").parent,
                 "{out}: --out: exists and is not a limb-mpc run folder (no metrics.json); "
                 "choose another folder, got '{out}'", id="a folder of other files"),
])
def test_an_out_folder_that_cannot_be_a_run_is_refused_before_running(
        make_out, expected, tmp_path, capsys, no_simulation):
    out = make_out(tmp_path)
    message = cli_error(capsys, ["run", CASE1, "--set", "duration=0.1", "--out", out])
    assert message == expected.format(out=out, parent=out.parent)
    with pytest.raises(ValueError, match=re.escape(message)):
        run_scenario(CASE1, out=out, sets=[("duration", 0.1)], jobs=1)


def test_yaml_merge_keys_and_anchors_are_not_mistaken_for_bad_input(tmp_path):
    # A file may keep a template under a root key starting with "_" and merge it in.
    path = write_case1(tmp_path, text=(
        "_push: &push {profile: constant, magnitude: 4.0, link: 1, distance: 0.29827,"
        " start: 0.4, end: 4.5}\n"
        "disturbances:\n  - <<: *push\n    kind: known\n  - *push\n"))
    _, _, [(_, scenario, _)] = load_and_validate(path)
    assert [d.kind for d in scenario.disturbances] == ["known", "unknown"]
    assert scenario.disturbances[1].magnitude == 4.0


@pytest.mark.slow
def test_a_speed_bound_too_low_is_not_bad_input_but_a_diverged_variant(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["run", "case1", "--variant", "unknown", "--set", "duration=0.3", "--set",
                 "max_speed=2", "--jobs", "1", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0
    assert "diverged at " in captured.err and "(joint speed above 2.0 rad/s)" in captured.err
    entry = json.loads((out / "metrics.json").read_text())["variants"]["unknown"]
    assert entry["diverged_at"] < 0.3
    assert entry["divergence_reason"] == "joint speed above 2.0 rad/s"
    assert entry["settling_time"] is None  # stopped mid-motion: never came to rest


# ------------------------------------------------------------------------- hypothesis
def _fuzz_base() -> dict:
    """Case 1 as plain data (the schema's own reader), its arm spelled out in full and a
    controller_arm added, so that every arm field is a leaf to spoil; only the ``known``
    variant kept, so that every override is validated."""
    data = read_scenario_file(CASE1)
    _, _, [(_, known)] = load_scenario(CASE1, variants=["known"])
    data["arm"] = scenario_data(known)["arm"]
    data["controller_arm"] = {"mass": [2.8, 0.6, 0.1], "tau_upper": [66.0, 60.3, 12.2]}
    data["variants"] = [v for v in data["variants"] if v["name"] == "known"]
    return data


FUZZ_BASE = _fuzz_base()


def _leaves(node, prefix=()):
    """Every key path of the plain data (inner mappings and lists too), as token tuples."""
    if prefix:
        yield prefix
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaves(value, prefix + (key,))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _leaves(value, prefix + (i,))


FUZZ_PATHS = sorted(_leaves(FUZZ_BASE), key=str)
# Paths --set can name: no variants (refused by design) and no keys that are key paths.
SET_PATHS = [p for p in FUZZ_PATHS if p[0] != "variants"]

IDENTIFIER = st.from_regex(r"[a-z][a-z0-9_]{0,7}", fullmatch=True)
BAD_VALUES = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 0, 0.0, -0.0, -1, -1.0, -1e-9, 1e308,
                     -1e308, 10 ** 30, -10 ** 30, 10 ** 400, True, False, None, "", "x", "nan",
                     "1.0", "known", [], {}, [math.nan], [math.inf] * 3, [[1.0]], [0, 0, 0],
                     [-1.0, -1.0, -1.0], {"a": 1}]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10 ** 30, max_value=10 ** 30),
    st.text(max_size=8),
    st.lists(st.floats(), max_size=4),
    st.lists(st.one_of(st.none(), st.booleans(), st.text(max_size=3)), min_size=1, max_size=3),
    st.dictionaries(IDENTIFIER, st.integers(), max_size=2),
)


def _derived_bad_values(original):
    """Values made from the leaf's own: negated, scaled out of range, zeroed, nested."""
    if isinstance(original, (int, float)) and not isinstance(original, bool):
        return st.sampled_from([-original, original * 1e6, -original * 1e6, original * 0,
                                original + 1e3, [original], {"value": original}])
    return st.sampled_from([[original], {"value": original}, None])


def _set(data, tokens, value):
    node = data
    for token in tokens[:-1]:
        node = node[token]
    node[tokens[-1]] = value


def _fuzz_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.getbasetemp() / "bad_input_fuzz"
    folder.mkdir(exist_ok=True)
    return folder


def _validate_through_the_cli(path: Path, sets=()):
    """``limb-mpc run`` up to its validation: the CLI's own ``load_and_validate`` call is
    watched, and ``--out`` is a file, so that a valid scenario is refused right after it
    (nothing is ever simulated). Returns (exit code, stderr, what validation raised or None)."""
    seen = {}

    def watched(*args, **kwargs):
        try:
            return load_and_validate(*args, **kwargs)
        except BaseException as error:
            seen["error"] = error
            raise
        finally:
            seen["called"] = True

    blocker = path.parent / "blocker.txt"
    blocker.write_text("not a folder")
    argv = ["run", str(path), "--jobs", "1", "--out", str(blocker)]
    for key_path, text in sets:
        argv += ["--set", f"{key_path}={text}"]
    err = io.StringIO()
    with mock.patch.object(limb_mpc.diagrams.runner, "load_and_validate", watched), \
            mock.patch.object(limb_mpc.diagrams.runner, "simulate", _no_simulation), \
            contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    assert seen.get("called"), err.getvalue()
    return code, err.getvalue(), seen.get("error")


def _assert_refused_cleanly(code, err, error, path, sets=()):
    lines = err.splitlines()
    assert "Traceback" not in err
    assert code == 2, err
    assert lines and lines[-1].startswith("error: "), err
    assert all(line.startswith("warning: ") for line in lines[:-1]), err
    if error is None:  # valid: the scenario passed validation and only --out was refused
        assert lines[-1] == f"error: {path.parent / 'blocker.txt'}: --out: exists and is not " \
                            f"a folder, got a file"
        return
    assert type(error) is ScenarioError and isinstance(error, ValueError), repr(error)
    message = str(error)
    assert "\n" not in message and lines[-1] == f"error: {message}"
    # Named by the file, or by the --set argument as typed (white space folded, as in any
    # message).
    sources = [re.escape(str(path))] + [re.escape(" ".join(f"--set {p}={text}".split()))
                                        for p, text in sets]
    assert re.fullmatch(rf"(?:{'|'.join(sources)})(?:: variant known)?: {KEY_PATH}: "
                        rf".+, got .+", message), message
    assert ": <root>:" not in message  # the loader's fallback: the schema's check missed it


FUZZ_SETTINGS = settings(max_examples=150, deadline=None,
                         suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.slow
@FUZZ_SETTINGS
@given(st.data())
def test_random_bad_values_are_refused_cleanly_or_pass_validation(tmp_path_factory, data):
    via_set = data.draw(st.booleans(), label="through --set")
    tokens = data.draw(st.sampled_from(SET_PATHS if via_set else FUZZ_PATHS), label="key path")
    original = FUZZ_BASE
    for token in tokens:
        original = original[token]
    value = data.draw(st.one_of(BAD_VALUES, _derived_bad_values(original)), label="value")
    scenario = copy.deepcopy(FUZZ_BASE)
    sets = []
    if via_set:
        sets = [(format_key_path(tokens), dump_yaml(value))]
    else:
        _set(scenario, tokens, value)
    path = _fuzz_folder(tmp_path_factory) / "case.yaml"
    path.write_text(dump_yaml(scenario), encoding="utf-8")
    code, err, error = _validate_through_the_cli(path, sets)
    _assert_refused_cleanly(code, err, error, path, sets)
    event("passed validation" if error is None else "refused")


def _mappings(schema, node, prefix=()):
    """Every mapping of the plain data where a key can go, with its schema type."""
    yield prefix, schema
    for key, value in node.items():
        if key in ("arm", "controller_arm"):
            yield from _mappings(ArmConfig, value, prefix + (key,))
        elif key == "controller":
            yield from _mappings(MpcSettings, value, prefix + (key,))
        elif key == "simulator":
            yield prefix + (key,), type(Scenario().simulator)
        elif key == "disturbances":
            for i, entry in enumerate(value):
                yield from _mappings(Disturbance, entry, prefix + (key, i))


UNKNOWN_KEY_SITES = list(_mappings(Scenario, FUZZ_BASE))


def _known_keys(schema) -> set:
    fields = getattr(schema, "__dataclass_fields__", None) or {
        f.name: f for f in schema.__fields__}  # Drake's C++ SimulatorConfig
    return set(fields)


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(site=st.sampled_from(UNKNOWN_KEY_SITES), in_a_variant=st.booleans(), key=IDENTIFIER,
       value=st.integers(0, 99))
def test_random_unknown_keys_at_random_depths_are_named_by_their_key_path(
        tmp_path_factory, site, in_a_variant, key, value):
    prefix, schema = site
    assume(key not in _known_keys(schema))
    key_path = format_key_path(prefix + (key,))
    scenario = copy.deepcopy(FUZZ_BASE)
    if in_a_variant:
        # The known variant overrides a key path that names no field.
        scenario["variants"][0]["overrides"][key_path] = value
        expected = f"variant known: {key_path}: unknown key"
    else:
        node = scenario
        for token in prefix:
            node = node[token]
        node[key] = value
        expected = f"{key_path}: unknown key"
    path = _fuzz_folder(tmp_path_factory) / "case.yaml"
    path.write_text(dump_yaml(scenario), encoding="utf-8")
    code, err, error = _validate_through_the_cli(path)
    _assert_refused_cleanly(code, err, error, path)
    assert str(error).startswith(f"{path}: {expected} (")
    assert str(error).endswith(f", got {value}")
