"""Progress inside a run: the simulation's reports, their way from pool workers to the main
process, the lines drawn from them, and ``limb-mpc run --progress`` on a terminal and off it."""

import io
import os
import pty
import re
import select
import subprocess
import sys

import numpy as np
import pytest

from limb_mpc.cli import main
from limb_mpc.diagrams import progress as progress_module
from limb_mpc.diagrams import simulation
from limb_mpc.diagrams.progress import ProgressBoard, time_left, variant_line
from limb_mpc.diagrams.runner import run_scenario, simulate_scenario
from limb_mpc.scenarios.loading import load_and_validate

SHORT = [("duration", 0.3), ("disturbances[0].start", 0.1)]


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def screen(text: str) -> list[str]:
    """The lines a terminal shows after ``text``: carriage return, newline, cursor up (ESC[nA),
    erase to the end of the line (ESC[K) and below (ESC[J), all a ProgressBoard writes."""
    lines, row, column = [""], 0, 0
    for token in re.findall(r"\x1b\[(\d*)([AKJ])|(\r)|(\n)|([^\x1b\r\n]+)", text):
        count, code, cr, nl, chars = token
        if code == "A":
            row = max(row - int(count or 1), 0)
        elif code == "K":
            lines[row] = lines[row][:column]
        elif code == "J":
            lines[row] = lines[row][:column]
            del lines[row + 1:]
        elif cr:
            column = 0
        elif nl:
            row, column = row + 1, 0
            if row == len(lines):
                lines.append("")
        else:
            line = lines[row]
            lines[row] = line[:column] + chars + line[column + len(chars):]
            column += len(chars)
    return [line for line in lines if line]


def test_the_line_shows_simulated_time_real_time_factor_and_time_left():
    line = variant_line("case1/known", 2.0, 5.0, 0.5)
    # 2 s simulated in 0.5 s: 4x real time, and the 3 s left take 0.75 s at that rate.
    assert line == "case1/known  2.00/5.00 s [########------------] 4x real time, about 0.8 s left"
    assert variant_line("case1/known", 0.0, 5.0, 0.0).endswith("starting")
    assert variant_line("case1/known", 0.04, 5.0, 0.6).endswith("starting")  # under 1%
    assert time_left(3, 10, 6.0) == pytest.approx(14.0)
    assert np.isnan(time_left(0, 10, 6.0))


def test_a_terminal_shows_one_line_per_running_variant_under_the_finished_ones():
    stream = _Terminal()
    board = ProgressBoard(stream)
    board.update("a", "a running 1")
    board.update("b", "b running 1")
    board.update("a", "a running 2")
    assert screen(stream.getvalue()) == ["a running 2", "b running 1"]
    board.finish("a", "[1/2] a done")
    board.update("b", "b running 2")
    assert screen(stream.getvalue()) == ["[1/2] a done", "b running 2"]
    board.finish("b", "[2/2] b done")
    board.close()
    assert screen(stream.getvalue()) == ["[1/2] a done", "[2/2] b done"]


def test_off_a_terminal_a_disabled_board_prints_only_finished_lines():
    stream = io.StringIO()
    board = ProgressBoard(stream, enabled=False, keep_finished=True)
    board.update("a", "a running")
    board.finish("a", "[1/1] a done")
    assert stream.getvalue() == "[1/1] a done\n"
    loud = io.StringIO()
    board = ProgressBoard(loud)
    for k in range(5):
        board.update("a", f"a running {k}")  # at most one line per PLAIN_PERIOD_S
    assert loud.getvalue() == "a running 0\n"


def test_simulate_reports_progress_without_changing_the_arrays(monkeypatch):
    _, _, checked = load_and_validate("case1", ["known"], SHORT)
    scenario = checked[0][1]
    quiet = simulate_scenario(scenario, "known")
    monkeypatch.setattr(simulation, "PROGRESS_PERIOD_S", 0.0)  # a report at every step
    reports = []
    loud = simulate_scenario(scenario, "known", progress=lambda t, wall: reports.append((t, wall)))
    for key, array in quiet.arrays.items():
        if key == "solver_status":  # its solve-time column is wall-clock
            array = np.delete(array, 1, axis=1)
            np.testing.assert_array_equal(np.delete(loud.arrays[key], 1, axis=1), array)
        else:
            np.testing.assert_array_equal(loud.arrays[key], array, err_msg=key)
    times = [t for t, _ in reports]
    assert len(reports) > 30  # many integrator steps over 0.3 s
    assert times == sorted(times) and times[-1] == pytest.approx(0.3)
    walls = [wall for _, wall in reports]
    assert walls == sorted(walls) and walls[-1] > 0


