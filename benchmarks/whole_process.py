"""The whole process of one run, beside a CasADi script of the same closed loop, and how long
spawned workers take to reach their first update.

    python benchmarks/whole_process.py [--runs 5] [--quick]

1. Whole process. In one loop, run by run in an order rotating from run to run so that machine
   load hits all alike, as subprocesses: ``limb-mpc run case1 --variant unknown --jobs 1`` with
   SNOPT (the bundled setting) and with ``--set controller.solver=sqp``, each with figures and
   with ``--no-figures``, and benchmarks/casadi_closed_loop.py (the same closed loop written as
   a CasADi user would: sqpmethod + qpOASES, an RK4 plant, the same two figures) with and
   without ``--no-figures``. Median wall time and CPU time (the subprocess's user + system) of
   ``--runs`` each, and the ratios ours / the CasADi script, figures against figures. One
   untimed run of each comes first, so that the compiled kernels and the bytecode are cached as
   on any machine after its first run (the subprocesses may write bytecode whatever
   ``PYTHONDONTWRITEBYTECODE`` says here).
2. Agreement: the largest joint-angle difference between the CasADi script's closed loop and
   ours with the SQP and with SNOPT, from the time series the last runs wrote.
3. Spawned workers: ``limb-mpc``'s ``run_scenario`` on all of ``case1`` (four variants) with
   ``jobs=2`` and without, from a fresh interpreter that imports what the ``limb-mpc`` script
   imports (its spawned workers do too): the time from the interpreter's start to the first
   variant's first update (its first progress report, sent at t = 0 just before the update)
   and to the end, median of ``--runs``. The main process reads the workers' reports every
   2 ms here instead of every 0.2 s, so the first one is seen when it is sent. Beside it, what
   a spawned worker pays before it can simulate: a fresh interpreter that imports what the
   ``limb-mpc`` script and the runner import (the worker's ``__mp_main__`` and its job's
   function), its wall and CPU time.

Prints the tables and writes benchmarks/results/whole_process.json (``--quick``:
whole_process_quick.json, one run each: a smoke test, not a measurement; ``--record``:
docs/measurements/whole_process.json, where the docs' numbers come from).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# benchmarks/common.py: the script's own folder is on sys.path
from common import add_record_options, machine, print_table, results_path, write_results

HERE = Path(__file__).resolve().parent
LIMB_MPC = str(Path(sys.executable).with_name("limb-mpc"))
CASE1_UNKNOWN = [LIMB_MPC, "run", "case1", "--variant", "unknown", "--jobs", "1"]
COMMANDS = {
    "ours snopt": CASE1_UNKNOWN,
    "ours snopt --no-figures": CASE1_UNKNOWN + ["--no-figures"],
    "ours sqp": CASE1_UNKNOWN + ["--set", "controller.solver=sqp"],
    "ours sqp --no-figures": CASE1_UNKNOWN + ["--set", "controller.solver=sqp", "--no-figures"],
    "casadi script": [sys.executable, str(HERE / "casadi_closed_loop.py")],
    "casadi script --no-figures": [sys.executable, str(HERE / "casadi_closed_loop.py"),
                                   "--no-figures"],
}
# Ours / the CasADi script, like against like.
RATIOS = {"sqp, figures": ("ours sqp", "casadi script"),
          "sqp, --no-figures": ("ours sqp --no-figures", "casadi script --no-figures"),
          "snopt, figures": ("ours snopt", "casadi script"),
          "snopt, --no-figures": ("ours snopt --no-figures", "casadi script --no-figures")}

# A fresh interpreter running case1 as the limb-mpc script would; it prints, as JSON, when
# (time.time()) the first variant reported its first update and when the run ended. Its
# workers, spawned, import this file again as __mp_main__: hence the guard, and the import of
# limb_mpc.cli at the top as the script has.
FIRST_UPDATE_DRIVER = '''
import json
import sys
import time

from limb_mpc.cli import main  # what the limb-mpc script imports, in every spawned worker too

if __name__ == "__main__":
    from limb_mpc.diagrams import pool
    from limb_mpc.diagrams.runner import run_scenario

    pool._REPORT_PERIOD_S = 0.002  # see the benchmark's docstring
    first = {}

    def seen(variant, simulated_s, wall_s):
        first.setdefault("at", time.time())

    jobs, out = int(sys.argv[1]), sys.argv[2]
    called = time.time()
    run_scenario("case1", out=out, jobs=jobs, plots=False, variant_progress=seen)
    print(json.dumps({"called": called, "first_update": first["at"], "end": time.time()}))
'''


def environment() -> dict:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def timed(command: list[str], out: Path) -> tuple[float, float]:
    """(wall s, CPU s) of one subprocess writing into ``out``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(command + ["--out", str(out)], check=True, capture_output=True,
                   env=environment())
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def whole_process(runs: int, folder: Path) -> dict:
    names = list(COMMANDS)
    for name in names:  # untimed: kernels and bytecode cached
        timed(COMMANDS[name], folder / "warm" / name.replace(" ", "_"))
    samples = {name: {"wall_s": [], "cpu_s": []} for name in names}
    for run in range(runs):
        for name in names[run % len(names):] + names[:run % len(names)]:
            wall, cpu = timed(COMMANDS[name], folder / f"run{run}" / name.replace(" ", "_"))
            samples[name]["wall_s"].append(wall)
            samples[name]["cpu_s"].append(cpu)
    return samples


