"""Messages name a scenario as its user gave it, the same on every machine: a bundled one by its
name, any other file by its path as given, never by where the package happens to be installed."""

import shutil

import pytest

from limb_mpc.scenarios import bundled_scenarios
from limb_mpc.diagrams.runner import prepare_run
from limb_mpc.scenarios.errors import ScenarioError

QD2_WARNING = "desired_q[1]: outside joint 2's limits [-2.58, -0.218] rad"


def all_warnings(prepared) -> list[str]:
    return [warning for warnings in prepared.warnings.values() for warning in warnings]


def test_warnings_name_a_bundled_scenario_by_its_name(tmp_path):
    warnings = all_warnings(prepare_run("case1", out=tmp_path / "out"))
    assert len(warnings) == 4  # one per variant
    assert all(warning.startswith(f"case1: {QD2_WARNING}") for warning in warnings), warnings


def test_warnings_name_a_scenario_file_by_its_path_as_given(tmp_path, monkeypatch):
    (tmp_path / "studies").mkdir()
    shutil.copy(bundled_scenarios()["case1"], tmp_path / "studies" / "mine.yaml")
    monkeypatch.chdir(tmp_path)
    warnings = all_warnings(prepare_run("studies/mine.yaml", out="out"))
    assert warnings and all(warning.startswith(f"studies/mine.yaml: {QD2_WARNING}")
                            for warning in warnings), warnings


def test_errors_name_a_bundled_scenario_by_its_name(tmp_path):
    with pytest.raises(ScenarioError) as error:
        prepare_run("case1", out=tmp_path / "out", variants=["unknwn"])
    assert str(error.value).startswith("case1: variants: no variant named 'unknwn'")
