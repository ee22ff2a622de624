"""The disturbance observer's gain against the sensing noise it passes and how fast it senses a push.

    python benchmarks/observer_noise.py [--record]

For each gain: (1) the thesis limb resting under the controller with the observer on, its
sensed state noisy (angle 1e-3 rad, speed 1e-2 rad/s per joint, seeded), no push: the standard
deviation of the estimate and of the joint angles over 1-3 s; (2) Case 1's unknown 4 N push at
the elbow, clean sensing: how long after the onset the estimate first holds 95% of the push's
J^T F on joint 1, and the largest joint-angle offset from 1.0 to 3.0 s against the measured
variant. Prints a table and writes benchmarks/results/observer_noise.json (``--record``:
docs/measurements/observer_noise.json, where docs/observer.md's table comes from).
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

# benchmarks/common.py: the script's own folder is on sys.path
from common import add_record_options, machine, print_table, results_path, write_results

from limb_mpc.diagrams.simulation import UnreachableTargetWarning, simulate
from limb_mpc.scenarios.schema import THESIS_INITIAL_Q
from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.control.mpc import MpcSettings, ObserverSettings
from limb_mpc.systems.estimation.sensing import SensingSettings
from limb_mpc.systems.plant.disturbances import Disturbance

GAINS = (5.0, 10.0, 20.0, 40.0, 80.0)
NOISE = SensingSettings(angle_std=[1e-3], speed_std=[1e-2], seed=1)
LIMB = ArmParameters.upper_limb_50th()
QD = np.array([0.0, -0.218, 0.0])  # reachable: joint 2 at its upper limit


def push(kind: str) -> Disturbance:
    return Disturbance(kind=kind, magnitude=4.0, direction_deg=90.0, link=1, distance=0.29827,
                       start=0.4, end=4.5)


def main() -> None:
    parser = argparse.ArgumentParser(description="The observer's gain against sensing noise.")
    add_record_options(parser)
    options = parser.parse_args()
    out = {"machine": machine(options.conditions)}
    warnings.simplefilter("ignore", UnreachableTargetWarning)
    q0, v0 = np.array(THESIS_INITIAL_Q), np.zeros(3)
    measured = simulate(LIMB, q0, v0, QD, 3.0, disturbances=[push("measured")])
    rows, results = [], []
    for gain in GAINS:
        observer = ObserverSettings(gain=gain)
        noisy = simulate(LIMB, q0, v0, QD, 3.0,
                         settings=MpcSettings(observer=observer, sensing=NOISE))
        rest = noisy.t >= 1.0
        pushed = simulate(LIMB, q0, v0, QD, 3.0, disturbances=[push("unknown")],
                          settings=MpcSettings(observer=observer))
        external = np.array([dynamics.generalized_force(
            LIMB, q, [dynamics.PointForce.at_distance(LIMB, 1, 0.29827, (0.0, 4.0, 0.0))])[0]
            for q in pushed.q])
        after = pushed.t >= 0.4
        sensed = after & (np.abs(pushed.disturbance_estimate[:, 0]) >= 0.95 * np.abs(external))
        rise = float(pushed.t[np.argmax(sensed)] - 0.4) if sensed.any() else float("nan")
        held = (pushed.t >= 1.0) & (pushed.t <= 3.0)
        offset = float(np.abs(pushed.q[held] - measured.q[held]).max())
        result = dict(gain=gain,
                      estimate_std_Nm=noisy.disturbance_estimate[rest].std(axis=0).tolist(),
                      angle_std_rad=noisy.q[rest].std(axis=0).tolist(),
                      rise_95_s=rise, offset_vs_measured_rad=offset)
        results.append(result)
        rows.append([f"{gain:g}", *(f"{x:.3g}" for x in result["estimate_std_Nm"]),
                     f"{max(result['angle_std_rad']):.2e}", f"{rise:.3f}", f"{offset:.2e}"])
    print_table("Observer gain vs sensing noise (angle 1e-3 rad, speed 1e-2 rad/s) and vs a push",
                ["gain 1/s", "estimate std j1 N m", "j2", "j3", "max angle std rad",
                 "95% of the push after s", "max |q - q_measured| 1-3 s"], rows)
    out["gains"] = results
    write_results(out, results_path("observer_noise.json", options.record))


if __name__ == "__main__":
    main()
