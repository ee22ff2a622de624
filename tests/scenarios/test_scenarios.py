"""Specification of the scenario files: the bundled thesis cases hold the thesis's tables, key-path
overrides, and every bad input is a one-line error naming the file and the key path."""

import math
import re
from pathlib import Path

import numpy as np
import pytest

from limb_mpc.scenarios import bundled_scenarios
from limb_mpc.scenarios.checks import validate_scenario
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.key_paths import apply_override, parse_key_path
from limb_mpc.scenarios.loading import load_and_validate, load_scenario, resolve
from limb_mpc.scenarios.schema import ArmConfig, Scenario
from limb_mpc.scenarios.writing import resolved_document, scenario_data
from limb_mpc.scenarios.yaml_io import dump_yaml, parse_yaml_value, read_scenario_file
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.control.mpc import MpcSettings
from limb_mpc.systems.plant.disturbances import Disturbance

BUNDLED = ("case1", "case2", "case3", "case4", "case5_velocity_weight",
           "case5_torque_weight", "push17n")
CASE1_TEXT = bundled_scenarios()["case1"].read_text()


def variants_of(name, **kwargs) -> dict:
    return dict(load_scenario(name, **kwargs)[2])


def write_case1(tmp_path: Path, old: str | None = None, new: str = "", text: str | None = None,
                name: str = "edited.yaml") -> Path:
    """case1.yaml with one edit (``old`` replaced by ``new``) or with the given text."""
    if text is None:
        assert CASE1_TEXT.count(old) == 1, old
        text = CASE1_TEXT.replace(old, new)
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(path_or_name, **kwargs) -> str:
    with pytest.raises(ScenarioError) as caught:
        load_and_validate(path_or_name, **kwargs)
    message = str(caught.value)
    assert "\n" not in message, message
    return message


# ------------------------------------------------------------------------------ bundled files
def test_bundled_scenarios_are_the_thesis_cases_the_17n_push_the_spatial_push_reaches_and_holds():
    bundled = bundled_scenarios()
    assert set(bundled) == set(BUNDLED) | {"spatial7_push", "quick_action", "reach_sequence",
                                           "percentiles_reach", "push17n_reach", "hold_fatigue",
                                           "strength_push"}
    assert all(path.is_file() and path.suffix == ".yaml" for path in bundled.values())


@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_scenario_loads_validates_and_warns_of_qd2(name):
    scenario_name, base, checked = load_and_validate(name)
    assert scenario_name == name
    assert checked
    for _, scenario, warnings in checked:
        # Thesis Table 5's qd2 = 0 is above joint 2's upper limit -0.218 (Table 4): warned, kept.
        assert any("desired_q[1]" in w and "-0.218" in w for w in warnings), warnings
        assert scenario.desired_q[1] == 0.0


@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_scenario_holds_tables_4_and_5(name):
    for scenario in variants_of(name).values():
        plant = scenario.plant()
        # Table 4 (the default arm).
        np.testing.assert_array_equal(plant.a, [0.29827, 0.247374, 0.1717])
        np.testing.assert_array_equal(plant.mass, [2.8, 0.6, 0.1])
        np.testing.assert_array_equal(plant.q_lower, [-0.401, -2.58, -0.9861])
        np.testing.assert_array_equal(plant.q_upper, [2.155, -0.218, 1.2042])
        np.testing.assert_array_equal(plant.tau_lower, [-47, -58.7, -6])
        np.testing.assert_array_equal(plant.tau_upper, [66, 60.3, 12.2])
        assert scenario.controller_arm is None
        # Table 5.
        assert scenario.initial_q == [1.39623, -0.6108, 0.26179]
        assert scenario.initial_v == [0, 0, 0]
        assert scenario.desired_q == [0, 0, 0]
        assert scenario.desired_v == [0, 0, 0]
        controller = scenario.controller
        assert controller.dt == 0.05
        assert controller.initial_torque == [1.0]
        assert controller.w1 == [3282.806]
        assert controller.torque_mode == "constant"
        assert controller.solver == "snopt"
        assert scenario.duration == 5.0
        assert scenario.simulator.integration_scheme == "runge_kutta3"
        assert scenario.simulator.accuracy == 1e-6
        assert scenario.simulator.max_step_size == 0.01


