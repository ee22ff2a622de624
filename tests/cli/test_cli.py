"""Specification of the ``limb-mpc`` command line, run in-process on a 0.3 s Case 1."""

import json
import os
import subprocess
import sys

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest

import limb_mpc.diagrams.runner
from limb_mpc.cli import main
from limb_mpc.diagrams.run_folder import (FATIGUE_ARRAY_KEYS, OBSERVER_ARRAY_KEYS,
                                          OPTIONAL_ARRAY_KEYS)
from limb_mpc.diagrams.runner import ARRAY_KEYS
from limb_mpc.scenarios import bundled_scenarios, bundled_sweeps
from limb_mpc.systems.control.mpc_status import SolverStatus

# A short Case 1 whose push starts inside the run, so the three kinds differ.
SHORT = ["--set", "duration=0.3", "--set", "disturbances[0].start=0.1"]
VARIANTS = ("unknown", "measured", "known", "estimated")
METRIC_KEYS = {"rms_angle_error", "final_angle_error", "max_abs_angle_error", "peak_abs_torque",
               "torque_limit_fraction", "integral_sq_angle_error", "integral_sq_torque",
               "settling_time", "solver_failures", "solve_time_ms_median", "solve_time_ms_p95",
               "wall_time_s", "diverged_at", "divergence_reason", "warnings"}
SOLVE_TIME_COLUMN = SolverStatus.SOLVE_TIME  # wall-clock seconds: differ between runs


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def load_arrays(folder) -> dict:
    with np.load(folder / "timeseries.npz") as saved:
        return {key: saved[key] for key in saved.files}


def assert_same_arrays(first: dict, second: dict) -> None:
    assert set(first) == set(second)
    for key in first:
        a, b = first[key], second[key]
        if key.endswith("/solver_status"):
            a, b = np.delete(a, SOLVE_TIME_COLUMN, axis=1), np.delete(b, SOLVE_TIME_COLUMN, axis=1)
        np.testing.assert_array_equal(a, b, err_msg=key)


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    """case1, 0.3 s, every variant, one after the other in this process."""
    out = tmp_path_factory.mktemp("serial") / "case1"
    code = main(["run", "case1", *SHORT, "--jobs", "1", "--out", str(out)])
    assert code == 0
    return out


