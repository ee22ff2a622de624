"""The joint stops (systems/body/joint_stops.py): zero inside the range, the specified rise past it,
exact derivatives (finite differences), energy conserved by the stiffness and dissipated by the
damping on the whole plant (Drake's integrator, the dynamics' own energy functions as the
oracle), and reachable from YAML, --set, the command line and Python."""

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from limb_mpc.cli import main
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.loading import load_and_validate
from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.joint_stops import (
    JointStops, JointStopsConfig, passive_moment, passive_moment_derivatives,
    stop_potential_energy)
from limb_mpc.systems.plant.arm_system import RecursiveLagrangianArm


def stops_of(arm, stiffness=200.0, damping=1.5, band=0.05) -> JointStops:
    return JointStopsConfig([stiffness], [damping], [band]).resolve(arm)


def test_moment_is_zero_everywhere_inside_the_range(limb):
    stops = stops_of(limb)
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.uniform(limb.q_lower, limb.q_upper)
        v = rng.normal(0.0, 5.0, 3)
        assert stops.inside(q)
        moment, by_angle, by_speed = passive_moment_derivatives(stops, q, v)
        assert not moment.any() and not by_angle.any() and not by_speed.any()
    # On the limits themselves too: the stop begins there.
    assert not passive_moment(stops, limb.q_upper, np.ones(3)).any()
    assert not passive_moment(stops, limb.q_lower, -np.ones(3)).any()


@pytest.mark.parametrize("overshoot", [0.01, 0.025, 0.05, 0.2])
def test_moment_rises_over_the_band_to_the_full_stiffness_beyond_it(limb, overshoot):
    K, D, b = 200.0, 1.5, 0.05
    stops = stops_of(limb, K, D, b)
    x = min(overshoot / b, 1.0)
    ramp = 10 * x ** 3 - 15 * x ** 4 + 6 * x ** 5  # Simbody's step, written out here
    speed = 0.7
    q = np.array(limb.q_upper) + np.array([overshoot, 0.0, 0.0]) - np.array([0, 0.1, 0.1])
    moment = passive_moment(stops, q, np.array([speed, 0.0, 0.0]))
    assert moment[0] == pytest.approx(-K * ramp * overshoot - D * ramp * speed, rel=1e-12)
    assert moment[1:] == pytest.approx([0.0, 0.0])
    q = np.array(limb.q_lower) - np.array([0.0, 0.0, overshoot]) + np.array([0.1, 0.1, 0])
    moment = passive_moment(stops, q, np.array([0.0, 0.0, -speed]))
    assert moment[2] == pytest.approx(K * ramp * overshoot + D * ramp * speed, rel=1e-12)
    if overshoot >= b:
        # Past the band: a plain spring and damper.
        assert moment[2] == pytest.approx(K * overshoot + D * speed, rel=1e-12)


def test_derivatives_match_central_finite_differences(limb):
    stops = stops_of(limb)
    rng = np.random.default_rng(1)
    h = 1e-7
    for _ in range(50):
        q = rng.uniform(limb.q_lower - 0.2, limb.q_upper + 0.2)
        v = rng.normal(0.0, 2.0, 3)
        _, by_angle, by_speed = passive_moment_derivatives(stops, q, v)
        for j in range(3):
            e = np.eye(3)[j] * h
            dq = (passive_moment(stops, q + e, v) - passive_moment(stops, q - e, v)) / (2 * h)
            dv = (passive_moment(stops, q, v + e) - passive_moment(stops, q, v - e)) / (2 * h)
            assert dq == pytest.approx(np.eye(3)[j] * by_angle[j], abs=1e-5)
            assert dv == pytest.approx(np.eye(3)[j] * by_speed[j], abs=1e-6)


