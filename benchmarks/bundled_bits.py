"""Every bundled scenario's arrays, written once and compared bit for bit with another checkout's.

A refactoring that should not change a single number is checked by running this on the code
before it and after it:

    python benchmarks/bundled_bits.py run  OUT_BEFORE      # on the old checkout
    python benchmarks/bundled_bits.py run  OUT_AFTER       # on the new one
    python benchmarks/bundled_bits.py compare OUT_BEFORE OUT_AFTER

``run`` runs every variant of every bundled scenario (``limb-mpc list``) into ``OUT/<name>``
without figures, and every bundled sweep into ``OUT/sweeps/<name>`` (``--no-sweeps`` skips
them). ``compare`` prints, for every array of every variant, whether its bits are equal and
otherwise the largest difference, and the sweeps' ``results.csv`` cell by cell; the solve-time
column of the solver status (the wall clock of each solve) is left out, being a measurement. It
writes the table as JSON (``--json``) and exits 1 if anything differs by more than ``--within``
(0: the bits).
"""

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

# The solver-status column that holds each solve's wall time: a measurement, not a result.
TIMING_COLUMNS = ("solve_time_s",)
# results.csv columns that hold measured times.
TIMING_FIELDS = ("wall_time_s", "solve_time_ms_median", "solve_time_ms_p95", "real_time_factor")


def run(out: Path, sweeps: bool, jobs: int) -> None:
    import limb_mpc
    from limb_mpc.scenarios import bundled_scenarios, bundled_sweeps

    out.mkdir(parents=True, exist_ok=True)
    for name, path in bundled_scenarios().items():
        print(f"run {name}", flush=True)
        limb_mpc.run_scenario(path, out=out / name, plots=False, jobs=jobs, force=True)
    if sweeps:
        for name, path in bundled_sweeps().items():
            print(f"sweep {name}", flush=True)
            limb_mpc.sweep(path, out=out / "sweeps" / name, jobs=jobs, force=True)


def _arrays(folder: Path) -> dict:
    with np.load(folder / "timeseries.npz", allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def _variant_arrays(arrays: dict) -> dict:
    """``timeseries.npz``'s keys ``<variant>/<array>`` grouped by variant."""
    variants: dict = {}
    for key, value in arrays.items():
        variant, _, name = key.partition("/")
        variants.setdefault(variant, {})[name] = value
    return variants


def _difference(a: np.ndarray, b: np.ndarray) -> float | None:
    """0.0 for equal bits, the largest absolute difference otherwise, None if not comparable."""
    if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
        return None
    if a.dtype.kind not in "fc":
        return 0.0 if np.array_equal(a, b) else None
    if a.tobytes() == b.tobytes():
        return 0.0
    same_nan = np.isnan(a) == np.isnan(b)
    if not same_nan.all():
        return float("inf")
    finite = ~np.isnan(a)
    return float(np.max(np.abs(a[finite] - b[finite]))) if finite.any() else 0.0


def compare_runs(before: Path, after: Path) -> list[dict]:
    rows = []
    for folder in sorted(p for p in before.iterdir() if (p / "timeseries.npz").exists()):
        other = after / folder.name
        if not (other / "timeseries.npz").exists():
            rows.append({"scenario": folder.name, "variant": "*", "array": "*",
                         "difference": None, "note": "missing after"})
            continue
        old, new = _variant_arrays(_arrays(folder)), _variant_arrays(_arrays(other))
        for variant in sorted(set(old) | set(new)):
            a, b = old.get(variant, {}), new.get(variant, {})
            for name in sorted(set(a) | set(b)):
                if name not in a or name not in b:
                    rows.append({"scenario": folder.name, "variant": variant, "array": name,
                                 "difference": None, "note": "only before" if name in a
                                 else "only after"})
                    continue
                x, y = a[name], b[name]
                if name == "solver_status":
                    columns = [str(c) for c in a.get("solver_status_columns", [])]
                    keep = [i for i, c in enumerate(columns) if c not in TIMING_COLUMNS]
                    x, y = x[..., keep], y[..., keep]
                rows.append({"scenario": folder.name, "variant": variant, "array": name,
                             "difference": _difference(x, y), "note": ""})
    return rows


def compare_sweeps(before: Path, after: Path) -> list[dict]:
    rows = []
    root = before / "sweeps"
    if not root.exists():
        return rows
    for folder in sorted(p for p in root.iterdir() if (p / "results.csv").exists()):
        other = after / "sweeps" / folder.name / "results.csv"
        if not other.exists():
            rows.append({"scenario": f"sweep {folder.name}", "variant": "*", "array": "*",
                         "difference": None, "note": "missing after"})
            continue
        with open(folder / "results.csv", newline="") as f:
            old = list(csv.DictReader(f))
        with open(other, newline="") as f:
            new = list(csv.DictReader(f))
        largest, note = 0.0, ""
        if len(old) != len(new):
            largest, note = None, f"{len(old)} rows before, {len(new)} after"
        else:
            for x, y in zip(old, new):
                for key in x:
                    if key in TIMING_FIELDS:
                        continue
                    if x[key] == y.get(key):
                        continue
                    try:
                        largest = max(largest, abs(float(x[key]) - float(y[key])))
                    except (TypeError, ValueError):
                        largest, note = None, f"column {key}: {x[key]!r} vs {y.get(key)!r}"
                        break
                if largest is None:
                    break
        rows.append({"scenario": f"sweep {folder.name}", "variant": "*", "array": "results.csv",
                     "difference": largest, "note": note})
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run_parser = sub.add_parser("run")
    run_parser.add_argument("out", type=Path)
    run_parser.add_argument("--no-sweeps", action="store_true")
    run_parser.add_argument("--jobs", type=int, default=1)
    compare_parser = sub.add_parser("compare")
    compare_parser.add_argument("before", type=Path)
    compare_parser.add_argument("after", type=Path)
    compare_parser.add_argument("--within", type=float, default=0.0)
    compare_parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    if args.command == "run":
        run(args.out, not args.no_sweeps, args.jobs)
        return 0
    rows = compare_runs(args.before, args.after) + compare_sweeps(args.before, args.after)
    failed = 0
    by_scenario: dict = {}
    for row in rows:
        d = row["difference"]
        bad = d is None or d > args.within
        failed += bad
        entry = by_scenario.setdefault((row["scenario"], row["variant"]), [0, 0, 0.0, []])
        entry[0] += 1
        entry[1] += d == 0.0
        if d is not None and d != float("inf"):
            entry[2] = max(entry[2], d)
        if bad:
            entry[3].append(f"{row['array']}: {row['note'] or d}")
    print(f"{'scenario':28} {'variant':18} {'arrays':>6} {'equal bits':>10} {'largest diff':>13}")
    for (scenario, variant), (count, equal, largest, bad) in by_scenario.items():
        print(f"{scenario:28} {variant:18} {count:6d} {equal:10d} {largest:13.3g}"
              + (f"  DIFFERS: {'; '.join(bad)}" if bad else ""))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    print(f"{len(rows)} arrays compared, {failed} differ by more than {args.within:g}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
