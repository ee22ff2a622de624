"""Sweeps: the points a sweep file expands to, their validation, the records a sweep leaves,
resuming, and the same results on every engine (this process, a local pool, a Dask cluster)."""

import csv

import pytest

from limb_mpc.diagrams.run_folder import load_run
from limb_mpc.cli import main
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.diagrams.sweep import (POINTS_FOLDER, RESULTS_FILE, RUNS_FOLDER, SWEEP_FILE,
                                      TIMING_COLUMNS, read_results, run_sweep)
from limb_mpc.scenarios import bundled_sweeps
from limb_mpc.scenarios.sweep_spec import read_sweep, sweep_points

# Short runs: the push of case1 starts at 0.4 s, so 0.5 s runs see it act for 0.1 s.
SHORT = """\
base: case1
grid:
  disturbances[0].magnitude: [2.0, 8.0]
  duration: [0.5]
variants: [unknown, known]
"""


def _spec(tmp_path, text=SHORT, name="sweep.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _untimed(rows):
    return [{key: value for key, value in row.items() if key not in TIMING_COLUMNS}
            for row in rows]


def test_grid_is_crossed_with_the_first_key_slowest(tmp_path):
    spec = read_sweep(_spec(tmp_path, """\
base: case1
grid:
  disturbances[0].magnitude: [1.0, 2.0, 3.0]
  controller.window_steps: [1, 2]
  duration: [0.3]
"""))
    points = sweep_points(spec)
    assert [(p.values["disturbances[0].magnitude"], p.values["controller.window_steps"])
            for p in points] == [(1.0, 1), (1.0, 2), (2.0, 1), (2.0, 2), (3.0, 1), (3.0, 2)]
    assert len({p.point_id for p in points}) == 6  # distinct scenarios, distinct ids
    assert points[0].variants == ["unknown", "measured", "known", "estimated"]
    assert points[3].resolve("unknown").controller.window_steps == 2


RANDOM = """\
base: case1
grid:
  duration: [0.3]
random:
  samples: 6
  seed: {seed}
  keys:
    disturbances[0].link: {{choice: [1, 2, 3]}}
    disturbances[0].distance: {{uniform: [0.02, 0.17]}}
    disturbances[0].direction_deg: {{normal: [90.0, 5.0]}}
variants: [unknown]
"""


def test_random_samples_depend_on_the_seed_alone(tmp_path):
    def values(seed, name):
        points = sweep_points(read_sweep(_spec(tmp_path, RANDOM.format(seed=seed), name)))
        return [p.values for p in points]

    first, again, other = values(7, "a.yaml"), values(7, "b.yaml"), values(8, "c.yaml")
    assert first == again
    assert first != other
    assert all(v["disturbances[0].link"] in (1, 2, 3) for v in first)
    assert all(0.02 <= v["disturbances[0].distance"] <= 0.17 for v in first)
    assert len({v["disturbances[0].distance"] for v in first}) == 6


def test_a_bad_point_is_refused_naming_the_point_and_key_before_anything_runs(tmp_path, capsys):
    spec = _spec(tmp_path, SHORT.replace("duration: [0.5]", "disturbances[0].link: [1, 2]"))
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    error = capsys.readouterr().err
    assert error.startswith(f"error: {spec}: point 1: disturbances[0].link=2: "
                            "disturbances[0].distance: must be")
    assert error.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize("text, problem", [
    ("base: case1\ngrid: {duration: 0.3}\n", "grid.duration: must be a non-empty list"),
    ("base: case1\ngird: {duration: [0.3]}\n", "gird: unknown key"),
    ("base: case1\nrandom: {samples: 2, keys: {duration: {beta: [1, 2]}}}\n",
     "random.keys.duration: must be one of"),
    ("base: case1\nrandom: {samples: 2, keys: {duration: {uniform: [2, 1]}}}\n",
     "random.keys.duration.uniform: must be [lo, hi]"),
    ("base: case1\ngrid: {controller.windw: [1]}\n", "controller.windw: unknown key"),
    ("base: case1\ngrid: {duration: [0.3]}\nvariants: [nope]\n", "no variant named 'nope'"),
])
def test_a_bad_sweep_file_is_one_line_naming_the_key(tmp_path, text, problem):
    with pytest.raises(ScenarioError, match=problem.replace("[", r"\[").replace(".", r"\.")):
        sweep_points(read_sweep(_spec(tmp_path, text)))


def test_a_failing_point_is_recorded_and_the_others_go_on(tmp_path, monkeypatch):
    from limb_mpc.diagrams import runner

    real = runner.simulate_loop

    def simulate(loop, name="", **options):
        if loop.disturbances[0].magnitude == 8.0 and name == "known":
            raise RuntimeError("a solver crashed")
        return real(loop, name, **options)

    monkeypatch.setattr(runner, "simulate_loop", simulate)
    summary = run_sweep(_spec(tmp_path), tmp_path / "out")
    assert (summary.ran, summary.failed, summary.lost) == (4, 1, 0)
    rows = read_results(tmp_path / "out")
    assert [(r["index"], r["variant"], r["status"]) for r in rows] == [
        ("0", "unknown", "ok"), ("0", "known", "ok"), ("1", "unknown", "ok"),
        ("1", "known", "failed")]
    assert rows[3]["error"] == "RuntimeError: a solver crashed"
    assert rows[3]["rms_angle_error_j1"] == ""
    assert float(rows[2]["rms_angle_error_j1"]) > 0
    assert rows[2]["disturbances[0].magnitude"] == "8.0"


@pytest.mark.slow
def test_a_rerun_resumes_skipping_the_recorded_points(tmp_path, capsys):
    spec, out = _spec(tmp_path), tmp_path / "out"
    first = run_sweep(spec, out)
    assert (first.skipped, first.ran) == (0, 4)
    before = read_results(out)
    records = sorted((out / POINTS_FOLDER).iterdir())
    records[0].unlink()
    assert main(["sweep", str(spec), "--out", str(out), "--jobs", "1"]) == 0
    assert "3 skipped (done before), 1 ran" in capsys.readouterr().err
    assert _untimed(read_results(out)) == _untimed(before)
    again = run_sweep(spec, out)
    assert (again.skipped, again.ran) == (4, 0)


@pytest.mark.slow
def test_an_interrupted_sweep_keeps_its_finished_points_and_resumes(tmp_path):
    spec, out = _spec(tmp_path), tmp_path / "out"

    def stop_after_two(done, total, failed, record):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, progress=stop_after_two)
    assert len(read_results(out)) == 2  # written on the way out
    resumed = run_sweep(spec, out)
    assert (resumed.skipped, resumed.ran) == (2, 2)
    fresh = tmp_path / "fresh"
    run_sweep(spec, fresh)
    assert _untimed(read_results(out)) == _untimed(read_results(fresh))


