"""Run and sweep folders as pandas tables (``limb_mpc.load_run``, ``limb_mpc.load_sweep``), read
back against the saved arrays and the CSV they come from."""

import csv
import json
import sys

import numpy as np
import pytest
import yaml

import limb_mpc
from limb_mpc.diagrams import tables
from limb_mpc.diagrams.run_folder import MissingRunFile, load_run, write_run
from limb_mpc.systems.body.arm_parameters import ArmParameters
from tests.synthetic_runs import arm_data, make_run_folder, synthetic_variant

pd = pytest.importorskip("pandas", reason="the tables need limb-mpc[analysis] (pandas)")


def test_a_run_is_one_time_series_table_per_variant(tmp_path):
    folder = make_run_folder(tmp_path / "run")
    run = limb_mpc.load_run(folder)
    arrays = load_run(folder).variants
    assert list(run.variants) == ["unknown", "measured", "known"]
    frame = run["known"]
    assert list(frame.columns) == ["t", "q1", "q2", "q3", "v1", "v2", "v3", "tau1", "tau2",
                                   "tau3", "qd1", "qd2", "qd3", "force1_x", "force1_y",
                                   "force1_z"]
    assert len(frame) == arrays["known"]["t"].size
    for j in range(3):
        np.testing.assert_array_equal(frame[f"q{j + 1}"], arrays["known"]["q"][:, j])
        np.testing.assert_array_equal(frame[f"tau{j + 1}"], arrays["known"]["tau"][:, j])
    np.testing.assert_array_equal(frame["force1_y"], arrays["known"]["force"][:, 1])
    assert (frame.loc[frame.force1_y > 0, "t"].agg(["min", "max"]).round(6).tolist()
            == [0.4, 1.49])  # the synthetic push's window
    solver = run.solver["known"]
    assert list(solver.columns[:2]) == ["solver_t", "success"]
    np.testing.assert_array_equal(solver["solver_t"], arrays["known"]["solver_t"])


def test_the_metrics_table_has_a_row_per_variant_and_a_column_per_joint(tmp_path):
    folder = make_run_folder(tmp_path / "run")
    run = limb_mpc.load_run(folder)
    saved = json.loads((folder / "metrics.json").read_text())["variants"]
    assert run.metrics.index.tolist() == ["unknown", "measured", "known"]
    assert run.metrics.index.name == "variant"
    for name, entry in saved.items():
        for j in range(3):
            assert run.metrics.loc[name, f"rms_angle_error_j{j + 1}"] == \
                entry["rms_angle_error"][j]
        assert run.metrics.loc[name, "integral_sq_torque"] == entry["integral_sq_torque"]
    assert str(run.metrics["solver_failures"].dtype) == "Int64"
    assert run.metrics["settling_time"].dtype == float


def test_a_per_joint_metric_null_in_one_variant_keeps_its_joint_columns():
    """steady_offset is a list with a long push and null without: one set of columns, the null
    variant's missing, as results.csv writes them."""
    table = tables.metrics_table({"variants": {
        "pushed": {"steady_offset": [0.1, -0.2, 0.3], "settling_time": 0.5},
        "still": {"steady_offset": None, "settling_time": None}}})
    assert [c for c in table.columns if c.startswith("steady_offset")] == \
        ["steady_offset_j1", "steady_offset_j2", "steady_offset_j3"]
    assert table.loc["pushed", "steady_offset_j2"] == -0.2
    assert table.loc[["still"], ["steady_offset_j1", "steady_offset_j3"]].isna().all(axis=None)
    assert table["steady_offset_j1"].dtype == float


def test_a_run_with_hand_targets_and_an_observer_gets_their_columns(tmp_path):
    arm = ArmParameters.upper_limb_50th()
    arrays = synthetic_variant(0.05)
    n = arrays["t"].size
    arrays.update(desired_times=np.array([0.0, 1.0]),
                  desired_postures=np.array([[0.0, 0.0, 0.0], [0.1, -0.3, 0.2]]),
                  desired_targets=np.array([[0.5, 0.1, 0.0], [0.4, 0.3, 0.0]]),
                  hand=np.tile([0.5, 0.2, 0.0], (n, 1)),
                  disturbance_estimate=np.full((n, 3), 0.5),
                  external_torque=np.full((n, 3), 0.6))
    write_run(tmp_path, {"scenario": "s", "variants": {"v": {}}}, {"v": arrays},
              yaml.safe_dump({"name": "s", "arm": arm_data(arm)}))
    frame = limb_mpc.load_run(tmp_path)["v"]
    assert {"estimate1", "external_torque3", "hand_x", "target_y", "hand_error"} <= \
        set(frame.columns)
    early, late = frame[frame.t < 1.0], frame[frame.t >= 1.0]
    np.testing.assert_allclose(early["hand_error"], 0.1)  # |(0.5, 0.2) - (0.5, 0.1)|
    np.testing.assert_allclose(late["hand_error"], np.hypot(0.1, 0.1))
    np.testing.assert_array_equal(late["qd2"], -0.3)  # the posture active from 1 s


