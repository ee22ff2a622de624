"""The run folder that ``limb-mpc run`` writes, in one place: its files, its arrays, the writer
and the loader.

.. code-block:: text

    runs/<name>/                   replaced whole by a rerun (limb_mpc.diagrams.runner)
        metrics.json               {"scenario": name, "warnings": [...], "variants": {V: {...}}}
        timeseries.npz             per variant V the arrays "V/<key>", key in ARRAY_KEYS
        scenario.yaml              the resolved scenario: every value spelled out, and per
                                   variant the top-level keys that differ from the base;
                                   ``limb-mpc run runs/<name>/scenario.yaml`` reruns it
        angle_error.png, ...       the figures of limb_mpc.diagrams.plots.plot_run
    runs/<name>.animations/        files made from a run afterwards, which a rerun leaves alone
        <variant>.gif              ``limb-mpc animate`` (limb_mpc.diagrams.animation)

The arrays of a variant (:data:`ARRAY_KEYS`): ``t`` (N,) s; ``q``, ``v``, ``tau`` (N, n) in
rad, rad/s, N m; ``force`` (N, 3m), the m disturbances' world-frame force vectors (N);
``solver_t`` (K,) s, the controller's update times, and ``solver_status`` (K, C), one row per
update, whose C columns are named by ``solver_status_columns`` (C,) (the names of
``limb_mpc.systems.control.mpc_status.SolverStatus``); the scenario's ``qd`` (n,) rad; the plant's
``tau_lower``, ``tau_upper`` (n,) N m, ``q_lower``, ``q_upper`` (n,) rad and DH ``link_lengths``
(n,) m, the ``a`` column; per disturbance ``disturbance_windows`` (m, 2) [start, end] s,
``disturbance_kinds`` (m,) text, ``disturbance_links`` (m,) 1-based and ``disturbance_points``
(m, 3) m, where it acts in its link's DH frame. Written when present (:data:`OPTIONAL_ARRAY_KEYS`,
described in :func:`limb_mpc.diagrams.runner.variant_arrays`): the desired postures of a
reaching task and the times they become active, their hand targets and the hand's position;
with a disturbance observer, its ``disturbance_estimate`` (N, n) N m and the ``external_torque``
(N, n) N m the pushes really put on the joints, sum_p J_p(q)^T F_p at each sample; with
fatigue (:data:`FATIGUE_ARRAY_KEYS`), the muscles' residual ``capacity`` (N, 2n), the fraction
of the fresh strength each direction can still give (the positive-torque pools, then the
negative), their ``compartments`` (N, 4n) ``[MA+, MA-, MF+, MF-]``, and the fresh strength
``strength_lower``, ``strength_upper`` (N, n) N m at each sample.

Reading needs numpy and PyYAML, not Drake, so a run's figures can be redrawn anywhere; text is
saved as numpy unicode arrays, so no pickle is needed (or allowed) to read it.

A folder that cannot be read as a run, a file truncated or damaged, an array missing or of the
wrong shape, an npz holding pickled objects, is a :class:`RunFolderError`: one line naming the
file and what is wrong (:func:`load_run`, the one reader); a missing file is also a
``FileNotFoundError``. Figures, animations and replays read a folder through
:func:`load_run_to_draw`, which ends each variant at its last finite sample: a run that diverged
may hold infinities or NaN at its end, and what came before is still worth drawing.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

__all__ = [
    "METRICS_FILE",
    "TIMESERIES_FILE",
    "SCENARIO_FILE",
    "RUN_FILES",
    "ANIMATIONS_SUFFIX",
    "ARRAY_KEYS",
    "json_safe",
    "OPTIONAL_ARRAY_KEYS",
    "OBSERVER_ARRAY_KEYS",
    "FATIGUE_ARRAY_KEYS",
    "SavedRun",
    "RunFolderError",
    "MissingRunFile",
    "load_run",
    "load_run_to_draw",
    "finite_part",
    "NAME_MAX",
    "fitting_name",
    "check_name_lengths",
    "write_run",
    "is_run_folder",
    "animations_folder",
]

METRICS_FILE = "metrics.json"
TIMESERIES_FILE = "timeseries.npz"
SCENARIO_FILE = "scenario.yaml"
RUN_FILES = (METRICS_FILE, TIMESERIES_FILE, SCENARIO_FILE)
ANIMATIONS_SUFFIX = ".animations"
ARRAY_KEYS = ("t", "q", "v", "tau", "force", "solver_t", "solver_status",
              "solver_status_columns", "qd", "tau_lower", "tau_upper", "q_lower", "q_upper",
              "disturbance_windows", "disturbance_kinds", "disturbance_links",
              "disturbance_points", "link_lengths")
# The arrays of a variant whose controller has a disturbance observer, and no other's.
OBSERVER_ARRAY_KEYS = ("disturbance_estimate", "external_torque")
# The arrays of a variant whose muscles tire (arm.fatigue).
FATIGUE_ARRAY_KEYS = ("capacity", "compartments", "strength_lower", "strength_upper")
OPTIONAL_ARRAY_KEYS = ("desired_times", "desired_postures", "desired_targets", "hand",
                       *OBSERVER_ARRAY_KEYS, *FATIGUE_ARRAY_KEYS)


# The shape of each array of a variant, by symbols that all its arrays share: N samples, n
# joints, K controller updates, C status columns (see the module docstring); ``3f``, ``2n``: a
# multiple of 3, twice n; ``*``: any size (each figure reads only the disturbances it finds, so their
# arrays need not agree in number: a folder without disturbances may hold one zero force).
ARRAY_SHAPES = {
    "t": ("N",), "q": ("N", "n"), "v": ("N", "n"), "tau": ("N", "n"), "force": ("N", "3f"),
    "solver_t": ("K",), "solver_status": ("K", "C"), "solver_status_columns": ("C",),
    "qd": ("n",), "tau_lower": ("n",), "tau_upper": ("n",), "q_lower": ("n",),
    "q_upper": ("n",), "disturbance_windows": ("*", 2), "disturbance_kinds": ("*",),
    "disturbance_links": ("*",), "disturbance_points": ("*", 3), "link_lengths": ("n",),
    "disturbance_estimate": ("N", "n"), "external_torque": ("N", "n"),
    "capacity": ("N", "2n"), "compartments": ("N", "4n"), "strength_lower": ("N", "n"),
    "strength_upper": ("N", "n"),
}
# The arrays every figure and animation reads; older folders may lack the others.
REQUIRED_ARRAYS = ("t", "q", "v", "tau", "force", "solver_t", "solver_status",
                   "solver_status_columns", "qd", "disturbance_points")


# The longest file name, in bytes, of the file systems limb-mpc writes to (ext4, XFS, Btrfs, tmpfs,
# APFS): a longer one cannot be made whatever the folder.
NAME_MAX = 255


def fitting_name(head: str, tail: str, room: int = 0) -> str:
    """``head + tail`` with ``head`` cut (whole characters, from its end) so that the name and
    ``room`` more bytes fit :data:`NAME_MAX`: the temporary names beside an output
    (``.<name>.partial-...``) fit whenever the output's own name does."""
    limit = NAME_MAX - room - len(os.fsencode(tail))
    while len(os.fsencode(head)) > limit:
        head = head[:-1]
    return head + tail


