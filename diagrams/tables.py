"""Run and sweep folders as pandas tables, for notebooks and scripts (the ``analysis`` extra).

:func:`load_run` reads a run folder (:mod:`limb_mpc.diagrams.run_folder`) into a
:class:`RunTables`: per variant a DataFrame of its time series, one row per logged sample,

=============================  ====================================================  =========
column                         what                                                  unit
=============================  ====================================================  =========
``t``                          the sample's time                                     s
``q1..qn``, ``v1..vn``         joint angles and speeds                               rad, rad/s
``tau1..taun``                 the torque held from the sample on                    N m
``qd1..qn``                    the desired posture active at the sample              rad
``force1_x .. forcem_z``       each disturbance's world force                        N
``estimate1..n``,              with an observer: its estimate and the external       N m
``external_torque1..n``        joint torque the pushes really put on the joints
``hand_x/y/z``,                with hand targets: the hand, the active target and    m
``target_x/y/z``,              the distance between them
``hand_error``
=============================  ====================================================  =========

the metrics of ``metrics.json`` as a table (one row per variant, a per-joint metric as columns
``name_j1..name_jn``, as in a sweep's ``results.csv``), and per variant the controller's updates
(``solver_t`` and the ``solver_status`` columns by name). :func:`load_sweep` reads a sweep
folder's ``results.csv`` with typed columns: numbers as numbers (a count as an integer, an empty
cell as missing), ``status`` as a category, swept values parsed as the YAML they were written as.

pandas is optional (``pip install 'limb-mpc[analysis]'``); without it both raise
:class:`MissingExtraError`, which names the extra.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from limb_mpc.diagrams import metrics as _metrics
from limb_mpc.diagrams import run_folder
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.yaml_io import parse_yaml_value

__all__ = ["RunTables", "MissingExtraError", "load_run", "load_sweep", "time_series",
           "metrics_table"]

_LEAD_TEXT = ("point", "variant", "error")


class MissingExtraError(ImportError):
    """An optional dependency that is not installed; the message names the extra holding it."""


def _pandas():
    try:
        import pandas
    except ImportError:
        raise MissingExtraError("limb_mpc.load_run and load_sweep need pandas, which is not "
                                "installed: pip install 'limb-mpc[analysis]'") from None
    return pandas


@dataclass
class RunTables:
    """A run folder as tables (:func:`load_run`).

    ``variants``: ``{variant: DataFrame}`` of the time series, in saved order; ``metrics``: one
    row per variant, indexed by its name; ``solver``: ``{variant: DataFrame}`` of the controller's
    updates; ``saved``: the folder as arrays (:class:`~limb_mpc.diagrams.run_folder.SavedRun`),
    for anything the tables leave out.
    """

    folder: Path
    variants: dict
    metrics: object  # pandas.DataFrame
    solver: dict
    saved: run_folder.SavedRun

    def __getitem__(self, variant: str):
        return self.variants[variant]


def _columns(prefix: str, count: int) -> list[str]:
    return [f"{prefix}{j + 1}" for j in range(count)]


def time_series(arrays: dict):
    """One variant's arrays (a run folder's ``V/<key>``) as a DataFrame; see the module
    docstring for its columns."""
    pd = _pandas()
    t = np.asarray(arrays["t"], dtype=float)
    q = np.atleast_2d(np.asarray(arrays["q"], dtype=float))
    n = q.shape[1]
    columns = {"t": t}
    columns.update(zip(_columns("q", n), q.T))
    columns.update(zip(_columns("v", n), np.asarray(arrays["v"], dtype=float).T))
    columns.update(zip(_columns("tau", n), np.asarray(arrays["tau"], dtype=float).T))
    times = arrays.get("desired_times")
    if times is not None and np.asarray(times).size > 1:
        desired = _metrics.desired_at_samples(t, times, arrays["desired_postures"])
    else:
        desired = np.broadcast_to(np.asarray(arrays["qd"], dtype=float), q.shape)
    columns.update(zip(_columns("qd", n), desired.T))
    forces = np.asarray(arrays["force"], dtype=float).reshape(t.size, -1, 3)
    for k in range(forces.shape[1]):
        for axis, name in enumerate("xyz"):
            columns[f"force{k + 1}_{name}"] = forces[:, k, axis]
    if "disturbance_estimate" in arrays:
        columns.update(zip(_columns("estimate", n),
                           np.asarray(arrays["disturbance_estimate"], dtype=float).T))
        columns.update(zip(_columns("external_torque", n),
                           np.asarray(arrays["external_torque"], dtype=float).T))
    if "hand" in arrays and "desired_targets" in arrays and times is not None:
        hand = np.asarray(arrays["hand"], dtype=float).reshape(t.size, -1)
        target = _metrics.desired_at_samples(t, times, arrays["desired_targets"])
        target = np.asarray(target, dtype=float).reshape(t.size, -1)
        for axis in range(hand.shape[1]):
            columns[f"hand_{'xyz'[axis]}"] = hand[:, axis]
        for axis in range(target.shape[1]):
            columns[f"target_{'xyz'[axis]}"] = target[:, axis]
        columns["hand_error"] = _metrics.hand_position_error(hand, target)
    return pd.DataFrame(columns)


def metrics_table(run_metrics: dict):
    """``metrics.json``'s variants as a DataFrame indexed by ``variant``: each scalar a column,
    each per-joint list the columns ``name_j1..name_jn``, ``warnings`` joined by ``; ``."""
    pd = _pandas()
    entries = run_metrics.get("variants") or {}
    # A per-joint metric may be null in one variant (steady_offset without a long push) and a
    # list in another: its columns are name_j1..name_jn in every row, as in results.csv.
    joints: dict = {}
    for entry in entries.values():
        for key, value in entry.items():
            if isinstance(value, list) and key != "warnings":
                joints[key] = max(joints.get(key, 0), len(value))
    rows = {}
    for name, entry in entries.items():
        row = {}
        for key, value in entry.items():
            if key == "warnings" and isinstance(value, list):
                row[key] = "; ".join(map(str, value))
            elif key in joints:
                row.update({f"{key}_j{j + 1}": value[j] if value and j < len(value) else None
                            for j in range(joints[key])})
            else:
                row[key] = value
        rows[name] = row
    table = pd.DataFrame.from_dict(rows, orient="index")
    table.index.name = "variant"
    for column in table.columns:
        if column not in ("warnings", "divergence_reason"):
            table[column] = _typed_numbers(pd, table[column])
    return table


def _typed_numbers(pd, column):
    """A column of numbers and None: integers (nullable) if every value is one, else floats;
    left as it is if it holds anything else."""
    values = [v for v in column if v is not None and not (isinstance(v, float) and np.isnan(v))]
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in values):
        return column
    if values and all(isinstance(v, int) for v in values):
        return column.astype("Int64")
    return pd.to_numeric(column, errors="coerce").astype(float)


def load_run(folder) -> RunTables:
    """Read a run folder into :class:`RunTables`. A folder that cannot be read as a run raises
    :class:`~limb_mpc.diagrams.run_folder.RunFolderError` naming the file; without pandas,
    :class:`MissingExtraError`."""
    pd = _pandas()  # before the folder is read: the missing extra is the first thing to say
    saved = run_folder.load_run(folder)
    variants = {name: time_series(arrays) for name, arrays in saved.variants.items()}
    solver = {}
    for name, arrays in saved.variants.items():
        names = [str(column) for column in arrays["solver_status_columns"]]
        status = np.asarray(arrays["solver_status"], dtype=float).reshape(-1, len(names))
        table = pd.DataFrame(status, columns=names)
        table.insert(0, "solver_t", np.asarray(arrays["solver_t"], dtype=float))
        solver[name] = table
    return RunTables(Path(folder), variants, metrics_table(saved.metrics), solver, saved)


def _parse_cell(text: str):
    """A swept value as ``results.csv`` wrote it (a number's repr, or flow YAML), read by the
    scenario files' own YAML reader: PyYAML's safe loader would keep ``repr(1e-05)``, ``1e-05``,
    as text (YAML 1.1 floats need a dot), and ``repr`` writes ``inf`` and ``nan`` bare."""
    if text == "":
        return None
    if text in ("inf", "-inf", "nan"):
        return float(text)
    try:
        return parse_yaml_value(text, where="results.csv")
    except ScenarioError:
        return text


def load_sweep(folder):
    """A sweep folder's ``results.csv`` as a DataFrame, one row per point and variant (columns
    as in :mod:`limb_mpc.diagrams.sweep`): ``index`` and counts as integers, metrics as floats
    (an empty cell missing), ``status`` a category, ``point``, ``variant`` and ``error`` text, and
    each swept key's values parsed back from YAML (numbers as floats, a one-element list
    ``[0.1]`` as its number, anything else as the parsed value)."""
    from limb_mpc.diagrams.sweep import SWEEP_FILE, read_results_table

    pd = _pandas()
    columns, rows = read_results_table(folder)  # a damaged table is named, as load_run does
    raw = pd.DataFrame(rows, columns=columns, dtype=str)
    swept = _swept_keys(Path(folder) / SWEEP_FILE)
    table = pd.DataFrame(index=raw.index)
    for column in raw.columns:
        text = raw[column]
        if column in _LEAD_TEXT:
            table[column] = text.astype("string")
        elif column == "status":
            table[column] = text.astype("category")
        elif column == "index":
            table[column] = text.astype("int64")
        elif column in swept if swept is not None else not re.fullmatch(r"\w+", column):
            table[column] = _swept_column(pd, text)  # disturbances[0].magnitude, duration
        else:
            table[column] = _number_column(pd, text)
    return table


def _swept_keys(path: Path) -> set | None:
    """The key paths that a sweep folder's ``sweep.yaml`` sweeps (its grid and random keys),
    read as plain YAML; None without the file, when a column that is no bare name is a key
    path. A file that is there but damaged raises :class:`RunFolderError` naming it."""
    try:
        spec = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except UnicodeDecodeError as error:
        raise run_folder.RunFolderError(f"{path}: not text (not UTF-8 at byte {error.start})"
                                        ) from None
    except OSError as error:
        raise run_folder.RunFolderError(f"{path}: cannot be read: {error.strerror or error}"
                                        ) from None
    except yaml.YAMLError as error:
        raise run_folder.RunFolderError(f"{path}: not valid YAML, truncated or damaged "
                                        f"({' '.join(str(error).split())})") from None
    if not isinstance(spec, dict):
        raise run_folder.RunFolderError(f"{path}: must hold the sweep, a YAML mapping, got "
                                        f"{type(spec).__name__}")
    random = spec.get("random")
    keys = random.get("keys") if isinstance(random, dict) else None
    grid = spec.get("grid")
    return set(grid if isinstance(grid, dict) else {}) | set(keys or {})


def _number_column(pd, text):
    if (text == "").all():
        return pd.Series([np.nan] * len(text), index=text.index, dtype=float)
    if text.str.fullmatch(r"-?\d+|").all():
        return pd.to_numeric(text.replace("", None)).astype("Int64")
    numbers = pd.to_numeric(text.replace("", None), errors="coerce")
    if numbers.notna().sum() == (text != "").sum():
        return numbers.astype(float)
    return text.astype("string")  # not a number after all: kept as written


def _swept_column(pd, text):
    values = [_parse_cell(cell) for cell in text]
    values = [v[0] if isinstance(v, list) and len(v) == 1 else v for v in values]
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                       for v in present):
        return pd.Series(values, index=text.index, dtype=float)
    return pd.Series(values, index=text.index, dtype=object)
