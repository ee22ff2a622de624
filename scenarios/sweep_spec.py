"""A sweep file read and expanded into points, every value validated before anything runs.

A sweep file names a ``base`` scenario (a bundled name or a path, relative to the sweep file
when it is one) and how its values vary::

    base: case1
    grid:                                   # key paths (the --set syntax) -> values, crossed
      disturbances[0].magnitude: [2.0, 8.0]
      duration: [0.6]
    random:                                 # samples drawn from the seed alone
      samples: 20
      seed: 1
      keys:
        disturbances[0].link: {choice: [1, 2, 3]}
        disturbances[0].magnitude: {uniform: [1.0, 20.0]}
        disturbances[0].direction_deg: {normal: [90.0, 10.0]}
    variants: [unknown, known]              # of the base, run at every point (default: all)

The points are the grid's crossing (the first key varies slowest), each crossed with every
random sample; the samples are drawn in the main process, in order, from ``numpy``'s
``default_rng(seed)`` (one draw per key per sample, in the file's key order), so they depend on
the seed only, never on the engine or the number of workers. A point's id is a hash of the base
scenario's file data, its variants and the point's values (:func:`point_id`), known without
resolving the point, so a rerun recognises the points it has already run before it resolves any.

Validation is per value, not per point: the number of points is computed (and capped at
:data:`MAX_POINTS`) before any is built, then every distinct value of each grid key, each
``choice`` of a random key and the smallest and largest draw of a ``uniform`` or ``normal`` key
is checked once, set alone on the base, naming the first point that has it. A sweep of 100,000
points thus costs a few validations per key, not 100,000. A point is resolved and validated
whole in the main process as it is handed to the engine (:meth:`SweepPoint.resolved`), and its
workers get its typed scenarios; a check above that was the point itself (a sweep of one key,
or of one key and others of one value each: ``duration: [1.5]``) is kept for it, so no point is
resolved twice. Values that are each valid but clash (a
``distance`` past the end of a chosen ``link``) make that point's record ``failed``, with the
same message naming the point and the key path, and the others go on.
"""

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from limb_mpc.scenarios.errors import ScenarioError, fail, labelled
from limb_mpc.scenarios.key_paths import check_key_path
from limb_mpc.scenarios.loading import (ScenarioSource, SetArgument, load_and_validate,
                                        read_scenario)
from limb_mpc.scenarios import bundled_sweeps
from limb_mpc.scenarios.schema import Scenario
from limb_mpc.scenarios.work import CAPS
from limb_mpc.scenarios.yaml_io import flow_yaml, read_scenario_file

__all__ = ["SWEEP_KEYS", "DISTRIBUTIONS", "MAX_POINTS", "SweepSpec", "SweepPoint",
           "read_sweep", "point_count", "sweep_points", "point_id"]

SWEEP_KEYS = ("description", "base", "grid", "random", "variants")
DISTRIBUTIONS = ("uniform", "normal", "choice")
MAX_POINTS = 1_000_000


@dataclass
class SweepSpec:
    """A sweep file as read: where it is, its base scenario and what varies."""

    path: Path
    base: str
    grid: dict = field(default_factory=dict)  # key path -> [values]
    samples: int = 0
    seed: int = 0
    distributions: dict = field(default_factory=dict)  # key path -> (name, parameters)
    variants: list | None = None
    description: str = ""

    @property
    def swept_keys(self) -> list[str]:
        return list(self.grid) + [k for k in self.distributions if k not in self.grid]


@dataclass
class SweepPoint:
    """One point: its place in the sweep, the values it sets, its variants' names, and the base
    file read once (shared by every point) that :meth:`resolved` resolves them from."""

    index: int
    values: dict  # key path -> value
    point_id: str
    variants: list  # [variant name]
    source: ScenarioSource
    label: str  # how errors name the sweep file
    force: bool = False  # past the work caps
    # The variants as validation resolved them, when that check was this very point.
    checked: list | None = field(default=None, repr=False, compare=False)

    def resolved(self, variants=None) -> list[tuple[str, Scenario]]:
        """``[(name, Scenario)]`` of the named variants (default: all), resolved and validated
        whole: the base's data with each variant's overrides and then the point's values
        written, exactly as ``limb-mpc run BASE --variant V --set key=value ...`` resolves it.
        Raises :class:`ScenarioError` naming the sweep file, the point and the key path."""
        names = list(variants) if variants is not None else list(self.variants)
        if self.checked is not None:
            checked, self.checked = dict(self.checked), None  # handed on once
            if all(name in checked for name in names):
                return [(name, checked[name]) for name in names]
        sets = [_set(key, value) for key, value in self.values.items()]
        try:
            _, _, resolved = load_and_validate(self.source, names, sets, with_base=False,
                                               caps=None if self.force else CAPS)
        except ScenarioError as error:
            raise _point_error(self.label, self.index, error) from None
        return [(name, scenario) for name, scenario, _ in resolved]

    def resolve(self, variant: str) -> Scenario:
        """This point's ``variant``, resolved and validated (:meth:`resolved`)."""
        return self.resolved([variant])[0][1]