@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_file_spells_out_the_controller_and_every_disturbance_field(name):
    raw = read_scenario_file(bundled_scenarios()[name])
    assert set(raw["controller"]) == set(MpcSettings.__dataclass_fields__)
    alternatives = {"direction", "point"}  # of direction_deg and distance, which they spell
    for disturbance in raw["disturbances"]:
        assert set(disturbance) == set(Disturbance.__dataclass_fields__) - alternatives
    for key in ("initial_q", "initial_v", "desired_q", "desired_v", "simulator", "duration",
                "log_period", "max_speed", "description", "variants"):
        assert key in raw
    # Only the arm comes from the default, as the thesis's robot: without joint stops.
    assert raw["arm"] == {"joint_stops": None}
    assert "Table" in bundled_scenarios()[name].read_text()


def case1_disturbance(**changes) -> Disturbance:
    """Table 6, column Case 1."""
    fields = dict(profile="constant", magnitude=4.0, frequency_hz=0.0, phase=0.0,
                  direction_deg=90.0, link=1, distance=0.29827, start=0.4, end=4.5,
                  kind="unknown")
    fields.update(changes)
    return Disturbance(**fields)


@pytest.mark.parametrize("name, expected", [
    ("case1", [case1_disturbance()]),
    ("case2", [case1_disturbance(profile="sinusoidal", frequency_hz=10.0)]),
    ("case3", [case1_disturbance(start=0.3, end=1.0), case1_disturbance(start=1.3, end=2.0)]),
])
def test_cases_1_to_3_hold_table_6_with_unknown_measured_known_variants(name, expected):
    variants = variants_of(name)
    observed = ["estimated"] if name in ("case1", "case3") else []  # case 2: a vibration
    assert list(variants) == ["unknown", "measured", "known", *observed]
    for name, scenario in variants.items():
        kind = "unknown" if name == "estimated" else name
        assert scenario.disturbances == [
            Disturbance(**{**d.__dict__, "kind": kind}) for d in expected]
        # The estimated variant is the unknown one with the disturbance observer on.
        assert (scenario.controller.observer is not None) == (name == "estimated")
        assert scenario.controller.window_steps == 2
        assert scenario.controller.w2 == [10.0] and scenario.controller.w3 == [0.1]


def test_case4_has_no_disturbance_and_windows_of_one_two_three_steps():
    variants = variants_of("case4")
    assert list(variants) == ["window_1", "window_2", "window_3"]
    assert [s.controller.window_steps for s in variants.values()] == [1, 2, 3]
    assert all(s.disturbances == [] for s in variants.values())


def test_case5_velocity_weight_holds_table_7_under_the_known_case1_push():
    variants = variants_of("case5_velocity_weight")
    assert list(variants) == ["w2_10", "w2_20", "w2_40"]
    assert [s.controller.w2 for s in variants.values()] == [[10.0], [20.0], [40.0]]
    for s in variants.values():
        assert s.controller.w1 == [3282.806] and s.controller.w3 == [0.1]
        assert s.disturbances == [case1_disturbance(kind="known")]


def test_case5_torque_weight_holds_table_8_under_the_unknown_case1_push():
    variants = variants_of("case5_torque_weight")
    assert list(variants) == ["w3_0.5", "w3_0.01", "w3_0.1"]
    assert [s.controller.w3 for s in variants.values()] == [[0.5], [0.01], [0.1]]
    for s in variants.values():
        assert s.controller.w1 == [3282.806] and s.controller.w2 == [10.0]
        assert s.disturbances == [case1_disturbance(kind="unknown")]