def check_name_lengths(path, where: str) -> None:
    """Raise :class:`~limb_mpc.scenarios.errors.ScenarioError` naming ``where`` if a part of
    ``path`` is longer than a file name can be (:data:`NAME_MAX` bytes)."""
    from limb_mpc.scenarios.errors import ScenarioError

    for part in Path(path).parts:
        size = len(os.fsencode(part))
        if size > NAME_MAX:
            raise ScenarioError(f"{where}: {part[:40]}... is {size} bytes long, past the "
                                f"{NAME_MAX} bytes a file name can have; choose a shorter name, "
                                f"got {str(path)!r}")


class RunFolderError(ValueError):
    """A run folder, or a file read from or written beside one, that cannot be used as asked.
    The message is one line: ``"<file>: <what is wrong>"``."""

    def __init__(self, message: str = ""):
        super().__init__(" ".join(str(message).split()))


class MissingRunFile(RunFolderError, FileNotFoundError):
    """A file of a run folder that is not there."""


@dataclass
class SavedRun:
    """A run folder as read back by :func:`load_run`.

    ``variants`` holds each variant's arrays (``{variant: {key: array}}``, in saved order),
    ``metrics`` the contents of ``metrics.json`` (``{}`` if it is missing) and ``scenario`` the
    resolved scenario of ``scenario.yaml`` as plain data (``None`` if it is missing).
    """

    folder: Path
    variants: dict[str, dict[str, np.ndarray]]
    metrics: dict
    scenario: dict | None

    def variant_scenario(self, variant: str) -> dict:
        """The resolved scenario of one variant: the base with the variant's top-level
        overrides (a null override removes the key), as ``scenario.yaml`` records it."""
        if self.scenario is None:
            raise MissingRunFile(f"{self.folder / SCENARIO_FILE}: missing; it holds the "
                                 f"resolved scenario of the run")
        if variant not in self.variants:
            raise ValueError(f"variant: must be one of {', '.join(self.variants)}, "
                             f"got {variant!r}")
        document = {key: value for key, value in self.scenario.items() if key != "variants"}
        for entry in self.scenario.get("variants") or []:
            if entry.get("name") == variant:
                for key, value in (entry.get("overrides") or {}).items():
                    if value is None:
                        document.pop(key, None)
                    else:
                        document[key] = value
        return document

    def arm(self, variant: str):
        """The simulated arm of ``variant`` (:class:`limb_mpc.systems.body.arm_parameters.
        ArmParameters`), rebuilt from the resolved scenario's ``arm``, which spells out every
        field (named by its ``preset`` where it has one)."""
        from limb_mpc.systems.body.arm_parameters import ArmParameters

        arm = self.variant_scenario(variant).get("arm")
        fields = {f.name for f in dataclasses.fields(ArmParameters) if f.init}
        if not isinstance(arm, dict):
            raise RunFolderError(f"{self.folder / SCENARIO_FILE}: arm: must be the resolved "
                                 f"arm's fields, got {type(arm).__name__}")
        values = {key: value for key, value in arm.items() if key in fields}
        if "name" not in values and isinstance(arm.get("preset"), str):
            values["name"] = arm["preset"]
        missing = sorted(fields - set(values) - {"name", "gravity"})
        if missing:
            raise RunFolderError(f"{self.folder / SCENARIO_FILE}: arm: must spell out every "
                                 f"field of the arm, missing {', '.join(missing)}")
        try:
            return ArmParameters(**values)
        except (TypeError, ValueError) as error:
            raise RunFolderError(f"{self.folder / SCENARIO_FILE}: arm: {error}") from None

    def solver_status(self, variant: str, column: str) -> np.ndarray:
        """One column (K,) of ``variant``'s ``solver_status``, by its name in
        ``solver_status_columns`` (e.g. ``"solve_time_s"``)."""
        arrays = self.variants[variant]
        names = [str(name) for name in arrays["solver_status_columns"]]
        if column not in names:
            raise ValueError(f"column: must be one of {', '.join(names)}, got {column!r}")
        return arrays["solver_status"][:, names.index(column)]


