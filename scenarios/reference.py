"""The reference of every scenario key (docs/scenarios.md, ``limb-mpc schema``), generated from
the schema's dataclasses: their types and defaults, and each field's unit, allowed values and
meaning from its metadata (:func:`limb_mpc.systems.field_doc.doc`; for Drake's SimulatorConfig,
:data:`~limb_mpc.scenarios.schema.SIMULATOR_DOCS`), so it cannot drift from what the loader
reads."""

import dataclasses
import typing

from pydrake.systems.analysis import SimulatorConfig

from limb_mpc.scenarios.schema import (ARM_PRESETS, ARM_SEGMENTS, DEFAULT_PRESET,
                                       REQUIRED_KEYS, SIMULATOR_DOCS, AnthropometryConfig,
                                       ArmConfig, DesiredConfig, ReachStep, Scenario, Variant)
from limb_mpc.scenarios.type_check import optional_inner, schema_fields
from limb_mpc.scenarios.yaml_io import flow_yaml
from limb_mpc.systems.body.fatigue import FatigueConfig
from limb_mpc.systems.body.joint_stops import JointStopsConfig
from limb_mpc.systems.body.strength import StrengthConfig
from limb_mpc.systems.control.mpc import MpcSettings, ObserverSettings, QuickActionSettings
from limb_mpc.systems.estimation.sensing import SensingSettings
from limb_mpc.systems.plant.disturbances import Disturbance

__all__ = ["schema_reference", "schema_keys", "field_doc", "SECTIONS"]

# (heading, the key path the section's keys sit under, the dataclass, an instance holding the
# defaults a scenario gets), in the order of a scenario file.
SECTIONS = [
    ("Top level", "", Scenario, Scenario()),
    ("The arms: `arm` and `controller_arm`", "arm.", ArmConfig, ArmConfig()),
    ("Body sizes: `arm.anthropometry`", "arm.anthropometry.", AnthropometryConfig,
     AnthropometryConfig()),
    ("Joint stops: `arm.joint_stops`", "arm.joint_stops.", JointStopsConfig,
     JointStopsConfig()),
    ("Muscle fatigue: `arm.fatigue`", "arm.fatigue.", FatigueConfig, FatigueConfig()),
    ("Strength surfaces: `arm.strength`", "arm.strength.", StrengthConfig, StrengthConfig()),
    ("Hand targets: `desired`", "desired.", DesiredConfig, DesiredConfig()),
    ("Reaching tasks: `desired.reaches[i]`", "desired.reaches[i].", ReachStep, ReachStep()),
    ("Disturbances: `disturbances[i]`", "disturbances[i].", Disturbance, Disturbance()),
    ("The controller: `controller`", "controller.", MpcSettings, MpcSettings()),
    ("The disturbance observer: `controller.observer`", "controller.observer.",
     ObserverSettings, ObserverSettings()),
    ("The quick action: `controller.quick_action`", "controller.quick_action.",
     QuickActionSettings, QuickActionSettings()),
    ("Sensing: `controller.sensing`", "controller.sensing.", SensingSettings,
     SensingSettings()),
    ("The simulator: `simulator`", "simulator.", SimulatorConfig, Scenario().simulator),
    ("Variants: `variants[i]`", "variants[i].", Variant, Variant()),
]

_INTRO = """\
# Scenario files: every key

<!-- Generated from limb_mpc.scenarios.schema by `limb-mpc schema`; do not edit by hand.
     Regenerate with: limb-mpc schema > docs/scenarios.md -->

A scenario is a YAML file read into the dataclasses of `limb_mpc.scenarios.schema` with Drake's
`yaml_load_typed`. A file gives only what differs from the defaults below (the thesis's Case 1
set-up without its push), but for the keys marked *required*: a disturbance must say how hard,
where and when it pushes (and a sinusoid how fast), since no default would push at all. Unknown
keys, wrong types and values outside the allowed range are refused before anything runs, on one
line naming the file, the key path and the value. Run `limb-mpc list` for the bundled scenarios.

A value deeper in the file is named by its *key path*: `controller.window_steps`,
`disturbances[0].kind`, `arm.mass[2]`. Key paths are what a variant's `overrides` and the
command line's `--set key.path=value` (the value read as YAML) write to; `--set` is applied last,
to every variant, and an index into a list the file leaves out (`--set arm.mass[0]=3.5` with
`arm: {}`) reaches into the default list.

Units are SI: m, kg, s, rad, N, N m; angles of joints in rad, the push direction `direction_deg`
in degrees. "One per joint" means a list as long as the arm has joints (3 for the thesis limb),
indexed from 0 in key paths: `arm.mass[0]` is link 1's mass, and a disturbance's `link` counts
from 1. Which link is which body segment: see the arm presets below.
"""