def test_the_cli_says_how_many_it_skipped(tmp_path, capsys):
    spec, out = _spec(tmp_path), tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--jobs", "1", "--keep-runs"]) == 0
    capsys.readouterr()
    assert main(["sweep", str(spec), "--out", str(out), "--jobs", "1"]) == 0
    assert "4 skipped" in capsys.readouterr().err
    assert (out / SWEEP_FILE).is_file()
    resolved = read_sweep(out / SWEEP_FILE)
    assert resolved.variants == ["unknown", "known"]
    kept = sorted((out / RUNS_FOLDER).iterdir())
    assert len(kept) == 4
    saved = load_run(kept[0])
    assert list(saved.variants) == [kept[0].name.split("-", 1)[1]]


def test_a_folder_that_is_no_sweep_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "precious.txt").write_text("keep")
    with pytest.raises(ScenarioError, match="not a limb-mpc sweep folder"):
        run_sweep(_spec(tmp_path), out)


@pytest.mark.slow
@pytest.mark.dask
def test_the_same_sweep_gives_the_same_results_on_every_engine(tmp_path, monkeypatch):
    import tempfile

    pytest.importorskip("dask.distributed")
    spec = _spec(tmp_path)
    run_sweep(spec, tmp_path / "serial", jobs=1)
    run_sweep(spec, tmp_path / "pool", jobs=2)
    scratch = tmp_path / "tmp"  # Dask's scratch space (lock files) goes here, and is removed
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    monkeypatch.setenv("TMPDIR", str(scratch))
    run_sweep(spec, tmp_path / "dask", scheduler="local:2")
    assert list(scratch.iterdir()) == []
    serial = read_results(tmp_path / "serial")
    assert len(serial) == 4 and all(row["status"] == "ok" for row in serial)
    with open(tmp_path / "dask" / RESULTS_FILE, newline="") as stream:
        header = next(csv.reader(stream))
    assert header == list(serial[0])
    assert _untimed(read_results(tmp_path / "pool")) == _untimed(serial)
    assert _untimed(read_results(tmp_path / "dask")) == _untimed(serial)


def test_a_scheduler_without_dask_is_a_clear_error(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    monkeypatch.setitem(sys.modules, "dask", None)
    with pytest.raises(ScenarioError, match=r"--scheduler: needs Dask.*limb-mpc\[cluster\]"):
        run_sweep(_spec(tmp_path), tmp_path / "out", scheduler="local:2")
    assert not (tmp_path / "out").exists()


def test_bad_scheduler_addresses_are_refused(tmp_path):
    for address in ("local:0", "local:x", "http://a:1", "tcp://"):
        with pytest.raises(ScenarioError, match="--scheduler"):
            run_sweep(_spec(tmp_path), tmp_path / "out", scheduler=address)


@pytest.mark.slow
def test_the_bundled_sweeps_validate():
    assert set(bundled_sweeps()) >= {"push_magnitude", "window_weights", "population"}
    for name in bundled_sweeps():
        points = sweep_points(read_sweep(name))
        assert points and len({p.point_id for p in points}) == len(points)


@pytest.mark.slow
def test_plot_on_a_sweep_folder_draws_each_metric_against_each_key(tmp_path, capsys):
    spec = _spec(tmp_path, """\
base: case1
grid:
  disturbances[0].magnitude: [2.0, 8.0]
  controller.window_steps: [1, 2]
  duration: [0.5]
variants: [unknown]
""")
    out = tmp_path / "out"
    run_sweep(spec, out)
    assert main(["plot", str(out)]) == 0
    drawn = capsys.readouterr().out.split()
    assert str(out / "sweep_integral_sq_torque.png") in drawn
    assert str(out / "sweep_integral_sq_torque_map.png") in drawn  # two grid keys
    assert str(out / "sweep_duration.png") not in drawn  # one value: not varied
    assert all((out / name).stat().st_size > 0 for name in drawn)