def test_push17n_is_an_unknown_17n_push_and_says_figure_21_gives_only_the_magnitude():
    variants = variants_of("push17n")
    assert list(variants) == ["unknown", "estimated"]
    scenario = variants["unknown"]
    assert scenario.disturbances == [case1_disturbance(magnitude=17.0)]
    assert scenario.controller.observer is None
    assert variants["estimated"].disturbances == scenario.disturbances
    assert variants["estimated"].controller.observer.gain == 20.0
    assert "Figure 21" in scenario.description
    assert "only the magnitude" in scenario.description


@pytest.mark.parametrize("name", BUNDLED)
def test_resolved_document_reloads_to_the_same_scenarios(name, tmp_path):
    scenario_name, base, checked = load_and_validate(name)
    variants = [(v, s) for v, s, _ in checked]
    path = tmp_path / "scenario.yaml"
    path.write_text(resolved_document(scenario_name, base, variants, header="a header"))
    reloaded_name, _, reloaded = load_scenario(path)
    assert reloaded_name == scenario_name
    assert [v for v, _ in reloaded] == [v for v, _ in variants]
    for (_, original), (_, again) in zip(variants, reloaded):
        assert scenario_data(again) == scenario_data(original)


# ------------------------------------------------------------------------------ key paths
def test_parse_key_path_splits_keys_and_indices():
    assert parse_key_path("disturbances[0].kind") == ["disturbances", 0, "kind"]
    assert parse_key_path("arm.com[1][0]") == ["arm", "com", 1, 0]
    for bad in ("", "a..b", "a[x]", "[0]", "a.", "a b"):
        with pytest.raises(ScenarioError, match="not a key path"):
            parse_key_path(bad)


def test_apply_override_writes_at_nested_keys_and_indices():
    data = {"controller": {"w2": [10.0]}, "disturbances": [{"kind": "unknown"}]}
    apply_override(data, "controller.window_steps", 3)
    apply_override(data, "disturbances[0].kind", "known")
    apply_override(data, "controller.w2[0]", 20.0)
    apply_override(data, "controller_arm.mass", [2.8, 0.6, 0.3])  # creates the mapping
    apply_override(data, "disturbances[1].magnitude", 2.0)  # one past the end appends
    assert data == {"controller": {"w2": [20.0], "window_steps": 3},
                    "disturbances": [{"kind": "known"}, {"magnitude": 2.0}],
                    "controller_arm": {"mass": [2.8, 0.6, 0.3]}}


def test_apply_override_copies_the_value():
    value = [1.0, 2.0]
    data = apply_override({}, "initial_q", value)
    value.append(3.0)
    assert data["initial_q"] == [1.0, 2.0]


@pytest.mark.parametrize("path, problem", [
    ("disturbances[5].kind", "disturbances[5]: index past the end of a list of 1"),
    ("duration.x", "duration: is not a mapping"),
    ("controller[0]", "controller: is not a list"),
])
def test_apply_override_rejects_impossible_paths(path, problem):
    data = {"duration": 5.0, "controller": {}, "disturbances": [{}]}
    with pytest.raises(ScenarioError, match=re.escape(f"f.yaml: {problem}")):
        apply_override(data, path, 1, where="f.yaml")


def test_variant_overrides_by_key_path_reach_the_typed_scenario():
    base = read_scenario_file(bundled_scenarios()["case1"])
    scenario = resolve(base, {"controller.window_steps": 3, "disturbances[0].kind": "known",
                              "controller.w2": [1.0, 2.0, 3.0]})
    assert isinstance(scenario, Scenario)
    assert scenario.controller.window_steps == 3
    assert scenario.disturbances[0].kind == "known"
    assert scenario.controller.w2 == [1.0, 2.0, 3.0]
    assert base["controller"]["window_steps"] == 2  # the base mapping is not touched