def load_run(folder) -> SavedRun:
    """Read a run folder: every variant's arrays, the metrics and the resolved scenario.

    Raises :class:`RunFolderError` naming the file for anything that cannot be read as a run
    (:class:`MissingRunFile`, a ``FileNotFoundError`` too, if there is no ``timeseries.npz``).
    """
    folder = Path(folder)
    variants = _read_arrays(folder / TIMESERIES_FILE)
    for variant, arrays in variants.items():
        _check_shapes(folder / TIMESERIES_FILE, variant, arrays)
    metrics_path = folder / METRICS_FILE
    metrics = _read_text(metrics_path, json.loads, "JSON") if metrics_path.exists() else {}
    if not isinstance(metrics, dict):
        raise RunFolderError(f"{metrics_path}: must hold a JSON object of the run's metrics, "
                             f"got {type(metrics).__name__}")
    scenario_path = folder / SCENARIO_FILE
    scenario = None
    if scenario_path.exists():
        scenario = _read_text(scenario_path, yaml.safe_load, "YAML")
        if not isinstance(scenario, dict):
            got = "nothing (the file is empty or truncated)" if scenario is None else \
                type(scenario).__name__
            raise RunFolderError(f"{scenario_path}: must hold the resolved scenario, a YAML "
                                 f"mapping, got {got}")
    return SavedRun(folder, variants, metrics, scenario)


