"""The joint stops against OpenSim's ``CoordinateLimitForce`` itself: the same two-link planar arm
(two bodies, two pin joints, gravity) built in OpenSim and in our plant, a stop on the elbow, and
(a) the stop's moment at angles and speeds through and past its transition band, (b) the arm
released to bounce on the stop for 2 s, each side integrated at tight accuracy (OpenSim's Manager,
Drake's error-controlled RK5 on our plant). OpenSim states a rotational coordinate's stiffness in
N m/deg, its damping in N m/(deg/s) and its transition in deg (systems/body/joint_stops.py).

OpenSim runs in a process of its own (tests/systems/opensim_arm.py says why)."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.joint_stops import JointStopsConfig, passive_moment
from limb_mpc.systems.plant.arm_system import RecursiveLagrangianArm

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("opensim") is None,
    reason="OpenSim's Python package (pip install opensim) is not installed: the comparison "
    "with its CoordinateLimitForce needs it")

OPENSIM_SIDE = Path(__file__).with_name("opensim_arm.py")
# The thesis limb's upper arm and forearm; the elbow's range narrowed so the falling arm swings
# the forearm into its stops; a soft stop so a bounce crosses the whole band.
LENGTH = [0.29827, 0.247374]  # m
MASS = [2.8, 0.6]  # kg
PLANAR_INERTIA = [0.233, 0.00305]  # kg m^2 about each centre of mass, normal to the plane
ELBOW_RANGE = (-0.5, 0.4)  # rad
STIFFNESS, DAMPING, BAND = 40.0, 0.3, 0.04  # N m/rad, N m s/rad, rad
Q0, V0 = np.array([0.0, 0.2]), np.array([0.0, 4.0])  # rad, rad/s


def our_arm() -> ArmParameters:
    inertia = np.array([np.diag([0.01 * izz, izz, izz]) for izz in PLANAR_INERTIA])
    return ArmParameters(
        a=np.array(LENGTH), d=np.zeros(2), alpha=np.zeros(2), theta_offset=np.zeros(2),
        mass=np.array(MASS), com=np.array([[-li / 2, 0.0, 0.0] for li in LENGTH]),
        inertia=inertia, q_lower=np.array([-10.0, ELBOW_RANGE[0]]),
        q_upper=np.array([10.0, ELBOW_RANGE[1]]), tau_lower=np.array([-50.0, -50.0]),
        tau_upper=np.array([50.0, 50.0]))


def our_stops(arm, stiffness=STIFFNESS, damping=DAMPING, band=BAND):
    """The elbow's stop; the shoulder's range is wide, its stop never reached and without
    stiffness or damping (OpenSim's arm has no force there)."""
    return JointStopsConfig([0.0, stiffness], [0.0, damping], [band]).resolve(arm)


def ask_opensim(**request):
    """The answer of tests/systems/opensim_arm.py for the arm above."""
    arm = {"length": LENGTH, "mass": MASS, "inertia": PLANAR_INERTIA, "stop": elbow_stop()}
    done = subprocess.run([sys.executable, str(OPENSIM_SIDE)],
                          input=json.dumps({"arm": arm, **request}), capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def elbow_stop(stiffness=STIFFNESS, damping=DAMPING, band=BAND) -> dict:
    return {"lower": ELBOW_RANGE[0], "upper": ELBOW_RANGE[1], "stiffness": stiffness,
            "damping": damping, "band": band}


def test_the_moment_is_opensims_through_and_past_the_band():
    """Three stops (soft, stiff and heavily damped, undamped and narrow), one OpenSim process."""
    rng = np.random.default_rng(3)
    cases = []
    for stiffness, damping, band in ((STIFFNESS, DAMPING, BAND), (600.0, 12.0, 0.05),
                                     (120.0, 0.0, 0.02)):
        rows = []
        for limit, outward in ((ELBOW_RANGE[1], 1.0), (ELBOW_RANGE[0], -1.0)):
            # Inside the range, on the limit, across the band (its end too) and past it.
            for overshoot in np.concatenate([[-0.1, 0.0], np.linspace(0.0, 1.0, 41)[1:] * band,
                                             [1.5 * band, 3.0 * band]]):
                for speed in np.concatenate([[0.0], rng.normal(0.0, 2.0, 3)]):
                    rows.append([0.3, limit + outward * overshoot, -0.5, speed])
        cases.append((our_stops(our_arm(), stiffness, damping, band), np.array(rows),
                      elbow_stop(stiffness, damping, band)))
    answers = ask_opensim(moments=[{"stop": stop, "rows": rows.tolist()}
                                   for _, rows, stop in cases])
    for (stops, rows, _), theirs in zip(cases, answers):
        theirs = np.array(theirs)
        ours = np.array([passive_moment(stops, row[:2], row[2:]) for row in rows])
        assert not ours[:, 0].any()
        inside = (rows[:, 1] >= ELBOW_RANGE[0]) & (rows[:, 1] <= ELBOW_RANGE[1])
        assert not theirs[inside].any() and not ours[inside, 1].any()
        assert np.all(theirs[~inside] != 0.0) and np.count_nonzero(~inside) > 300
        relative = np.abs(ours[~inside, 1] - theirs[~inside]) / np.abs(theirs[~inside])
        assert np.max(relative) < 1e-9


def our_angles(times) -> np.ndarray:
    arm = our_arm()
    builder = DiagramBuilder()
    plant = builder.AddSystem(RecursiveLagrangianArm(arm, np.concatenate([Q0, V0]),
                                                     joint_stops=our_stops(arm)))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
    builder.Connect(zero.get_output_port(), plant.actuation_port)
    simulator = Simulator(builder.Build())
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta5", accuracy=1e-11,
                                         max_step_size=0.005, use_error_control=True), simulator)
    context = plant.GetMyContextFromRoot(simulator.get_context())
    angles = []
    for t in times:
        simulator.AdvanceTo(t)
        angles.append(context.get_continuous_state_vector().CopyToVector()[:2])
    return np.array(angles)


@pytest.mark.slow
def test_the_arm_bouncing_on_the_stop_moves_as_opensims():
    times = np.linspace(0.01, 2.0, 200)
    ours = our_angles(times)
    theirs = np.array(ask_opensim(q0=Q0.tolist(), v0=V0.tolist(), times=times.tolist(),
                                  accuracy=1e-10))
    # The test's premise: the forearm enters the stops, crosses the band and comes back, more
    # than once.
    overshoot = np.maximum(ours[:, 1] - ELBOW_RANGE[1], ELBOW_RANGE[0] - ours[:, 1])
    past = overshoot > 0.0
    assert np.max(overshoot) > BAND
    assert np.count_nonzero(np.diff(past.astype(int)) == 1) >= 3
    assert np.max(np.abs(ours - theirs)) < 1e-4
