"""Sweeps that stay whole: a huge grid refused from its lengths, validation per value rather than
per point, nothing written before the engine is reached, every bad scheduler address exit 2, one
sweep per folder, damaged records run again, environment failures not recorded as results, and
``--out`` checked as ``run --out`` is."""

import fcntl
import json
import os

import pytest

import limb_mpc.scenarios.sweep_spec as sweep_spec
from limb_mpc.cli import main
from limb_mpc.diagrams import runner, sweep_engines
from limb_mpc.diagrams.sweep import (LOCK_FILE, POINTS_FOLDER, TIMING_COLUMNS,
                                      SweepEnvironmentError, read_results, run_sweep)
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.sweep_spec import read_sweep, sweep_points

# Two points by two variants of 0.3 s: four short runs.
FOUR = """\
base: case1
grid:
  disturbances[0].magnitude: [2.0, 8.0]
  duration: [0.3]
variants: [unknown, known]
"""


def _spec(tmp_path, text=FOUR, name="sweep.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _untimed(rows):
    return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in rows]


def _sweep(capsys, *argv) -> tuple[int, str]:
    code = main(["sweep", *map(str, argv)])
    return code, capsys.readouterr().err


def test_a_huge_grid_is_refused_from_its_lengths_before_any_point_is_built(tmp_path,
                                                                            monkeypatch):
    def refuse(*args):
        raise AssertionError("the grid was built")

    monkeypatch.setattr(sweep_spec.itertools, "product", refuse)
    keys = "".join(f"  controller.w{i}: [{', '.join(['[1.0]'] * 100)}]\n" for i in (1, 2, 3))
    ten_million = f"base: case1\ngrid:\n{keys}  disturbances[0].magnitude: {list(range(10))}\n"
    with pytest.raises(ScenarioError, match=r"sweep.yaml: grid: 10000000 points, more than the "
                                            r"1000000 a sweep may have"):
        read_sweep(_spec(tmp_path, ten_million))


@pytest.mark.slow
def test_100000_random_points_are_validated_by_a_few_checks_per_key(tmp_path, monkeypatch):
    checks = []
    real = sweep_spec.load_and_validate

    def counting(*args, **kwargs):
        checks.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(sweep_spec, "load_and_validate", counting)
    points = sweep_points(read_sweep(_spec(tmp_path, """\
base: case1
grid:
  duration: [0.3, 0.4]
random:
  samples: 50000
  seed: 1
  keys:
    disturbances[0].magnitude: {uniform: [1.0, 20.0]}
    disturbances[0].link: {choice: [1, 2]}
    disturbances[0].distance: {normal: [0.1, 0.01]}
variants: [unknown]
""")))
    assert len(points) == 100_000
    # Each grid value and choice once, the smallest and largest draw of the other two.
    assert len(checks) == 2 + 2 + 2 + 2
    assert len({p.point_id for p in points}) == 100_000


def test_values_that_clash_fail_their_point_naming_it_and_the_others_run(tmp_path):
    # Each value is valid alone (on the first point), but 0.29 m is past the end of link 3.
    spec = _spec(tmp_path, """\
base: case1
grid:
  disturbances[0].distance: [0.1, 0.29]
  disturbances[0].link: [1, 3]
  duration: [0.3]
variants: [unknown]
""")
    summary = run_sweep(spec, tmp_path / "out")
    assert (summary.ran, summary.failed) == (4, 1)
    rows = read_results(tmp_path / "out")
    assert [row["status"] for row in rows] == ["ok", "ok", "ok", "failed"]
    assert rows[3]["error"].startswith(
        f"ScenarioError: {spec}: point 3: disturbances[0].link=3 (with --set "
        "disturbances[0].distance=0.29): disturbances[0].distance: must")


@pytest.mark.parametrize("address, problem", [
    ("tcp://127.0.0.1:1", "cannot reach tcp://127.0.0.1:1"),
    ("tcp://[::1", "not an address HOST:PORT (Invalid IPv6 URL)"),
    ("tls://127.0.0.1:8786", "a tls:// address needs Dask's TLS settings"),
    ("local:1000", "local:N: at most"),
    ("tcp://host", "must be tcp://HOST:PORT"),
])
@pytest.mark.slow
def test_every_bad_scheduler_is_exit_2_with_nothing_written(tmp_path, capsys, monkeypatch,
                                                            address, problem):
    pytest.importorskip("dask.distributed")
    monkeypatch.setattr(sweep_engines, "CONNECT_TIMEOUT", "1s")
    for variable in [v for v in os.environ if v.startswith("DASK_")]:
        monkeypatch.delenv(variable)
    out = tmp_path / "out"
    code, err = _sweep(capsys, _spec(tmp_path), "--out", out, "--scheduler", address)
    assert code == 2
    assert err.startswith("error: --scheduler: ") and problem in err
    assert err.count("\n") == 1
    assert not out.exists()