def test_set_applies_to_every_variant_after_its_own_overrides():
    variants = variants_of("case4", sets=[("duration", 0.3), ("controller.window_steps", 5)])
    assert [s.duration for s in variants.values()] == [0.3, 0.3, 0.3]
    assert [s.controller.window_steps for s in variants.values()] == [5, 5, 5]


def test_only_the_chosen_variants_are_resolved():
    assert list(variants_of("case1", variants=["known"])) == ["known"]
    assert "no variant named 'knwon'" in error_of("case1", variants=["knwon"])


def test_parse_yaml_value_reads_numbers_text_and_lists_as_yaml():
    assert parse_yaml_value("0.3") == 0.3
    assert parse_yaml_value("3") == 3
    assert parse_yaml_value("1e-6") == 1e-6  # a float, as in YAML 1.2
    assert parse_yaml_value("known") == "known"
    assert parse_yaml_value("[10, 20]") == [10, 20]
    assert parse_yaml_value("") is None
    assert parse_yaml_value(dump_yaml({"x": "1e-6"})) == {"x": "1e-6"}  # quoted when written


def test_arm_fields_override_the_default_limb_and_controller_arm_overrides_the_plant(tmp_path,
                                                                                      limb):
    path = write_case1(tmp_path, "arm: {joint_stops: null}", "arm: {mass: [3.0, 0.6, 0.1]}\n"
                                            "controller_arm: {mass: [3.0, 0.6, 0.3]}")
    scenario = variants_of(path)["known"]
    assert isinstance(scenario.arm, ArmConfig)
    np.testing.assert_array_equal(scenario.plant().mass, [3.0, 0.6, 0.1])
    np.testing.assert_array_equal(scenario.plant().a, limb.a)
    np.testing.assert_array_equal(scenario.model().mass, [3.0, 0.6, 0.3])


# ------------------------------------------------------------------------------ bad input
def test_unknown_key_names_the_file_and_key_path(tmp_path):
    path = write_case1(tmp_path, "  window_steps: 2", "  windw_steps: 2")
    message = error_of(path)
    assert message.startswith(f"{path}: controller.windw_steps: unknown key")
    assert "did you mean 'window_steps'?" in message and message.endswith("got 2")


def test_unknown_key_in_a_disturbance_names_its_index(tmp_path):
    path = write_case1(tmp_path, "    link: 1 ", "    lnk: 1 ")
    assert error_of(path).startswith(f"{path}: disturbances[0].lnk: unknown key")


def test_unknown_top_level_key_is_an_error(tmp_path):
    path = write_case1(tmp_path, "duration: 5.0", "duration: 5.0\nduraton: 4.0")
    assert error_of(path).startswith(f"{path}: duraton: unknown key (did you mean 'duration'?)")


@pytest.mark.parametrize("old, new, expected", [
    ("    magnitude: 4.0 ", "    magnitude: four ", "disturbances[0].magnitude: must be a number, got 'four'"),
    ("  w1: [3282.806]", "  w1: 3282.806", "controller.w1: must be a list of numbers, got 3282.806"),
    ("duration: 5.0", "duration: [5.0]", "duration: must be a number, got [5.0]"),
    ("  window_steps: 2 ", "  window_steps: 2.5 ", "controller.window_steps: must be an integer, got 2.5"),
    ("  solver: snopt", "  solver: 3", "controller.solver: must be text, got 3"),
    ("  use_error_control: true", "  use_error_control: 1", "simulator.use_error_control: must be true or false, got 1"),
    ("  - profile: constant ", "  - profile: constnt ", "disturbances[0].profile: must be one of 'constant', 'sinusoidal', got 'constnt'"),
])
def test_wrong_types_name_the_file_and_key_path(tmp_path, old, new, expected):
    path = write_case1(tmp_path, old, new)
    assert error_of(path) == f"{path}: {expected}"


def test_missing_file_names_the_file(tmp_path):
    path = tmp_path / "missing.yaml"
    message = error_of(path)
    assert message.startswith(f"{path}: cannot read the scenario file")