def load_run_to_draw(folder) -> SavedRun:
    """:func:`load_run`, each variant cut to its samples before the first one that is not
    finite (:func:`finite_part`), with a warning line on standard error for each variant cut.
    Raises :class:`RunFolderError` naming the file and the array if a variant has nothing
    finite to draw."""
    from limb_mpc.diagrams.progress import note

    saved = load_run(folder)
    path = saved.folder / TIMESERIES_FILE
    for variant in list(saved.variants):
        arrays, cut = finite_part(path, variant, saved.variants[variant])
        saved.variants[variant] = arrays
        if cut:
            note(f"warning: {cut}")
    return saved


def finite_part(path: Path, variant: str, arrays: dict) -> tuple[dict, str]:
    """A variant's ``arrays`` up to the first sample where ``t`` or an array of samples (N
    rows) is not finite, and what was cut ("" if nothing): ``"<path>: <variant>/<array>: not
    finite from t = 1.234 s on (sample 124 of 200); drawn up to there"``. The controller's
    updates after the last sample kept are cut too. Raises :class:`RunFolderError` if the first
    sample is not finite."""
    t = np.asarray(arrays["t"])
    # The arrays of one row per sample (the hand's position too); not the desired postures and
    # targets, whose rows are the task's and which need not be finite.
    sampled = [name for name, value in arrays.items()
               if (ARRAY_SHAPES.get(name, ("",))[0] == "N" or name == "hand")
               and np.ndim(value) >= 1 and len(value) == len(t)
               and np.asarray(value).dtype.kind in "fc"]
    first, culprit = len(t), None
    for name in ["t", *(n for n in sampled if n != "t")]:
        bad = ~np.isfinite(np.asarray(arrays[name]).reshape(len(t), -1)).all(axis=1)
        if bad.any() and int(np.argmax(bad)) < first:
            first, culprit = int(np.argmax(bad)), name
    if culprit is None:
        return arrays, ""
    if first == 0:
        raise RunFolderError(f"{path}: {variant}/{culprit}: not finite from its first sample "
                             f"on, so there is nothing to draw; the run diverged at once or the "
                             f"folder is damaged")
    kept = dict(arrays)
    for name in sampled:
        kept[name] = np.asarray(arrays[name])[:first]
    if "solver_t" in arrays:
        updates = np.asarray(arrays["solver_t"]) <= t[first - 1]
        for name in ("solver_t", "solver_status"):
            if name in arrays and len(arrays[name]) == len(updates):
                kept[name] = np.asarray(arrays[name])[updates]
    where = f"t = {float(t[first]):.6g} s" if np.isfinite(t[first]) else f"sample {first + 1}"
    return kept, (f"{path}: {variant}/{culprit}: not finite from {where} on (sample {first + 1} "
                  f"of {len(t)}); drawn up to there")


