"""The output streams of ``limb-mpc run`` and ``sweep``: progress, warnings and the table are
optional, so a standard error or output that is closed, full or a pipe whose reader has gone
never takes a run or a sweep down. The run completes and writes its folder; the exit code says
what happened (3: written, but the report could not be printed)."""

import os
import subprocess
import sys

import pytest

from limb_mpc.diagrams.progress import OptionalStream, ProgressBoard
from limb_mpc.diagrams.run_folder import load_run
from limb_mpc.diagrams.sweep import read_results

QUICK = ["--variant", "unknown", "--set", "duration=0.05", "--jobs", "1", "--no-figures"]
TINY_SWEEP = """\
base: case1
grid:
  disturbances[0].magnitude: [2.0, 8.0, 4.0]
  duration: [0.05]
variants: [unknown]
"""
BUFFERED = {name: value for name, value in os.environ.items() if name != "PYTHONUNBUFFERED"}
# The shell's redirections, applied to the command that follows them.
REDIRECTIONS = {"stderr closed": "2>&-", "stderr full": "2>/dev/full",
                "stdout closed": ">&-", "stdout full": ">/dev/full"}


def _shell(redirection: str, *argv, cwd) -> subprocess.CompletedProcess:
    """``limb-mpc ARGV`` with the shell's ``redirection``; what is not redirected is captured."""
    command = ["sh", "-c", f'exec "$0" "$@" {redirection}', sys.executable, "-m",
               "limb_mpc.cli", *map(str, argv)]
    return subprocess.run(command, capture_output=True, text=True, cwd=cwd, env=BUFFERED,
                          timeout=300)


def _reader_gone(*argv, cwd) -> tuple[int, str]:
    """``limb-mpc ARGV`` whose standard error is a pipe closed before anything is read."""
    child = subprocess.Popen([sys.executable, "-m", "limb_mpc.cli", *map(str, argv)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=cwd,
                             env=BUFFERED)
    child.stderr.close()
    out = child.stdout.read().decode()
    return child.wait(timeout=300), out


def _sweep_file(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY_SWEEP)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("stream", ["stderr closed", "stderr full"])
def test_a_run_whose_stderr_fails_completes_and_prints_its_table(tmp_path, stream):
    done = _shell(REDIRECTIONS[stream], "run", "case1", *QUICK, "--out", "out", cwd=tmp_path)
    assert done.returncode == 0, done
    assert done.stdout.startswith("variant "), done.stdout
    assert "warning" not in done.stdout and "internal error" not in done.stdout
    assert list(load_run(tmp_path / "out").variants) == ["unknown"]


@pytest.mark.slow
def test_a_run_whose_stderr_reader_has_gone_completes(tmp_path):
    code, out = _reader_gone("run", "case1", *QUICK, "--progress", "--out", "out",
                             cwd=tmp_path)
    assert code == 0
    assert out.startswith("variant ")
    assert list(load_run(tmp_path / "out").variants) == ["unknown"]


@pytest.mark.slow
@pytest.mark.parametrize("stream, reason", [("stdout closed", "standard output is closed"),
                                            ("stdout full", "No space left on device")])
def test_a_run_whose_stdout_fails_is_exit_3_with_its_folder_written(tmp_path, stream, reason):
    done = _shell(REDIRECTIONS[stream], "run", "case1", *QUICK, "--out", "out", cwd=tmp_path)
    assert done.returncode == 3, done.stderr
    assert done.stderr.splitlines()[-1] == (
        f"error: out/ is written and complete, but its report could not be written to "
        f"standard output: {reason}")
    assert "internal error" not in done.stderr and "left unchanged" not in done.stderr
    assert list(load_run(tmp_path / "out").variants) == ["unknown"]


@pytest.mark.slow
@pytest.mark.parametrize("stream", ["stderr closed", "stderr full", "stdout closed",
                                    "stdout full"])
def test_a_sweep_whose_streams_fail_runs_every_point(tmp_path, stream):
    done = _shell(REDIRECTIONS[stream], "sweep", _sweep_file(tmp_path), "--out", "out",
                  "--jobs", "1", cwd=tmp_path)
    assert done.returncode == 0, done
    assert len(read_results(tmp_path / "out")) == 3
    assert done.stdout == ""  # the sweep's lines are all on standard error


@pytest.mark.slow
def test_a_sweep_whose_stderr_reader_has_gone_runs_every_point(tmp_path):
    code, _ = _reader_gone("sweep", _sweep_file(tmp_path), "--out", "out", "--jobs", "1",
                           cwd=tmp_path)
    assert code == 0
    assert len(read_results(tmp_path / "out")) == 3


def test_list_into_a_closed_stdout_is_exit_3(tmp_path):
    done = _shell(">&-", "list", cwd=tmp_path)
    assert done.returncode == 3
    assert done.stderr.splitlines()[-1] == ("error: list is done, but its output could not be "
                                            "written to standard output: standard output is "
                                            "closed")


class _Failing:
    """A stream whose every write fails as a full disk does; it counts the attempts."""

    def __init__(self):
        self.writes = 0

    def write(self, text):
        self.writes += 1
        raise OSError(28, "No space left on device")

    def flush(self):
        pass


def test_a_failing_stream_is_given_up_on_after_its_first_failure():
    failing = _Failing()
    stream = OptionalStream(failing)
    for _ in range(3):
        stream.write("a line\n")
        stream.flush()
    assert failing.writes == 1
    assert stream.lost is not None and stream.lost.errno == 28


def test_a_progress_board_on_a_failing_stream_draws_nothing_and_raises_nothing():
    failing = _Failing()
    board = ProgressBoard(failing)
    for key in range(3):
        board.update(key, "live")
        board.finish(key, "done")
    board.close()
    assert failing.writes == 1


def test_a_progress_board_without_a_stream_raises_nothing(monkeypatch):
    monkeypatch.setattr(sys, "stderr", None)  # what Python gives a process started with 2>&-
    board = ProgressBoard()
    board.finish("sweep", "[1/1] 0 failed")
