"""Sweep throughput: points per hour for 64 short points on each engine, against a direct
``simulate_scenario()`` loop and against today's shell loop of ``limb-mpc run``; with
``--reuse``, what a worker's reuse of the kernels and the controller's problem saves a point;
and, with ``--scale``, the memory of a long sweep on Dask.

The points: case1's push at 64 magnitudes (1-20 N), the unknown variant, ``--duration`` s each,
every ``--set KEY=VALUE`` given (``--set controller.solver=sqp``) held at every point.
Engines: this process (``--jobs 1``), a local pool of 2 workers, a Dask LocalCluster of 1 and 2
workers (each started inside the timing: its start-up is part of the cost). Each engine's
points per hour are given for the whole sweep (from ``run_sweep`` called to returned: the
points' validation and resolution, the engine's start and the results written) and after its
first record (from the first record to the last: the rate of a long sweep, whose start-up is
spread over its points; not for Dask, whose batches' records come back together). The per-point overhead is a one-worker engine's time per point less
the direct loop's. Prints a table and writes benchmarks/results/sweep.json (``--out``).

``--reuse`` runs the points in this process, alternately on fresh parts (every point builds its
kernels and problem, as without reuse) and on one :class:`limb_mpc.diagrams.reuse.BuiltParts`,
and prints the median wall and CPU time of a point for each.

``--scale N`` runs N points (default 2,000, of ``--scale-duration`` s) on ``local:2`` and on the
local pool of 2, sampling every half second the resident memory of each Dask worker process and
of each process a worker starts for a batch (limb_mpc.diagrams.sweep_engines.run_batch), and
checks that both engines write the same results.csv (apart from the timing columns). Drake
1.51 keeps ~0.65 MiB a point in the process that simulates it; the target is every worker under
600 MiB throughout. Writes benchmarks/results/sweep_scale.json.

    python benchmarks/sweep.py [--points 64] [--duration 1.0] [--shell-runs 3] [--set KEY=VALUE]
    python benchmarks/sweep.py --reuse [--points 64] [--set KEY=VALUE]
    python benchmarks/sweep.py --scale 2000 [--scale-duration 0.5]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


from common import print_table  # noqa: E402  (run as a script, benchmarks/ is on sys.path)
from limb_mpc.diagrams import sweep_engines  # noqa: E402
from limb_mpc.diagrams.reuse import BuiltParts  # noqa: E402
from limb_mpc.diagrams.runner import simulate_scenario  # noqa: E402
from limb_mpc.diagrams.sweep import (TIMING_COLUMNS, prepare_sweep, read_results,  # noqa: E402
                                      run_sweep)
from limb_mpc.scenarios.yaml_io import flow_yaml  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "sweep.json"
SCALE_RESULTS = RESULTS.with_name("sweep_scale.json")
MIB = 2 ** 20


def _spec(folder: Path, points: int, duration: float, sets: dict | None = None) -> Path:
    magnitudes = [round(float(m), 6) for m in np.linspace(1.0, 20.0, points)]
    held = "".join(f"  {key}: [{flow_yaml(value)}]\n" for key, value in (sets or {}).items())
    path = folder / "bench_sweep.yaml"
    path.write_text(f"base: case1\ngrid:\n  disturbances[0].magnitude: {magnitudes}\n"
                    f"  duration: [{duration}]\n{held}variants: [unknown]\n")
    return path


def _set(text: str) -> tuple:
    """``KEY=VALUE`` with VALUE read as YAML (``controller.solver=sqp``)."""
    import yaml

    key, separator, value = text.partition("=")
    if not separator or not key:
        raise argparse.ArgumentTypeError(f"--set: must be KEY=VALUE, got {text!r}")
    return key, yaml.safe_load(value)


def _direct(spec: Path, folder: Path) -> float:
    prepared = prepare_sweep(spec, folder / "direct-unused")
    scenarios = [point.resolve(variant) for point in prepared.points
                 for variant in point.variants]
    simulate_scenario(scenarios[0])  # warm: imports and compiled kernels, as a warm worker
    start = time.perf_counter()
    for scenario in scenarios:
        simulate_scenario(scenario)
    return time.perf_counter() - start


def _engine(spec: Path, folder: Path, scheduler, jobs: int) -> tuple[float, float]:
    """(seconds of the whole sweep, seconds from its first record to its last)."""
    finished = []
    start = time.perf_counter()
    summary = run_sweep(spec, folder, scheduler=scheduler, jobs=jobs,
                        progress=lambda *_: finished.append(time.perf_counter()))
    elapsed = time.perf_counter() - start
    assert summary.failed == 0 and summary.lost == 0, summary
    return elapsed, finished[-1] - finished[0]


def reuse(points: int, duration: float, sets: dict) -> None:
    """The ``--reuse`` comparison of the module docstring."""
    from limb_mpc.diagrams.sweep_engines import run_job

    with tempfile.TemporaryDirectory() as tmp:
        prepared = prepare_sweep(_spec(Path(tmp), points, duration, sets), Path(tmp) / "unused")
        jobs = [{"point": point.point_id, "index": point.index, "variant": variant,
                 "scenario": scenario, "error": "", "keep": False}
                for point in prepared.points
                for variant, scenario in point.resolved(point.variants)]
    shared = BuiltParts()
    times = {"fresh": [], "reused": []}
    try:
        for i, job in enumerate([jobs[0], *jobs]):  # the first, twice: warm
            for label in ("fresh", "reused") if i % 2 else ("reused", "fresh"):
                sweep_engines.PARTS = shared if label == "reused" else BuiltParts(kept=0)
                wall, cpu = time.perf_counter(), time.process_time()
                record = run_job(job)
                assert record["status"] == "ok", record
                if i:
                    times[label].append((time.perf_counter() - wall, time.process_time() - cpu))
    finally:
        sweep_engines.PARTS = BuiltParts()
    rows, results = [], {"points": points, "duration_s": duration, "sets": sets}
    for label, values in times.items():
        wall, cpu = np.median(np.array(values), axis=0) * 1e3
        results[label] = {"wall_ms_median": wall, "cpu_ms_median": cpu}
        rows.append([label, f"{wall:.1f}", f"{cpu:.1f}"])
    results["reused_parts"] = {"built": shared.built, "reused": shared.reused}
    print_table(f"{points} points of {duration} s (case1, unknown push{_shown(sets)}), one "
                f"process, fresh and reused parts alternately",
                ["parts", "wall ms/point (median)", "CPU ms/point (median)"], rows)
    print(f"\nbuilt {shared.built}, reused {shared.reused}")
    path = RESULTS.with_name("sweep_reuse.json")
    path.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {path}")


def _shown(sets: dict) -> str:
    return "".join(f", {key}={flow_yaml(value)}" for key, value in sets.items())


def _shell(runs: int, duration: float, sets: dict) -> float:
    """Seconds per point of ``limb-mpc run`` in a shell loop (one process a point)."""
    command = [sys.executable, "-m", "limb_mpc.cli", "run", "case1", "--variant",
               "unknown", "--set", f"duration={duration}", "--jobs", "1"]
    for key, value in sets.items():
        command += ["--set", f"{key}={flow_yaml(value)}"]
    times = []
    with tempfile.TemporaryDirectory() as folder:
        for i in range(runs):
            start = time.perf_counter()
            subprocess.run(command + ["--out", f"{folder}/run{i}"], check=True,
                           capture_output=True)
            times.append(time.perf_counter() - start)
    return float(np.median(times))


class MemorySampler(threading.Thread):
    """The largest resident memory of each process below this one, every ``period`` s, by
    kind: a Dask worker, a batch's process, a pool worker."""

    def __init__(self, period: float = 0.5):
        super().__init__(daemon=True)
        import psutil

        self.psutil, self.period, self.done = psutil, period, threading.Event()
        self.peaks: dict = {}  # pid -> (kind, bytes)

    @staticmethod
    def kind(command: list) -> str:
        text = " ".join(command)
        if "limb_mpc.diagrams.sweep_engines" in text:
            return "batch process"
        if "multiprocessing" in text and ("spawn_main" in text or "forkserver" in text):
            return "worker"  # a Dask nanny's worker or a pool worker, both spawned
        return "other"

    def run(self) -> None:
        me = self.psutil.Process()
        while not self.done.is_set():
            for process in me.children(recursive=True):
                try:
                    rss, command = process.memory_info().rss, process.cmdline()
                except self.psutil.Error:
                    continue
                kind, peak = self.peaks.get(process.pid, (self.kind(command), 0))
                self.peaks[process.pid] = (kind, max(peak, rss))
            self.done.wait(self.period)

    def stop(self) -> dict:
        self.done.set()
        self.join()
        summary = {}
        for kind, rss in self.peaks.values():
            entry = summary.setdefault(kind, {"processes": 0, "peak_rss_mib": 0.0})
            entry["processes"] += 1
            entry["peak_rss_mib"] = max(entry["peak_rss_mib"], rss / MIB)
        return summary


