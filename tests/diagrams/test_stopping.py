"""Specification of a stopped run: SIGINT, SIGTERM and SIGHUP, sent to the main process or to
its whole process group, and ``timeout``, all end a run as Ctrl-C does: one line saying which
signal, exit 128 + the signal's number, the previous output folder as it was, no temporary
folder, and no process of the run left alive (workers, resource tracker), for a serial and a
parallel run.

Each case runs the real command line in its own session, so that every process it starts can be
found (they share its session id) and a signal to its group reaches nothing else.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

# Long enough that the run is still going when the signal comes, however fast the machine.
LONG_RUN = ["run", "case1", "--set", "duration=600"]
WAIT_S = 60


def _session(sid: int) -> list[tuple[int, str]]:
    """(pid, state) of the live processes of session ``sid`` (zombies, being reaped, left out)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":
            found.append((int(entry.name), fields[0]))
    return found


def _wait_for(condition, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _partial_folders(parent: Path) -> list:
    return [p.name for p in parent.iterdir() if ".partial-" in p.name]


PREVIOUS = '{"scenario": "a previous run"}\n'


def _start(tmp_path: Path, jobs: int, prefix=()) -> tuple[subprocess.Popen, Path]:
    out = tmp_path / "out"  # a previous run's folder, which a stopped run must leave alone
    out.mkdir()
    (out / "metrics.json").write_text(PREVIOUS)
    command = [*prefix, sys.executable, "-m", "limb_mpc.cli", *LONG_RUN,
               "--jobs", str(jobs), "--out", str(out)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
    return process, out


def _assert_left_nothing(process: subprocess.Popen, out: Path, signum: int, err: str) -> None:
    name = signal.Signals(signum).name
    assert f"interrupted ({name}): nothing written, {out} left unchanged" in err, err
    assert "Traceback" not in err and "leaked" not in err and "resource_tracker" not in err, err
    assert [p.name for p in out.iterdir()] == ["metrics.json"]
    assert (out / "metrics.json").read_text() == PREVIOUS
    assert _partial_folders(out.parent) == []
    _wait_for(lambda: not _session(process.pid), "every process of the run to end")


@pytest.mark.parametrize("signum, target, jobs", [
    (signal.SIGTERM, "main", 1),
    (signal.SIGTERM, "main", 2),
    (signal.SIGTERM, "group", 2),
    (signal.SIGHUP, "main", 2),
    (signal.SIGHUP, "group", 1),
    (signal.SIGINT, "group", 2),
    (signal.SIGINT, "main", 1),
])
def test_a_stop_signal_ends_the_run_as_ctrl_c_does(signum, target, jobs, tmp_path):
    process, out = _start(tmp_path, jobs)
    try:
        _wait_for(lambda: _partial_folders(tmp_path), "the run to start")
        if jobs > 1:  # the main process, the resource tracker and the workers
            _wait_for(lambda: len(_session(process.pid)) >= 2 + jobs, "the workers to start")
        time.sleep(0.3)  # into the simulation
        (os.killpg if target == "group" else os.kill)(process.pid, signum)
        _, err = process.communicate(timeout=WAIT_S)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 128 + signum, err
    _assert_left_nothing(process, out, signum, err)


def test_timeout_ends_a_parallel_run_as_ctrl_c_does(tmp_path):
    # timeout signals its whole process group; --preserve-status returns the command's code.
    process, out = _start(tmp_path, 2, prefix=["timeout", "--preserve-status", "8"])
    try:
        _, err = process.communicate(timeout=WAIT_S)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 128 + signal.SIGTERM, err
    _assert_left_nothing(process, out, signal.SIGTERM, err)


def test_a_worker_dies_with_the_main_process_even_when_it_is_killed(tmp_path):
    process, out = _start(tmp_path, 2)
    try:
        _wait_for(lambda: len(_session(process.pid)) >= 4, "the workers to start")
        os.kill(process.pid, signal.SIGKILL)  # no handler runs: the workers must go by themselves
        process.communicate(timeout=WAIT_S)
        _wait_for(lambda: not _session(process.pid), "the workers to die with the main process")
    finally:
        if _session(process.pid):
            os.killpg(process.pid, signal.SIGKILL)
