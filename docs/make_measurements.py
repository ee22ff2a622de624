"""Write the docs' measured numbers from the benchmark JSON in docs/measurements/.

    python docs/make_measurements.py           # rewrite every marked region
    python docs/make_measurements.py --check   # exit 1 naming each region that differs

A measured number (a time, a real-time factor, a memory size, an agreement a benchmark finds) is
written once, by the benchmark that measures it: ``python benchmarks/NAME.py --record`` writes
docs/measurements/NAME.json with the machine, the UTC date, the commit and the load averages. A
doc quotes it only between markers,

    <!-- measured: sqp.per_update_table -->
    ...
    <!-- /measured -->

(or inline, ``<!-- measured: progress.walls -->...<!-- /measured -->`` in a sentence), whose
contents this script writes from the JSON; each region's name is one of MEASURES below.
tests/product/test_measurements_docs.py fails when a region differs from what its JSON gives, names
a measure that does not exist or a JSON that is not recorded. A benchmark too slow to rerun for a
doc change (the sweep at scale, the soak, the agreement over every bundled scenario) keeps its
figures in docs/performance.md's "last measured" table, with the command that measures them.

Standard library only, so the docs test runs it without building anything.
"""

import argparse
import json
import re
import statistics
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MEASUREMENTS = ROOT / "docs" / "measurements"
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
REGION = re.compile(r"<!-- measured: ([\w.]+) -->(.*?)<!-- /measured -->", re.DOTALL)


class MeasurementError(ValueError):
    """A marked region that no recorded JSON can fill."""


def load(source: str) -> dict:
    path = MEASUREMENTS / f"{source}.json"
    if not path.exists():
        raise MeasurementError(f"{path.relative_to(ROOT)} is not recorded: run "
                               f"`python benchmarks/{source}.py --record`")
    return json.loads(path.read_text())


# The command each recorded JSON came from, rebuilt from the settings it records.
COMMANDS = {
    "sqp": lambda d: f"python benchmarks/sqp.py --runs {d['runs']} --updates {d['updates']}",
    "mpc": lambda d: f"python benchmarks/mpc.py --runs {d['runs']} --updates {d['updates']}",
    "whole_process": lambda d: f"python benchmarks/whole_process.py --runs {d['runs']}",
    "progress": lambda d: (f"python benchmarks/progress.py --repeats {d['repeats']} "
                           f"--duration {d['duration']:g}"),
    "observer_noise": lambda d: "python benchmarks/observer_noise.py",
}


def provenance(source: str, data: dict) -> str:
    """When, where and how a JSON was measured, in one sentence wrapped to the docs' width: a
    reader weighs the numbers by it (a loaded machine's timings are slower and noisier than a
    quiet one's)."""
    m = data["machine"]
    start, end = m["load_average_start"][0], m["load_average_end"][0]
    conditions = f" ({m['conditions']})" if m.get("conditions") else ""
    return textwrap.fill(
        f"Measured {m['date']} at commit {m['commit']} by `{COMMANDS[source](data)} --record` on "
        f"{m['cpus']} CPUs{conditions}, Python {m['python']}; 1-minute load average {start:.1f} "
        f"at the start, {end:.1f} at the end.", width=94, break_on_hyphens=False,
        break_long_words=False)


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def ms(x: float) -> str:
    """A time in ms to a precision its run-to-run noise allows: two decimals below 1, one below
    10, none above (one update on a shared machine varies by more than the next figure)."""
    return f"{x:.2f}" if x < 1 else f"{x:.1f}" if x < 10 else f"{x:.0f}"


def per_update(data: dict, configuration: str, solver: str) -> dict:
    for row in data["per_update"]:
        if row["configuration"] == configuration and row["solver"] == solver:
            return row
    raise MeasurementError(f"no per-update row for {configuration!r}, {solver!r}")


CONFIGURATIONS = [("thesis arm k = 2", "thesis limb, `window_steps: 2`"),
                  ("thesis arm k = 10", "thesis limb, 10 steps"),
                  ("thesis arm k = 20", "thesis limb, 20 steps"),
                  ("7-joint arm k = 5", "7-joint arm, 5 steps")]