@pytest.mark.slow
def test_run_writes_every_documented_file(serial_run):
    names = {path.name for path in serial_run.iterdir()}
    assert {"metrics.json", "timeseries.npz", "scenario.yaml", "angle_error.png",
            "torque.png"} <= names
    leftovers = [p for p in serial_run.parent.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_timeseries_holds_the_documented_arrays_per_variant(serial_run):
    arrays = load_arrays(serial_run)
    # limb-mpc run writes the optional desired-state arrays too, and the observer's for the
    # variant that has one; no variant has fatigue.
    assert set(arrays) == {f"{v}/{key}" for v in VARIANTS
                           for key in ARRAY_KEYS + OPTIONAL_ARRAY_KEYS
                           if (v == "estimated" or key not in OBSERVER_ARRAY_KEYS)
                           and key not in FATIGUE_ARRAY_KEYS}
    for v in VARIANTS:
        t, q, n = arrays[f"{v}/t"], arrays[f"{v}/q"], 3
        assert t[0] == 0.0 and t[-1] == pytest.approx(0.3)
        assert q.shape == arrays[f"{v}/v"].shape == arrays[f"{v}/tau"].shape == (t.size, n)
        assert arrays[f"{v}/force"].shape == (t.size, 3)
        assert arrays[f"{v}/solver_status"].shape == (arrays[f"{v}/solver_t"].size,
                                                     SolverStatus.SIZE)
        np.testing.assert_array_equal(arrays[f"{v}/qd"], [0, 0, 0])
        np.testing.assert_array_equal(arrays[f"{v}/tau_lower"], [-47, -58.7, -6])
        np.testing.assert_array_equal(arrays[f"{v}/q_upper"], [2.155, -0.218, 1.2042])
        np.testing.assert_array_equal(arrays[f"{v}/disturbance_windows"], [[0.1, 4.5]])
        # The estimated variant's push is unknown to the model; its observer senses it.
        assert arrays[f"{v}/disturbance_kinds"].tolist() == [
            "unknown" if v == "estimated" else v]
        assert arrays[f"{v}/disturbance_links"].tolist() == [1]
        # distance 0.29827 along link 1: the point (0.29827 - a_1, 0, 0) of DH frame 1.
        np.testing.assert_array_equal(arrays[f"{v}/disturbance_points"], [[0.0, 0.0, 0.0]])
        assert tuple(arrays[f"{v}/solver_status_columns"]) == SolverStatus.NAMES
        np.testing.assert_array_equal(arrays[f"{v}/link_lengths"], [0.29827, 0.247374, 0.1717])
    # The push acts from 0.1 s: 4 N straight up.
    force, t = arrays["known/force"], arrays["known/t"]
    np.testing.assert_allclose(force[t > 0.15][0], [0, 4, 0], atol=1e-12)


def test_metrics_json_holds_the_documented_keys(serial_run):
    metrics = json.loads((serial_run / "metrics.json").read_text())
    assert metrics["scenario"] == "case1"
    assert any("desired_q[1]" in w for w in metrics["warnings"])
    assert list(metrics["variants"]) == list(VARIANTS)
    for entry in metrics["variants"].values():
        assert METRIC_KEYS <= set(entry)
        assert len(entry["rms_angle_error"]) == 3
        assert entry["diverged_at"] is None and entry["divergence_reason"] == ""
        assert any("desired_q[1]" in w for w in entry["warnings"])


@pytest.mark.slow
def test_run_prints_progress_and_a_table_of_the_main_metrics(tmp_path, capsys):
    code, out, err = run(capsys, "run", "case1", *SHORT, "--variant", "known", "--jobs", "1",
                         "--out", tmp_path / "one")
    assert code == 0
    assert "[1/1] case1/known" in err and "warning: " in err
    header, row = out.strip().splitlines()
    assert "rms e1" in header and "peak|tau3|" in header and "solve ms" in header
    assert row.startswith("known")


@pytest.mark.slow
def test_parallel_run_gives_the_same_arrays_as_the_serial_one(serial_run, tmp_path):
    out = tmp_path / "parallel"
    assert main(["run", "case1", *SHORT, "--jobs", "3", "--out", str(out)]) == 0
    assert_same_arrays(load_arrays(serial_run), load_arrays(out))


@pytest.mark.slow
def test_the_resolved_scenario_yaml_reruns_to_the_same_arrays(serial_run, tmp_path):
    out = tmp_path / "again"
    assert main(["run", str(serial_run / "scenario.yaml"), "--variant", "known", "--jobs", "1",
                 "--out", str(out)]) == 0
    serial = {k: v for k, v in load_arrays(serial_run).items() if k.startswith("known/")}
    assert_same_arrays(serial, load_arrays(out))


@pytest.mark.parametrize("argv", [
    ["run", "case9"],
    ["run", "case1", "--variant", "knwon"],
    ["run", "case1", "--set", "duration"],
    ["run", "case1", "--set", "controller.windw_steps=3"],
    ["run", "case1", "--set", "disturbances[0].link=4"],
    ["run", "case1", "--set", "initial_q=[1.39623, 0.5, 0.26179]"],
    ["run", "case1", "--jobs", "0"],
    ["run"],
    ["frobnicate"],
    [],
])
def test_bad_input_exits_2_with_one_line_and_runs_nothing(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    assert not (tmp_path / "runs").exists()


def test_a_run_into_a_folder_that_is_not_a_run_is_refused(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("keep me")
    code, _, err = run(capsys, "run", "case1", *SHORT, "--out", tmp_path)
    assert code == 2 and "not a limb-mpc run folder" in err
    assert (tmp_path / "notes.txt").read_text() == "keep me"


@pytest.fixture
def previous_run(serial_run, tmp_path):
    """A copy of a finished run, and a snapshot of its files."""
    import shutil

    out = tmp_path / "case1"
    shutil.copytree(serial_run, out)
    return out, {p.name: p.read_bytes() for p in out.iterdir()}


def test_a_failed_run_leaves_the_previous_folder_intact(previous_run, capsys, monkeypatch):
    out, before = previous_run

    def crash(*args, **kwargs):
        raise RuntimeError("integrator exploded")

    monkeypatch.setattr(limb_mpc.diagrams.runner, "simulate", crash)
    code, _, err = run(capsys, "run", "case1", *SHORT, "--jobs", "1", "--out", out)
    assert code == 1
    last = err.splitlines()[-1]  # after the scenario's warnings
    assert last.startswith("internal error: RunError: variant unknown:")
    assert "integrator exploded" in last and "left unchanged" in last
    assert "Traceback" not in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in out.parent.iterdir()] == ["case1"]  # no temporary folder left


@pytest.mark.slow
def test_a_failed_parallel_run_leaves_the_previous_folder_intact(previous_run):
    from limb_mpc.diagrams.runner import RunError, prepare_run, run_scenario

    out, before = previous_run
    prepared = prepare_run("case1", out, None, [("duration", 0.3)])
    prepared.variants[1][1].disturbances[0].link = 9  # validated already: fails in its worker
    with pytest.raises(RunError, match="variant measured: ValueError: disturbances.0..link"):
        run_scenario(None, jobs=3, prepared=prepared)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in out.parent.iterdir()] == ["case1"]


def test_debug_prints_the_traceback_of_an_internal_error(previous_run, capsys, monkeypatch):
    out, _ = previous_run
    monkeypatch.setattr(limb_mpc.diagrams.runner, "simulate",
                        lambda *a, **k: (_ for _ in ()).throw(RuntimeError("boom")))
    code, _, err = run(capsys, "run", "case1", *SHORT, "--jobs", "1", "--out", out, "--debug")
    assert code == 1 and "Traceback" in err and "boom" in err


def test_an_interrupted_run_leaves_the_previous_folder_intact(previous_run, capsys,
                                                                monkeypatch):
    out, before = previous_run

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(limb_mpc.diagrams.runner, "simulate", interrupt)
    code, _, err = run(capsys, "run", "case1", *SHORT, "--jobs", "1", "--out", out)
    assert code == 130 and "left unchanged" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in out.parent.iterdir()] == ["case1"]


