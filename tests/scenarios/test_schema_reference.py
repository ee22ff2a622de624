"""Specification of the scenario reference (docs/scenarios.md, ``limb-mpc schema``): generated
from the schema's dataclasses, so it lists every key the loader reads, with what a user needs."""

import re
from pathlib import Path

import pytest

from limb_mpc.cli import main
from limb_mpc.scenarios.reference import SECTIONS, documented_fields, field_doc, schema_reference
from limb_mpc.scenarios.schema import ARM_PRESETS, ARM_SEGMENTS, SIMULATOR_DOCS

DOCS = Path(__file__).resolve().parents[2] / "docs" / "scenarios.md"


def test_docs_scenarios_md_is_the_generated_reference():
    assert DOCS.read_text(encoding="utf-8") == schema_reference(), (
        "docs/scenarios.md is stale: regenerate it with `limb-mpc schema > docs/scenarios.md`")


def test_limb_mpc_schema_prints_the_reference(capsys):
    assert main(["schema"]) == 0
    assert capsys.readouterr().out == schema_reference()


def test_every_field_of_every_schema_dataclass_has_a_row():
    text = schema_reference()
    for (_, prefix, schema, _), (name, fields) in zip(SECTIONS, documented_fields().items()):
        assert fields, name
        for field in fields:
            assert f"| `{prefix}{field}` |" in text, f"{name}.{field}"


def test_every_row_gives_type_and_default_and_the_described_ones_unit_range_and_meaning():
    text = schema_reference()
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert len(rows) == sum(len(fields) for fields in documented_fields().values())
    for row in rows:
        key, kind, _, default, allowed, meaning = [c.strip() for c in row.strip("|").split(" | ")]
        assert kind and default, row
        assert allowed and meaning, row
    # The thesis's units appear where they belong.
    assert re.search(r"\| `duration` \| number \| s \| `5.0` \| > 0", text)
    assert re.search(r"\| `arm.mass` \| list of numbers or null \| kg \| the preset's \|", text)
    assert re.search(r"\| `arm.preset` \| text or null \|  \| `upper_limb_50th` \|", text)
    assert re.search(r"\| `disturbances\[i\].kind` \| text \|  \| `unknown` \|", text)
    assert re.search(r"\| `controller.window_steps` \| integer \|  \| `2` \| integer 1..200", text)
    assert re.search(r"\| `simulator.max_step_size` \| number \| s \| `0.01` \|", text)


def test_the_notes_describe_every_field_they_name_and_nothing_else_is_undescribed():
    fields = documented_fields()
    for schema, notes in {"SimulatorConfig": SIMULATOR_DOCS}.items():
        assert schema in fields, schema
        assert set(notes) <= set(fields[schema]), schema  # no note for a field that is gone
    undescribed = [f"{schema.__name__}.{field}" for _, _, schema, _ in SECTIONS
                   for field in fields[schema.__name__] if field_doc(schema, field) is None]
    assert undescribed == []


@pytest.mark.parametrize("preset, links", [
    ("upper_limb_50th", {1: "upper arm", 2: "forearm", 3: "hand"}),
    ("spatial_arm_7dof", {3: "upper arm", 5: "forearm", 7: "hand"}),
])
def test_the_reference_says_which_link_is_which_body_segment(preset, links):
    text = schema_reference()
    table = text[text.index(f"`preset: {preset}`"):]
    for link, segment in links.items():
        assert re.search(rf"^\| {link} \| {segment}\b", table, re.M), (preset, link)
    assert len(ARM_SEGMENTS[preset]) == ARM_PRESETS[preset]().num_joints