def update_cell(row: dict) -> str:
    """One solver's median ms over the recorded states, its failed updates said when any."""
    if row["failed"] == row["states"]:
        return f"fails on all {row['states']}"
    return ms(row["median_ms"]) + (f" ({row['failed']} failed)" if row["failed"] else "")


def sqp_per_update_table(data: dict) -> str:
    """The README's one-update times: SNOPT, the SQP, CasADi's SQP on the same states."""
    rows = [[label, *(update_cell(per_update(data, c, s)) for s in
                      ("snopt", "sqp+daqp", "casadi sqpmethod+qpoases"))]
            for c, label in CONFIGURATIONS]
    return table(["one update, median ms", "SNOPT", "`solver: sqp`",
                  "CasADi sqpmethod + qpOASES"], rows)


def sqp_kernel_table(data: dict) -> str:
    """docs/formulation.md's generic iteration against one kernel per iteration."""
    rows = [[label.replace("`window_steps: 2`", "k = 2").replace("10 steps", "k = 10")
             .replace("20 steps", "k = 20").replace("5 steps", "k = 5"),
             *(update_cell(per_update(data, c, s)) for s in
               ("sqp+daqp, generic iteration", "sqp+daqp", "casadi sqpmethod+qpoases"))]
            for c, label in CONFIGURATIONS]
    return table(["configuration", "generic iteration", "one kernel per iteration",
                  "CasADi sqpmethod + qpOASES"], rows)


def sqp_qp_solver_table(data: dict) -> str:
    """docs/formulation.md's QP solvers on the generic iteration: median ms, failed updates."""
    solvers = [("sqp+daqp, generic iteration", "DAQP"),
               ("sqp+quadprog", "quadprog (Goldfarb-Idnani, dense dual active set)"),
               ("sqp+clarabel", "Drake `ClarabelSolver`, program updated in place")]
    rows = [[label, *(f"{ms(r['median_ms'])}, {r['failed']}" for r in
                      (per_update(data, c, s) for c, _ in CONFIGURATIONS))]
            for s, label in solvers]
    return table(["QP solver", "thesis k = 2", "k = 10", "k = 20", "7-joint k = 5"], rows)


def states(data: dict) -> str:
    return str(data["updates"])


def times(x: float) -> str:
    return f"{x:.1f}" if x < 10 else f"{x:.0f}"


def real_time_cell(loop: dict) -> str:
    return f"{times(loop['real_time_factor'])} (best {times(loop['real_time_factor_best'])})"


def whole_process_cell(data: dict, name: str) -> str:
    """Wall and CPU seconds: on a loaded machine the wall time waits for the other processes,
    the CPU time much less."""
    run = data["whole_process"][name]
    return f"{run['median_wall_s']:.1f} ({run['median_cpu_s']:.1f})"


def closed_loop_table(mpc: dict, whole: dict) -> str:
    """The README's closed loop and whole process: ours with each solver, the CasADi script."""
    rows = [["Case 1 `unknown`'s 5 s closed loop, times faster than real time",
             real_time_cell(mpc["case1_unknown_closed_loop"]),
             real_time_cell(mpc["case1_unknown_closed_loop_sqp"]), "-"],
            ["`limb-mpc run case1 --variant unknown --jobs 1`, wall (CPU) s",
             whole_process_cell(whole, "ours snopt"), whole_process_cell(whole, "ours sqp"),
             whole_process_cell(whole, "casadi script")],
            ["the same with `--no-figures`, wall (CPU) s",
             whole_process_cell(whole, "ours snopt --no-figures"),
             whole_process_cell(whole, "ours sqp --no-figures"),
             whole_process_cell(whole, "casadi script --no-figures")]]
    return table(["", "SNOPT", "`solver: sqp`", "CasADi script"], rows)


def progress_walls(data: dict) -> str:
    walls = [statistics.median(v) for v in data["wall_s"].values()]
    return ", ".join(f"{w:.2f}" for w in walls[:-1]) + f" and {walls[-1]:.2f} s"


def progress_same(data: dict) -> str:
    return ("the arrays the same to the bit" if all(data["same_arrays"].values())
            else "the arrays NOT the same")


