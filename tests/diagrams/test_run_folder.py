"""The run folder: one module names its files and arrays, writes them and reads them back; a
rerun replaces the folder whole but leaves the animations made from it."""

import json

import numpy as np
import pytest
import yaml

from limb_mpc.diagrams import run_folder
from limb_mpc.diagrams.animation import animate_run
from limb_mpc.diagrams.run_folder import (ARRAY_KEYS, FATIGUE_ARRAY_KEYS, OBSERVER_ARRAY_KEYS,
                                          OPTIONAL_ARRAY_KEYS,
                                          RUN_FILES, SCENARIO_FILE, TIMESERIES_FILE, animations_folder,
                                          RunFolderError, load_run, write_run)
from limb_mpc.diagrams.runner import run_scenario
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.control.mpc_status import SolverStatus
from tests.synthetic_runs import arm_data, make_run_folder, synthetic_variant

SHORT = [("duration", 0.3)]  # s: enough for a few controller updates


def assert_same_arm(rebuilt: ArmParameters, original: ArmParameters) -> None:
    for name in ("a", "d", "alpha", "theta_offset", "mass", "com", "inertia", "q_lower",
                 "q_upper", "tau_lower", "tau_upper", "gravity"):
        np.testing.assert_array_equal(getattr(rebuilt, name), getattr(original, name), name)
    assert rebuilt.name == original.name


def test_written_arrays_metrics_and_scenario_read_back_as_written(tmp_path):
    spatial = ArmParameters.spatial_arm_7dof()
    arrays = synthetic_variant(0.1, arm=spatial)
    document = {"name": "reach", "arm": arm_data(spatial), "duration": 2.0,
                "variants": [{"name": "slow", "overrides": {"duration": 4.0}},
                             {"name": "gone", "overrides": {"duration": None}}]}
    metrics = {"scenario": "reach", "variants": {"slow": {"rms": 0.5}, "gone": {}}}
    write_run(tmp_path, metrics, {"slow": arrays, "gone": arrays}, yaml.safe_dump(document))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(RUN_FILES)
    saved = load_run(tmp_path)
    assert list(saved.variants) == ["slow", "gone"]
    assert list(saved.variants["slow"]) == list(ARRAY_KEYS)
    for key in ARRAY_KEYS:
        np.testing.assert_array_equal(saved.variants["slow"][key], arrays[key], key)
    assert saved.metrics == metrics and saved.scenario == document
    assert saved.variant_scenario("slow")["duration"] == 4.0
    assert "duration" not in saved.variant_scenario("gone")
    assert "variants" not in saved.variant_scenario("slow")
    assert_same_arm(saved.arm("slow"), spatial)
    np.testing.assert_array_equal(saved.solver_status("slow", "solve_time_s"),
                                  arrays["solver_status"][:, 1])
    with pytest.raises(ValueError, match="column: must be one of success, solve_time_s"):
        saved.solver_status("slow", "solve_time")
    with pytest.raises(ValueError, match="variant: must be one of slow, gone, got 'fast'"):
        saved.variant_scenario("fast")


def test_the_arm_is_rebuilt_from_a_preset_and_its_spelled_out_fields(tmp_path):
    spatial = ArmParameters.spatial_arm_7dof()
    fields = {key: value for key, value in arm_data(spatial).items() if key != "name"}
    write_run(tmp_path, {}, {"base": synthetic_variant(0.1, arm=spatial)},
              yaml.safe_dump({"arm": {"preset": "spatial_arm_7dof", **fields}}))
    assert_same_arm(load_run(tmp_path).arm("base"), spatial)
    del fields["inertia"]
    write_run(tmp_path, {}, {"base": synthetic_variant(0.1, arm=spatial)},
              yaml.safe_dump({"arm": {"preset": "spatial_arm_7dof", **fields}}))
    with pytest.raises(ValueError, match="arm: must spell out every field of the arm, missing "
                                         "inertia"):
        load_run(tmp_path).arm("base")


