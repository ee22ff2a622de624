"""Run a sweep (what ``limb-mpc sweep`` does, for scripts) and write its folder.

The folder ``--out`` holds:

* ``sweep.yaml``: the sweep resolved (its base located, its variants named, its seed given),
  which reruns the same points;
* ``points/<point id>.<variant>.json``: one record per point and variant, written as it finishes
  (to a temporary name, then renamed), so an interrupted sweep, or one whose worker was lost,
  keeps every finished point; a rerun skips the points recorded here and says how many, and
  runs again, saying so, a point whose record is damaged (empty, cut short, not a record);
* ``results.csv``: one row per point and variant, in the sweep's order (:data:`LEAD_COLUMNS`,
  every swept key, every scalar metric, per-joint metrics as ``name_j1..name_jn``, then
  ``status`` and ``error``), written from the records when the sweep ends, however it ends;
* with ``--keep-runs``, ``runs/<point id>-<variant>/``: each run folder (``limb-mpc plot`` and
  ``animate`` read it).

Nothing is written outside ``--out``, and nothing in it before the engine is started (a
scheduler that cannot be reached leaves no folder). One folder holds one sweep at a time: a
sweep holds a lock on ``.sweep.lock`` while it runs, so a second sweep into the same folder is
refused, and a folder whose ``sweep.yaml`` is another sweep's is refused too. When the first
runs all fail the same way (:data:`ENVIRONMENT_PROBE`, or every run of a smaller sweep), the
fault is the environment's (a broken install, a kernel that cannot be built), not the points':
the sweep stops with :class:`SweepEnvironmentError` and records none of them, so fixing the
environment and rerunning runs them. The columns of :data:`TIMING_COLUMNS` are wall-clock
times; every other column is the same on every engine and worker count.
"""

import contextlib
import csv
import fcntl
import io
import itertools
import json
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from limb_mpc.diagrams.pool import check_jobs
from limb_mpc.diagrams.progress import ProgressBoard, note, time_left
from limb_mpc.diagrams.run_folder import (MissingRunFile, RunFolderError, fitting_name,
                                          json_safe, write_run)
from limb_mpc.diagrams.sweep_engines import check_scheduler, open_engine
from limb_mpc.scenarios.closed_loop import closed_loop
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.sweep_spec import SweepPoint, SweepSpec, read_sweep, sweep_points
from limb_mpc.scenarios.yaml_io import dump_yaml, flow_yaml

__all__ = ["SWEEP_FILE", "RESULTS_FILE", "POINTS_FOLDER", "RUNS_FOLDER", "LOCK_FILE",
           "LEAD_COLUMNS", "TIMING_COLUMNS", "ENVIRONMENT_PROBE", "SweepSummary",
           "SweepEnvironmentError", "ProgressLine", "plot_sweep_folder", "prepare_sweep",
           "run_sweep", "read_results", "read_results_table", "is_sweep_folder"]

SWEEP_FILE = "sweep.yaml"
RESULTS_FILE = "results.csv"
POINTS_FOLDER = "points"
RUNS_FOLDER = "runs"
LOCK_FILE = ".sweep.lock"
# Failures of this many first runs, all the same, are the environment's (module docstring).
ENVIRONMENT_PROBE = 8
RECORD_STATUSES = ("ok", "diverged", "failed")
LEAD_COLUMNS = ("point", "index", "variant")
TIMING_COLUMNS = ("wall_time_s", "solve_time_ms_median", "solve_time_ms_p95")


@dataclass
class PreparedSweep:
    spec: SweepSpec
    points: list  # [SweepPoint]
    out: Path


class SweepEnvironmentError(ScenarioError):
    """The first runs of a sweep all failed the same way: the environment is at fault, not the
    points (module docstring). Nothing was recorded for them."""


@dataclass
class SweepSummary:
    out: Path
    rows: int  # point-variant pairs in the sweep
    skipped: int  # recorded by an earlier run
    ran: int
    failed: int  # failed or diverged, recorded
    lost: int  # lost by the engine, not recorded: a rerun runs them
    redone: int = 0  # damaged records found and run again


def is_sweep_folder(folder) -> bool:
    return (Path(folder) / SWEEP_FILE).is_file()