def test_a_report_read_after_its_variant_finished_draws_no_line():
    from limb_mpc.diagrams.progress import RunProgress
    from limb_mpc.diagrams.runner import VariantRun

    stream = _Terminal()
    lines = RunProgress("case1", {"known": 0.3}, live=True, stream=stream)
    lines.running("known", 0.1, 0.05)
    run = VariantRun(name="known", arrays={"solver_status": np.ones((3, 8))}, wall_time_s=0.2,
                     diverged_at=None, divergence_reason="")
    lines.finished(1, 1, run)
    lines.running("known", 0.3, 0.2)  # the worker's last report, late
    lines.close()
    shown = screen(stream.getvalue())
    assert len(shown) == 1
    assert shown[0].startswith("[1/1] case1/known: ok, simulated in 0.2 s, 0 solver failures")


@pytest.mark.slow
def test_pool_workers_report_progress_to_the_main_process(tmp_path):
    reports = []
    run_scenario("case1", out=tmp_path / "run", variants=["unknown", "known"], sets=SHORT,
                 jobs=2, plots=False,
                 variant_progress=lambda name, t, wall: reports.append((name, t, wall)))
    assert {name for name, _, _ in reports} == {"unknown", "known"}
    for variant in ("unknown", "known"):
        times = [t for name, t, _ in reports if name == variant]
        assert times == sorted(times) and times[-1] == pytest.approx(0.3)


def _short_cli(tmp_path, *extra):
    return ["run", "case1", "--set", "duration=0.3", "--set", "disturbances[0].start=0.1",
            "--variant", "known", "--jobs", "1", "--out", str(tmp_path / "one"), *extra]


@pytest.mark.slow
def test_progress_is_quiet_off_a_terminal_unless_asked(tmp_path, capsys):
    assert main(_short_cli(tmp_path)) == 0
    quiet = capsys.readouterr()
    assert "case1/known  0." not in quiet.err and "[1/1] case1/known: ok" in quiet.err
    assert main(_short_cli(tmp_path, "--progress")) == 0
    loud = capsys.readouterr()
    assert re.search(r"case1/known  0\.\d\d/0\.30 s \[[#-]{20}\]", loud.err)
    for out in (quiet.out, loud.out):  # the table alone on standard output
        assert out.splitlines()[0].startswith("variant") and "0.30 s" not in out
    assert main(_short_cli(tmp_path, "--no-progress")) == 0
    assert "case1/known  0." not in capsys.readouterr().err


@pytest.mark.slow
def test_on_a_terminal_each_variant_has_a_live_line_and_the_table_stays_clean(tmp_path):
    """``limb-mpc run`` with standard error on a pseudo-terminal and standard output on a pipe,
    as ``limb-mpc run spatial7_push > table.txt`` in a terminal."""
    leader, follower = pty.openpty()
    limb_mpc = os.path.join(os.path.dirname(sys.executable), "limb-mpc")
    # The 7-joint arm simulates at about real time here, so 0.6 s gives a few reports each.
    argv = [limb_mpc, "run", "spatial7_push", "--set", "duration=0.6", "--variant", "unknown",
            "--variant", "known", "--jobs", "2", "--out", str(tmp_path / "tty")]
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=follower, stdin=follower,
                               cwd=tmp_path)
    os.close(follower)
    seen = b""
    while True:
        ready, _, _ = select.select([leader], [], [], 120)
        if not ready:
            break
        try:
            chunk = os.read(leader, 65536)
        except OSError:  # the terminal closed: the process is gone
            break
        if not chunk:
            break
        seen += chunk
    table = process.stdout.read().decode()
    assert process.wait(timeout=60) == 0
    os.close(leader)
    text = seen.decode(errors="replace")
    for variant in ("unknown", "known"):
        assert re.search(rf"spatial7_push/{variant}  \d\.\d\d/0\.60 s \[[#-]{{20}}\]", text)
    assert "x real time, about" in text and "\x1b[" in text  # redrawn in place
    final = screen(text.replace("\r\n", "\n"))
    assert [line for line in final if "/0.60 s [" in line] == []  # live lines cleared at the end
    assert sum(line.startswith(("[1/2]", "[2/2]")) for line in final) == 2
    assert "\x1b" not in table and table.splitlines()[0].startswith("variant")


def test_the_sweep_line_is_drawn_by_the_same_board():
    from limb_mpc.diagrams.sweep import ProgressLine

    stream = _Terminal()
    line = ProgressLine(stream)
    assert isinstance(line.board, ProgressBoard)
    line(1, 2, 0, {})
    line(2, 2, 1, {})
    shown = screen(stream.getvalue())
    assert len(shown) == 1 and shown[0].startswith("[2/2] 1 failed")
    assert progress_module.time_left(1, 2, 4.0) == 4.0
