"""Every key that ``limb-mpc schema`` lists can be used: written in a scenario file and given by
``--set``, a valid value loads and validates, and an invalid one (of the wrong type; for the
keys below with a range, out of it too) is refused on one line naming the key path.

A key's valid value is the one its scenario resolves to (written back, it must load again); the
scenarios hold what the key's section needs (a disturbance, an observer, a hand target...).
"""

import copy
import re
import typing

import pytest

from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.key_paths import apply_override, parse_key_path
from limb_mpc.scenarios.loading import SetArgument, load_and_validate
from limb_mpc.scenarios.reference import schema_keys
from limb_mpc.scenarios.writing import scenario_data
from limb_mpc.scenarios.yaml_io import dump_yaml, flow_yaml, parse_yaml_value

# biorbd's test model pyomecaman_withActuators.bioMod, the shoulder's positive Gauss3p curve.
SHOULDER_STRENGTH = {"T0": 89.0611, "Tmax": 112.8107, "wmax": 1000.0, "wc": 400.0,
                     "amin": 0.878, "wr": 40.0, "w1": -6.275, "r": 109.6679, "qopt": -41.0307}
BASE = {
    "duration": 1.0,
    "disturbances": [{"magnitude": 4.0, "link": 2, "start": 0.1, "end": 0.5, "distance": 0.1}],
    "controller": {"observer": {"gain": 20.0}, "quick_action": {"kp": [1.0], "kd": [0.1]},
                   "sensing": {"angle_std": [0.001], "speed_std": [0.01], "seed": 3}},
}
# The scenario a key is tried on, by the start of its key path (the longest match wins).
SCENARIOS = {
    "": BASE,
    "arm.anthropometry": {**BASE, "arm": {"anthropometry": {"stature": 1.6}}},
    "desired": {**BASE, "desired": {"target": [0.45, 0.30]}},
    "desired.reaches": {**BASE, "desired": {"reaches": [{"start": 0.0, "target": [0.45, 0.3]},
                                                       {"start": 0.5, "q": [1.0, -1.0, 0.0]}]}},
    "variants": {**BASE, "variants": [{"name": "v", "overrides": {"duration": 0.5}}]},
    "arm.fatigue": {**BASE, "arm": {"fatigue": {}}},
    "arm.strength": {**BASE, "arm": {"strength": {"joints": [
        {"positive": SHOULDER_STRENGTH, "negative": SHOULDER_STRENGTH}] * 3}}},
}
# Values out of a key's range (the type right), for the keys whose checks issue 19 found
# missing and a few of every section.
OUT_OF_RANGE = {
    "controller.sensing.angle_std": [-0.1], "controller.sensing.speed_std": [0.1, 0.2],
    "controller.sensing.delay": 101, "controller.sensing.seed": -1,
    "controller.observer.gain": -1.0, "controller.quick_action.kp": [-1.0],
    "controller.quick_action.kd": [1.0, 2.0], "controller.window_steps": 0,
    "controller.dt": 0.0, "controller.w1": [-1.0], "controller.solver": "gurobi",
    "duration": -1.0, "log_period": 0.0, "max_speed": 0.0, "initial_q": [10.0, 0.0, 0.0],
    "arm.mass": [-1.0, 0.6, 0.1], "arm.preset": "robot", "arm.anthropometry.stature": 9.0,
    "arm.anthropometry.sex": "other", "disturbances[0].link": 4,
    "disturbances[0].magnitude": -4.0, "disturbances[0].kind": "guessed",
    "disturbances[0].distance": 5.0, "desired.target": [9.0, 9.0], "desired.starts": 0,
    "desired.solver": "gurobi", "desired.tolerance": 0.0, "desired.reaches[0].start": 1.0,
    "simulator.integration_scheme": "euler_bogus", "simulator.start_time": 1.0,
    "simulator.accuracy": 0.0, "variants[0].name": "a/b",
    "arm.joint_stops.band": [0.0], "arm.joint_stops.stiffness": [-1.0],
    "arm.fatigue.awareness": "psychic", "arm.fatigue.fatigue_rate": [-1.0],
    "arm.fatigue.joints": ["knee", "elbow", "hand"],
}


def _scenario_for(key: str) -> dict:
    prefix = max((p for p in SCENARIOS if key == p or key.startswith(p + ".")
                  or key.startswith(p + "[") or not p), key=len)
    return copy.deepcopy(SCENARIOS[prefix])


def _resolved_value(data: dict, key: str, tmp_path):
    path = tmp_path / "resolved.yaml"
    path.write_text(dump_yaml(data))
    _, _, [(_, scenario, _), *_] = load_and_validate(path)
    node = scenario_data(scenario)
    for token in parse_key_path(key):
        try:
            node = node[token]
        except (KeyError, IndexError):
            return None  # a null the writer leaves out
    return node


def _wrong_type(kind):
    inner = [a for a in typing.get_args(kind) if a is not type(None)]
    kind = inner[0] if inner and type(None) in typing.get_args(kind) else kind
    return 12345 if kind is str else "not-a-value"


def _load(key: str, value, data: dict, tmp_path, by_set: bool):
    data = copy.deepcopy(data)
    sets = []
    if by_set:
        text = f"{key}={flow_yaml(value)}"
        sets = [SetArgument(key, parse_yaml_value(flow_yaml(value)), text=text)]
    else:
        apply_override(data, key, value)
    path = tmp_path / "scenario.yaml"
    path.write_text(dump_yaml(data))
    return load_and_validate(path, sets=sets)


KEYS = schema_keys()


def test_the_reference_lists_every_section_and_controller_sensing():
    assert len(KEYS) > 90
    assert {"controller.sensing.angle_std", "controller.sensing.delay",
            "disturbances[i].magnitude", "desired.reaches[i].target"} <= set(KEYS)


@pytest.mark.parametrize("key", KEYS)
def test_every_key_loads_from_a_file_and_by_set_and_refuses_a_bad_value(key, tmp_path):
    kind = KEYS[key]
    key = key.replace("[i]", "[0]")
    data = _scenario_for(key)
    valid = _resolved_value(data, key, tmp_path)
    bad = [_wrong_type(kind)] + ([OUT_OF_RANGE[key]] if key in OUT_OF_RANGE else [])
    if key.startswith("variants"):
        valid = {"name": "w", "overrides": {"duration": 0.5}}[key.split(".")[-1]]
        _load(key, valid, data, tmp_path, by_set=False)
        for value in bad:
            with pytest.raises(ScenarioError, match=re.escape(f"scenario.yaml: {key}:")) as error:
                _load(key, value, data, tmp_path, by_set=False)
            assert "\n" not in str(error.value)
        with pytest.raises(ScenarioError, match=r"variants cannot be overridden"):
            _load(key, valid, data, tmp_path, by_set=True)
        return
    for by_set in (False, True):
        _load(key, valid, data, tmp_path, by_set)
        for value in bad:
            with pytest.raises(ScenarioError) as error:
                _load(key, value, data, tmp_path, by_set)
            message = str(error.value)
            source = f"--set {key}=" if by_set else f"{tmp_path / 'scenario.yaml'}: "
            assert message.startswith(source), message
            assert f": {key}" in message, message
            assert "\n" not in message
