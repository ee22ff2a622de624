"""Imperfect sensing: seeded noise and whole-period delays on the state the controller sees."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from limb_mpc.diagrams.simulation import simulate
from limb_mpc.systems.control.mpc import MpcSettings, ObserverSettings
from limb_mpc.systems.estimation.sensing import SensedState, SensingSettings
from limb_mpc.systems.plant.disturbances import Disturbance

PUSH = Disturbance(kind="unknown", magnitude=4.0, direction_deg=90.0, link=1, distance=0.29827,
                   start=0.2, end=0.6)


def sensed_samples(settings, dt=0.05, duration=0.5):
    """A ramp of a state through SensedState, logged at every update instant."""
    times = np.array([0.0, duration + 1.0])
    values = np.array([np.arange(6) * 0.0, np.arange(1, 7) * (duration + 1.0)]).T
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(times, values)))
    sensor = builder.AddSystem(SensedState(settings, 3, dt, np.zeros(6)))
    builder.Connect(source.get_output_port(), sensor.state_port)
    logger = LogVectorOutput(sensor.sensed_state_port, builder, dt)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(duration)
    log = logger.FindLog(simulator.get_context())
    return log.sample_times(), log.data().T, sensor


def test_a_delayed_sensor_reports_the_state_of_whole_periods_ago():
    t, sensed, _ = sensed_samples(SensingSettings(delay=2))
    ramp = np.arange(1, 7)[None, :] * np.maximum(t - 0.1, 0.0)[:, None]  # the state at t - 2 dt
    np.testing.assert_allclose(sensed, ramp, atol=1e-12)


def test_noise_has_its_standard_deviation_is_held_over_a_period_and_follows_its_seed():
    settings = SensingSettings(angle_std=[0.01, 0.02, 0.03], speed_std=[0.5], seed=11)
    sensor = SensedState(settings, 3, 0.05, np.zeros(6))
    draws = np.array([sensor.noise(0.05 * k) for k in range(4000)])
    np.testing.assert_allclose(draws.std(axis=0), [0.01, 0.02, 0.03, 0.5, 0.5, 0.5], rtol=0.05)
    np.testing.assert_array_equal(sensor.noise(0.10), sensor.noise(0.149))  # held
    assert not np.array_equal(sensor.noise(0.10), sensor.noise(0.15))       # a new period
    other = SensedState(SensingSettings(angle_std=[0.01], speed_std=[0.5], seed=12), 3, 0.05,
                        np.zeros(6))
    assert not np.array_equal(sensor.noise(0.1), other.noise(0.1))


def test_noise_depends_on_the_period_alone_whatever_order_it_is_asked_in():
    """The sensor keeps its last period's draw: asked back and forth, each time still gets the
    draw a fresh sensor gives it."""
    settings = SensingSettings(angle_std=[0.01], speed_std=[0.5], seed=3)
    sensor = SensedState(settings, 3, 0.05, np.zeros(6))
    for t in [0.0, 0.07, 0.02, 0.3, 0.07, 0.149, 0.0, 0.1, 0.0999999, 0.3]:
        fresh = SensedState(settings, 3, 0.05, np.zeros(6))
        np.testing.assert_array_equal(sensor.noise(t), fresh.noise(t))
    sensor.noise(0.3)[:] = 1.0  # a caller's change does not reach the next call
    np.testing.assert_array_equal(sensor.noise(0.3), fresh.noise(0.3))


def test_noisy_runs_with_the_same_seed_repeat_to_the_bit(limb, q0):
    settings = MpcSettings(sensing=SensingSettings(angle_std=[1e-3], speed_std=[1e-2], seed=5))
    runs = [simulate(limb, q0, np.zeros(3), np.zeros(3), 0.6, disturbances=[PUSH],
                     settings=settings) for _ in range(2)]
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[0].tau, runs[1].tau)
    clean = simulate(limb, q0, np.zeros(3), np.zeros(3), 0.6, disturbances=[PUSH])
    assert np.max(np.abs(runs[0].tau - clean.tau)) > 1e-3  # the noise does reach the torque


def test_perfect_sensing_changes_nothing_to_the_bit(limb, q0):
    clean = simulate(limb, q0, np.zeros(3), np.zeros(3), 0.6, disturbances=[PUSH])
    sensed = simulate(limb, q0, np.zeros(3), np.zeros(3), 0.6, disturbances=[PUSH],
                      settings=MpcSettings(sensing=SensingSettings()))
    np.testing.assert_array_equal(clean.q, sensed.q)
    np.testing.assert_array_equal(clean.tau, sensed.tau)


def test_a_delay_is_survived_by_rolling_the_model_forward(limb, q0):
    """A 0.1 s delay: the controller brings the sensed state forward with the torques it set
    since; the arm still reaches and holds its posture (joint 2 at its limit)."""
    result = simulate(limb, q0, np.zeros(3), np.zeros(3), 2.0,
                      settings=MpcSettings(sensing=SensingSettings(delay=2)))
    assert result.diverged_at is None
    assert abs(result.q[-1, 1] - limb.q_upper[1]) < 0.02
    assert np.max(np.abs(result.v[-1])) < 0.05


@pytest.mark.parametrize("sensing, message", [
    (SensingSettings(angle_std=[1.0, 2.0]), r"controller.sensing.angle_std: must have 1 or 3"),
    (SensingSettings(speed_std=[-1.0]), r"controller.sensing.speed_std\[0\]: must be a finite"),
    (SensingSettings(delay=-1), r"controller.sensing.delay: must be an integer in 0..100"),
    (SensingSettings(seed=1.5), r"controller.sensing.seed: must be an integer"),
])
def test_bad_sensing_settings_are_refused_naming_the_field(sensing, message):
    with pytest.raises(ValueError, match=message):
        MpcSettings(sensing=sensing).validate(3)


def test_a_delay_with_an_observer_is_refused():
    settings = MpcSettings(sensing=SensingSettings(delay=1), observer=ObserverSettings())
    with pytest.raises(ValueError, match=r"controller.sensing.delay: must be 0 with an observer"):
        settings.validate(3)


@pytest.mark.slow
def test_sensing_given_in_a_file_or_by_set_runs_and_reaches_the_controller(tmp_path):
    # The same block from a file and by --set gives the same run, and its noise and delay reach
    # the controller: the arm's path differs from the run without sensing.
    from limb_mpc.cli import main

    block = "{angle_std: [0.002], speed_std: [0.02], delay: 1, seed: 4}"
    scenario = tmp_path / "sensed.yaml"
    scenario.write_text(f"duration: 0.3\ncontroller:\n  sensing: {block}\n")
    runs = {}
    for label, argv in (("file", [scenario]),
                        ("set", [scenario, "--set", "controller.sensing=null",
                                 "--set", f"controller.sensing={block}"]),
                        ("none", [scenario, "--set", "controller.sensing=null"])):
        assert main(["run", *map(str, argv), "--jobs", "1", "--out",
                     str(tmp_path / label)]) == 0
        with np.load(tmp_path / label / "timeseries.npz") as saved:
            runs[label] = saved["base/q"]
    np.testing.assert_array_equal(runs["file"], runs["set"])
    assert not np.array_equal(runs["file"], runs["none"])