@pytest.mark.slow
def test_a_new_run_replaces_the_previous_folder(previous_run, capsys):
    out, before = previous_run
    (out / "stale.png").write_bytes(b"old")
    code, _, _ = run(capsys, "run", "case1", *SHORT, "--variant", "known", "--jobs", "1",
                     "--out", out)
    assert code == 0
    assert not (out / "stale.png").exists()
    assert list(json.loads((out / "metrics.json").read_text())["variants"]) == ["known"]


def _listed(out: str) -> dict[str, list[str]]:
    """``limb-mpc list``'s sections: heading -> its lines (blank-line separated)."""
    sections = {}
    for block in out.strip().split("\n\n"):
        heading, *lines = block.splitlines()
        sections[heading] = lines
    return sections


def test_list_names_every_bundled_scenario_with_its_description(capsys):
    code, out, _ = run(capsys, "list")
    assert code == 0
    lines = _listed(out)["scenarios (limb-mpc run NAME):"]
    assert [line.split()[0] for line in lines] == list(bundled_scenarios())
    assert any("Figure 21" in line for line in lines)


def test_list_names_every_bundled_sweep_with_its_description(capsys):
    code, out, _ = run(capsys, "list")
    assert code == 0
    sections = _listed(out)
    assert list(sections) == ["scenarios (limb-mpc run NAME):",
                              "sweeps (limb-mpc sweep NAME --out DIR):"]
    lines = sections["sweeps (limb-mpc sweep NAME --out DIR):"]
    assert [line.split()[0] for line in lines] == list(bundled_sweeps()) == [
        "hold_endurance", "population", "push_magnitude", "window_weights"]
    assert any("random pushes on random links" in line for line in lines)
    # One column for the descriptions, across both sections.
    names = [name for bundled in (bundled_scenarios(), bundled_sweeps()) for name in bundled]
    start = 2 + max(len(name) for name in names) + 2
    every = [line for block in sections.values() for line in block]
    assert [line[:start].strip() for line in every] == names
    assert all(line[start] != " " for line in every)


