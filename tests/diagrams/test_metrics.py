"""The run metrics against cases whose values are known by hand."""

import json
import math

import numpy as np
import pytest

from limb_mpc.diagrams import metrics

NAN_ROW = [np.nan] * 7


def status_row(success, solve_time_s, attempt, failed_attempts):
    return [success, solve_time_s, 1.0, np.nan, attempt, 1.0, failed_attempts]


def test_rms_of_constant_error_is_its_magnitude():
    t = np.linspace(0.0, 2.0, 21)
    q = np.tile([0.1, -0.3], (t.size, 1))
    np.testing.assert_allclose(metrics.rms_angle_error(t, q, [0.0, 0.0]), [0.1, 0.3])


def test_rms_of_linear_ramp_is_time_weighted():
    # e(t) = t on [0, 1]: integral of e^2 is 1/3, so RMS = 1/sqrt(3). The error is sampled densely
    # on [0, 0.5] and sparsely after; a plain sample mean would be biased toward the dense part.
    t = np.concatenate([np.linspace(0.0, 0.5, 501), np.linspace(0.6, 1.0, 5)])
    q = t[:, None]
    rms = metrics.rms_angle_error(t, q, [0.0])
    assert rms[0] == pytest.approx(1 / math.sqrt(3), rel=2e-3)
    assert np.sqrt(np.mean(q[:, 0] ** 2)) < 0.6  # the sample mean would be far off


def test_final_angle_error_is_signed_at_last_sample():
    q = np.array([[1.0, 1.0], [0.2, -0.5]])
    np.testing.assert_allclose(metrics.final_angle_error(q, [0.0, 0.1]), [0.2, -0.6])


def test_max_abs_angle_error_takes_the_magnitude():
    q = np.array([[0.1, -0.4], [-0.3, 0.2]])
    np.testing.assert_allclose(metrics.max_abs_angle_error(q, [0.0, 0.0]), [0.3, 0.4])


def test_peak_abs_torque_takes_the_magnitude():
    tau = np.array([[1.0, -7.0], [-5.0, 3.0]])
    np.testing.assert_allclose(metrics.peak_abs_torque(tau), [5.0, 7.0])


def test_torque_exactly_at_a_limit_for_a_known_fraction():
    # 11 samples over 1 s: sample k holds over [t_k, t_k+1). Joint 1 sits at its upper limit for
    # samples 0-2 (0.3 s), joint 2 at its lower limit for samples 5-9 (0.5 s); sample 10 holds
    # over no logged time and carries no weight, so its limit value does not count.
    t = np.linspace(0.0, 1.0, 11)
    tau = np.zeros((11, 2))
    tau[:3, 0] = 66.0
    tau[5:10, 1] = -58.7
    tau[10, 0] = 66.0
    fraction = metrics.torque_limit_fraction(t, tau, [-47.0, -58.7], [66.0, 60.3])
    np.testing.assert_allclose(fraction, [0.3, 0.5])


def test_torque_near_but_not_at_limit_is_not_counted():
    t = np.linspace(0.0, 1.0, 11)
    tau = np.full((11, 1), 66.0 - 1e-3)
    assert metrics.torque_limit_fraction(t, tau, [-47.0], [66.0])[0] == 0.0
    assert metrics.torque_limit_fraction(t, tau, [-47.0], [66.0], rtol=1e-4)[0] == 1.0


def test_integral_of_linear_ramp_squared_error_in_closed_form():
    # Two joints with errors 2t and -t on [0, 3]: integral of (4t^2 + t^2) = 5 * 9 = 45.
    t = np.linspace(0.0, 3.0, 3001)
    q = np.column_stack([2 * t, -t]) + [0.5, 0.0]
    assert metrics.integral_sq_angle_error(t, q, [0.5, 0.0]) == pytest.approx(45.0, rel=1e-6)


def test_integral_of_constant_torque_squared():
    t = np.linspace(0.0, 2.0, 5)
    tau = np.tile([3.0, 4.0], (5, 1))
    assert metrics.integral_sq_torque(t, tau) == pytest.approx(50.0)


def test_cumulative_integrals_run_from_zero_to_the_total():
    t = np.linspace(0.0, 1.0, 1001)
    q = t[:, None]
    running = metrics.cumulative_sq_angle_error(t, q, [0.0])
    assert running.shape == t.shape and running[0] == 0.0
    np.testing.assert_allclose(running, t ** 3 / 3, atol=1e-6)
    assert running[-1] == pytest.approx(metrics.integral_sq_angle_error(t, q, [0.0]))
    torque = metrics.cumulative_sq_torque(t, np.full((t.size, 2), 2.0))
    np.testing.assert_allclose(torque, 8.0 * t)


def test_settling_time_is_last_entry_into_the_band():
    # The error decays below 0.02 rad at t = 1.0, is pushed out on [2.0, 2.5], and re-enters at 2.6.
    t = np.round(np.arange(0.0, 5.0001, 0.1), 10)
    error = np.where(t < 1.0, 1.0 - t, 0.0)
    error[(t >= 2.0) & (t <= 2.5)] = 0.05
    q = np.column_stack([error, np.zeros_like(t)])
    assert metrics.settling_time(t, q, [0.0, 0.0]) == pytest.approx(2.6)
    assert metrics.settling_time(t, q, [0.0, 0.0], tolerance=0.15) == pytest.approx(0.9)