def _locate(path_or_name) -> Path:
    text = str(path_or_name)
    bundled = bundled_sweeps()
    if text in bundled and not Path(text).exists():
        return bundled[text]
    path = Path(text)
    if not path.is_file():
        raise ScenarioError(f"{text}: not a bundled sweep ({', '.join(bundled)}) nor a sweep "
                            f"file, got {text!r}")
    return path


def _number(path: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        fail(path, "must be a finite number", value)
    return float(value)


def _distribution(path: str, raw: Any) -> tuple[str, list]:
    if not isinstance(raw, dict) or len(raw) != 1 or next(iter(raw)) not in DISTRIBUTIONS:
        fail(path, "must be one of {uniform: [lo, hi]}, {normal: [mean, std]}, "
             "{choice: [values...]}", raw)
    (name, parameters), = raw.items()
    if name == "choice":
        if not isinstance(parameters, list) or not parameters:
            fail(f"{path}.choice", "must be a non-empty list of values", parameters)
        return name, list(parameters)
    if not isinstance(parameters, list) or len(parameters) != 2:
        fail(f"{path}.{name}", "must be a list of two numbers", parameters)
    first, second = (_number(f"{path}.{name}[{i}]", v) for i, v in enumerate(parameters))
    if name == "uniform" and not first <= second:
        fail(f"{path}.uniform", "must be [lo, hi] with lo <= hi", parameters)
    if name == "normal" and second < 0:
        fail(f"{path}.normal[1]", "the standard deviation must be >= 0", parameters)
    return name, [first, second]


def _count(path: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        fail(path, f"must be an integer >= {low}", value)
    return value


def read_sweep(path_or_name) -> SweepSpec:
    """Read and check a sweep file (a bundled sweep's name or a path); raises
    :class:`ScenarioError` naming the file and key."""
    path = _locate(path_or_name)
    data = read_scenario_file(path)
    with labelled(str(path)):
        spec = _spec(path, data)
    _check_count(spec)  # from the lengths: a huge grid is refused before it is built
    return spec


def _spec(path: Path, data: dict) -> SweepSpec:
    """The sweep file's checked data; an error names the key path only."""
    for key in data:
        if key not in SWEEP_KEYS:
            fail(str(key), f"unknown key (known keys: {', '.join(SWEEP_KEYS)})", data[key])
    base = data.get("base")
    if not isinstance(base, str) or not base:
        fail("base", "must name a bundled scenario or a scenario file", base)
    if ("/" in base or base.endswith((".yaml", ".yml"))) and not Path(base).is_absolute():
        base = str(path.parent / base)  # a path is relative to the sweep file
    grid = data.get("grid") or {}
    if not isinstance(grid, dict):
        fail("grid", "must be a mapping of key paths to lists of values", grid)
    for key, values in grid.items():
        with labelled("grid"):
            check_key_path(key, values)
        if not isinstance(values, list) or not values:
            fail(f"grid.{key}", "must be a non-empty list of values", values)
    spec = SweepSpec(path=path, base=base, grid=dict(grid),
                     description=str(data.get("description") or ""))
    random = data.get("random")
    if random is not None:
        if not isinstance(random, dict):
            fail("random", "must be a mapping with keys samples, seed and keys", random)
        for key in random:
            if key not in ("samples", "seed", "keys"):
                fail(f"random.{key}", "unknown key (known keys: samples, seed, keys)",
                     random[key])
        spec.samples = _count("random.samples", random.get("samples"), 1)
        spec.seed = _count("random.seed", random.get("seed", 0), 0)
        keys = random.get("keys")
        if not isinstance(keys, dict) or not keys:
            fail("random.keys", "must map key paths to distributions", keys)
        for key, raw in keys.items():
            with labelled("random.keys"):
                check_key_path(key, raw)
            if key in grid:
                fail(f"random.keys.{key}", "is swept by the grid already", raw)
            spec.distributions[key] = _distribution(f"random.keys.{key}", raw)
    variants = data.get("variants")
    if variants is not None:
        if not isinstance(variants, list) or not variants or not all(
                isinstance(v, str) for v in variants):
            fail("variants", "must be a non-empty list of the base's variant names",
                 variants)
        spec.variants = list(variants)
    if not spec.grid and not spec.distributions:
        fail("grid", "a sweep needs a grid or random keys", None)
    return spec


def _draw(rng: np.random.Generator, name: str, parameters: list):
    if name == "uniform":
        return float(rng.uniform(*parameters))
    if name == "normal":
        return float(rng.normal(*parameters))
    return parameters[int(rng.integers(len(parameters)))]


def point_count(spec: SweepSpec) -> int:
    """How many points the sweep has, from the lengths alone (nothing is built)."""
    return math.prod(len(values) for values in spec.grid.values()) * max(1, spec.samples)


def _check_count(spec: SweepSpec) -> None:
    count = point_count(spec)
    if count > MAX_POINTS:
        path = "random.samples" if spec.samples > 1 and count // spec.samples <= MAX_POINTS \
            else "grid"
        raise ScenarioError(f"{spec.path}: {path}: {count} points, more than the {MAX_POINTS} "
                            f"a sweep may have, got {count}")


def _assignments(spec: SweepSpec) -> list[dict]:
    _check_count(spec)
    grid = [dict(zip(spec.grid, values)) for values in itertools.product(*spec.grid.values())]
    if not spec.distributions:
        return grid
    rng = np.random.default_rng(spec.seed)
    samples = [{key: _draw(rng, *dist) for key, dist in spec.distributions.items()}
               for _ in range(spec.samples)]
    return [{**point, **sample} for point in grid for sample in samples]


def _canonical(value) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str).encode()


def point_id(base: dict, values: dict) -> str:
    """A hash of a point: its base scenario's data (the file's, with the variants swept) and the
    values it sets, 16 hex digits."""
    return _point_hash(hashlib.sha256(_canonical(base)), values)


def _point_hash(base_hash, values: dict) -> str:
    digest = base_hash.copy()  # the base hashed once for every point
    digest.update(b"\0" + _canonical(values))
    return digest.hexdigest()[:16]


def _set(key: str, value) -> SetArgument:
    return SetArgument(key, value, text=f"{key}={flow_yaml(value)}")


def _point_error(label: str, index: int, error: ScenarioError) -> ScenarioError:
    return ScenarioError(f"{label}: point {index}: {str(error).removeprefix('--set ')}")


def _values_to_check(spec: SweepSpec, assignments: list[dict]) -> dict:
    """(key, value as JSON) -> (the first point index with it, the value): every distinct grid
    value and ``choice``, and the extreme draws of a ``uniform`` or ``normal`` key."""
    checks = {}
    ranged = {key for key, (name, _) in spec.distributions.items() if name != "choice"}
    extremes = {}
    for index, values in enumerate(assignments):
        for key, value in values.items():
            if key in ranged:
                low, high = extremes.get(key, ((index, value), (index, value)))
                extremes[key] = (min(low, (index, value), key=lambda p: p[1]),
                                 max(high, (index, value), key=lambda p: p[1]))
            else:
                checks.setdefault((key, _canonical(value)), (index, value))
    for key, pair in extremes.items():
        for index, value in pair:
            checks.setdefault((key, _canonical(value)), (index, value))
    return checks


def sweep_points(spec: SweepSpec, force: bool = False) -> list[SweepPoint]:
    """Every point, its values validated one by one (module docstring): each value is set on
    the base with the first point's other values, so a value that needs another key's (a
    duration that only a short ``controller.dt`` keeps within the caps) is checked as a point
    would be. The first bad value raises :class:`ScenarioError` naming the sweep file, the first
    point that has it and the key path."""
    label = str(spec.path)
    source = read_scenario(spec.base)
    caps = None if force else CAPS
    assignments = _assignments(spec)
    context = assignments[0]
    names: list = []
    checked = {}  # point index -> its variants, when a check set exactly its values in order
    for (key, _), (index, value) in _values_to_check(spec, assignments).items():
        # The value checked is set last, so an error it causes is blamed on it.
        sets = [_set(k, v) for k, v in context.items() if k != key] + [_set(key, value)]
        # A check of the point's own values is the point: set in its order, as resolved()
        # would, it is kept for it; an error is still blamed on the value checked, set last.
        point = assignments[index] == {**context, key: value}
        ordered = [_set(k, v) for k, v in assignments[index].items()] if point else sets
        try:
            _, _, resolved = load_and_validate(source, spec.variants, ordered, caps=caps,
                                               with_base=False)
        except ScenarioError as error:
            if ordered is not sets:
                try:
                    load_and_validate(source, spec.variants, sets, caps=caps, with_base=False)
                except ScenarioError as blamed:
                    error = blamed
            raise _point_error(label, index, error) from None
        names = names or [name for name, _, _ in resolved]
        if point:
            checked[index] = [(name, scenario) for name, scenario, _ in resolved]
    swept = ScenarioSource(source.path, source.data,
                           [v for v in source.variants if v.name in names], source.label)
    identity = {"base": source.data, "variants": [[v.name, v.overrides]
                                                   for v in swept.variants]}
    base_hash = hashlib.sha256(_canonical(identity))
    return [SweepPoint(index, values, _point_hash(base_hash, values), names, swept, label,
                       force, checked.get(index))
            for index, values in enumerate(assignments)]