def test_writer_refuses_a_variant_missing_an_array(tmp_path):
    arrays = synthetic_variant(0.1)
    del arrays["disturbance_points"]
    with pytest.raises(ValueError, match=r"variants\['known'\]: missing arrays disturbance_points"):
        write_run(tmp_path, {}, {"known": arrays}, "name: x\n")
    assert not (tmp_path / TIMESERIES_FILE).exists()


def test_a_folder_without_points_and_status_columns_is_refused_naming_them(tmp_path):
    arrays = synthetic_variant(0.1)
    old = {key: value for key, value in arrays.items()
           if key not in ("disturbance_points", "solver_status_columns")}
    np.savez(tmp_path / TIMESERIES_FILE, **{f"known/{key}": value for key, value in old.items()})
    with pytest.raises(RunFolderError, match=r"variant known: missing arrays "
                                             r"solver_status_columns, disturbance_points"):
        load_run(tmp_path)


def test_a_run_saves_every_array_the_status_column_names_and_the_arm(tmp_path):
    out = tmp_path / "case1"
    run_scenario("case1", out=out, variants=["known"], sets=SHORT, jobs=1, plots=False)
    assert sorted(p.name for p in out.iterdir()) == sorted(RUN_FILES)
    saved = load_run(out)
    arrays = saved.variants["known"]
    # A run writes the optional arrays too, all but the observer's and the muscles' (this
    # variant has neither).
    assert set(arrays) == (set(ARRAY_KEYS + OPTIONAL_ARRAY_KEYS) - set(OBSERVER_ARRAY_KEYS)
                           - set(FATIGUE_ARRAY_KEYS))
    assert tuple(arrays["solver_status_columns"]) == SolverStatus.NAMES
    np.testing.assert_array_equal(saved.solver_status("known", "time"), arrays["solver_t"])
    np.testing.assert_allclose(arrays["disturbance_points"], [[0.0, 0.0, 0.0]], atol=1e-15)
    assert_same_arm(saved.arm("known"), ArmParameters.upper_limb_50th())
    assert saved.variant_scenario("known")["duration"] == 0.3


@pytest.mark.slow
def test_a_rerun_replaces_the_folder_but_keeps_its_animation(tmp_path):
    out = tmp_path / "case1"
    run_scenario("case1", out=out, variants=["unknown"], sets=SHORT, jobs=1, plots=False)
    gif = animate_run(out, fps=10)
    assert gif == animations_folder(out) / "unknown.gif" == tmp_path / "case1.animations" / \
        "unknown.gif"
    (out / "stale.txt").write_text("from the previous run")
    first = json.loads((out / "metrics.json").read_text())
    run_scenario("case1", out=out, variants=["unknown"], sets=[("duration", 0.25)], jobs=1,
                 plots=False)
    assert not (out / "stale.txt").exists()  # the folder was replaced whole
    assert json.loads((out / "metrics.json").read_text()) != first
    assert gif.is_file() and gif.read_bytes()[:3] == b"GIF"
    # The animations folder is not a run folder and is never taken for one.
    assert not run_folder.is_run_folder(gif.parent) and run_folder.is_run_folder(out)


def test_animations_folder_sits_beside_the_run_whatever_the_spelling(tmp_path, monkeypatch):
    assert animations_folder(tmp_path / "runs" / "case1") == tmp_path / "runs" / "case1.animations"
    assert animations_folder("runs/case1/").as_posix() == "runs/case1.animations"
    monkeypatch.chdir(tmp_path)
    assert animations_folder(".") == tmp_path.parent / f"{tmp_path.name}.animations"


def test_synthetic_run_folders_are_written_by_the_same_writer(tmp_path):
    run_dir = make_run_folder(tmp_path / "run")
    assert sorted(p.name for p in run_dir.iterdir()) == sorted(RUN_FILES)
    assert set(load_run(run_dir).variants["known"]) == set(ARRAY_KEYS)