def _check_out(given: Path) -> Path:
    from limb_mpc.diagrams.runner import checked_output

    out = checked_output(given, writes_inside=True)
    shown = str(given) if out == given else f"{given} (a link to {out})"
    if out.is_dir() and any(p.name != LOCK_FILE for p in out.iterdir()) \
            and not is_sweep_folder(out):
        raise ScenarioError(f"{shown}: --out: exists and is not a limb-mpc sweep folder (no "
                            f"{SWEEP_FILE}); choose another folder, got {str(given)!r}")
    return out


def _body(text: str) -> str:
    return "".join(line for line in text.splitlines(keepends=True) if not line.startswith("#"))


def _check_same_sweep(prepared: PreparedSweep) -> None:
    """Refuse a folder that holds another sweep: its ``sweep.yaml`` differs from this one's."""
    path = prepared.out / SWEEP_FILE
    try:
        recorded = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return
    except UnicodeDecodeError as error:
        raise ScenarioError(f"{path}: not text (not UTF-8 at byte {error.start}), so the "
                            f"folder's sweep is damaged; choose another folder") from None
    except OSError as error:
        raise ScenarioError(f"{path}: cannot read the folder's sweep: "
                            f"{error.strerror or error}") from None
    if _body(recorded) != _body(_resolved_sweep(prepared)):
        raise ScenarioError(f"{prepared.out}: --out: holds another sweep (its {SWEEP_FILE} is "
                            f"not {prepared.spec.path} resolved); choose another folder, got "
                            f"{str(prepared.out)!r}")


def prepare_sweep(path_or_name, out, force: bool = False) -> PreparedSweep:
    """Read the sweep and validate its values; raise :class:`ScenarioError` before anything
    runs or is written."""
    out = _check_out(Path(out))
    spec = read_sweep(path_or_name)
    prepared = PreparedSweep(spec, sweep_points(spec, force), out)
    _check_same_sweep(prepared)
    return prepared


def _resolved_sweep(prepared: PreparedSweep) -> str:
    spec = prepared.spec
    data = {}
    if spec.description:
        data["description"] = spec.description
    data["base"] = spec.base if not Path(spec.base).exists() else str(Path(spec.base).resolve())
    if spec.grid:
        data["grid"] = spec.grid
    if spec.distributions:
        data["random"] = {"samples": spec.samples, "seed": spec.seed,
                          "keys": {k: {name: p} for k, (name, p) in spec.distributions.items()}}
    data["variants"] = list(prepared.points[0].variants)
    return (f"# Resolved by limb-mpc from {spec.path}: {len(prepared.points)} points\n"
            + dump_yaml(data))


@contextlib.contextmanager
def _locked(out: Path):
    """Hold the folder's lock for the block; a sweep already holding it is refused."""
    with open(out / LOCK_FILE, "a+", encoding="utf-8", errors="replace") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            holder = lock.read().strip() or "another process"
            raise ScenarioError(f"{out}: --out: another limb-mpc sweep is running into this "
                                f"folder (pid {holder}); wait for it to end or choose another "
                                f"folder, got {str(out)!r}") from None
        lock.seek(0)
        lock.truncate()
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _record_path(out: Path, point: str, variant: str) -> Path:
    return out / POINTS_FOLDER / f"{point}.{variant}.json"


def _write_atomically(path: Path, text: str) -> None:
    partial = path.with_name(fitting_name(f".{path.name}", f".partial-{os.getpid()}"))
    partial.write_text(text, encoding="utf-8")
    os.replace(partial, path)