def test_unknown_scenario_name_lists_the_bundled_ones():
    message = error_of("case9")
    assert message.startswith("case9: not a bundled scenario") and "case1" in message


def test_yaml_syntax_error_names_the_file_and_line(tmp_path):
    path = write_case1(tmp_path, "  w3: [0.1]", "  w3: [0.1")
    message = error_of(path)
    assert message.startswith(f"{path}: line ") and "YAML syntax error" in message


def test_empty_file_is_an_error(tmp_path):
    path = write_case1(tmp_path, text="# nothing here\n")
    assert error_of(path) == f"{path}: empty scenario file, got no YAML mapping"


def test_duplicate_key_is_an_error_with_both_lines(tmp_path):
    path = write_case1(tmp_path, "duration: 5.0", "duration: 5.0\nduration: 4.0")
    message = error_of(path)
    assert message.startswith(f"{path}: line ") and "duplicate key 'duration'" in message


def test_file_that_is_not_a_mapping_is_an_error(tmp_path):
    path = write_case1(tmp_path, text="- 1\n- 2\n")
    assert error_of(path).startswith(f"{path}: the file must be a YAML mapping")


def test_bad_link_names_the_disturbance(tmp_path):
    path = write_case1(tmp_path, "    link: 1 ", "    link: 4 ")
    assert error_of(path) == f"{path}: disturbances[0].link: must be 1..3, got 4"


def test_distance_beyond_the_link_is_an_error(tmp_path):
    path = write_case1(tmp_path, "    distance: 0.29827 ", "    distance: 0.5 ")
    assert error_of(path).startswith(f"{path}: disturbances[0].distance: must be 0..0.29827 m")


@pytest.mark.parametrize("old, new, expected", [
    ("    magnitude: 4.0 ", "    magnitude: .nan ", "disturbances[0].magnitude: must be a finite number, got nan"),
    ("initial_q: [1.39623, -0.6108, 0.26179]", "initial_q: [1.39623, .nan, 0.26179]", "initial_q[1]: must be a finite number (rad), got nan"),
    ("duration: 5.0", "duration: .inf", "duration: must be a finite number > 0 s, got inf"),
    ("  w2: [10.0]", "  w2: [.nan]", "controller.w2[0]: must be finite, got nan"),
    ("  accuracy: 1.0e-6", "  accuracy: .nan", "simulator.accuracy: must be a finite number > 0, got nan"),
])
def test_nan_and_infinity_are_errors(tmp_path, old, new, expected):
    path = write_case1(tmp_path, old, new)
    assert error_of(path) == f"{path}: {expected}"


def test_nan_in_the_arm_reuses_arm_parameters_message(tmp_path):
    path = write_case1(tmp_path, "arm: {joint_stops: null}", "arm: {mass: [2.8, .nan, 0.1]}")
    assert error_of(path) == f"{path}: arm.mass[1]: must be finite, got nan"


def test_bad_arm_value_reuses_arm_parameters_message(tmp_path):
    path = write_case1(tmp_path, "arm: {joint_stops: null}", "arm: {mass: [2.8, -0.6, 0.1]}")
    assert error_of(path) == f"{path}: arm.mass[1]: must be > 0 kg, got -0.6"


def test_initial_state_outside_the_joint_limits_is_an_error(tmp_path):
    path = write_case1(tmp_path, "initial_q: [1.39623, -0.6108, 0.26179]",
                       "initial_q: [1.39623, 0.1, 0.26179]")
    assert error_of(path) == (f"{path}: initial_q[1]: must be within joint 2's limits "
                              f"[-2.58, -0.218] rad (arm.q_lower, arm.q_upper), got 0.1")


def test_state_lists_must_have_one_value_per_joint(tmp_path):
    path = write_case1(tmp_path, "initial_v: [0.0, 0.0, 0.0]", "initial_v: [0.0, 0.0]")
    assert error_of(path) == f"{path}: initial_v: must have one value per joint (3, rad/s), got [0.0, 0.0]"