def _read_arrays(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """Every variant's arrays of ``timeseries.npz``: a damaged archive (truncated, not a zip,
    a member that fails its checksum) or pickled objects are a :class:`RunFolderError`."""
    if not path.exists():
        raise MissingRunFile(f"{path}: missing, so {path.parent} is not a run folder (a run "
                             f"writes it with metrics.json and scenario.yaml)")
    variants: dict[str, dict[str, np.ndarray]] = {}
    key = None
    try:
        with np.load(path, allow_pickle=False) as saved:
            if not hasattr(saved, "files"):  # a bare .npy array, not an archive
                raise RunFolderError(f"{path}: not a numpy .npz archive of named arrays, got "
                                     f"one bare array")
            for key in saved.files:
                variant, _, name = key.partition("/")
                if name:
                    variants.setdefault(variant, {})[name] = saved[key]
    except RunFolderError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as error:
        within = f"{key}: " if key is not None else ""
        if "allow_pickle" in str(error) and key is not None:  # (numpy tries a file that is
            # no archive at all as a pickle, and says so: that is the message below)
            raise RunFolderError(f"{path}: {within}holds pickled Python objects, which are "
                                 f"never loaded (a run saves numbers and text only)") from None
        problem = ("not a zip file" if key is None and "pickle" in str(error)
                   else " ".join(str(error).split()) or type(error).__name__)
        raise RunFolderError(f"{path}: {within}cannot be read as a numpy .npz archive, "
                             f"truncated or damaged ({problem}); rerun the scenario") from None
    if not variants:
        raise RunFolderError(f"{path}: holds no variant arrays (names like known/q)")
    return variants


def _read_text(path: Path, parse, language: str):
    try:
        return parse(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as error:
        problem = getattr(error, "strerror", None) or getattr(error, "reason", None) or error
        raise RunFolderError(f"{path}: cannot be read: {problem}") from None
    except (ValueError, yaml.YAMLError) as error:  # json.JSONDecodeError is a ValueError
        problem = " ".join(str(error).split())
        raise RunFolderError(f"{path}: not valid {language}, truncated or damaged "
                             f"({problem})") from None


def _check_shapes(path: Path, variant: str, arrays: dict) -> None:
    """Every array of :data:`REQUIRED_ARRAYS` present and every array of the shape
    :data:`ARRAY_SHAPES` gives, its symbols agreeing across the arrays (a short array is one
    whose samples do not match ``t``'s)."""
    missing = [name for name in REQUIRED_ARRAYS if name not in arrays]
    if missing:
        raise RunFolderError(f"{path}: variant {variant}: missing arrays {', '.join(missing)}")
    sizes: dict[str, int] = {}
    for name, shape in ARRAY_SHAPES.items():
        if name not in arrays:
            continue
        actual = np.shape(arrays[name])
        ok = len(actual) == len(shape)
        for symbol, size in zip(shape, actual) if ok else ():
            factor, letter = (int(symbol[0]), symbol[1:]) \
                if isinstance(symbol, str) and symbol[0].isdigit() else (1, symbol)
            if letter == "*":
                continue
            if isinstance(letter, int):
                ok = ok and size == letter
            elif letter in sizes:
                ok = ok and size == factor * sizes[letter]
            elif size % factor == 0:
                sizes[letter] = size // factor
            else:
                ok = False
        if not ok:
            expected = ", ".join(str(symbol) + (f" = {sizes[symbol]}" if symbol in sizes else "")
                                 for symbol in shape)
            raise RunFolderError(f"{path}: {variant}/{name}: must have shape ({expected}), got "
                                 f"{actual}; the folder is damaged, rerun the scenario")
    if sizes.get("N", 0) < 1:
        raise RunFolderError(f"{path}: {variant}/t: holds no samples")


def json_safe(value):
    """``value`` as JSON can hold it: numpy arrays and scalars as lists and numbers, keys as
    text, and NaN or an infinity as null (``metrics.json`` is written with allow_nan=False)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_run(folder, metrics: dict, variants: dict[str, dict], scenario_text: str) -> None:
    """Write ``metrics.json``, ``timeseries.npz`` (every key of :data:`ARRAY_KEYS` of every
    variant, in order) and ``scenario.yaml`` into the existing ``folder``."""
    folder = Path(folder)
    for name, arrays in variants.items():
        missing = [key for key in ARRAY_KEYS if key not in arrays]
        if missing:
            raise ValueError(f"variants[{name!r}]: missing arrays {', '.join(missing)}")
    (folder / METRICS_FILE).write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    np.savez_compressed(folder / TIMESERIES_FILE,
                        **{f"{name}/{key}": np.asarray(arrays[key])
                           for name, arrays in variants.items()
                           for key in ARRAY_KEYS + OPTIONAL_ARRAY_KEYS if key in arrays})
    # UTF-8 whatever the locale, as the scenario reader reads it.
    (folder / SCENARIO_FILE).write_text(scenario_text, encoding="utf-8")


def is_run_folder(folder) -> bool:
    """Whether ``folder`` holds a run's arrays."""
    return (Path(folder) / TIMESERIES_FILE).is_file()


def animations_folder(folder) -> Path:
    """Where the files made from run ``folder`` afterwards go: ``<folder>.animations`` beside
    it, so that a rerun, which replaces the run folder whole, does not delete them (the run's
    name cut as much as a file name's length needs: :func:`fitting_name`)."""
    folder = Path(folder)
    if not folder.name:  # "." or "/"
        folder = folder.absolute()
    return folder.parent / fitting_name(folder.name, ANIMATIONS_SUFFIX)
