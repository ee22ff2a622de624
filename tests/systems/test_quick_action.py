"""The PD quick action between re-plans: what it adds to the held torque, and what it buys
against an impulsive push."""

import numpy as np
import pytest

from limb_mpc.diagrams.simulation import simulate
from limb_mpc.systems.control.mpc import ModelPredictiveController, MpcSettings, QuickActionSettings
from limb_mpc.systems.plant.disturbances import Disturbance

GAINS = QuickActionSettings(kp=[60.0, 30.0, 2.0], kd=[3.0, 1.5, 0.05])


def updated_controller(limb, q0, settings):
    controller = ModelPredictiveController(limb, settings)
    context = controller.CreateDefaultContext()
    controller.estimated_state_port.FixValue(context, np.concatenate([q0, np.zeros(3)]))
    controller.desired_state_port.FixValue(context, np.zeros(6))
    context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
    return controller, context


def test_on_the_plan_the_quick_action_adds_nothing_and_off_it_a_pd_term(limb, q0):
    controller, context = updated_controller(limb, q0, MpcSettings(quick_action=GAINS))
    held = controller.actuation_port.Eval(context).copy()
    solution = controller.last_solution(context)
    a0 = solution[controller.problem.layout.a[0]]
    s = 0.02
    context.SetTime(s)
    on_plan = np.concatenate([q0 + 0.5 * s * s * a0, s * a0])  # v_0 = 0
    controller.estimated_state_port.FixValue(context, on_plan)
    held_now = controller.actuation_port.Eval(context).copy()
    np.testing.assert_allclose(held_now, held, atol=1e-12)
    offset = np.array([1e-3, -2e-3, 5e-3, 0.01, 0.0, -0.02])
    controller.estimated_state_port.FixValue(context, on_plan + offset)
    expected = np.clip(held - np.asarray(GAINS.kp) * offset[:3] - np.asarray(GAINS.kd) * offset[3:],
                       limb.tau_lower, limb.tau_upper)
    np.testing.assert_allclose(controller.actuation_port.Eval(context), expected, atol=1e-12)


def test_without_a_plan_the_quick_action_holds_the_torque(limb, q0):
    settings = MpcSettings(quick_action=GAINS)
    controller = ModelPredictiveController(limb, settings)
    context = controller.CreateDefaultContext()  # no update yet: no plan
    controller.estimated_state_port.FixValue(context, np.concatenate([q0 + 0.1, np.ones(3)]))
    np.testing.assert_array_equal(controller.actuation_port.Eval(context), np.ones(3))


@pytest.mark.slow
def test_the_quick_action_resists_an_impulsive_push_before_the_next_update(limb, q0):
    """15 N up at the wrist for 0.05 s, just after an update: the held torque lets the hand
    flip over before the next update sees it; the quick action reacts within a log sample and
    keeps the deviation a small fraction of that."""
    push = Disturbance(kind="unknown", magnitude=15.0, direction_deg=90.0, link=2,
                       distance=0.247374, start=1.02, end=1.07)
    runs = {label: simulate(limb, q0, np.zeros(3), np.zeros(3), 1.3, disturbances=[push],
                            settings=MpcSettings(quick_action=gains), log_period=0.005)
            for label, gains in (("held", None), ("quick_action", GAINS))}
    still = simulate(limb, q0, np.zeros(3), np.zeros(3), 1.3, log_period=0.005)
    deviation = {k: np.abs(r.q - still.q).max() for k, r in runs.items()}
    assert deviation["quick_action"] < 0.1 * deviation["held"]

    def reaction(result):
        departed = (result.t >= push.start) & (np.abs(result.tau - still.tau).max(axis=1) > 0.5)
        return result.t[np.argmax(departed)]

    assert reaction(runs["held"]) >= 1.05 - 1e-9  # the next update
    assert reaction(runs["quick_action"]) <= push.start + 0.01


@pytest.mark.parametrize("field, value, message", [
    ("kp", [1.0, 2.0], r"controller.quick_action.kp: must have 1 or 3 entries"),
    ("kd", [-1.0], r"controller.quick_action.kd\[0\]: must be a finite number >= 0"),
    ("kp", [float("nan")], r"controller.quick_action.kp\[0\]: must be a finite number >= 0"),
])
def test_bad_quick_action_gains_are_refused_naming_the_field(field, value, message):
    gains = QuickActionSettings(**{field: value})
    with pytest.raises(ValueError, match=message):
        MpcSettings(quick_action=gains).validate(3)
