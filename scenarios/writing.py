"""A resolved scenario written back as plain data and as a scenario file that reruns it."""

from typing import Any, Sequence

import numpy as np

from limb_mpc.scenarios.schema import ARM_FIELDS, BASE_VARIANT, DEFAULT_PRESET, Scenario
from limb_mpc.scenarios.type_check import schema_fields
from limb_mpc.scenarios.yaml_io import dump_yaml
from limb_mpc.systems.body.arm_parameters import ArmParameters

__all__ = ["scenario_data", "resolved_document"]


def _to_data(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_to_data(item) for item in value]
    if isinstance(value, dict):
        return {key: _to_data(item) for key, item in value.items()}
    fields = schema_fields(type(value))
    if fields is not None:
        return {name: _to_data(getattr(value, name)) for name in fields
                if getattr(value, name) is not None}
    if isinstance(value, np.generic):
        return value.item()
    return value


def _arm_data(preset: str, params: ArmParameters, anthropometry=None, config=None) -> dict:
    body = {} if anthropometry is None else {"anthropometry": _to_data(anthropometry)}
    return {"preset": preset, **body,
            **{name: _to_data(getattr(params, name)) for name in ARM_FIELDS},
            **_human_data(config, params)}


def _human_data(config, params: ArmParameters) -> dict:
    """The joint stops spelled out (null when off: they are on by default), the fatigue and the
    strength surfaces."""
    stops = config.joint_stops
    fatigue = {} if config.fatigue is None else {"fatigue": _to_data(config.fatigue)}
    if config.strength is not None:
        fatigue["strength"] = _to_data(config.strength)
    if stops is None:
        return {"joint_stops": None, **fatigue}
    resolved = stops.resolve(params)
    return {"joint_stops": {name: _to_data(getattr(resolved, name))
                            for name in ("stiffness", "damping", "band")}, **fatigue}


def scenario_data(s: Scenario) -> dict:
    """The scenario as plain data with every value spelled out (the arms in full, all controller
    and simulator settings), which :func:`limb_mpc.scenarios.loading.resolve` loads back into an
    equal scenario."""
    data = _to_data(s)
    arm_preset = s.arm.preset or DEFAULT_PRESET
    data["arm"] = _arm_data(arm_preset, s.plant(), s.arm.anthropometry, s.arm)
    if s.controller_arm is not None:
        data["controller_arm"] = _arm_data(s.controller_arm.preset or arm_preset, s.model(),
                                           s.controller_arm.anthropometry, s.controller_arm)
    if s.desired is not None:
        # desired_q is the prediction from the target, recorded as desired.predicted_q.
        data.pop("desired_q", None)
    return data


def resolved_document(name: str, base: Scenario, variants: Sequence[tuple[str, Scenario]],
                      header: str = "") -> str:
    """A scenario file that reproduces the given variants exactly: the base fully resolved, and
    per variant the top-level keys whose resolved value differs from the base's."""
    base_data = scenario_data(base)
    base_data["name"] = name
    entries = []
    for variant_name, scenario in variants:
        data = scenario_data(scenario)
        data["name"] = name
        overrides = {key: value for key, value in data.items() if base_data.get(key) != value}
        overrides.update({key: None for key in base_data if key not in data})
        entries.append({"name": variant_name, "overrides": overrides})
    document = dict(base_data)
    if not (len(entries) == 1 and entries[0]["name"] == BASE_VARIANT
            and not entries[0]["overrides"]):
        document["variants"] = entries
    comment = "".join(f"# {line}\n".replace("# \n", "#\n") for line in header.splitlines())
    return comment + dump_yaml(document)