def _imported_by(argv: list[str]) -> tuple[str, set[str], str]:
    """(exit code, the heavy libraries imported, stderr) of ``limb-mpc ARGV`` in a fresh
    interpreter."""
    code = ("import sys\nfrom limb_mpc.cli import main\n"
            f"code = main({[str(a) for a in argv]!r})\n"
            "print(code, ' '.join(sorted({m.split('.')[0] for m in sys.modules} & "
            "{'numpy', 'pydrake', 'matplotlib', 'casadi', 'dask', 'pandas', 'plotly', 'tqdm'})))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    exit_code, _, loaded = done.stdout.strip().splitlines()[-1].partition(" ")
    return exit_code, set(loaded.split()), done.stderr


@pytest.mark.parametrize("argv", [["--version"], ["list"]])
def test_version_and_list_import_neither_numpy_nor_drake(argv):
    assert _imported_by(argv)[:2] == ("0", set())


@pytest.mark.slow
def test_a_run_without_figures_imports_no_matplotlib_and_on_cached_kernels_no_casadi(tmp_path):
    argv = ["run", "case1", "--variant", "unknown", "--jobs", "1", "--set", "duration=0.1",
            "--no-figures", "--out", tmp_path / "run"]
    _imported_by(argv)  # the kernels compiled and cached, if they were not
    code, loaded, _ = _imported_by(argv)
    assert code == "0" and loaded == {"numpy", "pydrake"}
    # Redrawing its figures needs Matplotlib, not Drake.
    code, loaded, _ = _imported_by(["plot", tmp_path / "run"])
    assert code == "0" and loaded == {"numpy", "matplotlib"}
    assert (tmp_path / "run" / "angle_error.png").is_file()
    # A bad --set is reported while the scenario is read, before anything is simulated.
    code, loaded, err = _imported_by(["run", "case1", "--set", "dt=1"])
    assert code == "2" and "dt: unknown key" in err and loaded <= {"numpy", "pydrake"}


@pytest.mark.slow
def test_plot_redraws_the_figures_from_the_saved_files(previous_run, capsys):
    out, _ = previous_run
    for figure in out.glob("*.png"):
        figure.unlink()
    code, printed, _ = run(capsys, "plot", out)
    assert code == 0
    assert (out / "angle_error.png").is_file() and (out / "torque.png").is_file()
    assert "angle_error.png" in printed


def test_plot_and_animate_of_a_folder_that_is_not_a_run_exit_2(tmp_path, capsys):
    for command in ("plot", "animate"):
        code, _, err = run(capsys, command, tmp_path)
        assert code == 2 and err.startswith("error: ") and "timeseries.npz" in err


@pytest.mark.slow
def test_animate_writes_a_gif_of_the_chosen_variant(previous_run, capsys):
    pytest.importorskip("limb_mpc.diagrams.animation")
    out, _ = previous_run
    gif = out / "known.gif"
    code, printed, _ = run(capsys, "animate", out, "--variant", "known", "--out", gif,
                           "--fps", "10")
    assert code == 0 and gif.is_file() and gif.read_bytes()[:3] == b"GIF"
    code, _, err = run(capsys, "animate", out, "--variant", "knwon")
    assert code == 2 and "no variant named 'knwon'" in err


def test_help_exits_0(capsys):
    assert main(["--help"]) == 0
    assert "run" in capsys.readouterr().out


def test_list_into_a_reader_that_has_gone_is_not_an_internal_error():
    """`limb-mpc list | head -1`: the pipe closes before the listing is written. Output to a
    pipe is block-buffered (unless PYTHONUNBUFFERED is set, as it may be where tests run), so
    the write fails only when it is flushed."""
    buffered = {name: value for name, value in os.environ.items() if name != "PYTHONUNBUFFERED"}
    reader_gone = subprocess.Popen([sys.executable, "-m", "limb_mpc.cli", "list"],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=buffered)
    reader_gone.stdout.close()
    _, stderr = reader_gone.communicate(timeout=120)
    assert reader_gone.returncode == 0
    assert b"internal error" not in stderr and b"Traceback" not in stderr


@pytest.mark.parametrize("argument, expected", [
    ("duration=", "--set duration=: duration: must be a number, not null, got null"),
    ("controller.dt=-0.05", "--set controller.dt=-0.05: controller.dt: must be > 0 s, got -0.05"),
    ("disturbances[0].link=3", "--set disturbances[0].link=3: disturbances[0].distance: must be "
                               "0..0.1717 m (|a_3|, the DH length of link 3), got 0.29827"),
    ("controller.windw_steps=3", "--set controller.windw_steps=3: controller.windw_steps: "
                                 "unknown key (did you mean 'window_steps'?), got 3"),
])
def test_a_bad_set_is_named_by_the_set_argument_as_typed(argument, expected, tmp_path, capsys):
    code, out, err = run(capsys, "run", "case1", "--set", argument, "--out", tmp_path / "out")
    assert code == 2 and out == ""
    assert err == f"error: {expected}\n"
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_set_of_an_index_into_the_default_arm_reaches_the_run(tmp_path, capsys):
    out = tmp_path / "heavy"
    code, _, err = run(capsys, "run", "case1", *SHORT, "--set", "arm.mass[0]=3.5", "--variant",
                       "known", "--jobs", "1", "--out", out)
    assert code == 0, err
    from limb_mpc.scenarios.yaml_io import read_scenario_file

    written = read_scenario_file(out / "scenario.yaml")
    assert written["arm"]["mass"] == [3.5, 0.6, 0.1]
    assert written["arm"]["preset"] == "upper_limb_50th"
    assert "arm.mass[0]=3.5" in (out / "scenario.yaml").read_text().splitlines()[0]


def test_schema_lists_every_scenario_key(capsys):
    code, out, _ = run(capsys, "schema")
    assert code == 0
    for key in ("`duration`", "`arm.preset`", "`controller.window_steps`",
                "`disturbances[i].kind`", "`simulator.integration_scheme`"):
        assert key in out
