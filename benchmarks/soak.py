"""Soak: many random short closed loops in one process.

Prints how many ran, failed solves per 1000 controller updates, the worst recovery (the longest
streak of updates that held the torque before a solve succeeded again), peak memory, and whether
the resident memory grows run over run (a least-squares slope over the second half of the runs,
after the caches have warmed). Writes benchmarks/results/soak.json.

It does grow, about 1.3 MiB per run: in drake 1.51 a LeafSystem written in Python is never freed
once it has declared a port (drake issues #22515 and #24162; a bare LeafSystem is freed, one with
a single input port is not), so each run's arm, disturbance source, controller and program stay
in memory. The command line recycles its worker processes for that reason.

    python benchmarks/soak.py [--runs 200] [--duration 0.5] [--seed 0]
"""

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

from limb_mpc.diagrams.simulation import simulate
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.control.mpc import MpcSettings
from limb_mpc.systems.control.mpc_status import Attempt, SolverStatus
from limb_mpc.systems.plant.disturbances import Disturbance


def resident_mib() -> float:
    """Current resident set size from /proc (Linux), MiB."""
    with open("/proc/self/statm") as statm:
        pages = int(statm.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def random_scenario(rng: np.random.Generator, limb: ArmParameters, duration: float) -> dict:
    disturbances = []
    for _ in range(rng.integers(0, 4)):
        link = int(rng.integers(1, 4))
        start = float(rng.uniform(0, duration))
        disturbances.append(Disturbance(
            profile=str(rng.choice(["constant", "sinusoidal"])),
            magnitude=float(rng.uniform(0, 20)), frequency_hz=float(rng.uniform(0, 15)),
            phase=float(rng.uniform(-np.pi, np.pi)), direction_deg=float(rng.uniform(-180, 180)),
            link=link, distance=float(rng.uniform(0, limb.a[link - 1])),
            start=start, end=start + float(rng.uniform(0, duration)),
            kind=str(rng.choice(["unknown", "measured", "known"]))))
    settings = MpcSettings(
        window_steps=int(rng.integers(1, 6)),
        torque_mode=str(rng.choice(["constant", "per_step"])),
        w1=[float(rng.uniform(500, 5000))], w2=[float(rng.uniform(1, 40))],
        w3=[float(10 ** rng.uniform(-2, 0))])
    q0 = rng.uniform(limb.q_lower + 0.05, limb.q_upper - 0.05)
    return dict(q0=q0, v0=np.zeros(3), qd=np.zeros(3), duration=duration,
                disturbances=disturbances, settings=settings)


def worst_recovery(status: np.ndarray) -> int:
    """Longest run of consecutive updates that held the torque."""
    longest = current = 0
    for held in status[:, SolverStatus.ATTEMPT] == Attempt.HELD:
        current = current + 1 if held else 0
        longest = max(longest, current)
    return longest


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--duration", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    limb = ArmParameters.upper_limb_50th()
    rng = np.random.default_rng(args.seed)
    memory, updates, failures, attempts_failed, worst, diverged, errors = [], 0, 0, 0, 0, 0, []
    start = time.perf_counter()
    for run in range(args.runs):
        scenario = random_scenario(rng, limb, args.duration)
        try:
            result = simulate(limb, **scenario)
        except Exception as error:  # the soak counts, it never stops on one scenario
            errors.append(f"run {run}: {type(error).__name__}: {error}")
            continue
        status = result.solver_status
        updates += len(status)
        failures += int(np.sum(status[:, SolverStatus.SUCCESS] == 0))
        attempts_failed += int(np.nansum(status[:, SolverStatus.FAILURES]))
        worst = max(worst, worst_recovery(status))
        diverged += result.diverged_at is not None
        memory.append(resident_mib())
        if (run + 1) % 20 == 0:
            print(f"  {run + 1}/{args.runs} runs, {resident_mib():.0f} MiB", file=sys.stderr)
    wall = time.perf_counter() - start

    half = np.asarray(memory[len(memory) // 2:])
    slope = float(np.polyfit(np.arange(len(half)), half, 1)[0]) if len(half) > 2 else 0.0
    report = {
        "runs": args.runs, "completed": len(memory), "raised": len(errors),
        "errors": errors[:10], "diverged": int(diverged), "updates": updates,
        "failed_updates_per_1000": 1000 * failures / max(updates, 1),
        "failed_attempts_per_1000": 1000 * attempts_failed / max(updates, 1),
        "worst_recovery_updates": worst, "worst_recovery_s": worst * 0.05,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "rss_first_mib": memory[0] if memory else None,
        "rss_last_mib": memory[-1] if memory else None,
        "rss_slope_mib_per_run_second_half": slope,
        "memory_grows": slope > 0.05,
        "wall_s": wall, "duration_per_run_s": args.duration, "seed": args.seed,
    }
    width = max(len(key) for key in report)
    for key, value in report.items():
        if key != "errors":
            print(f"{key:<{width}}  {value:.3f}" if isinstance(value, float)
                  else f"{key:<{width}}  {value}")
    for error in errors[:10]:
        print("  ", error)
    out = Path(__file__).resolve().parent / "results" / "soak.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"wrote {out}")
    return 0 if not errors else 1


if __name__ == "__main__":
    raise SystemExit(main())