def test_potential_energy_is_the_integral_of_the_stiffness_moment(limb):
    stops = stops_of(limb, damping=0.0)
    overshoots = np.linspace(0.0, 0.2, 20001)
    work = []
    for d in overshoots:
        q = np.array(limb.q_upper) - 0.05
        q[1] = limb.q_upper[1] + d
        work.append(-passive_moment(stops, q, np.zeros(3))[1])
    # The trapezoid rule on the moment (error ~ h^2, 2e-7 relative at h = 1e-5 rad) against
    # the closed-form potential.
    integral = np.concatenate([[0.0], np.cumsum(np.diff(overshoots) * 0.5
                                                 * (np.array(work[1:]) + work[:-1]))])
    for d, expected in zip(overshoots[::2000], integral[::2000]):
        q = np.array(limb.q_upper) - 0.05
        q[1] = limb.q_upper[1] + d
        assert stop_potential_energy(stops, q) == pytest.approx(expected, rel=1e-6, abs=1e-12)


def released_past_the_stop(arm: ArmParameters, stops: JointStops, q0, duration=1.0,
                           accuracy=1e-9) -> np.ndarray:
    """The logged states (2n, steps) of the arm at zero torque, with its stops."""
    n = arm.num_joints
    builder = DiagramBuilder()
    plant = builder.AddSystem(RecursiveLagrangianArm(arm, np.concatenate([q0, np.zeros(n)]),
                                                     joint_stops=stops))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(n)))
    builder.Connect(zero.get_output_port(), plant.actuation_port)
    logger = LogVectorOutput(plant.state_port, builder, 0.001)
    simulator = Simulator(builder.Build())
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta5", accuracy=accuracy,
                                         max_step_size=0.01, use_error_control=True), simulator)
    simulator.AdvanceTo(duration)
    return logger.FindLog(simulator.get_context()).data()


def total_energy(arm, stops, states) -> np.ndarray:
    n = arm.num_joints
    return np.array([dynamics.kinetic_energy(arm, x[:n], x[n:])
                     + dynamics.potential_energy(arm, x[:n]) + stop_potential_energy(stops, x[:n])
                     for x in states.T])


@pytest.mark.slow
def test_a_stiff_stop_without_damping_conserves_energy_and_bounces_the_arm_back(limb):
    stops = stops_of(limb, stiffness=300.0, damping=0.0)
    # The elbow at its upper limit, the hand hanging: gravity drives the elbow past its stop.
    q0 = np.array([0.3, limb.q_upper[1] - 0.01, 0.0])
    states = released_past_the_stop(limb, stops, q0)
    energy = total_energy(limb, stops, states)
    kinetic = [dynamics.kinetic_energy(limb, x[:3], x[3:]) for x in states.T]
    past = states[1] - limb.q_upper[1]
    assert past.max() > 0.01  # the stop was really hit
    assert np.ptp(energy) < 1e-6 * max(kinetic)


@pytest.mark.slow
def test_damping_only_dissipates_energy_at_the_stop(limb):
    stops = stops_of(limb, stiffness=300.0, damping=2.0)
    q0 = np.array([0.3, limb.q_upper[1] - 0.01, 0.0])
    energy = total_energy(limb, stops, released_past_the_stop(limb, stops, q0))
    assert np.all(np.diff(energy) < 1e-7)
    assert energy[-1] < energy[0] - 1e-3


def test_default_stops_hold_the_joints_strongest_torque_a_tenth_of_a_radian_past(limb):
    stops = JointStopsConfig().resolve(limb)
    assert stops.stiffness == pytest.approx(np.array([66.0, 60.3, 12.2]) / 0.1)
    middle = 0.5 * (limb.q_lower + limb.q_upper)
    inertia = np.diag(dynamics.mass_matrix(limb, middle))
    assert stops.damping == pytest.approx(2 * np.sqrt(stops.stiffness * inertia))
    assert stops.band == pytest.approx([0.05] * 3)


