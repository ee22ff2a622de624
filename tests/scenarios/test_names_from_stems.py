"""A scenario file without a ``name`` key is named after its file: a stem with spaces or
accented letters gives a plain file name (``my café case.yaml``: ``my_cafe_case``); a stem
that gives none is refused naming the file as the problem."""

import pytest

from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.loading import load_and_validate


@pytest.mark.parametrize("stem, name", [("my case", "my_case"), ("café", "cafe"),
                                        ("Ünïcode  and   spaces", "Unicode_and_spaces"),
                                        ("push+17N", "push+17N")])
def test_a_stem_that_is_no_plain_name_gives_one(tmp_path, stem, name):
    scenario = tmp_path / f"{stem}.yaml"
    scenario.write_text("duration: 0.2\n")
    assert load_and_validate(scenario)[0] == name


@pytest.mark.parametrize("stem", ["日本", ".."])
def test_a_stem_that_gives_no_name_is_refused_naming_the_file(tmp_path, stem):
    scenario = tmp_path / f"{stem}.yaml"
    scenario.write_text("duration: 0.2\n")
    with pytest.raises(ScenarioError) as raised:
        load_and_validate(scenario)
    assert f"the file has no name key and its file name '{stem}.yaml' gives none: give it a " \
           f"name: key or rename the file, got '{stem}'" in str(raised.value)


def test_a_given_name_is_kept(tmp_path):
    scenario = tmp_path / "my case.yaml"
    scenario.write_text("name: chosen\nduration: 0.2\n")
    assert load_and_validate(scenario)[0] == "chosen"
