"""The thesis's chapter-4 findings, checked on the bundled scenarios (thesis section 4.2).

Each finding that holds is asserted; each that does not has a test pinning what the model does
instead, with the numbers in docs/reproduction.md. Horizons are cut where a shorter run shows
the same thing.
"""

import numpy as np
import pytest

from limb_mpc.diagrams.runner import simulate_scenario
from limb_mpc.scenarios.loading import load_scenario

pytestmark = pytest.mark.slow


def run(name, duration, variants=None, sets=()):
    """{variant: arrays} of a bundled scenario run for ``duration`` seconds."""
    _, _, resolved = load_scenario(name, variants=variants,
                                   sets=[("duration", duration), *sets])
    return {variant: simulate_scenario(s, variant).arrays for variant, s in resolved}


def reachable(v):
    return np.clip(v["qd"], v["q_lower"], v["q_upper"])


def integral_sq_error(v, start=0.0):
    pushed = v["t"] >= start
    error = v["q"][pushed] - reachable(v)
    return np.trapezoid(np.sum(error ** 2, axis=1), v["t"][pushed])


@pytest.fixture(scope="module")
def case1():
    return run("case1", 1.5)


def test_case1_unknown_push_leaves_larger_angle_errors_than_measured_and_known(case1):
    errors = {kind: integral_sq_error(v, 0.4) for kind, v in case1.items()}
    assert errors["unknown"] > 5 * errors["measured"]
    assert errors["unknown"] > 5 * errors["known"]


def test_case1_known_push_draws_counter_torque_before_onset_measured_at_onset(case1):
    t = case1["unknown"]["t"]
    before = t < 0.4 - 1e-9
    departs = lambda kind, when: np.max(np.abs(case1[kind]["tau"][when]
                                               - case1["unknown"]["tau"][when]))
    assert departs("known", before & (t >= 0.35 - 1e-9)) > 0.3
    assert departs("measured", before) < 1e-6
    first_update_after_onset = (t >= 0.4 - 1e-9) & (t < 0.45 - 1e-9)
    assert departs("measured", first_update_after_onset) > 0.5


def test_case1_known_counter_torque_is_earlier_not_larger_as_the_push_arrives(case1):
    """Does not hold as the thesis words it (docs/reproduction.md, Case 1): over the first
    update after onset the measured controller, answering the full push at once, departs
    further from the unknown one than the known controller, which spread its answer over the
    preview."""
    t = case1["unknown"]["t"]
    arriving = (t >= 0.4 - 1e-9) & (t < 0.45 - 1e-9)
    departs = {kind: np.max(np.abs(case1[kind]["tau"][arriving]
                                   - case1["unknown"]["tau"][arriving]))
               for kind in ("measured", "known")}
    assert departs["measured"] > departs["known"] > 0.3


def test_case2_measured_vibration_is_sampled_at_its_zeros_and_unseen():
    """Does not hold (docs/reproduction.md, Case 2): 4 sin(2 pi 10 t) is zero at every 0.05 s
    update, so the measured controller sees nothing and follows the unknown one; the known one,
    previewing each step's mean force, does respond."""
    case2 = run("case2", 1.0)
    unknown = case2["unknown"]["q"]
    assert np.max(np.abs(case2["measured"]["q"] - unknown)) < 1e-9
    assert np.max(np.abs(case2["known"]["q"] - unknown)) > 1e-4


def test_case3_known_and_measured_both_keep_deviation_far_below_unknown():
    """Does not hold strictly (docs/reproduction.md, Case 3): known and measured tie within a
    few percent, measured a little ahead, and both stay far below unknown."""
    case3 = run("case3", 2.2)
    errors = {kind: integral_sq_error(v, 0.3) for kind, v in case3.items()}
    assert errors["unknown"] > 3 * max(errors["known"], errors["measured"])
    assert errors["known"] == pytest.approx(errors["measured"], rel=0.1)


def test_case4_a_longer_window_gives_lower_torques():
    case4 = run("case4", 1.5)
    torque = [np.trapezoid(np.sum(case4[w]["tau"] ** 2, axis=1), case4[w]["t"])
              for w in ("window_1", "window_2", "window_3")]
    assert torque[0] > torque[1] > torque[2]


def test_case5_a_lower_angle_to_velocity_weight_ratio_gives_larger_angle_errors():
    case5 = run("case5_velocity_weight", 1.5)
    errors = [integral_sq_error(case5[w]) for w in ("w2_10", "w2_20", "w2_40")]
    assert errors[0] < errors[1] < errors[2]


def test_case5_heavier_torque_penalty_sags_further_without_oscillating():
    """Does not hold (docs/reproduction.md, Case 5b): with W3 = 0.5 the arm sags further under
    the unknown push but comes to rest; it neither oscillates nor fails to settle."""
    case5 = run("case5_torque_weight", 3.0, variants=["w3_0.5", "w3_0.1"])
    heavy, default = case5["w3_0.5"], case5["w3_0.1"]
    late = heavy["t"] >= 2.0
    assert np.max(np.abs(heavy["v"][late])) < 1e-2
    assert np.ptp(heavy["q"][late], axis=0).max() < 2e-3
    assert abs(heavy["q"][-1, 0] - reachable(heavy)[0]) > 3 * abs(
        default["q"][-1, 0] - reachable(default)[0])


def test_a_17_newton_unknown_push_is_held_within_the_torque_limits():
    push = run("push17n", 1.5)["unknown"]
    status = push["solver_status"]
    assert np.all(status[:, 0] == 1)
    assert np.all(push["tau"] >= push["tau_lower"]) and np.all(push["tau"] <= push["tau_upper"])
    assert np.max(np.abs(push["v"][-1])) < 0.05