def agreement(folder: Path) -> dict:
    """The largest |q_casadi - q_ours| (rad) over the 5 s, against ours with the SQP and SNOPT."""
    peer = np.load(folder / "warm" / "casadi_script" / "timeseries.npz")
    out = {}
    for ours in ("ours_sqp", "ours_snopt"):
        arrays = np.load(folder / "warm" / ours / "timeseries.npz")
        assert np.array_equal(arrays["unknown/t"], peer["t"])
        out[ours.replace("_", " ")] = float(np.max(np.abs(arrays["unknown/q"] - peer["q"])))
    return out


def first_update(runs: int, folder: Path) -> dict:
    driver = folder / "first_update_driver.py"
    driver.write_text(FIRST_UPDATE_DRIVER)
    samples = {jobs: {"first_update_s": [], "end_s": [], "import_s": []} for jobs in (1, 2)}
    for run in range(runs + 1):  # the first untimed
        for jobs in (1, 2) if run % 2 else (2, 1):
            start = time.time()
            done = subprocess.run([sys.executable, str(driver), str(jobs),
                                   str(folder / f"first{run}_{jobs}")], check=True,
                                  capture_output=True, text=True, env=environment())
            times = json.loads(done.stdout.strip().splitlines()[-1])
            if run:
                samples[jobs]["first_update_s"].append(times["first_update"] - start)
                samples[jobs]["end_s"].append(times["end"] - start)
                samples[jobs]["import_s"].append(times["called"] - start)
    return samples


WORKER_IMPORTS = ("import limb_mpc.cli  # a spawned worker's __mp_main__, the limb-mpc script\n"
                  "import limb_mpc.diagrams.runner  # its job's function\n")


def worker_imports(runs: int) -> dict:
    """(wall s, CPU s) of a fresh interpreter importing what a spawned worker imports before
    it unpickles its job (one untimed first)."""
    samples = {"wall_s": [], "cpu_s": []}
    for run in range(runs + 1):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", WORKER_IMPORTS], check=True, env=environment())
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if run:
            samples["wall_s"].append(wall)
            samples["cpu_s"].append((after.ru_utime - before.ru_utime)
                                    + (after.ru_stime - before.ru_stime))
    return samples


def main() -> None:
    parser = argparse.ArgumentParser(description="The whole process, ours beside CasADi.")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--quick", action="store_true")
    add_record_options(parser)
    options = parser.parse_args()
    runs = 1 if options.quick else options.runs
    out = {"machine": machine(options.conditions), "runs": runs}
    with tempfile.TemporaryDirectory() as temporary:
        folder = Path(temporary)
        samples = whole_process(runs, folder)
        differences = agreement(folder)
        spawned = first_update(runs, folder)
        imports = worker_imports(runs)
    medians = {name: {key: statistics.median(values) for key, values in s.items()}
               for name, s in samples.items()}
    out["whole_process"] = {name: {**samples[name], **{f"median_{k}": v for k, v in m.items()}}
                            for name, m in medians.items()}
    print_table(f"1. Whole process, case1 unknown, median of {runs} runs",
                ["command", "wall s", "CPU s"],
                [[name, f"{m['wall_s']:.2f}", f"{m['cpu_s']:.2f}"] for name, m in medians.items()])
    ratios = {label: {key: medians[ours][key] / medians[peer][key] for key in ("wall_s", "cpu_s")}
              for label, (ours, peer) in RATIOS.items()}
    out["ours_over_casadi_script"] = ratios
    print_table("   ours / the CasADi script", ["ours", "wall", "CPU"],
                [[label, f"{r['wall_s']:.2f}", f"{r['cpu_s']:.2f}"] for label, r in ratios.items()])
    out["max_abs_angle_difference_rad"] = differences
    print_table("2. Closed loops, the CasADi script against ours", ["ours", "max |q - q_casadi| rad"],
                [[name, f"{d:.1e}"] for name, d in differences.items()])
    spawned_medians = {jobs: {key: statistics.median(values) for key, values in s.items()}
                       for jobs, s in spawned.items()}
    out["case1_first_update"] = {str(jobs): {**spawned[jobs], **{f"median_{k}": v
                                                                 for k, v in m.items()}}
                                 for jobs, m in spawned_medians.items()}
    print_table(f"3. case1 (4 variants) from a fresh interpreter, median of {runs} runs, s",
                ["jobs", "imports done", "first variant's first update", "end"],
                [[jobs, f"{m['import_s']:.2f}", f"{m['first_update_s']:.2f}", f"{m['end_s']:.2f}"]
                 for jobs, m in spawned_medians.items()])
    out["worker_imports"] = {**imports, **{f"median_{k}": statistics.median(v)
                                           for k, v in imports.items()}}
    print(f"   a fresh interpreter importing what a spawned worker imports before its job: "
          f"{out['worker_imports']['median_wall_s']:.2f} s wall, "
          f"{out['worker_imports']['median_cpu_s']:.2f} s CPU")
    write_results(out, results_path("whole_process_quick.json" if options.quick
                                    else "whole_process.json", options.record))


if __name__ == "__main__":
    main()
