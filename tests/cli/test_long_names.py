"""Output names near the file-name limit (255 bytes): a longer one is refused before anything
runs, naming the option; any legal one works, the temporary names beside it being shortened to
fit."""

import pytest

from tests.cli.test_cli import run
from tests.synthetic_runs import make_run_folder

QUICK = ["--variant", "known", "--set", "duration=0.05", "--jobs", "1", "--no-figures"]


@pytest.mark.parametrize("command", [["run", "case1", *QUICK], ["sweep", "push_magnitude"]])
def test_an_out_past_the_file_name_limit_is_refused_before_anything_runs(tmp_path, capsys,
                                                                       command):
    out = tmp_path / ("a" * 300)
    code, stdout, err = run(capsys, *command, "--out", out)
    assert code == 2 and stdout == ""
    assert err.startswith(f"error: --out: {'a' * 40}... is 300 bytes long, past the 255 bytes a "
                          f"file name can have; choose a shorter name, got ")


def test_a_legal_name_of_250_characters_is_a_run_folder(tmp_path, capsys):
    out = tmp_path / ("b" * 250)
    code, stdout, err = run(capsys, "run", "case1", *QUICK, "--out", out)
    assert code == 0, err
    assert (out / "metrics.json").is_file()


@pytest.mark.parametrize("option, suffix", [("--out", ".gif"), ("--html", ".html")])
def test_animate_into_a_long_legal_name_and_past_the_limit(tmp_path, capsys, option, suffix):
    if option == "--html":
        pytest.importorskip("plotly", reason="the replay needs limb-mpc[viewer] (plotly)")
    folder = make_run_folder(tmp_path / "run", variant_names=("known",), duration=0.2)
    legal = tmp_path / ("d" * (255 - len(suffix)) + suffix)
    code, stdout, err = run(capsys, "animate", folder, option, legal, "--fps", "5")
    assert code == 0, err
    assert legal.is_file()
    too_long = tmp_path / ("d" * 256 + suffix)
    code, stdout, err = run(capsys, "animate", folder, option, too_long, "--fps", "5")
    assert code == 2
    assert err.startswith(f"error: {option}: {'d' * 40}... is {256 + len(suffix)} bytes long")


def test_the_default_animation_folder_of_a_long_run_name_fits(tmp_path, capsys):
    folder = make_run_folder(tmp_path / ("r" * 250), variant_names=("known",), duration=0.2)
    code, stdout, err = run(capsys, "animate", folder, "--fps", "5")
    assert code == 0, err
    assert stdout.strip().endswith(".animations/known.gif")
