"""What watching a run costs: a simulation with and without its progress callback.

``simulate(..., progress=f)`` calls ``f`` from the Simulator's monitor, which already runs after
every integrator step to catch a divergence; the callback adds a clock read per step and a call
every ``PROGRESS_PERIOD_S`` of wall time. This times Case 1's known variant (5 s simulated)
without a callback, with one at the default period and with one at every step (period 0), the
runs interleaved so that the machine's load falls on all three alike, and checks that the arrays
are the same. Writes benchmarks/results/progress.json (``--record``:
docs/measurements/progress.json, where the README's numbers come from).

    python benchmarks/progress.py [--repeats 5] [--duration 5.0] [--record]
"""

import argparse
import statistics
import time

import numpy as np

# benchmarks/common.py (run as a script, benchmarks/ is on sys.path)
from common import add_record_options, machine, print_table, results_path, write_results
from limb_mpc.diagrams import simulation
from limb_mpc.diagrams.runner import simulate_scenario
from limb_mpc.scenarios.loading import load_and_validate


def _timed(scenario, period: float | None) -> tuple[float, int, dict]:
    calls = []
    if period is not None:
        simulation.PROGRESS_PERIOD_S = period
    start = time.perf_counter()
    run = simulate_scenario(scenario, "known",
                            progress=None if period is None else
                            lambda t, wall: calls.append(t))
    return time.perf_counter() - start, len(calls), run.arrays


def _same(key: str, first: np.ndarray, second: np.ndarray) -> bool:
    """Equal to the bit, NaN where NaN (the iterations SNOPT does not report), the solve-time
    column of ``solver_status`` (wall clock) aside."""
    if key == "solver_status":
        first, second = np.delete(first, 1, axis=1), np.delete(second, 1, axis=1)
    return np.array_equal(first, second, equal_nan=first.dtype.kind == "f")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--duration", type=float, default=5.0)
    add_record_options(parser)
    args = parser.parse_args(argv)
    out = {"machine": machine(args.conditions)}
    _, _, checked = load_and_validate("case1", ["known"], [("duration", args.duration)])
    scenario = checked[0][1]
    default_period = simulation.PROGRESS_PERIOD_S
    cases = {"no callback": None, f"every {default_period} s": default_period,
             "every step": 0.0}
    _timed(scenario, None)  # compiled kernels loaded, caches warm
    times = {name: [] for name in cases}
    calls, arrays = {}, {}
    for _ in range(args.repeats):
        for name, period in cases.items():
            wall, count, arrays[name] = _timed(scenario, period)
            times[name].append(wall)
            calls[name] = count
    simulation.PROGRESS_PERIOD_S = default_period
    reference = arrays["no callback"]
    same = {name: all(_same(key, a, reference[key]) for key, a in result.items())
            for name, result in arrays.items()}
    base = statistics.median(times["no callback"])
    rows = [[name, f"{statistics.median(times[name]):.3f}",
             f"{100 * (statistics.median(times[name]) / base - 1):+.1f}%", calls[name],
             "yes" if same[name] else "NO"] for name in cases]
    print_table(f"case1/known, {args.duration} s simulated, median of {args.repeats}",
                ["progress", "wall s", "vs none", "calls", "same arrays"], rows)
    out.update({"duration": args.duration, "repeats": args.repeats, "wall_s": times,
                "calls": calls, "same_arrays": same})
    write_results(out, results_path("progress.json", args.record))


if __name__ == "__main__":
    main()