def test_duration_must_be_positive(tmp_path):
    path = write_case1(tmp_path, "duration: 5.0", "duration: 0.0")
    assert error_of(path) == f"{path}: duration: must be a finite number > 0 s, got 0.0"


def test_bad_controller_setting_reuses_mpc_settings_message(tmp_path):
    path = write_case1(tmp_path, "  window_steps: 2 ", "  window_steps: 0 ")
    assert error_of(path) == f"{path}: controller.window_steps: must be an integer in 1..200, got 0"


def test_bad_integration_scheme_lists_drakes_schemes(tmp_path):
    path = write_case1(tmp_path, "  integration_scheme: runge_kutta3",
                       "  integration_scheme: rk4")
    message = error_of(path)
    assert message.startswith(f"{path}: simulator.integration_scheme: must be one of ")
    assert "runge_kutta3" in message and message.endswith("got 'rk4'")


def test_an_error_caused_by_a_variant_names_the_variant(tmp_path):
    path = write_case1(tmp_path, "      disturbances[0].kind: known",
                       "      disturbances[0].kind: knwon")
    assert error_of(path) == (f"{path}: variant known: disturbances[0].kind: must be one of "
                              f"'unknown', 'measured', 'known', got 'knwon'")


def test_a_variant_override_with_an_unknown_key_names_the_variant(tmp_path):
    path = write_case1(tmp_path, "      disturbances[0].kind: known",
                       "      controller.windw_steps: 3")
    assert error_of(path).startswith(f"{path}: variant known: controller.windw_steps: unknown key")


def test_bad_variant_entries_are_errors(tmp_path):
    path = write_case1(tmp_path, "  - name: measured", "  - name: unknown")
    assert error_of(path) == f"{path}: variants[1].name: must be unique among the variants, got 'unknown'"
    path = write_case1(tmp_path, "  - name: measured", "  - nme: measured")
    assert error_of(path).startswith(f"{path}: variants[1].nme: unknown key")


def test_set_of_variants_is_refused():
    with pytest.raises(ScenarioError, match="variants cannot be overridden"):
        load_scenario("case1", sets=[("variants[0].name", "x")])


def test_desired_posture_outside_the_limits_is_a_warning_and_is_kept(tmp_path):
    path = write_case1(tmp_path, "desired_q: [0.0, 0.0, 0.0]", "desired_q: [0.0, -0.5, 1.5]")
    _, _, checked = load_and_validate(path)
    for _, scenario, warnings in checked:
        assert scenario.desired_q == [0.0, -0.5, 1.5]
        assert len([w for w in warnings if "desired_q" in w]) == 1
        (warning,) = [w for w in warnings if "desired_q" in w]
        assert warning.startswith(f"{path}: desired_q[2]: outside joint 3's limits")
        assert warning.endswith("got 1.5")


def test_validate_scenario_of_the_defaults_warns_only_of_qd2():
    warnings = validate_scenario(Scenario(), where="defaults")
    assert len(warnings) == 1 and warnings[0].startswith("defaults: desired_q[1]")


def test_a_disturbance_after_the_end_of_the_run_is_a_warning():
    _, _, checked = load_and_validate("case1", sets=[("duration", 0.3)])
    for _, _, warnings in checked:
        assert any(w.startswith("case1: disturbances[0].start")
                   for w in warnings)
    assert not math.isnan(checked[0][1].duration)


# ------------------------------------------------------------------ --set and the defaults
def test_set_of_an_index_reaches_into_the_resolved_default_list():
    # case1 gives `arm: {joint_stops: null}`: the mass list exists only in the default arm.
    (scenario,) = variants_of("case1", variants=["known"], sets=[("arm.mass[0]", 3.5)]).values()
    np.testing.assert_array_equal(scenario.plant().mass, [3.5, 0.6, 0.1])
    np.testing.assert_array_equal(scenario.plant().a, ArmParameters.upper_limb_50th().a)
    (scenario,) = variants_of("case1", variants=["known"],
                              sets=[("controller_arm.mass[2]", 0.3)]).values()
    np.testing.assert_array_equal(scenario.plant().mass, [2.8, 0.6, 0.1])
    np.testing.assert_array_equal(scenario.model().mass, [2.8, 0.6, 0.3])


