"""What the benchmark scripts share: the table they print, the machine they ran on, where their
JSON goes.

A benchmark writes its JSON to benchmarks/results/ (ignored by git: a scratch measurement) or,
with ``--record``, to docs/measurements/, the one committed place the docs' measured numbers
come from (docs/make_measurements.py writes them into the docs' marked regions)."""

import datetime
import json
import os
import platform
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
MEASUREMENTS = ROOT / "docs" / "measurements"
# What a measurement measures: a change here, uncommitted, marks the commit it records dirty.
CODE = ("systems", "scenarios", "diagrams", "limb_mpc", "benchmarks", "pyproject.toml")


def print_table(title: str, header: list[str], rows: list[list]) -> None:
    """A plain-text table with a title line, columns padded to their widest cell."""
    print(f"\n{title}")
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    print("  ".join(str(h).ljust(w) for h, w in zip(header, widths)))
    print("  ".join("-" * w for w in widths))
    for row in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(row, widths)))


def add_record_options(parser) -> None:
    """``--record`` and ``--conditions``, the flags that make a run the docs' source."""
    parser.add_argument("--record", action="store_true",
                        help="write the JSON to docs/measurements/ (the docs' measured numbers "
                             "are generated from there by docs/make_measurements.py) instead "
                             "of benchmarks/results/")
    parser.add_argument("--conditions", default="",
                        help="how the machine was while measuring, in words (e.g. 'shared "
                             "with other sessions'); recorded beside the load averages")


def machine(conditions: str = "") -> dict:
    """What the numbers were measured on and of: the machine, the UTC date, the checkout's
    commit (with ``+dirty`` when the measured code, the package or the benchmarks, has
    uncommitted changes; the docs' do not change a number), the load average at the start and
    the conditions in words. ``write_results`` adds the load average at the end."""
    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True,
                                  text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return ""
    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    if git("status", "--porcelain", "--untracked-files=no", "--", *CODE):
        commit += "+dirty"
    return {"python": platform.python_version(), "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "commit": commit, "conditions": conditions,
            "load_average_start": [round(x, 2) for x in os.getloadavg()]}


def results_path(name: str, record: bool) -> Path:
    """Where a benchmark's JSON ``name`` goes: docs/measurements/ with ``--record``, else
    benchmarks/results/."""
    return (MEASUREMENTS if record else RESULTS) / name


def write_results(out: dict, path: Path) -> None:
    """Close a benchmark: the load average at the end into ``out["machine"]``, both load
    averages printed (the numbers above are only as good as the machine was quiet), ``out``
    written to ``path`` as JSON."""
    out["machine"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    print(f"\nload average: start {out['machine']['load_average_start']}, "
          f"end {out['machine']['load_average_end']}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")
