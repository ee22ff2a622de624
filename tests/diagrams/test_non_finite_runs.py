"""A run folder whose arrays hold infinities or NaN (a run that diverged ends so): ``limb-mpc
plot``, ``animate`` and ``animate --html`` draw each variant up to its last finite sample and
say where they stopped, naming the file and the array; a variant with nothing finite is
refused on one line naming them."""

import numpy as np
import pytest

from limb_mpc.cli import main
from limb_mpc.diagrams.run_folder import TIMESERIES_FILE
from tests.synthetic_runs import make_run_folder


def _spoil(folder, array, first, value=np.nan, variant="known"):
    """Set ``variant/array`` to ``value`` from sample ``first`` on."""
    path = folder / TIMESERIES_FILE
    with np.load(path) as saved:
        arrays = {key: saved[key] for key in saved.files}
    spoiled = np.array(arrays[f"{variant}/{array}"], dtype=float)
    spoiled[first:] = value
    arrays[f"{variant}/{array}"] = spoiled
    np.savez(path, **arrays)
    return path, float(arrays[f"{variant}/t"][first]) if first < len(spoiled) else None


def _folder(tmp_path):
    return make_run_folder(tmp_path / "run", variant_names=("known",), duration=0.5)


@pytest.mark.slow
@pytest.mark.parametrize("array, value", [("q", np.nan), ("tau", np.inf), ("v", -np.inf)])
def test_plot_draws_up_to_the_first_sample_that_is_not_finite(tmp_path, capsys, array, value):
    folder = _folder(tmp_path)
    path, t = _spoil(folder, array, 40, value)
    assert main(["plot", str(folder)]) == 0
    captured = capsys.readouterr()
    assert f"warning: {path}: known/{array}: not finite from t = {t:.6g} s on (sample 41 of " \
           in captured.err
    assert "internal error" not in captured.err
    assert (folder / "angle_error.png").is_file()


@pytest.mark.slow
def test_animate_draws_up_to_the_first_sample_that_is_not_finite(tmp_path, capsys):
    folder = _folder(tmp_path)
    path, t = _spoil(folder, "q", 45)
    out = tmp_path / "known.gif"
    assert main(["animate", str(folder), "--out", str(out), "--fps", "5"]) == 0
    assert f"warning: {path}: known/q: not finite from t = {t:.6g} s" in capsys.readouterr().err
    assert out.stat().st_size > 0


def test_the_html_replay_says_the_same(tmp_path, capsys):
    pytest.importorskip("plotly", reason="the replay needs limb-mpc[viewer] (plotly)")
    folder = _folder(tmp_path)
    path, t = _spoil(folder, "force", 30, np.inf)
    out = tmp_path / "replay.html"
    assert main(["animate", str(folder), "--html", str(out), "--fps", "5"]) == 0
    assert f"warning: {path}: known/force: not finite from t = {t:.6g} s" in \
        capsys.readouterr().err
    assert out.is_file()


@pytest.mark.parametrize("command", [["plot"], ["animate", "--fps", "5"]])
def test_a_variant_with_nothing_finite_is_one_line_naming_the_file_and_array(tmp_path, capsys,
                                                                            command):
    folder = _folder(tmp_path)
    path, _ = _spoil(folder, "q", 0)
    assert main([command[0], str(folder), *command[1:]]) == 2
    assert capsys.readouterr().err == (f"error: {path}: known/q: not finite from its first "
                                       f"sample on, so there is nothing to draw; the run "
                                       f"diverged at once or the folder is damaged\n")