def test_set_of_an_index_into_a_preset_reaches_the_presets_list(tmp_path):
    path = write_case1(tmp_path, text=SPATIAL_TEXT)
    (scenario,) = variants_of(path, sets=[("arm.mass[2]", 3.0)]).values()
    expected = ArmParameters.spatial_arm_7dof().mass.copy()
    expected[2] = 3.0
    np.testing.assert_array_equal(scenario.plant().mass, expected)
    (scenario,) = variants_of(path, sets=[("arm.com[2][1]", -0.1)]).values()
    np.testing.assert_array_equal(scenario.plant().com[2], [0.0, -0.1, 0.0])


def test_an_error_a_set_causes_names_that_set_not_the_file():
    message = error_of("case1", sets=[("duration", 0.3), ("controller.dt", -1.0)])
    assert message == "--set controller.dt=-1.0: controller.dt: must be > 0 s, got -1.0"
    # An error at another key path than the one set, but caused by it.
    message = error_of("case1", sets=[("duration", 0.005)])
    assert message == "--set duration=0.005: log_period: must be <= duration = 0.005 s, got 0.01"
    with pytest.raises(ScenarioError) as caught:
        load_scenario("case1", sets=[("duration", None)])
    assert str(caught.value) == ("--set duration=null: duration: must be a number, not null, "
                                 "got null")


def test_an_error_of_the_file_is_the_files_even_with_a_set(tmp_path):
    path = write_case1(tmp_path, "duration: 5.0", "duration: -5.0")
    assert error_of(path, sets=[("controller.dt", 0.05)]) == (
        f"{path}: duration: must be a finite number > 0 s, got -5.0")


# ------------------------------------------------------------------------- arm presets
SPATIAL_TEXT = """\
arm: {preset: spatial_arm_7dof}
initial_q: [0.2, 0.1, 0.0, -0.5, 0.0, 0.0, 0.0]
desired_q: [0.6, 0.2, 0.1, -1.0, 0.0, 0.1, 0.0]
duration: 1.0
"""


def test_preset_selects_the_spatial_arm_and_velocities_default_to_zeros(tmp_path):
    path = write_case1(tmp_path, text=SPATIAL_TEXT)
    _, base, [(_, scenario, warnings)] = load_and_validate(path)
    spatial = ArmParameters.spatial_arm_7dof()
    plant = scenario.plant()
    assert plant.num_joints == 7
    for name in ("a", "d", "alpha", "theta_offset", "mass", "com", "inertia", "q_lower",
                 "q_upper", "tau_lower", "tau_upper", "gravity"):
        np.testing.assert_array_equal(getattr(plant, name), getattr(spatial, name), name)
    assert scenario.initial_v == [0.0] * 7 and scenario.desired_v == [0.0] * 7
    assert warnings == []
    # Written back and read again: the same arm, the same state.
    document = tmp_path / "again.yaml"
    document.write_text(resolved_document("edited", base, [("base", scenario)]))
    (again,) = variants_of(document).values()
    assert scenario_data(again) == scenario_data(scenario)
    assert read_scenario_file(document)["arm"]["preset"] == "spatial_arm_7dof"


def test_fields_given_with_a_preset_replace_the_presets(tmp_path):
    path = write_case1(tmp_path, text=SPATIAL_TEXT.replace(
        "{preset: spatial_arm_7dof}", "{preset: spatial_arm_7dof, mass: [1, 1, 3, 1, 1, 1, 1]}"))
    (scenario,) = variants_of(path).values()
    np.testing.assert_array_equal(scenario.plant().mass, [1, 1, 3, 1, 1, 1, 1])
    np.testing.assert_array_equal(scenario.plant().d, ArmParameters.spatial_arm_7dof().d)