def _type_name(schema) -> str:
    inner = optional_inner(schema)
    if inner is not None:
        return f"{_type_name(inner)} or null"
    names = {float: "number", int: "integer", str: "text", bool: "true/false", dict: "mapping"}
    if schema in names:
        return names[schema]
    if typing.get_origin(schema) is list:
        (item,) = typing.get_args(schema)
        plural = {"number": "numbers", "integer": "integers", "text": "texts"}
        name = _type_name(item)
        return "list of " + (plural.get(name) or name.replace("list of", "lists of", 1)
                             if name.startswith("list of") or name in plural else f"{name}s")
    return getattr(schema, "__name__", str(schema))


def _default(name, value, holder) -> str:
    for rule in REQUIRED_KEYS.get(holder.__name__, ()):
        if name in rule.keys:
            others = " or ".join(f"`{key}`" for key in rule.keys if key != name)
            return ("required" + (f" (or {others})" if others else "")
                    + (f" for {rule.when[0]}: {rule.when[1]}" if rule.when else ""))
    if holder is ArmConfig and name == "preset":
        return f"`{DEFAULT_PRESET}`"
    if holder is ArmConfig and value is None and name != "anthropometry":
        return "the preset's"
    if schema_fields(type(value)) is not None:
        return "below"
    if isinstance(value, list) and value and schema_fields(type(value[0])) is not None:
        return "below"
    return f"`{flow_yaml(value)}`"


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def field_doc(schema, name: str) -> tuple[str, str, str] | None:
    """(unit, allowed values, meaning) of a field: its metadata's ``doc``, or for Drake's
    SimulatorConfig, :data:`~limb_mpc.scenarios.schema.SIMULATOR_DOCS`'s entry."""
    if not dataclasses.is_dataclass(schema):
        return SIMULATOR_DOCS.get(name) if schema is SimulatorConfig else None
    return {f.name: f.metadata.get("doc") for f in dataclasses.fields(schema)}.get(name)


def _table(prefix: str, schema, defaults) -> list[str]:
    lines = ["| key | type | unit | default | allowed | meaning |",
             "|---|---|---|---|---|---|"]
    for name, kind in schema_fields(schema).items():
        unit, allowed, meaning = field_doc(schema, name) or ("", "", "(not described yet)")
        default = _default(name, getattr(defaults, name), schema)
        lines.append("| " + " | ".join(_cell(x) for x in (
            f"`{prefix}{name}`", _type_name(kind), unit, default, allowed, meaning)) + " |")
    return lines


def _presets() -> list[str]:
    lines = ["### The arm presets and their body segments", "",
             "Link i is the body that joint i turns; a disturbance's `link` counts the same way.",
             ""]
    for preset, make in ARM_PRESETS.items():
        arm = make()
        lines += [f"`preset: {preset}`" + (" (the default)" if preset == "upper_limb_50th"
                                           else "") + ":", "",
                  "| link | segment | a m | d m | mass kg | joint limits rad | "
                  "torque limits N m |", "|---|---|---|---|---|---|---|"]
        for i in range(arm.num_joints):
            lines.append(
                f"| {i + 1} | {ARM_SEGMENTS[preset][i]} | {arm.a[i]:g} | {arm.d[i]:g} | "
                f"{arm.mass[i]:g} | {arm.q_lower[i]:g} .. {arm.q_upper[i]:g} | "
                f"{arm.tau_lower[i]:g} .. {arm.tau_upper[i]:g} |")
        lines.append("")
    return lines


def schema_reference() -> str:
    """The reference as Markdown: one table per dataclass of the schema, then the presets."""
    lines = [_INTRO]
    for heading, prefix, schema, defaults in SECTIONS:
        lines += [f"## {heading}", ""]
        if schema is ArmConfig:
            lines += ["An arm starts from its `preset` and replaces the fields it gives. "
                      "`controller_arm` takes the same keys (`controller_arm.mass`); its "
                      "fields not given come from the resolved `arm`. An arm of another number "
                      "of joints than its preset must give every per-joint field. An arm has "
                      "no `name`: choose it with `preset`.", ""]
        if schema is Variant:
            lines += ["A file without `variants` is one variant named `base`.", ""]
        if schema is DesiredConfig:
            lines += ["Instead of `desired_q`, the posture the hand reaches a target with, "
                      "predicted by `limb_mpc.systems.body.posture.predict_posture` (Marler et al. "
                      "2009; the weights and their sources: docs/posture.md). One `target`, or "
                      "`reaches`, targets or postures each active from its `start`.", ""]
        lines += _table(prefix, schema, defaults) + [""]
        if schema is ArmConfig:
            lines += _presets()
    return "\n".join(lines).rstrip("\n") + "\n"


def documented_fields() -> dict[str, list[str]]:
    """Every dataclass of the schema and its fields, as the reference lists them."""
    return {schema.__name__: list(schema_fields(schema)) for _, _, schema, _ in SECTIONS}


def schema_keys() -> dict:
    """Every key path the reference lists (``disturbances[i].magnitude``), with its type."""
    return {f"{prefix}{name}": kind for _, prefix, schema, _ in SECTIONS
            for name, kind in schema_fields(schema).items()}