def test_a_second_sweep_into_a_folder_in_use_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    with open(out / LOCK_FILE, "w") as lock:  # another sweep's lock, held
        fcntl.flock(lock, fcntl.LOCK_EX)
        lock.write("12345\n")
        lock.flush()
        code, err = _sweep(capsys, _spec(tmp_path), "--out", out, "--jobs", "1")
    assert code == 2
    assert "another limb-mpc sweep is running into this folder (pid 12345)" in err
    assert sorted(p.name for p in out.iterdir()) == [LOCK_FILE]


def test_a_folder_that_holds_another_sweep_is_refused_and_left_alone(tmp_path, capsys):
    out = tmp_path / "out"
    first = _spec(tmp_path, FOUR.replace("[2.0, 8.0]", "[2.0]").replace("known]", "known]\n"))
    assert _sweep(capsys, first, "--out", out, "--jobs", "1")[0] == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    code, err = _sweep(capsys, _spec(tmp_path, name="other.yaml"), "--out", out, "--jobs", "1")
    assert code == 2
    assert f"{out}: --out: holds another sweep" in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    # The same sweep again, or its resolved copy in the folder, resumes.
    assert _sweep(capsys, out / "sweep.yaml", "--out", out, "--jobs", "1")[0] == 0


@pytest.mark.slow
def test_damaged_records_are_run_again_and_said_so(tmp_path, capsys):
    spec, out = _spec(tmp_path), tmp_path / "out"
    assert _sweep(capsys, spec, "--out", out, "--jobs", "1")[0] == 0
    before = read_results(out)
    records = sorted((out / POINTS_FOLDER).iterdir())
    assert len(records) == 4
    records[0].write_text(records[0].read_text()[:40])  # cut short
    records[1].write_text("")
    records[2].write_text("{}\n")
    records[3].write_text("[1, 2]\n")
    code, err = _sweep(capsys, spec, "--out", out, "--jobs", "1")
    assert code == 0
    assert err.count("damaged record") == 4
    assert "(cut short or not JSON)" in err and "(empty)" in err and "(not a record" in err
    assert "0 skipped (done before), 4 ran (4 of them again, their records damaged)" in err
    assert _untimed(read_results(out)) == _untimed(before)
    assert all(isinstance(json.loads(p.read_text()), dict) for p in records)


def test_runs_that_all_fail_alike_stop_the_sweep_and_are_not_recorded(tmp_path, capsys,
                                                                     monkeypatch):
    def broken(loop, name="", **options):
        raise OSError("libkernel.so: cannot open shared object file")

    monkeypatch.setattr(runner, "simulate_loop", broken)
    spec, out = _spec(tmp_path), tmp_path / "out"
    with pytest.raises(SweepEnvironmentError, match="every one of the first 4 runs failed the "
                                                    "same way.*OSError: libkernel.so"):
        run_sweep(spec, out)
    assert list((out / POINTS_FOLDER).iterdir()) == []
    assert read_results(out) == []
    code, err = _sweep(capsys, spec, "--out", out, "--jobs", "1")
    assert code == 2 and err.startswith(f"error: {out}: every one of the first 4 runs")
    monkeypatch.undo()  # the environment fixed: the same command runs them
    assert run_sweep(spec, out).ran == 4


def test_runs_that_fail_differently_are_recorded(tmp_path, monkeypatch):
    def broken(loop, name="", **options):
        raise RuntimeError(f"a solver crashed at {loop.disturbances[0].magnitude} N")

    monkeypatch.setattr(runner, "simulate_loop", broken)
    summary = run_sweep(_spec(tmp_path), tmp_path / "out")
    assert (summary.ran, summary.failed) == (4, 4)


@pytest.mark.parametrize("make, problem", [
    (lambda tmp: [(tmp / "file").write_text("x"), tmp / "file" / "out"][1],
     "which is a file"),
    (lambda tmp: (tmp / "loop").symlink_to(tmp / "loop") or tmp / "loop",
     "is a loop of symbolic links"),
    (lambda tmp: (tmp / "loop").symlink_to(tmp / "loop") or tmp / "loop" / "out",
     "is a loop of symbolic links"),
    (lambda tmp: "/sys/limb-mpc-test/out", "cannot write in /sys"),
])
@pytest.mark.parametrize("command", ["sweep", "run"])
def test_bad_out_paths_are_refused_by_sweep_and_run_alike(tmp_path, capsys, make, problem,
                                                          command):
    out = make(tmp_path)
    first = [_spec(tmp_path)] if command == "sweep" else ["case1", "--set", "duration=0.2"]
    code = main([command, *map(str, first), "--out", str(out), "--jobs", "1"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("error: ") and problem in err and err.count("\n") == 1


def test_a_sweep_out_through_a_dangling_link_makes_the_folder_it_points_at(tmp_path, capsys):
    link, target = tmp_path / "link", tmp_path / "target"
    link.symlink_to(target, target_is_directory=True)
    spec = _spec(tmp_path, FOUR.replace("[2.0, 8.0]", "[2.0]").replace("unknown, known",
                                                                      "unknown"))
    assert _sweep(capsys, spec, "--out", link, "--jobs", "1")[0] == 0
    assert (target / "results.csv").is_file() and link.is_symlink()
