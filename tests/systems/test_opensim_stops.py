"""The joint stops against OpenSim's ``CoordinateLimitForce`` itself: the same two-link planar arm
(two bodies, two pin joints, gravity) built in OpenSim and in our plant, a stop on the elbow, and
(a) the stop's moment at angles and speeds through and past its transition band, (b) the arm
released to bounce on the stop for 2 s, each side integrated at tight accuracy (OpenSim's Manager,
Drake's error-controlled RK5 on our plant). OpenSim states a rotational coordinate's stiffness in
N m/deg, its damping in N m/(deg/s) and its transition in deg (systems/body/joint_stops.py)."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.joint_stops import JointStopsConfig, passive_moment
from limb_mpc.systems.plant.arm_system import RecursiveLagrangianArm

osim = pytest.importorskip(
    "opensim", reason="OpenSim's Python package (pip install opensim) is not installed: the "
    "comparison with its CoordinateLimitForce needs it")

# The thesis limb's upper arm and forearm; the elbow's range narrowed so the falling arm swings
# the forearm into its stops; a soft stop so a bounce crosses the whole band.
LENGTH = np.array([0.29827, 0.247374])
MASS = np.array([2.8, 0.6])
PLANAR_INERTIA = np.array([0.233, 0.00305])  # kg m^2 about each centre of mass, normal to plane
ELBOW_RANGE = (-0.5, 0.4)  # rad
STIFFNESS, DAMPING, BAND = 40.0, 0.3, 0.04  # N m/rad, N m s/rad, rad
Q0, V0 = np.array([0.0, 0.2]), np.array([0.0, 4.0])  # rad, rad/s


def our_arm() -> ArmParameters:
    inertia = np.array([np.diag([0.01 * izz, izz, izz]) for izz in PLANAR_INERTIA])
    return ArmParameters(
        a=LENGTH, d=np.zeros(2), alpha=np.zeros(2), theta_offset=np.zeros(2), mass=MASS,
        com=np.array([[-li / 2, 0.0, 0.0] for li in LENGTH]), inertia=inertia,
        q_lower=np.array([-10.0, ELBOW_RANGE[0]]), q_upper=np.array([10.0, ELBOW_RANGE[1]]),
        tau_lower=np.array([-50.0, -50.0]), tau_upper=np.array([50.0, 50.0]))


def our_stops(arm, stiffness=STIFFNESS, damping=DAMPING, band=BAND):
    """The elbow's stop; the shoulder's range is wide, its stop never reached and without
    stiffness or damping (OpenSim's arm has no force there)."""
    return JointStopsConfig([0.0, stiffness], [0.0, damping], [band]).resolve(arm)


def opensim_arm(stiffness=STIFFNESS, damping=DAMPING, band=BAND):
    """(model, elbow coordinate, limit force) of the same arm in OpenSim: each body's frame at its
    proximal joint, its x axis along the link, the pin joints about z."""
    osim.Logger.setLevelString("error")
    model = osim.Model()
    model.setGravity(osim.Vec3(0.0, -9.81, 0.0))
    parent, offset, coordinates = model.getGround(), 0.0, []
    for i, name in enumerate(("upper_arm", "forearm")):
        izz = PLANAR_INERTIA[i]
        body = osim.Body(name, MASS[i], osim.Vec3(LENGTH[i] / 2, 0.0, 0.0),
                         osim.Inertia(0.01 * izz, izz, izz))
        model.addBody(body)
        joint = osim.PinJoint(f"{name}_joint", parent, osim.Vec3(offset, 0.0, 0.0),
                              osim.Vec3(0.0), body, osim.Vec3(0.0), osim.Vec3(0.0))
        coordinate = joint.upd_coordinates(0)
        coordinate.setName(f"q{i + 1}")
        coordinate.setRangeMin(-10.0)
        coordinate.setRangeMax(10.0)
        model.addJoint(joint)
        coordinates.append(coordinate)
        parent, offset = body, LENGTH[i]
    force = osim.CoordinateLimitForce()
    force.set_coordinate("q2")
    per_degree = math.pi / 180.0
    force.setUpperLimit(math.degrees(ELBOW_RANGE[1]))
    force.setLowerLimit(math.degrees(ELBOW_RANGE[0]))
    force.setUpperStiffness(stiffness * per_degree)  # N m/deg
    force.setLowerStiffness(stiffness * per_degree)
    force.setDamping(damping * per_degree)  # N m/(deg/s)
    force.setTransition(math.degrees(band))  # deg
    model.addForce(force)
    return model, coordinates, force


@pytest.mark.parametrize("stiffness, damping, band", [(STIFFNESS, DAMPING, BAND),
                                                      (600.0, 12.0, 0.05), (120.0, 0.0, 0.02)])
def test_the_moment_is_opensims_through_and_past_the_band(stiffness, damping, band):
    arm = our_arm()
    stops = our_stops(arm, stiffness, damping, band)
    model, coordinates, force = opensim_arm(stiffness, damping, band)
    state = model.initSystem()
    rng = np.random.default_rng(3)
    relative = []
    for limit, outward in ((ELBOW_RANGE[1], 1.0), (ELBOW_RANGE[0], -1.0)):
        # Inside the range, across the band (its ends too) and past it.
        for overshoot in np.concatenate([[-0.1, 0.0], np.linspace(0.0, 1.0, 41)[1:] * band,
                                         [1.5 * band, 3.0 * band]]):
            for speed in np.concatenate([[0.0], rng.normal(0.0, 2.0, 3)]):
                q = np.array([0.3, limit + outward * overshoot])
                v = np.array([-0.5, speed])
                coordinates[0].setValue(state, q[0], False)
                coordinates[1].setValue(state, q[1], False)
                coordinates[0].setSpeedValue(state, v[0])
                coordinates[1].setSpeedValue(state, v[1])
                model.realizeVelocity(state)
                theirs = force.calcLimitForce(state)
                ours = passive_moment(stops, q, v)
                assert ours[0] == 0.0
                if overshoot <= 0.0:
                    assert theirs == 0.0 and ours[1] == 0.0
                    continue
                assert theirs != 0.0
                relative.append(abs(ours[1] - theirs) / abs(theirs))
    assert len(relative) > 300
    assert max(relative) < 1e-9


def opensim_angles(times) -> np.ndarray:
    model, coordinates, _ = opensim_arm()
    state = model.initSystem()
    for coordinate, q, v in zip(coordinates, Q0, V0):
        coordinate.setValue(state, q, False)
        coordinate.setSpeedValue(state, v)
    manager = osim.Manager(model)
    manager.setIntegratorAccuracy(1e-10)
    state.setTime(0.0)
    manager.initialize(state)
    angles = []
    for t in times:
        state = manager.integrate(t)
        angles.append([coordinate.getValue(state) for coordinate in coordinates])
    return np.array(angles)


def our_angles(times) -> np.ndarray:
    arm = our_arm()
    builder = DiagramBuilder()
    plant = builder.AddSystem(RecursiveLagrangianArm(arm, np.concatenate([Q0, V0]),
                                                     joint_stops=our_stops(arm)))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
    builder.Connect(zero.get_output_port(), plant.actuation_port)
    diagram = builder.Build()
    simulator = Simulator(diagram)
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
    ours, theirs = our_angles(times), opensim_angles(times)
    # The test's premise: the forearm enters the stops, crosses the band and comes back, more
    # than once.
    overshoot = np.maximum(ours[:, 1] - ELBOW_RANGE[1], ELBOW_RANGE[0] - ours[:, 1])
    past = overshoot > 0.0
    assert np.max(overshoot) > BAND
    assert np.count_nonzero(np.diff(past.astype(int)) == 1) >= 3
    assert np.max(np.abs(ours - theirs)) < 1e-4