def test_settling_time_none_when_outside_band_at_the_end():
    t = np.linspace(0.0, 1.0, 11)
    q = np.zeros((11, 2))
    q[-1, 1] = 0.03  # only the last sample of one joint leaves the band
    assert metrics.settling_time(t, q, [0.0, 0.0]) is None
    assert metrics.settling_time(t, np.full((11, 1), 0.5), [0.0]) is None


def test_settling_time_respects_after():
    t = np.linspace(0.0, 1.0, 11)
    q = np.zeros((11, 1))
    assert metrics.settling_time(t, q, [0.0]) == 0.0
    assert metrics.settling_time(t, q, [0.0], after=0.45) == pytest.approx(0.5)
    assert metrics.settling_time(t, q, [0.0], after=2.0) is None


def test_solver_statistics_ignore_nan_rows():
    status = np.array([
        NAN_ROW,
        status_row(1, 0.010, 0, 0),
        status_row(1, 0.020, 1, 1),  # a restart rescued a failed warm start
        status_row(0, 0.030, 3, 3),  # every attempt failed: the torque was held
        NAN_ROW,
        status_row(1, 0.040, 0, 0),
    ])
    stats = metrics.solver_statistics(status)
    assert stats["updates"] == 4
    assert stats["solver_failures"] == 1
    assert stats["failed_attempts"] == 4
    assert stats["held_updates"] == 1
    assert stats["solve_time_ms_median"] == pytest.approx(25.0)
    assert stats["solve_time_ms_p95"] == pytest.approx(np.percentile([10, 20, 30, 40], 95))


def test_solver_statistics_of_no_updates_are_none_not_nan():
    stats = metrics.solver_statistics(np.array([NAN_ROW]))
    assert stats["updates"] == 0 and stats["solver_failures"] == 0
    assert stats["solve_time_ms_median"] is None and stats["solve_time_ms_p95"] is None


def synthetic_variant():
    t = np.linspace(0.0, 1.0, 101)
    # Joint 1 ramps from 0.45 rad to rest at 0 by t = 0.6 s.
    q = np.column_stack([np.maximum(0.45 * (1 - t / 0.6), 0.0), np.zeros_like(t),
                         np.full_like(t, 0.01)])
    tau = np.column_stack([np.full_like(t, 66.0), np.zeros_like(t), np.ones_like(t)])
    return {
        "t": t, "q": q, "v": np.zeros_like(q), "tau": tau, "qd": np.zeros(3),
        "tau_lower": np.array([-47.0, -58.7, -6.0]), "tau_upper": np.array([66.0, 60.3, 12.2]),
        "solver_status": np.array([NAN_ROW, status_row(1, 0.01, 0, 0), status_row(0, 0.03, 3, 3)]),
    }


def test_variant_metrics_has_exactly_the_documented_keys_and_is_json():
    result = metrics.variant_metrics(synthetic_variant(), wall_time_s=1.5)
    assert set(result) == {
        "rms_angle_error", "final_angle_error", "max_abs_angle_error", "peak_abs_torque",
        "torque_limit_fraction", "integral_sq_angle_error", "integral_sq_torque",
        "settling_time", "solver_failures", "solve_time_ms_median", "solve_time_ms_p95",
        "wall_time_s"}
    text = json.dumps(result, allow_nan=False)  # raises on NaN or numpy types
    assert json.loads(text) == result
    assert result["torque_limit_fraction"] == [1.0, 0.0, 0.0]
    assert result["final_angle_error"] == pytest.approx([0.0, 0.0, 0.01])
    # 0.45 (1 - t / 0.6) is within 0.02 rad of its rest at 0 from t = 0.5733 s.
    assert result["settling_time"] == pytest.approx(0.58)
    assert result["solver_failures"] == 1
    assert result["wall_time_s"] == 1.5
    assert all(type(x) is float for x in result["rms_angle_error"])


def test_variant_metrics_settling_is_to_the_final_value_and_none_if_never():
    arrays = synthetic_variant()
    arrays["q"] = arrays["q"] + 1.0  # an offset from qd does not stop a settled arm settling
    assert metrics.variant_metrics(arrays, 0.0)["settling_time"] is not None
    # Still swinging 0.1 rad at the end: never settled.
    arrays["q"] = arrays["q"] + 0.1 * np.sin(40 * arrays["t"])[:, None]
    assert metrics.variant_metrics(arrays, 0.0)["settling_time"] is None


def test_variant_metrics_writes_the_settling_time_as_the_sample_time_not_its_float_sum():
    arrays = synthetic_variant()
    arrays["t"] = np.arange(101) * 0.01  # sample k at k * 0.01 s, as the loggers record it
    assert arrays["t"][57] == 0.5700000000000001
    # 0.45 (1 - t / 0.59) is within 0.02 rad of its rest at 0 from t = 0.5638 s: sample 57.
    arrays["q"][:, 0] = np.maximum(0.45 * (1 - arrays["t"] / 0.59), 0.0)
    result = metrics.variant_metrics(arrays, 0.0)
    assert result["settling_time"] == 0.57
    assert '"settling_time": 0.57,' in json.dumps(result)


def test_mismatched_shapes_are_errors():
    with pytest.raises(ValueError, match="qd"):
        metrics.rms_angle_error([0.0, 1.0], np.zeros((2, 3)), [0.0, 0.0])
    with pytest.raises(ValueError, match="samples"):
        metrics.integral_sq_torque([0.0, 1.0, 2.0], np.zeros((2, 3)))
