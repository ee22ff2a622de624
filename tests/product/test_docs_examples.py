"""The notebook-style examples of docs/examples/ run as a user runs them, each in a fresh
folder, writing only under its ``runs/``."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "docs" / "examples").glob("*.py"))

pytest.importorskip("pandas", reason="the examples read runs as tables (limb-mpc[analysis])")


def test_there_are_examples():
    assert [path.name for path in EXAMPLES] == ["case1_figure9.py"]


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda path: path.stem)
def test_the_example_runs_and_writes_only_under_runs(example, tmp_path):
    text = example.read_text(encoding="utf-8")
    assert text.count("# %%") >= 3  # cells, as an editor or jupytext splits them
    done = subprocess.run([sys.executable, str(example)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600, env={**os.environ, "MPLBACKEND": "Agg"})
    assert done.returncode == 0, done.stderr
    assert [path.name for path in tmp_path.iterdir()] == ["runs"]
    figure = tmp_path / "runs" / "examples" / "case1_figure9.png"
    assert figure.stat().st_size > 10_000
    assert "rms_angle_error_j1" in done.stdout
