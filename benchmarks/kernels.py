"""Compiled kernels: the cost of the compile step and of one call of each evaluator.

For the thesis limb and the 7-joint arm, in a fresh cache folder: ``compile_for`` cold (code
generation, compiler, the known-answer check in a child process) and warm (a new process's
first call: checksum, load, the in-process check), each in its own process; then the
microseconds of one call of the plant's forward dynamics, a point Jacobian, the observer's
momentum terms and the controller's residual over a 2-step window, compiled and numpy. Prints a
table and writes benchmarks/results/kernels.json.

    python benchmarks/kernels.py [--calls 20000]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

import numpy as np

from common import print_table  # noqa: E402  (run as a script, benchmarks/ is on sys.path)
from limb_mpc.systems.body.arm_parameters import ArmParameters  # noqa: E402
from limb_mpc.systems.codegen import kernels  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "kernels.json"
ARMS = {"thesis_limb": ("upper_limb_50th", 1, (0.0, 0.0, 0.0)),
        "spatial_arm_7dof": ("spatial_arm_7dof", 5, (0.0, -0.12, 0.01))}

COMPILE = """
import json, sys, time
from limb_mpc.systems.codegen import kernels
from limb_mpc.systems.body.arm_parameters import ArmParameters
arm = getattr(ArmParameters, sys.argv[1])()
point = (int(sys.argv[2]), tuple(json.loads(sys.argv[3])))
start = time.perf_counter()
built = kernels.compile_for(arm, [point], modelled=[point], observer=True)
assert built.residual.backend == "compiled"
print(time.perf_counter() - start)
"""


def _compile_seconds(arm: str, link: int, point, cache: str) -> float:
    output = subprocess.run([sys.executable, "-c", COMPILE, arm, str(link), json.dumps(point)],
                            env={**os.environ, "LIMB_MPC_CACHE": cache}, check=True,
                            capture_output=True, text=True).stdout
    return float(output.split()[-1])


def _per_call_us(function, calls: int) -> float:
    return min(timeit.repeat(function, number=calls, repeat=5)) / calls * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000)
    args = parser.parse_args()
    rows, results = [], {}
    with tempfile.TemporaryDirectory(prefix="limb-mpc-bench-kernels-") as cache:
        for name, (factory, link, point) in ARMS.items():
            cold = _compile_seconds(factory, link, point, cache)
            warm = _compile_seconds(factory, link, point, cache)
            arm = getattr(ArmParameters, factory)()
            n = arm.num_joints
            q, v, u = np.linspace(-0.5, 0.5, n), np.ones(n), np.zeros(n)
            steps = np.random.default_rng(0).normal(size=(2, 3 * n + 3))
            timings = {}
            for backend in ("compiled", "numpy"):
                fd = kernels.ForwardDynamicsEvaluator(arm, backend)
                jacobian = kernels.PointJacobianEvaluator(arm, link, backend)
                momentum = kernels.MomentumEvaluator(arm, backend)
                residual = kernels.ResidualEvaluator(arm, (link,), (point,), backend)
                calls = args.calls if backend == "compiled" else max(1, args.calls // 100)
                timings[backend] = {
                    "forward_dynamics_us": _per_call_us(lambda: fd(q, v, u), calls),
                    "point_jacobian_us": _per_call_us(lambda: jacobian(q, point), calls),
                    "momentum_us": _per_call_us(lambda: momentum(q, v), calls),
                    "residual_window_2_us": _per_call_us(lambda: residual.evaluate(steps),
                                                         calls),
                }
            results[name] = {"compile_for_cold_s": cold, "compile_for_warm_s": warm, **timings}
            rows.append([name, f"{cold:.2f}", f"{warm:.3f}"]
                        + [f"{timings[b][k]:.1f}" for k in timings["compiled"]
                           for b in ("compiled", "numpy")])
    header = ["arm", "cold s", "warm s"] + [f"{k[:-3]} {b} us" for k in
                                           ("forward_dynamics_us", "point_jacobian_us",
                                            "momentum_us", "residual_window_2_us")
                                           for b in ("compiled", "numpy")]
    print_table("compile_for (a new process each) and one call of each kernel", header, rows)
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({"machine": platform.platform(), "python": sys.version,
                                   "calls": args.calls, "arms": results}, indent=2))
    print(f"\nwrote {RESULTS}")


if __name__ == "__main__":
    main()