def _read_record(path: Path):
    """The record at ``path`` (a dict), None if there is none, or why it is damaged (a str)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as error:
        return f"unreadable: {error}"
    try:
        record = json.loads(text)
    except ValueError:
        return "empty" if not text.strip() else "cut short or not JSON"
    if not isinstance(record, dict) or record.get("status") not in RECORD_STATUSES \
            or not isinstance(record.get("metrics"), dict) \
            or not isinstance(record.get("error"), str):
        return "not a record (status, error and metrics)"
    return record


def _keep_run(out: Path, point: SweepPoint, variant: str, scenario, record: dict) -> None:
    from limb_mpc.scenarios.writing import scenario_data

    data = scenario_data(scenario)
    folder = out / RUNS_FOLDER / f"{point.point_id}-{variant}"
    folder.mkdir(parents=True, exist_ok=True)
    entry = dict(record["metrics"], divergence_reason=record.get("divergence_reason", ""),
                 warnings=[])
    name = data.get("name") or "point"
    document = {**data, "variants": [{"name": variant, "overrides": {}}]}
    write_run(folder, json_safe({"scenario": name, "warnings": [], "variants": {variant: entry}}),
              {variant: record["arrays"]},
              f"# Point {point.index} ({point.point_id}) of a limb-mpc sweep\n" + dump_yaml(document))


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return flow_yaml(value)


def _write_results(prepared: PreparedSweep) -> Path:
    """``results.csv`` from the records on disk, in the sweep's order; a pair not yet recorded
    has no row."""
    out = prepared.out
    keys = prepared.spec.swept_keys
    records = []
    for point in prepared.points:
        for variant in point.variants:
            record = _read_record(_record_path(out, point.point_id, variant))
            if isinstance(record, dict):
                records.append((point, variant, record))
    # A per-joint metric may be null in one record (steady_offset without a long push) and a
    # list in another: its columns are name_j1..name_jn in every row.
    joints = {}
    for _, _, record in records:
        for name, value in record["metrics"].items():
            if isinstance(value, list):
                joints[name] = max(joints.get(name, 0), len(value))
    rows, metric_columns = [], {}
    for point, variant, record in records:
        row = {"point": point.point_id, "index": point.index, "variant": variant,
               **{key: _cell(point.values.get(key)) for key in keys}}
        for name, value in record["metrics"].items():
            if name in joints:
                for j in range(joints[name]):
                    metric_columns[f"{name}_j{j + 1}"] = None
                    row[f"{name}_j{j + 1}"] = _cell(value[j] if value and j < len(value)
                                                    else None)
            else:
                metric_columns[name] = None
                row[name] = _cell(value)
        row["status"], row["error"] = record["status"], record["error"]
        rows.append(row)
    columns = [*LEAD_COLUMNS, *keys, *metric_columns, "status", "error"]
    text_path = out / RESULTS_FILE
    partial = text_path.with_name(f".{RESULTS_FILE}.partial-{os.getpid()}")
    with open(partial, "w", newline="", encoding="utf-8") as stream:
        writer = csv.DictWriter(stream, columns, restval="")
        writer.writeheader()
        writer.writerows(rows)
    os.replace(partial, text_path)
    return text_path


def read_results(folder) -> list[dict]:
    """The rows of a sweep folder's ``results.csv`` as dictionaries of text
    (:func:`read_results_table`)."""
    return read_results_table(folder)[1]


def read_results_table(folder) -> tuple[list[str], list[dict]]:
    """A sweep folder's ``results.csv``: its columns, and its rows as dictionaries of text.

    A table that is not one a sweep writes raises :class:`RunFolderError` naming the file and
    what is wrong: missing (:class:`MissingRunFile`), not text, empty, cut mid-row (the sweep
    writes whole rows, each ending a line), not a limb-mpc results table (a lead column,
    ``status`` or ``error`` missing), or a row whose ``index`` or ``status`` no sweep writes.
    """
    path = Path(folder) / RESULTS_FILE
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MissingRunFile(f"{path}: missing, so {path.parent} is not a sweep folder (a "
                             f"sweep writes it as it ends)") from None
    except OSError as error:
        raise RunFolderError(f"{path}: cannot be read: {error.strerror or error}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise RunFolderError(f"{path}: not text (not UTF-8 at byte {error.start}); the sweep "
                             f"folder is damaged, rerun the sweep") from None
    if "\0" in text:
        raise RunFolderError(f"{path}: not text (a NUL byte at character {text.index(chr(0))}); "
                             f"the sweep folder is damaged, rerun the sweep")
    if not text.strip():
        raise RunFolderError(f"{path}: empty (no header row); rerun the sweep to write it")
    try:
        table = list(csv.reader(io.StringIO(text, newline=""), strict=True))
    except csv.Error as error:
        raise RunFolderError(f"{path}: not a CSV table ({error}); the sweep folder is damaged, "
                             f"rerun the sweep") from None
    columns, lines = table[0], table[1:]
    missing = [c for c in (*LEAD_COLUMNS, "status", "error") if c not in columns]
    if missing:
        raise RunFolderError(f"{path}: not a limb-mpc results table (missing columns "
                             f"{', '.join(missing)})")
    if not text.endswith("\n") or any(len(line) != len(columns) for line in lines[-1:]):
        raise RunFolderError(f"{path}: cut mid-row: its last row is incomplete (a sweep ends "
                             f"every row with a line end); rerun the same sweep command to "
                             f"write it again from the records")
    rows = []
    for number, line in enumerate(lines, start=1):
        if len(line) != len(columns):
            raise RunFolderError(f"{path}: row {number}: must have {len(columns)} cells, as "
                                 f"the header has, got {len(line)}")
        row = dict(zip(columns, line))
        if not re.fullmatch(r"\d+", row["index"]):
            raise RunFolderError(f"{path}: row {number}: index: must be a whole number, got "
                                 f"{row['index']!r}")
        if row["status"] not in RECORD_STATUSES:
            raise RunFolderError(f"{path}: row {number}: status: must be "
                                 f"{', '.join(RECORD_STATUSES[:-1])} or {RECORD_STATUSES[-1]}, "
                                 f"got {row['status']!r}")
        rows.append(row)
    return columns, rows


def plot_sweep_folder(folder) -> list[Path]:
    """Draw a sweep folder's figures (:func:`limb_mpc.diagrams.plots.plot_sweep`) from its
    ``sweep.yaml`` and ``results.csv``: the grid keys of more than one value and the random keys
    are the varied ones."""
    from limb_mpc.diagrams.plots import plot_sweep

    folder = Path(folder)
    spec = read_sweep(folder / SWEEP_FILE)
    rows = read_results(folder)
    grid = [key for key, values in spec.grid.items() if len(values) > 1]
    return plot_sweep(folder, rows, grid + list(spec.distributions), grid,
                      fixed_keys=[key for key in spec.grid if key not in grid],
                      scenario=f"{Path(spec.base).stem} sweep")


def _failure(record) -> tuple:
    """What a failed or lost run failed of, to compare runs by (module docstring)."""
    if isinstance(record, BaseException):
        return ("lost", type(record).__name__)
    return ("failed", record["error"]) if record["status"] == "failed" else ()


def run_sweep(path_or_name=None, out=None, scheduler: str | None = None, jobs: int = 1,
              keep_runs: bool = False, force: bool = False,
              progress: Callable | None = None, prepared: PreparedSweep | None = None
              ) -> SweepSummary:
    """Validate the sweep, start the engine (:func:`~limb_mpc.diagrams.sweep_engines.open_engine`),
    run the points not yet recorded under ``out`` and write the sweep folder.

    ``progress(done, total, failed, record)`` is called as each pair finishes (``total`` counts
    the pairs to run this time). Raises :class:`ScenarioError` for bad input or an engine that
    cannot be reached, before anything runs or is written, and :class:`SweepEnvironmentError`
    when the first runs all fail the same way; an interruption leaves every finished point
    recorded and ``results.csv`` written from them. ``force`` runs points past the work caps
    and starts more ``local:N`` workers than cores.
    """
    check_jobs(jobs)
    check_scheduler(scheduler, force)
    prepared = prepared or prepare_sweep(path_or_name, out, force)
    out = prepared.out
    with open_engine(scheduler, jobs, force) as engine:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise ScenarioError(f"{out}: --out: cannot make the folder: "
                                f"{error.strerror or error}, got {str(out)!r}") from None
        with _locked(out):
            _check_same_sweep(prepared)  # again, now that no other sweep can write it
            return _run_locked(prepared, engine, keep_runs, progress)


def _jobs(todo: list, keep_runs: bool):
    """The engine's jobs, each point resolved in this process as the engine takes its first
    variant (:meth:`~limb_mpc.scenarios.sweep_spec.SweepPoint.resolved`): a point whose values
    clash gives jobs that carry its error instead of a scenario, recorded as failed."""
    for _, pairs in itertools.groupby(todo, key=lambda pair: pair[0].point_id):
        pairs = list(pairs)
        point, names = pairs[0][0], [variant for _, variant in pairs]
        error = ""
        try:
            resolved = [(name, scenario, closed_loop(scenario))
                        for name, scenario in point.resolved(names)]
        except ScenarioError as failure:
            resolved = [(name, None, None) for name in names]
            error = " ".join(f"{type(failure).__name__}: {failure}".split())
        for variant, scenario, loop in resolved:
            yield {"point": point.point_id, "index": point.index, "variant": variant,
                   "scenario": scenario, "loop": loop, "error": error, "keep": keep_runs}


def _run_locked(prepared: PreparedSweep, engine, keep_runs: bool, progress) -> SweepSummary:
    out = prepared.out
    (out / POINTS_FOLDER).mkdir(exist_ok=True)
    _write_atomically(out / SWEEP_FILE, _resolved_sweep(prepared))
    points = {point.point_id: point for point in prepared.points}  # equal points run once
    pairs = [(point, variant) for point in points.values() for variant in point.variants]
    todo, redone = [], 0
    for point, variant in pairs:
        path = _record_path(out, point.point_id, variant)
        record = _read_record(path)
        if isinstance(record, str):
            redone += 1
            note(f"warning: {path}: damaged record ({record}): running point {point.index} "
                 f"variant {variant} again")
        if not isinstance(record, dict):
            todo.append((point, variant))
    summary = SweepSummary(out, sum(len(p.variants) for p in prepared.points),
                           len(pairs) - len(todo), 0, 0, 0, redone)
    count = len(todo)
    progress = progress or (lambda done, total, failed, record: None)
    # Failures held back until a run succeeds: all alike, they are the environment's.
    probe = min(ENVIRONMENT_PROBE, count)
    held, trusted = [], False

    def take(job, record):
        if isinstance(record, BaseException):
            summary.lost += 1
            note(f"warning: point {job['index']} variant {job['variant']}: lost "
                 f"({type(record).__name__}: {record}); a rerun runs it again")
            return
        if keep_runs and "arrays" in record:
            _keep_run(out, points[job["point"]], job["variant"], job["scenario"], record)
        for key in ("arrays", "divergence_reason"):
            record.pop(key, None)
        _write_atomically(_record_path(out, job["point"], job["variant"]),
                          json.dumps(json_safe(record), allow_nan=False) + "\n")
        summary.ran += 1
        summary.failed += record["status"] != "ok"
        progress(summary.ran + summary.lost, count, summary.failed, record)

    def check_environment(final: bool) -> None:
        if len(held) < max(2, count if final else probe):
            return
        if len({_failure(record) for _, record in held}) == 1:
            record = held[0][1]
            error = (f"{type(record).__name__}: {record}" if isinstance(record, BaseException)
                     else record["error"])
            raise SweepEnvironmentError(
                f"{out}: every one of the first {len(held)} runs failed the same way, a fault "
                f"of the environment rather than of the points, so none was recorded: "
                f"{' '.join(error.split())}; fix it and rerun the same command")

    try:
        for job, record in engine.run(_jobs(todo, keep_runs), count):
            held.append((job, record))
            if not trusted and _failure(record):
                check_environment(final=False)
                if len(held) < probe:
                    continue
            trusted = True  # a run that succeeded, or failures that differ: the points'
            for earlier in held:
                take(*earlier)
            held.clear()
        if held:
            check_environment(final=True)
            for earlier in held:
                take(*earlier)
    finally:
        _write_results(prepared)
    return summary


class ProgressLine:
    """One line on standard error: pairs done of the total, failures, and the time left, drawn
    by the same :class:`~limb_mpc.diagrams.progress.ProgressBoard` as a run's variant lines; on a
    terminal it is redrawn in place, elsewhere a line every tenth of the sweep."""

    def __init__(self, stream=None):
        self.board = ProgressBoard(stream)
        self.stream = self.board.stream
        self.start = time.perf_counter()
        self.tty = self.board.tty
        self.shown = -1

    def __call__(self, done: int, total: int, failed: int, record: dict) -> None:
        elapsed = time.perf_counter() - self.start
        left = time_left(done, total, elapsed)
        line = (f"[{done}/{total}] {failed} failed, {elapsed:.0f} s elapsed, "
                f"about {left:.0f} s left")
        if self.tty and done < total:
            self.board.update("sweep", line)
        elif self.tty or done == total or done * 10 // max(total, 1) > self.shown:
            self.shown = done * 10 // max(total, 1)
            self.board.finish("sweep", line)
