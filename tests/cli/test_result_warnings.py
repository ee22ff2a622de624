"""Results that mean nothing are flagged, solver chatter stays off standard output, and the exit
code keeps its promise when standard output fails after the run folder is written."""

import os
import subprocess
import sys

import numpy as np
import pytest

from limb_mpc import cli
from limb_mpc.cli import main
from limb_mpc.diagrams import runner
from limb_mpc.diagrams.run_folder import load_run
from limb_mpc.scenarios.loading import load_and_validate

QUICK = ["--variant", "unknown", "--set", "duration=0.3", "--jobs", "1"]


def test_a_run_whose_every_solve_fails_is_warned_of_on_stderr_and_in_its_metrics(tmp_path,
                                                                                capsys):
    out = tmp_path / "out"
    assert main(["run", "case1", *QUICK, "--set", "controller.w1=[1e308]", "--out",
                 str(out)]) == 0
    err = capsys.readouterr().err
    saved = load_run(out)
    status = saved.variants["unknown"]["solver_status"]
    assert np.all(status[:, 0] == 0)  # the solver's own record: no update succeeded
    expected = (f"case1: variant unknown: controller: every one of its solves failed, so the "
                f"torque was held or restarted rather than planned")
    assert f"warning: {expected}" in err
    assert any(w.startswith(expected) for w in saved.metrics["warnings"])
    assert any(w.startswith(expected) for w in saved.metrics["variants"]["unknown"]["warnings"])


@pytest.mark.slow
def test_a_run_whose_solves_succeed_has_no_such_warning(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", "case1", *QUICK, "--out", str(out)]) == 0
    assert "solves failed" not in capsys.readouterr().err
    assert not any("solves failed" in w for w in load_run(out).metrics["warnings"])


@pytest.mark.slow
def test_a_reach_that_no_controller_update_sees_is_warned_of():
    # Updates every 0.05 s fall at 2.00 and 2.05: none in [2.01, 2.04), the second reach.
    _, _, [(_, _, warnings)] = load_and_validate(
        "reach_sequence", ["unknown"],
        [("desired.reaches[1].start", 2.01), ("desired.reaches[2].start", 2.04)])
    assert ("reach_sequence: desired.reaches[1].start: no controller update (every "
            "controller.dt = 0.05 s) falls between it and 2.04 s, when the next reach starts, "
            "so the controller never steers to this reach, got 2.01") in warnings
    assert not any("desired.reaches[2]" in w or "desired.reaches[0]" in w for w in warnings)
    # A reach starting on an update time is seen, once if the next starts within dt.
    _, _, [(_, _, warnings)] = load_and_validate(
        "reach_sequence", ["unknown"],
        [("desired.reaches[1].start", 2.0), ("desired.reaches[2].start", 2.03)])
    assert not any("no controller update" in w for w in warnings)
    assert ("reach_sequence: desired.reaches[1].start: less than controller.dt = 0.05 s before "
            "the next reach's start 2.03 s, so the controller plans for this reach once at "
            "most, got 2.0") in warnings
    _, _, [(_, _, warnings)] = load_and_validate(
        "reach_sequence", ["unknown"],
        [("desired.reaches[1].start", 2.0), ("desired.reaches[2].start", 2.05)])
    assert not any("desired.reaches[1]" in w for w in warnings)


@pytest.mark.slow
def test_solver_chatter_on_file_descriptor_1_goes_to_stderr(tmp_path, capfd, monkeypatch):
    real = runner.simulate_loop

    def chatty(loop, name="", **options):
        os.write(1, b"XXX Singular basis after 5 factorization attempts\n")
        # A process started meanwhile (a pool's worker) inherits the descriptor.
        subprocess.run([sys.executable, "-c", "print('XXX from a worker')"], check=True)
        return real(loop, name, **options)

    monkeypatch.setattr(runner, "simulate_loop", chatty)
    assert main(["run", "case1", *QUICK, "--out", str(tmp_path / "out")]) == 0
    captured = capfd.readouterr()
    assert "XXX" not in captured.out
    assert captured.out.startswith("variant ")
    assert "XXX Singular basis" in captured.err and "XXX from a worker" in captured.err
    os.write(1, b"after\n")  # descriptor 1 is standard output again
    assert capfd.readouterr().out == "after\n"


@pytest.mark.slow
@pytest.mark.parametrize("buffered", [True, False])
def test_a_full_disk_after_the_folder_is_written_is_exit_3_with_the_folder_complete(tmp_path,
                                                                                   buffered):
    # Buffered, the report is still in stdout's buffer at exit, where the interpreter's own
    # flush fails too (exit 120 unless stdout is sent elsewhere first).
    out = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    if not buffered:
        env["PYTHONUNBUFFERED"] = "1"
    with open("/dev/full", "w") as full:
        done = subprocess.run([sys.executable, "-m", "limb_mpc.cli", "run", "case1", *QUICK,
                               "--out", str(out)], stdout=full, stderr=subprocess.PIPE,
                              text=True, env=env)
    assert done.returncode == 3, done.stderr
    assert done.stderr.splitlines()[-1] == (
        f"error: {out}/ is written and complete, but its report could not be written to "
        f"standard output: No space left on device")
    assert list(load_run(out).variants) == ["unknown"]


@pytest.mark.parametrize("failures, updates, warned", [(10, 10, True), (5, 10, True),
                                                        (4, 10, False), (0, 0, False)])
def test_the_failed_solves_warning_starts_at_half_of_the_updates(failures, updates, warned):
    entry = {"solver_failures": failures}
    assert bool(runner.run_warnings("s", "v", entry, updates)) is warned


def test_the_exit_codes_are_documented():
    assert "3 the work is done and its folder written and complete" in " ".join(
        cli.__doc__.split())
