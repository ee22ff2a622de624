"""The closed loop of arm, disturbances and controller, built and run by Drake."""

import warnings

import numpy as np
import pytest
from pydrake.systems.analysis import SimulatorConfig

from limb_mpc.diagrams.simulation import (UnreachableTargetWarning, build_diagram, simulate,
                                          state_divergence)
from limb_mpc.scenarios.closed_loop import ClosedLoop
from limb_mpc.systems.control.mpc import MpcSettings
from limb_mpc.systems.control.mpc_status import SolverStatus
from limb_mpc.systems.plant.disturbances import Disturbance

QD = np.zeros(3)
CASE1 = dict(profile="constant", magnitude=4.0, direction_deg=90.0, link=1, distance=0.29827,
             start=0.4, end=4.5)


@pytest.fixture
def run_case1(limb, q0):
    """Runs the thesis's Case 1 push, of the given kind, on the thesis's limb from its q0."""
    def run(kind, duration=1.0, **options):
        return simulate(limb, q0, np.zeros(3), QD, duration,
                        disturbances=[Disturbance(**CASE1, kind=kind)], **options)
    return run


def test_diagram_names_its_subsystems_and_ports(limb, q0):
    handles = build_diagram(ClosedLoop.of(limb, q0, np.zeros(3), QD,
                                          disturbances=[Disturbance(**CASE1, kind="measured")]))
    names = {system.get_name() for system in handles.diagram.GetSystems()}
    assert {"arm", "disturbances", "controller", "desired_state", "state_logger", "tau_logger",
            "force_logger", "solver_status_logger"} <= names
    assert handles.controller.measured_disturbance_port.size() == 3


def test_without_disturbance_the_arm_settles_at_the_nearest_feasible_posture(limb, q0):
    """qd = 0 puts joint 2 above its upper limit -0.218 rad: the controller holds it at the
    limit and brings joints 1 and 3 near zero, never commanding torque outside the limits.

    Joint 1 keeps a -0.03 rad offset: the W3 torque penalty trades a little angle error for less
    of the 7.2 N m that holds the arm up. The discrete loop then rests in a small limit cycle
    (the torque alternates between two values every update), well under 1e-4 rad.
    """
    result = simulate(limb, q0, np.zeros(3), QD, 3.0)
    final = result.q[-1]
    assert final[1] == pytest.approx(limb.q_upper[1], abs=2e-3)
    assert abs(final[0]) < 0.05 and abs(final[2]) < 0.05
    last_second = result.q[result.t >= 2.0]
    assert np.all(np.ptp(last_second, axis=0) < 1e-4)
    assert np.all(result.tau >= limb.tau_lower) and np.all(result.tau <= limb.tau_upper)
    assert np.all(result.solver_status[:, SolverStatus.SUCCESS] == 1)


def test_measured_disturbance_reacts_at_the_first_update_after_onset(run_case1):
    """The 0.4 s onset falls on an update: the measured controller's torque changes from that
    update on, and matches the unknown one's up to it."""
    unknown, measured = run_case1("unknown", 0.6), run_case1("measured", 0.6)
    status_t = measured.solver_t
    before = np.searchsorted(measured.t, 0.399)
    np.testing.assert_allclose(measured.tau[:before], unknown.tau[:before], atol=1e-9)
    after = np.searchsorted(measured.t, 0.401)
    assert np.max(np.abs(measured.tau[after] - unknown.tau[after])) > 0.5
    assert len(status_t) > 0


def test_known_disturbance_draws_counter_torque_before_onset(run_case1):
    unknown, known = run_case1("unknown", 0.6), run_case1("known", 0.6)
    window = (known.t > 0.3) & (known.t < 0.399)
    assert np.max(np.abs(known.tau[window] - unknown.tau[window])) > 0.1


def test_unknown_disturbance_leaves_the_largest_angle_error(limb, run_case1):
    """Integrated squared error from the feasible target (joint 2 at its limit) from onset."""
    feasible = np.clip(QD, limb.q_lower, limb.q_upper)

    def integral_sq_error(kind):
        result = run_case1(kind, 2.0)
        pushed = result.t >= 0.4
        error = result.q[pushed] - feasible
        return np.trapezoid(np.sum(error ** 2, axis=1), result.t[pushed])

    errors = {kind: integral_sq_error(kind) for kind in ("unknown", "measured", "known")}
    assert errors["unknown"] > 3 * errors["measured"]
    assert errors["unknown"] > 3 * errors["known"]


def test_mixed_kinds_on_several_links_in_one_scenario(limb, q0):
    disturbances = [
        Disturbance(**{**CASE1, "end": 1.0}, kind="unknown"),
        Disturbance(profile="sinusoidal", magnitude=2.0, frequency_hz=3.0, direction_deg=0.0,
                    link=2, distance=0.2, start=0.2, end=0.8, kind="measured"),
        Disturbance(profile="constant", magnitude=1.0, direction_deg=180.0, link=3,
                    distance=0.1, start=0.5, end=0.9, kind="known"),
    ]
    result = simulate(limb, q0, np.zeros(3), QD, 1.0, disturbances=disturbances)
    assert result.force.shape == (len(result.t), 9)
    assert result.diverged_at is None
    assert np.all(result.solver_status[:, SolverStatus.SUCCESS] == 1)
    # The logged forces are the scheduled ones: link 2's sinusoid is zero outside its window.
    assert np.all(result.force[result.t < 0.2, 3:6] == 0)
    assert np.max(np.abs(result.force[(result.t > 0.2) & (result.t < 0.8), 3])) > 1.5