def test_the_default_preset_is_the_thesis_limb(tmp_path):
    path = write_case1(tmp_path, "arm: {joint_stops: null}", "arm: {preset: upper_limb_50th}")
    for scenario in variants_of(path).values():
        assert scenario_data(scenario)["arm"] == scenario_data(Scenario())["arm"]


@pytest.mark.parametrize("field, needed", [("initial_q", 7), ("desired_q", 7)])
def test_a_spatial_arm_without_its_posture_names_the_field_and_its_length(tmp_path, field,
                                                                           needed):
    text = "\n".join(line for line in SPATIAL_TEXT.splitlines()
                     if not line.startswith(field)) + "\n"
    path = write_case1(tmp_path, text=text)
    message = error_of(path)
    assert message.startswith(f"{path}: {field}: must be given for an arm of {needed} joints")
    assert "3-joint thesis limb" in message and message.endswith("got nothing")


def test_a_state_list_of_the_wrong_length_for_a_preset_names_the_length(tmp_path):
    path = write_case1(tmp_path, text=SPATIAL_TEXT + "initial_v: [0.0, 0.0, 0.0]\n")
    assert error_of(path) == (f"{path}: initial_v: must have one value per joint (7, rad/s), "
                              f"got [0.0, 0.0, 0.0]")


@pytest.mark.parametrize("arm, expected", [
    ("{name: spatial_arm_7dof}",
     "arm.name: unknown key (did you mean preset: spatial_arm_7dof? an arm is chosen by its "
     "preset, not named), got 'spatial_arm_7dof'"),
    ("{name: my_arm}",
     "arm.name: unknown key (an arm is chosen by its preset (upper_limb_50th, "
     "spatial_arm_7dof), not named), got 'my_arm'"),
    ("{preset: spatial_arm}",
     "arm.preset: must be one of 'upper_limb_50th', 'spatial_arm_7dof', got 'spatial_arm'"),
    ("{preset: 7}", "arm.preset: must be text, got 7"),
    ("{}\ncontroller_arm: {preset: spatial_arm_7dof}",
     "controller_arm.preset: must have the plant's 3 joints, got 'spatial_arm_7dof'"),
])
def test_an_arm_field_that_would_not_change_the_arm_is_refused(tmp_path, arm, expected):
    path = write_case1(tmp_path, "arm: {joint_stops: null}", f"arm: {arm}")
    assert error_of(path) == f"{path}: {expected}"


def test_a_set_of_the_arm_name_is_refused_with_the_preset_hint():
    message = error_of("case1", sets=[("arm.name", "spatial_arm_7dof")])
    assert message.startswith("--set arm.name=spatial_arm_7dof: arm.name: unknown key (did you "
                              "mean preset: spatial_arm_7dof?")


def test_the_default_simulator_config_lives_in_the_scenario_schema():
    from limb_mpc.scenarios.schema import default_simulator_config

    config = Scenario().simulator
    assert config is not Scenario().simulator  # one object per scenario, never shared
    assert (config.integration_scheme, config.accuracy, config.max_step_size) == (
        default_simulator_config().integration_scheme, default_simulator_config().accuracy,
        default_simulator_config().max_step_size) == ("runge_kutta3", 1e-6, 0.01)


def test_a_run_reads_its_scenario_file_once(monkeypatch):
    import limb_mpc.scenarios.loading as loading
    from limb_mpc.diagrams.runner import prepare_run

    reads = []
    real = loading.read_scenario_file
    monkeypatch.setattr(loading, "read_scenario_file",
                        lambda path: reads.append(path) or real(path))
    prepared = prepare_run("case1", sets=[("duration", 0.3)])
    assert [name for name, _ in prepared.variants] == ["unknown", "measured", "known",
                                                       "estimated"]
    assert reads == [bundled_scenarios()["case1"]]
