"""Progress on standard error: one line per running variant of a run, and a sweep's line.

Both draw through one :class:`ProgressBoard`. On a terminal its live lines are redrawn in place
below the lines already finished, so several variants running in parallel each keep their own
line; elsewhere (a pipe, a log file) a live line is printed at most every
:data:`PLAIN_PERIOD_S` seconds, and finished lines as they come. Progress never goes to standard
output, where ``limb-mpc run`` prints its table. Progress is optional: the board writes through
an :class:`OptionalStream`, so a standard error that is closed, full or a pipe whose reader has
gone is given up on at its first failure and never takes a run or a sweep down.

A variant reports as it is simulated: :func:`limb_mpc.diagrams.simulation.simulate` calls its
``progress(simulated time, wall time)`` from the Simulator's monitor every
:data:`limb_mpc.diagrams.simulation.PROGRESS_PERIOD_S` of wall time; in a process pool each
worker puts those reports on a queue that the main process reads (:mod:`limb_mpc.diagrams.runner`).
"""

import errno
import math
import shutil
import sys
import time

from limb_mpc.systems.control.mpc_status import SolverStatus

__all__ = ["PLAIN_PERIOD_S", "OptionalStream", "ProgressBoard", "RunProgress", "note",
           "time_left", "variant_line"]

# Off a terminal a live line is a new line of text, not a redraw: at most one per this many
# seconds per line keeps a log readable.
PLAIN_PERIOD_S = 5.0
_BAR_WIDTH = 20
# Before this fraction of the duration is simulated, the rate is mostly the first solves' and
# the set-up's, not the run's: no estimate is shown.
_WARM_UP_FRACTION = 0.01


class OptionalStream:
    """A text stream for output that may be lost (progress, warnings): the first write or flush
    that fails (``OSError``: a full disk, a reader gone; ``ValueError``: a closed file) gives the
    stream up, its error kept in :attr:`lost`, and nothing more is written to it. ``None`` (what
    Python gives a process started with its standard error closed) is a stream whose first
    write fails, its error saying ``name`` is closed. ``on_lost(error)``, if given, is called
    once, when the stream is given up."""

    def __init__(self, stream, on_lost=None, name: str = "the stream"):
        self.stream = stream
        self.on_lost = on_lost
        self.name = name
        self.lost: Exception | None = None

    def write(self, text: str) -> int:
        if self.lost is None:
            try:
                if self.stream is None:
                    raise OSError(errno.EBADF, f"{self.name} is closed")
                self.stream.write(text)
            except (OSError, ValueError) as error:
                self._give_up(error)
        return len(text)

    def flush(self) -> None:
        if self.lost is None and self.stream is not None:
            try:
                self.stream.flush()
            except (OSError, ValueError) as error:
                self._give_up(error)

    def isatty(self) -> bool:
        if self.lost is not None or self.stream is None:
            return False
        try:
            return bool(self.stream.isatty())
        except (AttributeError, OSError, ValueError):
            return False

    def fileno(self) -> int:
        if self.stream is None:
            raise OSError(errno.EBADF, f"{self.name} is closed")
        return self.stream.fileno()

    def __getattr__(self, name):  # encoding, errors, buffer...: the stream's own
        if name in ("stream", "name") or self.stream is None:
            raise AttributeError(name)
        return getattr(self.stream, name)

    def _give_up(self, error: Exception) -> None:
        self.lost = error
        if self.on_lost is not None:
            self.on_lost(error)


def optional(stream) -> OptionalStream:
    """``stream`` as an :class:`OptionalStream` (itself if it is one)."""
    return stream if isinstance(stream, OptionalStream) else OptionalStream(stream)


def note(text: str) -> None:
    """Print ``text`` as a line on standard error, as optional output: if standard error fails
    the line is lost, and nothing is raised."""
    stream = optional(sys.stderr)
    stream.write(text + "\n")
    stream.flush()


def time_left(done: float, total: float, elapsed_s: float) -> float:
    """The wall time (s) left if the rest goes at the rate so far; NaN before anything is done."""
    if not done > 0:
        return float("nan")
    return elapsed_s / done * max(total - done, 0.0)


def _seconds(value: float) -> str:
    if not math.isfinite(value):
        return "?"
    return f"{value:.1f} s" if value < 60 else f"{int(value // 60)} min {int(value % 60):02d} s"