def test_the_same_setup_gives_identical_arrays(run_case1):
    first, second = run_case1("known", 1.0), run_case1("known", 1.0)
    for name in ("t", "q", "v", "tau", "force", "solver_t"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name))
    timing = [SolverStatus.SOLVE_TIME]
    np.testing.assert_array_equal(np.delete(first.solver_status, timing, axis=1),
                                  np.delete(second.solver_status, timing, axis=1))


@pytest.mark.slow
def test_tightening_integrator_accuracy_tenfold_changes_case1_by_less_than_1e_6_rad(
        run_case1):
    def trajectory(accuracy):
        config = SimulatorConfig(integration_scheme="runge_kutta3", accuracy=accuracy,
                                 max_step_size=0.01)
        return run_case1("unknown", 5.0, simulator_config=config,
                         settings=MpcSettings(tolerance=1e-10)).q

    difference = np.max(np.abs(trajectory(1e-7) - trajectory(1e-8)))
    assert difference < 1e-6


def test_a_plant_that_blows_up_is_stopped_and_marked_diverged(limb, q0):
    """A 2000 N push with a zero torque limit left to resist it: the speed bound stops the run."""
    weak = limb.replace(tau_lower=[-1e-3] * 3, tau_upper=[1e-3] * 3)
    push = Disturbance(profile="constant", magnitude=2000.0, direction_deg=0.0, link=3,
                       distance=0.17, start=0.0, end=5.0)
    result = simulate(weak, q0, np.zeros(3), QD, 5.0, disturbances=[push], max_speed=50.0)
    assert result.diverged_at is not None and result.diverged_at < 5.0
    assert "speed" in result.divergence_reason
    assert result.t[-1] <= result.diverged_at + 1e-9
    assert np.all(np.isfinite(result.q))


@pytest.mark.parametrize("state, reason", [
    ([0.1, -0.2, 3.0, -4.0], ""),
    ([0.1, -0.2, 5.0, -4.0], ""),  # at the bound is not above it
    ([0.1, -0.2, 5.0000001, 0.0], "joint speed above 5.0 rad/s"),
    ([0.1, -0.2, 0.0, -7.0], "joint speed above 5.0 rad/s"),
    ([float("nan"), 0.0, 0.0, 0.0], "non-finite state"),
    ([0.0, 0.0, float("nan"), 0.0], "non-finite state"),
    ([0.0, float("-inf"), 0.0, 0.0], "non-finite state"),
    ([0.0, 0.0, float("inf"), float("-inf")], "non-finite state"),  # the sum is NaN
    ([1e308, 1e308, 0.0, 0.0], ""),  # finite, though the sum overflows
    ([1e308, 1e308, 0.0, 9.0], "joint speed above 5.0 rad/s"),
])
def test_state_divergence_names_a_non_finite_or_too_fast_state(state, reason):
    """What simulate's monitor checks after every integrator step, for n = 2, max 5 rad/s."""
    assert state_divergence(state, 2, 5.0) == reason


def test_simulate_warns_of_a_desired_angle_outside_the_joint_limits(limb, q0):
    """As the command line does for desired_q: the thesis's qd_2 = 0 is above joint 2's upper
    limit. The warning points at the caller and names the joint, its limits and the value; the
    run goes on with the value as given."""
    with pytest.warns(UnreachableTargetWarning) as record:
        result = simulate(limb, q0, np.zeros(3), QD, 0.05)
    unreachable = [w for w in record if w.category is UnreachableTargetWarning]
    assert [str(w.message) for w in unreachable] == [
        "qd[1]: outside joint 2's limits [-2.58, -0.218] rad, so the controller's angle "
        "constraints keep the joint from reaching it (kept as given), got 0.0"]
    assert unreachable[0].filename == __file__
    assert result.diverged_at is None


def test_simulate_does_not_warn_of_a_reachable_desired_posture(limb, q0):
    reachable = np.clip(QD, limb.q_lower, limb.q_upper)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnreachableTargetWarning)
        simulate(limb, q0, np.zeros(3), reachable, 0.05)


@pytest.mark.slow
def test_the_bundled_7_joint_push_runs_clean_and_measured_holds_the_reach(tmp_path):
    """spatial7_push, cut just after the push starts: every update solves (some with the angle
    limits relaxed while the unknown push whips the wrist), nothing diverges, the arm is pushed
    off its reach, and the measured push is countered at once."""
    import json

    from limb_mpc.diagrams.runner import run_scenario

    out = tmp_path / "spatial7"
    run_scenario("spatial7_push", out=out, variants=["unknown", "measured"],
                 sets=[("duration", 1.5)], jobs=1, plots=False)
    metrics = json.loads((out / "metrics.json").read_text())["variants"]
    for name in ("unknown", "measured"):
        assert metrics[name]["solver_failures"] == 0
        assert metrics[name]["diverged_at"] is None
    arrays = np.load(out / "timeseries.npz")
    t = arrays["unknown/t"]
    pushed = (t > 1.2) & (t <= 1.5)
    off_unknown = np.abs(arrays["unknown/q"] - arrays["unknown/qd"])[pushed].max()
    off_measured = np.abs(arrays["measured/q"] - arrays["measured/qd"])[pushed].max()
    assert off_unknown > 0.1 and off_measured < 0.05
