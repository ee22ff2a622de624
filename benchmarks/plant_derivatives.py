"""Microseconds per call of the plant's time derivatives (RecursiveLagrangianArm's
DoCalcTimeDerivatives, what the integrator pays at every stage), with and without the human
arm's parts: joint stops inside the range and past a limit, the muscles' torque saturation, and
a push acting, handed over as ``build_diagram`` does (the DisturbanceSource's
``applied_forces`` as the plant's ``pushes``) and through the ``applied_force`` port.

    python benchmarks/plant_derivatives.py

Each figure is the median over REPEATS timeit loops (``Timer.autorange``, >= 0.2 s a loop) of
``CalcTimeDerivatives`` on the plant's own context, its actuation fixed, with the compiled
forward dynamics ``build_diagram`` gives it (``kernels.compile_for``, with the push's point for
the push columns). With the push through the port, the source's output is evaluated at a new
time in every call, as at an integrator stage; with ``pushes`` the context's time moves the same
way. An installed package without joint stops or without ``pushes`` (an older checkout) leaves
those columns out. The table is printed and written to benchmarks/results/plant_derivatives.json.
"""

import inspect
import json
import platform
import statistics
import sys
import timeit
from importlib import metadata
from pathlib import Path

import numpy as np

from pydrake.systems.framework import DiagramBuilder

from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.codegen import kernels
from limb_mpc.systems.plant.arm_system import RecursiveLagrangianArm
from limb_mpc.systems.plant.disturbances import Disturbance, DisturbanceSource
from common import print_table  # noqa: E402  (run as a script, benchmarks/ is on sys.path)

REPEATS = 7
RESULTS = Path(__file__).resolve().parent / "results" / "plant_derivatives.json"
ARMS = (ArmParameters.upper_limb_50th, ArmParameters.spatial_arm_7dof)
# A constant push acting from t = 0 on, per arm: Case 1's at the elbow and spatial7_push's on
# the forearm.
PUSHES = {
    "upper_limb_50th": Disturbance(magnitude=4.0, direction_deg=90.0, link=1, distance=0.29827,
                                   start=0.0, end=1e9),
    "spatial_arm_7dof": Disturbance(magnitude=10.0, direction=[0.0, 0.8, 0.6], link=5,
                                    point=[0.0, -0.123687, 0.0], start=0.0, end=1e9),
}


def microseconds(plant, q, v, capacity=None, root=None, moving_time=False) -> float:
    """Median us per CalcTimeDerivatives on the plant's context (its own, or in the diagram
    context ``root``), the time advanced by 1 ns before each call with ``moving_time`` (a new
    integrator stage, where a source's output is computed afresh)."""
    context = plant.CreateDefaultContext() if root is None else (
        plant.GetMyMutableContextFromRoot(root))
    root = context if root is None else root
    n = len(q)
    plant.set_state(context, q, v)
    plant.actuation_port.FixValue(context, np.full(n, 0.5))
    if capacity is not None:
        plant.capacity_port.FixValue(context, capacity)
    derivatives = plant.AllocateTimeDerivatives()
    clock = [1.0]

    def call():
        if moving_time:
            clock[0] += 1e-9
            root.SetTime(clock[0])
        plant.CalcTimeDerivatives(context, derivatives)

    timer = timeit.Timer(call)
    loops, _ = timer.autorange()
    return 1e6 * statistics.median(t / loops for t in timer.repeat(REPEATS, loops))


def push_columns(arm, inside, v) -> dict:
    """us per call with the arm's push acting, through the port (a source in a diagram) and,
    where the installed plant takes them, as ``pushes``."""
    push = PUSHES[arm.name]
    compiled = kernels.compile_for(arm, [(push.link, push.local_point(arm))])
    builder = DiagramBuilder()
    source = builder.AddSystem(DisturbanceSource([push], arm))
    plant = builder.AddSystem(RecursiveLagrangianArm(arm, kernels=compiled))
    builder.Connect(source.GetOutputPort("applied_force"), plant.applied_force_port)
    diagram = builder.Build()
    root = diagram.CreateDefaultContext()
    columns = {"a push, through the port": microseconds(plant, inside, v, root=root,
                                                        moving_time=True)}
    if "pushes" in inspect.signature(RecursiveLagrangianArm).parameters:
        columns["a push, as pushes"] = microseconds(
            RecursiveLagrangianArm(arm, kernels=compiled, pushes=source.applied_forces),
            inside, v, moving_time=True)
    return columns


def main() -> None:
    has_stops = "joint_stops" in inspect.signature(RecursiveLagrangianArm).parameters
    rows, results = [], {}
    for make in ARMS:
        arm = make()
        n = arm.num_joints
        inside = 0.5 * (arm.q_lower + arm.q_upper)
        past = inside.copy()
        past[-1] = arm.q_upper[-1] + 0.03
        v = np.full(n, 0.3)
        compiled = kernels.compile_for(arm)
        entry = {"plain": microseconds(RecursiveLagrangianArm(arm, kernels=compiled), inside, v)}
        if has_stops:
            from limb_mpc.systems.body.joint_stops import JointStopsConfig

            stops = JointStopsConfig().resolve(arm)
            entry["stops, inside the range"] = microseconds(
                RecursiveLagrangianArm(arm, kernels=compiled, joint_stops=stops), inside, v)
            entry["stops, past a limit"] = microseconds(
                RecursiveLagrangianArm(arm, kernels=compiled, joint_stops=stops), past, v)
            entry["stops and muscle saturation"] = microseconds(
                RecursiveLagrangianArm(arm, kernels=compiled, joint_stops=stops,
                                       strength_limited=True), inside, v, np.full(2 * n, 0.8))
        entry.update(push_columns(arm, inside, v))
        results[arm.name] = entry
        rows.append([arm.name, *(f"{value:.1f}" for value in entry.values())])
    header = ["arm", *next(iter(results.values())).keys()]
    print_table("plant time derivatives, microseconds per call", header, rows)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({
        "microseconds_per_call": results,
        "python": sys.version.split()[0], "machine": platform.machine(),
        "drake": metadata.version("drake"),
    }, indent=2) + "\n")
    print(f"\nwrote {RESULTS}")


if __name__ == "__main__":
    main()