def observer_noise_table(data: dict) -> str:
    rows = [[f"{g['gain']:g}", " / ".join(f"{x:.3g}" for x in g["estimate_std_Nm"]),
             f"{max(g['angle_std_rad']):.2e}", f"{g['rise_95_s']:.3f}",
             f"{g['offset_vs_measured_rad']:.2e}"] for g in data["gains"]]
    return table(["gain (1/s)", "estimate std, joints 1 / 2 / 3 (N m)", "max angle std (rad)",
                  "95% of the push after (s)", "max abs(q - q_measured), 1-3 s (rad)"], rows)


def from_one(source: str, render):
    return (source,), lambda data: render(data[source])


# name -> (the JSON it reads, a function of those JSON's contents giving the region's text)
MEASURES = {
    "sqp.provenance": (("sqp",), lambda d: provenance("sqp", d["sqp"])),
    "sqp.states": from_one("sqp", states),
    "sqp.per_update_table": from_one("sqp", sqp_per_update_table),
    "sqp.kernel_table": from_one("sqp", sqp_kernel_table),
    "sqp.qp_solver_table": from_one("sqp", sqp_qp_solver_table),
    "mpc.provenance": (("mpc",), lambda d: provenance("mpc", d["mpc"])),
    "whole_process.provenance": (("whole_process",),
                                 lambda d: provenance("whole_process", d["whole_process"])),
    "whole_process.worker_start_s": from_one(
        "whole_process", lambda d: (f"{d['worker_imports']['median_wall_s']:.1f} s of wall time, "
                                    f"{d['worker_imports']['median_cpu_s']:.2f} s of CPU")),
    "closed_loop_table": (("mpc", "whole_process"),
                          lambda d: closed_loop_table(d["mpc"], d["whole_process"])),
    "progress.provenance": (("progress",), lambda d: provenance("progress", d["progress"])),
    "progress.step_calls": from_one("progress", lambda d: str(d["calls"]["every step"])),
    "progress.walls": from_one("progress", progress_walls),
    "progress.same": from_one("progress", progress_same),
    "observer_noise.provenance": (("observer_noise",),
                                  lambda d: provenance("observer_noise", d["observer_noise"])),
    "observer_noise.table": from_one("observer_noise", observer_noise_table),
}


def render(name: str) -> str:
    """The text of the region ``name``, from the recorded JSON."""
    if name not in MEASURES:
        raise MeasurementError(f"no measure {name!r} (docs/make_measurements.py MEASURES: "
                               f"{', '.join(sorted(MEASURES))})")
    sources, text = MEASURES[name]
    return text({source: load(source) for source in sources})


def fill(text: str, where: str = "") -> str:
    """``text`` with every marked region rewritten from the JSON. A region whose opening marker
    ends its line is a block: its text on the lines between the markers, each indented as the
    opening marker is (a table inside a list item); else it is inline."""
    def replace(match: re.Match) -> str:
        name, old = match.group(1), match.group(2)
        try:
            new = render(name)
        except MeasurementError as error:
            raise MeasurementError(f"{where}: {error}") from None
        if old.startswith("\n"):
            line_start = text.rfind("\n", 0, match.start()) + 1
            indent = text[line_start:match.start()]
            indent = indent if not indent.strip() else ""
            lines = [indent + line if line else "" for line in new.splitlines()]
            new = "\n" + "\n".join(lines) + "\n" + indent
        return f"<!-- measured: {name} -->{new}<!-- /measured -->"
    return REGION.sub(replace, text)


def stale_regions(text: str, where: str = "") -> list[str]:
    """The names of the regions of ``text`` that differ from what their JSON gives."""
    filled = fill(text, where)
    old, new = REGION.findall(text), REGION.findall(filled)
    return [name for (name, a), (_, b) in zip(old, new) if a != b]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="change nothing; exit 1 if a region differs from its JSON")
    args = parser.parse_args()
    differing = 0
    for page in PAGES:
        text = page.read_text()
        where = str(page.relative_to(ROOT))
        stale = stale_regions(text, where)
        differing += len(stale)
        for name in stale:
            print(f"{where}: {name} {'differs from' if args.check else 'rewritten from'} its JSON")
        if stale and not args.check:
            page.write_text(fill(text, where))
    return 1 if args.check and differing else 0


if __name__ == "__main__":
    sys.exit(main())
