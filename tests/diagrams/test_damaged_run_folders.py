"""Specification of damaged run folders: ``plot`` and ``animate`` of a folder whose files are
truncated, not what they claim, hold pickled objects, or lack or shorten an array end with one
line naming the file and what is wrong (exit 2), as does ``animate --out`` that cannot be
written; ``load_run`` raises the same message as a RunFolderError (a ValueError). And a
scenario path that is not a regular file but reads as empty (``/dev/null``) says so.
"""

import json

import numpy as np
import pytest

from limb_mpc.diagrams.animation import animate_run
from limb_mpc.diagrams.run_folder import (METRICS_FILE, SCENARIO_FILE, TIMESERIES_FILE,
                                          MissingRunFile, RunFolderError, load_run)
from limb_mpc.cli import main
from tests.synthetic_runs import make_run_folder


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    return make_run_folder(tmp_path_factory.mktemp("good") / "run", ("known",), duration=0.3)


@pytest.fixture
def damaged(good_run, tmp_path):
    """A copy of a good run folder, to damage."""
    import shutil

    folder = tmp_path / "run"
    shutil.copytree(good_run, folder)
    return folder


def _arrays(folder) -> dict:
    with np.load(folder / TIMESERIES_FILE) as saved:
        return dict(saved)


def _truncate(path, keep: float = 0.5):
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * keep)])


def _flip_a_byte_inside(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF
    path.write_bytes(bytes(data))


DAMAGES = {
    "truncated npz": (lambda f: _truncate(f / TIMESERIES_FILE),
                      f"{TIMESERIES_FILE}: cannot be read as a numpy .npz archive, truncated or "
                      f"damaged (File is not a zip file); rerun the scenario"),
    "empty npz": (lambda f: (f / TIMESERIES_FILE).write_bytes(b""),
                  f"{TIMESERIES_FILE}: cannot be read as a numpy .npz archive, truncated or "
                  f"damaged (No data left in file); rerun the scenario"),
    "text as npz": (lambda f: (f / TIMESERIES_FILE).write_text("hello\n"),
                    f"{TIMESERIES_FILE}: cannot be read as a numpy .npz archive, truncated or "
                    f"damaged (not a zip file); rerun the scenario"),
    "pickled objects": (lambda f: np.savez(f / TIMESERIES_FILE, **{
        **_arrays(f), "known/t": np.array([{"t": 0.0}], dtype=object)}),
        f"{TIMESERIES_FILE}: known/t: holds pickled Python objects, which are never loaded (a "
        f"run saves numbers and text only)"),
    "short array": (lambda f: np.savez(f / TIMESERIES_FILE, **{
        **_arrays(f), "known/q": _arrays(f)["known/q"][:-5]}),
        f"{TIMESERIES_FILE}: known/q: must have shape (N = 31, n = 3), got (26, 3); the folder "
        f"is damaged, rerun the scenario"),
    "missing array": (lambda f: np.savez(f / TIMESERIES_FILE, **{
        key: value for key, value in _arrays(f).items() if key != "known/tau"}),
        f"{TIMESERIES_FILE}: variant known: missing arrays tau"),
    "no variants": (lambda f: np.savez(f / TIMESERIES_FILE, t=np.zeros(3)),
                    f"{TIMESERIES_FILE}: holds no variant arrays (names like known/q)"),
    "truncated metrics": (lambda f: _truncate(f / METRICS_FILE, 0.3),
                          f"{METRICS_FILE}: not valid JSON, truncated or damaged ("),
    "metrics not an object": (lambda f: (f / METRICS_FILE).write_text("[1, 2]\n"),
                              f"{METRICS_FILE}: must hold a JSON object of the run's metrics, "
                              f"got list"),
    "truncated scenario": (lambda f: (f / SCENARIO_FILE).write_text("arm: {preset: [\n"),
                           f"{SCENARIO_FILE}: not valid YAML, truncated or damaged ("),
    "empty scenario": (lambda f: (f / SCENARIO_FILE).write_text("# nothing\n"),
                       f"{SCENARIO_FILE}: must hold the resolved scenario, a YAML mapping, got "
                       f"nothing (the file is empty or truncated)"),
}


@pytest.mark.parametrize("damage", DAMAGES)
@pytest.mark.parametrize("command", ["plot", "animate"])
def test_a_damaged_run_folder_is_one_line_naming_the_file(damage, command, damaged, capsys):
    do_damage, message = DAMAGES[damage]
    do_damage(damaged)
    code = main([command, str(damaged)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith(f"error: {damaged}/{message}") and err.count("\n") == 1, err
    assert not (damaged.parent / "run.animations").exists()


def test_load_run_raises_the_same_message(damaged):
    _truncate(damaged / TIMESERIES_FILE)
    with pytest.raises(RunFolderError, match=r"timeseries.npz: cannot be read as a numpy"):
        load_run(damaged)


def test_a_missing_timeseries_is_a_file_not_found_error_too(tmp_path):
    with pytest.raises(MissingRunFile) as error:
        load_run(tmp_path)
    assert isinstance(error.value, FileNotFoundError) and isinstance(error.value, ValueError)
    assert str(error.value) == (f"{tmp_path / TIMESERIES_FILE}: missing, so {tmp_path} is not a "
                                f"run folder (a run writes it with metrics.json and "
                                f"scenario.yaml)")


@pytest.mark.parametrize("out, message", [
    ("{tmp}", "{tmp}: is a folder; the animation is written to a file (a path ending .gif)"),
    ("{tmp}/missing/arm.gif", "{tmp}/missing/arm.gif: its folder {tmp}/missing does not exist"),
    ("{tmp}/metrics.json/arm.gif",
     "{tmp}/metrics.json/arm.gif: its folder {tmp}/metrics.json is not a folder"),
    ("{tmp}/arm.png", "{tmp}/arm.png: must end .gif (the animation is a GIF), got .png"),
])
def test_an_animation_output_that_cannot_be_written_is_refused_before_drawing(out, message,
                                                                             good_run,
                                                                             tmp_path, capsys):
    (tmp_path / "metrics.json").write_text("{}")
    code = main(["animate", str(good_run), "--out", out.format(tmp=tmp_path)])
    assert code == 2
    assert capsys.readouterr().err == f"error: {message.format(tmp=tmp_path)}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_a_failed_animation_leaves_the_previous_file_and_no_partial_one(good_run, tmp_path,
                                                                       monkeypatch):
    out = tmp_path / "arm.gif"
    out.write_bytes(b"previous")

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("matplotlib.animation.PillowWriter.finish", full_disk)
    with pytest.raises(RunFolderError, match=f"{out}: cannot write the animation: No space"):
        animate_run(good_run, out=out, fps=10)
    assert out.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["arm.gif"]


def test_dev_null_as_a_scenario_is_empty_not_missing(capsys):
    code = main(["run", "/dev/null"])
    assert code == 2
    assert capsys.readouterr().err == "error: /dev/null: empty scenario file, got no YAML mapping\n"


def test_an_intact_folder_still_loads(good_run):
    saved = load_run(good_run)
    assert list(saved.variants) == ["known"]
    assert json.loads((good_run / METRICS_FILE).read_text()) == saved.metrics


def test_a_resolved_arm_that_is_no_arm_is_named_with_its_file(damaged, capsys):
    (damaged / SCENARIO_FILE).write_text("arm: {preset: upper_limb_50th, a: [1, 2]}\n")
    code = main(["animate", str(damaged)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"error: {damaged / SCENARIO_FILE}: arm: must spell out every field "
                          f"of the arm, missing "), err