@pytest.mark.parametrize("key, value, problem", [
    ("arm.joint_stops.stiffness", [-1.0], "must be >= 0"),
    ("arm.joint_stops.damping", [1.0, 2.0], "must have 1 or 3 entries"),
    ("arm.joint_stops.band", [0.0], "must be > 0"),
    ("arm.joint_stops.band", [float("nan")], "must be a finite number"),
])
def test_bad_stop_parameters_are_refused_naming_the_key_path(key, value, problem):
    with pytest.raises(ScenarioError) as caught:
        load_and_validate("case1", sets=[(key, value)])
    message = str(caught.value)
    assert key.split(".", 1)[1] in message and problem in message and "\n" not in message


def test_stops_are_on_by_default_off_by_null_and_settable_by_set():
    _, _, [(_, scenario, _), *_] = load_and_validate("spatial7_push")
    assert scenario.plant_joint_stops() is not None
    _, _, [(_, scenario, _), *_] = load_and_validate(
        "spatial7_push", sets=[("arm.joint_stops", None)])
    assert scenario.plant_joint_stops() is None and scenario.model_joint_stops() is None
    _, _, [(_, scenario, _), *_] = load_and_validate(
        "spatial7_push", sets=[("arm.joint_stops.stiffness", [50.0])])
    assert scenario.plant_joint_stops().stiffness == pytest.approx([50.0] * 7)
    assert scenario.model_joint_stops().stiffness == pytest.approx([50.0] * 7)


@pytest.mark.slow
def test_the_command_line_sets_the_stops(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["run", "case1", "--variant", "unknown", "--set", "duration=0.2",
                 "--set", "arm.joint_stops.band=[0.1]", "--out", str(out), "--jobs", "1"])
    assert code == 0
    _, _, [(_, rerun, _)] = load_and_validate(out / "scenario.yaml")
    assert rerun.plant_joint_stops().band == pytest.approx([0.1] * 3)


def test_the_controllers_model_holds_the_stops_with_exact_gradients(limb):
    """The dynamics residual of the controller's problem with stops, from a measured state past
    joint 2's upper limit and joint 3's lower one: it is the stop-free residual less
    P(q_y, v_y) at every predicted step (the plant's sign: P is a generalised force on the
    arm), and its gradient matches central differences."""
    from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

    from limb_mpc.systems.control.mpc_problem import MpcProblem
    from limb_mpc.systems.control.mpc_settings import MpcSettings
    from limb_mpc.systems.control.mpc_solvers import NlpSolver

    stops = stops_of(limb, stiffness=400.0, damping=3.0, band=0.05)
    with_stops = NlpSolver(MpcProblem(limb, MpcSettings(window_steps=3), joint_stops=stops))
    without = NlpSolver(MpcProblem(limb, MpcSettings(window_steps=3)))
    q0 = np.array([0.5, limb.q_upper[1] + 0.03, limb.q_lower[2] - 0.08])
    v0 = np.array([0.2, 0.5, -0.4])
    for solver in (with_stops, without):
        solver.write(solver.problem.describe(q0, v0, np.zeros(3), np.zeros(3),
                                             np.zeros((0, 3, 3))))
    rng = np.random.default_rng(5)
    evaluator = with_stops.dynamics_constraint.evaluator()
    x = rng.uniform(-3, 3, evaluator.num_vars())
    q, v = with_stops.problem.predicted_states(x, q0, v0)
    moments = np.concatenate([passive_moment(stops, q[y], v[y]) for y in range(3)])
    assert np.abs(moments).max() > 1.0  # the stops really act in the window
    np.testing.assert_allclose(evaluator.Eval(x),
                               without.dynamics_constraint.evaluator().Eval(x) - moments,
                               rtol=1e-12, atol=1e-9)
    gradient = ExtractGradient(evaluator.Eval(InitializeAutoDiff(x)))
    step = 1e-6
    numeric = np.array([(evaluator.Eval(x + step * e) - evaluator.Eval(x - step * e)) / (2 * step)
                        for e in np.eye(len(x))]).T
    np.testing.assert_allclose(gradient, numeric, rtol=1e-6, atol=1e-6)