def variant_line(label: str, simulated_s: float, duration_s: float, wall_s: float) -> str:
    """``label  2.35/5.00 s [#########-----------] 12.3x real time, about 0.2 s left``: the
    simulated time, the real-time factor so far (simulated over wall time) and the wall time
    left at that factor."""
    fraction = min(max(simulated_s / duration_s, 0.0), 1.0) if duration_s > 0 else 1.0
    filled = round(fraction * _BAR_WIDTH)
    line = (f"{label}  {simulated_s:.2f}/{duration_s:.2f} s [{'#' * filled}"
            f"{'-' * (_BAR_WIDTH - filled)}]")
    if not (fraction >= _WARM_UP_FRACTION and wall_s > 0):
        return f"{line} starting"
    left = time_left(simulated_s, duration_s, wall_s)
    return f"{line} {simulated_s / wall_s:.3g}x real time, about {_seconds(left)} left"


class ProgressBoard:
    """Live lines, one per key, under the lines already finished, on ``stream`` (standard error
    by default), written through an :class:`OptionalStream`. ``enabled=False`` draws nothing;
    ``finish`` lines are printed even then only if ``keep_finished``."""

    def __init__(self, stream=None, enabled: bool = True, keep_finished: bool = True):
        self.stream = optional(sys.stderr if stream is None else stream)
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.enabled = enabled
        self.keep_finished = keep_finished
        self.lines: dict = {}  # key -> text, in the order they started
        self._drawn = 0  # live lines on the screen below the cursor's line
        self._printed: dict = {}  # key -> when its live line was last printed (off a terminal)

    def update(self, key, text: str) -> None:
        """Set the live line of ``key``."""
        if not self.enabled:
            return
        self.lines[key] = text
        if self.tty:
            self._redraw()
            return
        now = time.monotonic()
        if now - self._printed.get(key, -math.inf) >= PLAIN_PERIOD_S:
            self._printed[key] = now
            self._write(text + "\n")

    def finish(self, key, text: str | None = None) -> None:
        """Remove the live line of ``key`` (if any) and print ``text`` (if any) for good."""
        self.lines.pop(key, None)
        self._printed.pop(key, None)
        shown = text if text is not None and (self.enabled or self.keep_finished) else None
        if self.tty and self.enabled:
            self._redraw(shown)
        elif shown is not None:
            self._write(shown + "\n")

    def close(self) -> None:
        """Clear every live line."""
        self.lines.clear()
        if self.tty and self.enabled and self._drawn:
            self._redraw()

    def _redraw(self, finished: str | None = None) -> None:
        width = max(shutil.get_terminal_size((100, 24)).columns - 1, 20)
        # Back to the first live line; a line longer than the terminal would wrap and throw
        # the count of lines to go back over, so each is cut to the width.
        parts = [f"\033[{self._drawn}A\r" if self._drawn else "\r"]
        if finished is not None:
            parts.append(f"{finished}\033[K\n")
        parts += [f"{text[:width]}\033[K\n" for text in self.lines.values()]
        parts.append("\033[J")  # the lines of variants that finished
        self._drawn = len(self.lines)
        self._write("".join(parts))

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()


class RunProgress:
    """The progress of ``limb-mpc run``: a live line per running variant (:func:`variant_line`)
    and a line as each finishes. ``durations`` maps each variant to its simulated duration (s);
    ``live`` turns the live lines on (``limb-mpc run`` does on a terminal, or with
    ``--progress``)."""

    def __init__(self, name: str, durations: dict, live: bool, stream=None):
        self.name = name
        self.durations = dict(durations)
        self.board = ProgressBoard(stream, enabled=live, keep_finished=True)
        self.start = time.perf_counter()
        self.finished_variants: set = set()

    def running(self, variant: str, simulated_s: float, wall_s: float) -> None:
        """A report from a variant being simulated (``run_scenario``'s ``variant_progress``)."""
        if variant in self.finished_variants:
            return  # a worker's last report, read after its result: its line is done
        self.board.update(variant, variant_line(f"{self.name}/{variant}", simulated_s,
                                                self.durations.get(variant, math.nan), wall_s))

    def finished(self, done: int, total: int, run) -> None:
        """A variant done (``run_scenario``'s ``progress``)."""
        status = (f"diverged at {run.diverged_at:.3f} s ({run.divergence_reason})"
                  if run.diverged_at is not None else "ok")
        failures = int((run.arrays["solver_status"][:, SolverStatus.SUCCESS] == 0).sum())
        self.finished_variants.add(run.name)
        self.board.finish(run.name, f"[{done}/{total}] {self.name}/{run.name}: {status}, "
                          f"simulated in {run.wall_time_s:.1f} s, {failures} solver failures "
                          f"({time.perf_counter() - self.start:.1f} s elapsed)")

    def close(self) -> None:
        self.board.close()