def _write_results(folder, rows, header):
    folder.mkdir()
    (folder / "sweep.yaml").write_text("base: case1\ngrid:\n  disturbances[0].magnitude: "
                                       "[2.0, 8.0]\n  controller.w3: [[0.1]]\n  duration: "
                                       "[0.3]\n")
    with open(folder / "results.csv", "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(header)
        writer.writerows(rows)


def test_a_sweep_is_its_results_csv_with_typed_columns(tmp_path):
    header = ["point", "index", "variant", "disturbances[0].magnitude", "controller.w3",
              "duration", "rms_angle_error_j1", "settling_time", "solver_failures",
              "status", "error"]
    _write_results(tmp_path / "sweep", [
        ["0a1b", "0", "known", "2.0", "[0.1]", "0.3", "0.0125", "0.21", "0", "ok", ""],
        ["0a1b", "0", "unknown", "2.0", "[0.1]", "0.3", "0.0311", "", "2", "ok", ""],
        ["9f9f", "1", "known", "8.0", "[0.1]", "0.3", "", "", "", "failed",
         "RuntimeError: a solver crashed"],
    ], header)
    table = limb_mpc.load_sweep(tmp_path / "sweep")
    assert list(table.columns) == header
    assert table["index"].dtype == np.int64
    assert table["disturbances[0].magnitude"].tolist() == [2.0, 2.0, 8.0]
    assert table["disturbances[0].magnitude"].dtype == float
    assert table["controller.w3"].tolist() == [0.1, 0.1, 0.1]  # a one-element list: its number
    assert table["duration"].dtype == float  # a swept key, though a bare name
    assert table["rms_angle_error_j1"].iloc[0] == 0.0125
    assert np.isnan(table["rms_angle_error_j1"].iloc[2])
    assert str(table["solver_failures"].dtype) == "Int64"
    assert table["solver_failures"].tolist()[:2] == [0, 2]
    assert table["status"].dtype == "category"
    assert table.loc[2, "error"] == "RuntimeError: a solver crashed"
    assert table.groupby("variant")["rms_angle_error_j1"].mean()["unknown"] == 0.0311


def test_swept_values_read_back_as_the_sweep_wrote_them(tmp_path):
    """Each cell as the sweep's own writer puts it into results.csv (a float's repr: 1e-05,
    1e+20, inf) reads back as that float, not as text."""
    from limb_mpc.diagrams.sweep import _cell

    values = [1e-05, 1e20, 2.5, float("inf")]
    header = ["point", "index", "variant", "controller.tolerance", "status", "error"]
    _write_results(tmp_path / "sweep", [[f"p{i}", str(i), "known", _cell(value), "ok", ""]
                                        for i, value in enumerate(values)], header)
    (tmp_path / "sweep" / "sweep.yaml").write_text(
        "base: case1\ngrid:\n  controller.tolerance: [1.0e-5, 1.0e+20, 2.5, .inf]\n")
    table = limb_mpc.load_sweep(tmp_path / "sweep")
    assert table["controller.tolerance"].dtype == float
    assert table["controller.tolerance"].tolist() == values


def test_a_folder_without_results_is_named(tmp_path):
    with pytest.raises(MissingRunFile, match="results.csv: missing"):
        limb_mpc.load_sweep(tmp_path)


def test_without_pandas_the_error_names_the_extra(tmp_path, monkeypatch):
    folder = make_run_folder(tmp_path / "run")
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(tables.MissingExtraError, match=r"pip install 'limb-mpc\[analysis\]'"):
        limb_mpc.load_run(folder)
    with pytest.raises(ImportError, match=r"limb-mpc\[analysis\]"):
        limb_mpc.load_sweep(folder)