def _untimed(rows: list) -> list:
    return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in rows]


def scale(points: int, duration: float) -> None:
    """The ``--scale`` study of the module docstring."""
    results = {"points": points, "duration_s": duration, "engines": {}}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        spec = _spec(tmp, points, duration)
        for label, scheduler, jobs in (("Dask LocalCluster of 2", "local:2", 1),
                                       ("local pool of 2", None, 2)):
            sampler = MemorySampler()
            sampler.start()
            start = time.perf_counter()
            summary = run_sweep(spec, tmp / label.replace(" ", "_"), scheduler=scheduler,
                                jobs=jobs)
            seconds = time.perf_counter() - start
            memory = sampler.stop()
            results["engines"][label] = {"seconds": seconds, "ran": summary.ran,
                                         "failed": summary.failed, "lost": summary.lost,
                                         "memory": memory}
            for kind, entry in sorted(memory.items()):
                rows.append([label, f"{seconds:.0f}", f"{summary.ran}", kind,
                             str(entry["processes"]), f"{entry['peak_rss_mib']:.0f}"])
        dask_rows, pool_rows = (read_results(tmp / name) for name in
                                ("Dask_LocalCluster_of_2", "local_pool_of_2"))
        results["same_results_csv"] = _untimed(dask_rows) == _untimed(pool_rows)
    print_table(f"{points} points of {duration} s (case1, unknown push): peak resident memory",
                ["engine", "total s", "ran", "process", "count", "peak RSS MiB"], rows)
    print(f"\nsame results.csv (untimed columns) on both engines: {results['same_results_csv']}")
    SCALE_RESULTS.parent.mkdir(parents=True, exist_ok=True)
    SCALE_RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {SCALE_RESULTS}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=64)
    parser.add_argument("--duration", type=float, default=1.0)
    parser.add_argument("--shell-runs", type=int, default=3)
    parser.add_argument("--scale", type=int, nargs="?", const=2000, default=None,
                        metavar="POINTS", help="the memory study of a long sweep on Dask")
    parser.add_argument("--scale-duration", type=float, default=0.5)
    parser.add_argument("--set", dest="sets", type=_set, action="append", default=[],
                        metavar="KEY=VALUE", help="held at every point (controller.solver=sqp)")
    parser.add_argument("--reuse", action="store_true",
                        help="fresh against reused parts, in this process")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    sets = dict(args.sets)
    if args.scale is not None:
        scale(args.scale, args.scale_duration)
        return
    if args.reuse:
        reuse(args.points, args.duration, sets)
        return
    rows, results = [], {"points": args.points, "duration_s": args.duration, "sets": sets,
                         "machine": platform.processor() or platform.machine(),
                         "load_average": list(os.getloadavg()), "engines": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        spec = _spec(tmp, args.points, args.duration, sets)
        direct = _direct(spec, tmp)
        shell = _shell(args.shell_runs, args.duration, sets)
        engines = [("direct simulate_scenario() loop", None, None, 1),
                   ("shell loop of limb-mpc run", None, None, 1),
                   ("sweep, this process (--jobs 1)", "serial", None, 1),
                   ("sweep, local pool of 2", "pool2", None, 2),
                   ("sweep, Dask LocalCluster of 1", "dask1", "local:1", 1),
                   ("sweep, Dask LocalCluster of 2", "dask2", "local:2", 2)]
        for label, key, scheduler, jobs in engines:
            steady = None
            if key is None:
                seconds = direct if label.startswith("direct") else shell * args.points
            else:
                seconds, recording = _engine(spec, tmp / key, scheduler,
                                             jobs if scheduler is None else 1)
                # A Dask batch's records come back together: no rate between them.
                steady = (args.points - 1) / recording * 3600 if scheduler is None else None
            per_point = seconds / args.points
            overhead = (per_point - direct / args.points) * 1e3 if jobs == 1 else None
            results["engines"][label] = {
                "seconds": seconds, "points_per_hour": 3600 / per_point,
                "points_per_hour_after_first_record": steady,
                "points_per_minute": 60 / per_point, "overhead_ms_per_point": overhead}
            rows.append([label, f"{seconds:.1f}", f"{3600 / per_point:,.0f}",
                         "-" if steady is None else f"{steady:,.0f}",
                         "-" if overhead is None else f"{overhead:.0f}"])
    print_table(f"{args.points} points of {args.duration} s (case1, unknown push{_shown(sets)}), "
                f"load average {os.getloadavg()[0]:.1f}",
                ["engine", "total s", "points/h", "points/h after the first record",
                 "overhead ms/point (1 worker)"], rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
