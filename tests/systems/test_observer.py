"""The generalised-momentum disturbance observer against analytic responses, and the
offset-free controller it makes."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource, LogVectorOutput

from limb_mpc.diagrams.simulation import build_diagram, simulate
from limb_mpc.scenarios.closed_loop import ClosedLoop
from limb_mpc.systems.body import dynamics
from limb_mpc.systems.codegen import kernels
from limb_mpc.systems.control.mpc import MpcSettings, ObserverSettings
from limb_mpc.systems.estimation.observer import DisturbanceObserver
from limb_mpc.systems.plant.arm_system import RecursiveLagrangianArm
from limb_mpc.systems.plant.disturbances import Disturbance

GAIN = 20.0
ELBOW_PUSH = dynamics.PointForce(1, (0.0, 0.0, 0.0), (0.0, 4.0, 0.0))  # 4 N up at the elbow


def observe(plant_params, model_params, q0, torque, pushes=(), duration=0.5, backend=None):
    """Open loop: the plant under a constant torque and pushes, the observer (of
    ``model_params``) watching it. Returns times, states and estimates."""
    n = plant_params.num_joints
    builder = DiagramBuilder()
    compiled = kernels.compile_for(plant_params, [(p.link, p.point) for p in pushes], backend,
                                   model=model_params, observer=True)
    arm = builder.AddSystem(RecursiveLagrangianArm(plant_params, np.concatenate([q0, np.zeros(n)]),
                                                   compiled))
    observer = builder.AddSystem(DisturbanceObserver(model_params, GAIN,
                                                     np.concatenate([q0, np.zeros(n)]),
                                                     compiled.momentum))
    torque_source = builder.AddSystem(ConstantVectorSource(torque))
    push_source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(list(pushes))))
    builder.Connect(torque_source.get_output_port(), arm.actuation_port)
    builder.Connect(torque_source.get_output_port(), observer.actuation_port)
    builder.Connect(push_source.get_output_port(), arm.applied_force_port)
    builder.Connect(arm.state_port, observer.estimated_state_port)
    estimates = LogVectorOutput(observer.estimate_port, builder, 0.01)
    states = LogVectorOutput(arm.state_port, builder, 0.01)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.get_mutable_integrator().set_target_accuracy(1e-10)
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    log = estimates.FindLog(context)
    return (log.sample_times(), states.FindLog(context).data().T,
            log.data().T)


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_a_push_on_a_held_arm_is_estimated_as_a_first_order_response(limb, q0, backend):
    """The torque holds the arm still against gravity and the push exactly, so tau_ext = J^T F
    is constant and the estimate must be (1 - exp(-K t)) J^T F."""
    external = dynamics.generalized_force(limb, q0, [ELBOW_PUSH])
    torque = dynamics.gravity(limb, q0) - external
    t, states, estimate = observe(limb, limb, q0, torque, [ELBOW_PUSH], backend=backend)
    assert np.max(np.abs(states[:, :3] - q0)) < 1e-9  # the arm is held still
    expected = (1 - np.exp(-GAIN * t))[:, None] * external
    np.testing.assert_allclose(estimate, expected, atol=1e-7 * np.max(np.abs(external)))


@pytest.mark.slow
def test_a_moving_undisturbed_arm_with_its_own_model_gives_no_estimate(limb, q0):
    """Not held: the arm swings under a torque that does not balance gravity, so M, C^T v and
    gravity all change; with no push and the right model the estimate stays at zero."""
    torque = dynamics.gravity(limb, q0) + np.array([3.0, -0.5, 0.05])
    t, states, estimate = observe(limb, limb, q0, torque, duration=0.4)
    assert np.max(np.abs(states[:, 3:])) > 1.0  # it really moves
    assert np.max(np.abs(estimate)) < 1e-6


def test_a_wrong_model_is_estimated_as_the_mismatch_torque(limb, q0):
    """The plant held still by its own gravity torque, watched through a model 20% heavier:
    the estimate converges to what that model misses, gravity_model - gravity_true."""
    heavier = limb.replace(mass=limb.mass * 1.2)
    torque = dynamics.gravity(limb, q0)
    t, _, estimate = observe(limb, heavier, q0, torque)
    mismatch = dynamics.gravity(heavier, q0) - torque
    expected = (1 - np.exp(-GAIN * t))[:, None] * mismatch
    np.testing.assert_allclose(estimate, expected, atol=1e-7 * np.max(np.abs(mismatch)))


def test_momentum_terms_equal_finite_differences_of_the_mass_matrix(limb):
    rng = np.random.default_rng(7)
    q, v = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3)
    step = 1e-6
    mass_rate = (dynamics.mass_matrix(limb, q + step * v)
                 - dynamics.mass_matrix(limb, q - step * v)) / (2 * step)
    expected = mass_rate @ v - dynamics.bias(limb, q, v) - dynamics.gravity(limb, q)
    for backend in ("compiled", "numpy"):
        momentum, rate = kernels.MomentumEvaluator(limb, backend)(q, v)
        np.testing.assert_allclose(momentum, dynamics.mass_matrix(limb, q) @ v, rtol=1e-12)
        np.testing.assert_allclose(rate, expected, rtol=1e-7, atol=1e-7)


@pytest.mark.slow
def test_with_the_observer_an_unknown_push_is_held_as_a_measured_one_is(limb, q0):
    """Case 1's unknown 4 N push at the elbow: with the observer the arm is held, from 1.0 s
    to 4.4 s, within 1e-3 rad of where the measured variant holds it (without, 0.1 rad off)."""
    def push(kind):
        return Disturbance(kind=kind, magnitude=4.0, direction_deg=90.0, link=1,
                           distance=0.29827, start=0.4, end=4.5)

    measured = simulate(limb, q0, np.zeros(3), np.zeros(3), 4.4, disturbances=[push("measured")])
    estimated = simulate(limb, q0, np.zeros(3), np.zeros(3), 4.4, disturbances=[push("unknown")],
                         settings=MpcSettings(observer=ObserverSettings(gain=GAIN)))
    held = (measured.t >= 1.0) & (measured.t <= 4.4)
    assert np.max(np.abs(estimated.q[held] - measured.q[held])) < 1e-3
    external = np.array([dynamics.generalized_force(limb, q, [ELBOW_PUSH])
                         for q in estimated.q])
    after = estimated.t >= 0.4 + 0.3
    during = after & (estimated.t < 4.5)
    assert np.all(np.abs(estimated.disturbance_estimate[during, 0])
                  >= 0.95 * np.abs(external[during, 0]))


def test_the_observer_is_wired_only_when_asked_for(limb, q0):
    plain = build_diagram(ClosedLoop.of(limb, q0, np.zeros(3), np.zeros(3)))
    assert plain.controller.estimated_disturbance_port is None
    assert "observer" not in {s.get_name() for s in plain.diagram.GetSystems()}
    observed = build_diagram(ClosedLoop.of(limb, q0, np.zeros(3), np.zeros(3),
                                           settings=MpcSettings(observer=ObserverSettings())))
    assert "observer" in {s.get_name() for s in observed.diagram.GetSystems()}
    assert observed.controller.estimated_disturbance_port.size() == 3


@pytest.mark.parametrize("gain", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_observer_gain_is_refused_naming_the_field(gain):
    with pytest.raises(ValueError, match=r"controller.observer.gain: must be a finite number > 0"):
        MpcSettings(observer=ObserverSettings(gain=gain)).validate(3)


def test_rise_time_and_steady_offset_of_analytic_responses():
    from limb_mpc.diagrams import metrics

    t = np.linspace(0.0, 2.0, 2001)
    external = np.where(t[:, None] >= 0.5, [[2.0, -0.5, 0.0]], 0.0)
    estimate = external * (1 - np.exp(-GAIN * np.clip(t - 0.5, 0, None)))[:, None]
    rise = metrics.estimate_rise_time(t, estimate, external, onset=0.5)
    assert rise == pytest.approx(np.log(20.0) / GAIN, abs=1e-3)  # 1 - exp(-K t) = 0.95
    q = np.column_stack([0.1 * t, np.full_like(t, -0.2), np.zeros_like(t)])
    offset = metrics.steady_offset(t, q, [0.0, -0.218, 0.0], (0.5, 1.5))
    np.testing.assert_allclose(offset, [0.1 * 1.375, 0.018, 0.0], atol=2e-4)  # mean t, last 0.25 s
    assert metrics.steady_offset(t, q, [0, 0, 0], (0.5, 0.9)) is None  # too short to be steady


@pytest.mark.slow
def test_a_run_with_the_observer_saves_its_estimate_the_true_torque_and_a_figure(limb, tmp_path):
    import json

    from limb_mpc.diagrams.runner import run_scenario
    from limb_mpc.systems.body.multibody_reference import PlantOracle

    out = tmp_path / "case1"
    run_scenario("case1", out=out, variants=["unknown", "estimated"], jobs=1,
                 sets=[("duration", 1.5)])
    arrays = np.load(out / "timeseries.npz")
    assert "unknown/disturbance_estimate" not in arrays.files
    estimate, external = arrays["estimated/disturbance_estimate"], arrays["estimated/external_torque"]
    q, t = arrays["estimated/q"], arrays["estimated/t"]
    assert estimate.shape == external.shape == q.shape
    # The true external torque is the push's J^T F, as MultibodyPlant maps it.
    oracle = PlantOracle(limb)
    push = dynamics.PointForce.at_distance(limb, 1, 0.29827, (0.0, 4.0, 0.0))
    np.testing.assert_allclose(external[-1], oracle.generalized_force(q[-1], [push]), atol=1e-12)
    assert np.all(external[t < 0.4] == 0.0)
    metrics = json.loads((out / "metrics.json").read_text())["variants"]
    assert 0.0 < metrics["estimated"]["estimate_rise_time"] < 0.3
    assert "estimate_rise_time" not in metrics["unknown"]
    # Held against the push, the observed arm is nearer its target than the unknown one.
    assert abs(metrics["estimated"]["steady_offset"][2]) < abs(metrics["unknown"]["steady_offset"][2])
    assert (out / "disturbance_estimate.png").stat().st_size > 10_000
