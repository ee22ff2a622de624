"""The model-predictive controller: its problem (MpcProblem), its retry policy, its update and
its fault handling."""

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, InitializeAutoDiff
from pydrake.solvers import MathematicalProgramResult

from limb_mpc.systems import dynamics
from limb_mpc.systems.disturbances import Disturbance
from limb_mpc.systems.mpc import ModelPredictiveController, MpcSettings
from limb_mpc.systems.mpc_policy import solve_with_retries
from limb_mpc.systems.mpc_problem import MpcProblem, SolveOutcome
from limb_mpc.systems.mpc_status import Attempt, SolverStatus

CASE1 = dict(profile="constant", magnitude=4.0, direction_deg=90.0, link=1, distance=0.29827,
             start=0.4, end=4.5)


def controller_context(controller, q, v, qd=np.zeros(3), measured=None):
    context = controller.CreateDefaultContext()
    controller.estimated_state_port.FixValue(context, np.concatenate([q, v]))
    controller.desired_state_port.FixValue(context, np.concatenate([qd, np.zeros(3)]))
    if measured is not None:
        controller.measured_disturbance_port.FixValue(context, measured)
    return context


def update(controller, context, t=0.0):
    """Run one periodic update at time t and return (torque, status)."""
    context.SetTime(t)
    context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
    return (controller.actuation_port.Eval(context).copy(),
            controller.solver_status_port.Eval(context).copy())


def test_ports_are_named_and_sized(limb):
    measured = Disturbance(**CASE1, kind="measured")
    controller = ModelPredictiveController(limb, measured=[measured, measured])
    assert controller.estimated_state_port.get_name() == "estimated_state"
    assert controller.estimated_state_port.size() == 6
    assert controller.desired_state_port.size() == 6
    assert controller.measured_disturbance_port.get_name() == "measured_disturbance"
    assert controller.measured_disturbance_port.size() == 6
    assert controller.actuation_port.get_name() == "actuation"
    assert controller.actuation_port.size() == 3
    assert controller.solver_status_port.size() == SolverStatus.SIZE
    assert ModelPredictiveController(limb).measured_disturbance_port is None


def test_initial_torque_is_held_before_the_first_update(limb, q0):
    controller = ModelPredictiveController(limb, MpcSettings(initial_torque=[1.0]))
    context = controller_context(controller, q0, np.zeros(3))
    np.testing.assert_array_equal(controller.actuation_port.Eval(context), np.ones(3))


def taylor_rollout(q0, v0, accelerations, dt=0.05):
    """The predicted states of eq 3.8 step by step, (k + 1, n) each: the oracle for the
    controller's closed-form maps."""
    q, v = [np.asarray(q0, float)], [np.asarray(v0, float)]
    for a in accelerations:
        q.append(q[-1] + dt * v[-1] + 0.5 * dt * dt * a)
        v.append(v[-1] + dt * a)
    return np.array(q), np.array(v)


@pytest.mark.parametrize("mode", ["constant", "per_step"])
def test_model_residual_is_the_recursion_at_the_taylor_states(mode, limb, q0):
    """The program's dynamics constraint, evaluated at random accelerations and torques, equals
    inverse_dynamics - J^T F - tau computed by the plant's own functions at the states of a
    step-by-step Taylor rollout."""
    known = Disturbance(**CASE1, kind="known")
    problem = MpcProblem(limb, MpcSettings(window_steps=3, torque_mode=mode), known=[known])
    prog, layout = problem.prog, problem.layout
    rng = np.random.default_rng(3)
    q0, v0 = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3)
    forces = rng.uniform(-5, 5, (1, 3, 3))
    problem.load(q0, v0, np.zeros(3), np.zeros(3), forces)
    x = rng.uniform(-20, 20, prog.num_vars())
    binding = problem.dynamics_constraint
    residuals = binding.evaluator().Eval(x[prog.FindDecisionVariableIndices(binding.variables())])
    # The description's residual is the same function as the program's constraint.
    np.testing.assert_array_equal(problem.description().residual(x)[0], residuals)
    accelerations = [x[indices] for indices in layout.a]
    q, v = taylor_rollout(q0, v0, accelerations)
    expected = []
    for y in range(3):
        force = dynamics.PointForce.at_distance(limb, 1, 0.29827, forces[0, y])
        tau = x[layout.tau[min(y, len(layout.tau) - 1)]]
        expected.extend(dynamics.inverse_dynamics(limb, q[y], v[y], accelerations[y])
                        - dynamics.generalized_force(limb, q[y], [force]) - tau)
    np.testing.assert_allclose(residuals, expected, rtol=1e-10, atol=1e-9)
    predicted_q, predicted_v = problem.predicted_states(x)
    np.testing.assert_allclose(predicted_q, q, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(predicted_v, v, rtol=1e-12, atol=1e-12)


def test_constraint_gradients_match_finite_differences(limb):
    measured = Disturbance(**CASE1, kind="measured")
    problem = MpcProblem(limb, MpcSettings(window_steps=3), measured=[measured])
    rng = np.random.default_rng(4)
    problem.load(rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3), np.zeros(3), np.zeros(3),
                 rng.uniform(-4, 4, (1, 3, 3)))
    evaluator = problem.dynamics_constraint.evaluator()
    x = rng.uniform(-5, 5, evaluator.num_vars())
    gradient = ExtractGradient(evaluator.Eval(InitializeAutoDiff(x)))
    step = 1e-6
    numeric = np.array([(evaluator.Eval(x + step * e) - evaluator.Eval(x - step * e)) / (2 * step)
                        for e in np.eye(len(x))]).T
    np.testing.assert_allclose(gradient, numeric, rtol=1e-6, atol=1e-6)
    # The description's residual Jacobian, the one an SQP step linearises with, is the same.
    np.testing.assert_allclose(problem.residual(x)[1], numeric, rtol=1e-6, atol=1e-6)
    # A gradient seed other than the identity is chained through (as any caller may pass).
    seed = rng.normal(size=(len(x), 2))
    chained = ExtractGradient(evaluator.Eval(InitializeAutoDiff(x, seed)))
    np.testing.assert_allclose(chained, numeric @ seed, rtol=1e-6, atol=1e-6)


def test_objective_matches_the_thesis_sum_and_its_gradient_finite_differences(limb, q0):
    settings = MpcSettings(window_steps=3, w1=[2.0, 3.0, 4.0], w2=[0.5], w3=[0.1])
    problem = MpcProblem(limb, settings)
    qd = np.array([0.1, -0.3, 0.2])
    v0 = np.array([0.3, -0.2, 0.5])
    problem.load(q0, v0, qd, np.zeros(3), np.zeros((0, 3, 3)))
    prog, layout = problem.prog, problem.layout
    index = prog.FindDecisionVariableIndices
    x = np.random.default_rng(5).uniform(-1, 1, prog.num_vars())

    def objective(values):
        return sum(binding.evaluator().Eval(values[index(binding.variables())])[0]
                   for binding in prog.GetAllCosts())

    tau = x[layout.tau[0]]
    q, v = taylor_rollout(q0, v0, [x[indices] for indices in layout.a])
    thesis = sum(np.sum(np.array([2.0, 3.0, 4.0]) * (qd - q[y]) ** 2)
                 + np.sum(0.5 * v[y] ** 2) + np.sum(0.1 * tau ** 2)
                 for y in range(1, 4))
    assert objective(x) == pytest.approx(thesis, rel=1e-12)
    # The description's quadratic is the same objective.
    d = problem.description()
    assert 0.5 * x @ d.cost_hessian @ x + d.cost_linear @ x + d.cost_constant == pytest.approx(
        thesis, rel=1e-12)
    gradient = _autodiff_gradient(objective, x)
    step = 1e-6
    numeric = [(objective(x + step * e) - objective(x - step * e)) / (2 * step)
               for e in np.eye(len(x))]
    np.testing.assert_allclose(gradient, numeric, rtol=1e-6, atol=1e-5)


def _autodiff_gradient(function, x):
    value = function(InitializeAutoDiff(x).ravel())
    if isinstance(value, AutoDiffXd):
        return value.derivatives()
    return np.asarray(value.derivatives())


def test_torque_stays_within_limits_from_the_thesis_start(limb, q0):
    controller = ModelPredictiveController(limb)
    torque, status = update(controller, controller_context(controller, q0, np.zeros(3)))
    assert status[SolverStatus.SUCCESS] == 1
    assert np.all(torque >= limb.tau_lower) and np.all(torque <= limb.tau_upper)


@pytest.mark.parametrize("mode", ["constant", "per_step"])
def test_snopt_and_ipopt_return_the_same_torque(mode, limb, q0):
    torques = []
    for solver in ("snopt", "ipopt"):
        settings = MpcSettings(solver=solver, torque_mode=mode, window_steps=3, tolerance=1e-9)
        problem = MpcProblem(limb, settings)
        problem.load(q0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((0, 3, 3)))
        outcome = problem.solve(problem.rollout_guess(np.ones(3)))
        assert outcome.success, solver
        torques.append(outcome.torque)
    np.testing.assert_allclose(torques[0], torques[1], rtol=1e-5, atol=1e-5)


def test_known_disturbance_enters_before_onset_and_measured_does_not(limb):
    """At t = 0.35 s the window [0.35, 0.45] s overlaps the 0.4 s onset: only the known kind can
    see it; a measured one reads zero from its port until the force acts."""
    state = (np.array([0.0, -0.3, 0.0]), np.zeros(3))
    torques = {}
    for kind in ("unknown", "measured", "known"):
        d = Disturbance(**CASE1, kind=kind)
        controller = ModelPredictiveController(
            limb, measured=[d] if kind == "measured" else [], known=[d] if kind == "known" else [])
        context = controller_context(controller, *state,
                                     measured=np.zeros(3) if kind == "measured" else None)
        torques[kind], _ = update(controller, context, t=0.35)
    np.testing.assert_allclose(torques["measured"], torques["unknown"], atol=1e-6)
    # The 4 N upward push at the elbow is resisted by less shoulder torque against gravity.
    assert torques["known"][0] < torques["unknown"][0] - 0.1


def test_measured_disturbance_enters_with_its_current_value(limb):
    d = Disturbance(**CASE1, kind="measured")
    state = (np.array([0.0, -0.3, 0.0]), np.zeros(3))
    controller = ModelPredictiveController(limb, measured=[d])
    before, _ = update(controller, controller_context(controller, *state, measured=np.zeros(3)))
    controller = ModelPredictiveController(limb, measured=[d])
    after, _ = update(controller, controller_context(controller, *state,
                                                     measured=np.array([0.0, 4.0, 0.0])), t=0.4)
    # The model's generalised force of the push, 4 N up at the elbow: J^T F.
    push = dynamics.generalized_force(limb, state[0], [dynamics.PointForce.at_distance(limb, 1, 0.29827, (0, 4, 0))])
    assert push[0] > 1.0
    assert after[0] < before[0] - 0.5 * push[0]


def test_known_sinusoid_mean_and_point_previews_differ_at_nyquist(limb):
    """A 10 Hz sinusoid with phase 0 is zero at every 0.05 s step start: the point preview sees
    no force, the step mean does."""
    d = Disturbance(profile="sinusoidal", magnitude=4.0, frequency_hz=10.0, direction_deg=90.0,
                    link=1, distance=0.29827, start=0.0, end=5.0, kind="known")
    forces = {}
    for sampling in ("point", "mean"):
        problem = MpcProblem(limb, MpcSettings(known_force_sampling=sampling), known=[d])
        forces[sampling] = problem.modelled_forces(1.0)
    assert np.max(np.abs(forces["point"])) < 1e-9
    assert np.max(np.abs(forces["mean"])) > 2.0


class _FailingSolver:
    """Stands in for SNOPT: fails on the calls listed, else defers to the real solver."""

    def __init__(self, real, fail_calls):
        self.real, self.fail_calls, self.calls = real, set(fail_calls), 0

    def Solve(self, prog, initial_guess, options):
        self.calls += 1
        if self.calls in self.fail_calls:
            return MathematicalProgramResult()  # not a success, no solution
        return self.real.Solve(prog, initial_guess, options)


def test_failed_solves_are_retried_then_the_last_torque_is_held(limb, q0):
    from pydrake.solvers import SnoptSolver
    solver = _FailingSolver(SnoptSolver(), fail_calls={1, 2})
    controller = ModelPredictiveController(limb, MpcSettings(infeasible_limits="hold"),
                                           solver=solver)
    context = controller_context(controller, q0, np.zeros(3))
    torque, status = update(controller, context)
    assert status[SolverStatus.SUCCESS] == 1
    assert status[SolverStatus.ATTEMPT] == 2  # the zero-torque restart succeeded
    assert status[SolverStatus.FAILURES] == 2

    solver.fail_calls = {solver.calls + 1, solver.calls + 2, solver.calls + 3}
    held, status = update(controller, context, t=0.05)
    assert status[SolverStatus.SUCCESS] == 0
    assert status[SolverStatus.ATTEMPT] == Attempt.HELD
    assert status[SolverStatus.FAILURES] == 3
    np.testing.assert_array_equal(held, torque)


def test_after_every_restart_fails_the_limits_are_relaxed_before_the_torque_is_held(limb, q0):
    from pydrake.solvers import SnoptSolver
    solver = _FailingSolver(SnoptSolver(), fail_calls={1, 2, 3})
    controller = ModelPredictiveController(limb, solver=solver)
    torque, status = update(controller, controller_context(controller, q0, np.zeros(3)))
    assert status[SolverStatus.SUCCESS] == 1
    assert status[SolverStatus.ATTEMPT] == Attempt.RELAXED
    assert status[SolverStatus.FAILURES] == 3
    assert np.all(torque >= limb.tau_lower) and np.all(torque <= limb.tau_upper)
    # The angle limits are back for the next update: its program is the full one again.
    bounds = controller.problem.prog.linear_constraints()[0].evaluator()
    assert np.all(np.isfinite(bounds.lower_bound())) and np.all(np.isfinite(bounds.upper_bound()))


def test_non_finite_measurement_holds_the_torque_without_solving(limb):
    controller = ModelPredictiveController(limb)
    context = controller_context(controller, np.array([np.nan, 0, 0]), np.zeros(3))
    torque, status = update(controller, context)
    np.testing.assert_array_equal(torque, np.ones(3))
    assert status[SolverStatus.SUCCESS] == 0 and status[SolverStatus.ATTEMPT] == Attempt.HELD


@pytest.mark.parametrize("field, value, message", [
    ("dt", 0.0, r"controller.dt: must be > 0 s, got 0.0"),
    ("window_steps", 0, r"controller.window_steps: must be an integer in 1..200, got 0"),
    ("w1", [-1.0], r"controller.w1\[0\]: must be >= 0, got -1.0"),
    ("w2", [1.0, 2.0], r"controller.w2: must have 1 or 3 entries, got 2: \[1.0, 2.0\]"),
    ("solver", "gurobi", r"controller.solver: must be one of snopt, ipopt, sqp, got 'gurobi'"),
    ("torque_mode", "ramp", r"controller.torque_mode: must be one of constant, per_step"),
    # From Python no loader types them first: int() of these would raise its own error.
    ("window_steps", float("inf"), r"controller.window_steps: must be an integer in 1..200, "
                                   r"got inf"),
    ("max_iterations", float("nan"), r"controller.max_iterations: must be an integer >= 1, "
                                     r"got nan"),
    ("max_iterations", float("inf"), r"controller.max_iterations: must be an integer >= 1, "
                                     r"got inf"),
])
def test_bad_settings_are_refused_with_the_field_named(field, value, message, limb):
    with pytest.raises(ValueError, match=message):
        ModelPredictiveController(limb, MpcSettings(**{field: value}))


def test_all_zero_weights_are_refused():
    with pytest.raises(ValueError, match="must not all be zero"):
        MpcSettings(w1=[0.0], w2=[0.0], w3=[0.0]).validate(3)


def test_description_limits_and_bounds_are_the_programs(limb):
    """The limit rows of the description give the predicted angles less their drift, its bounds
    are the joint limits less that drift, and its variable bounds are the program's torque
    bounds: the same constraints the Drake program holds."""
    problem = MpcProblem(limb, MpcSettings(window_steps=4, torque_mode="per_step"))
    rng = np.random.default_rng(6)
    q0, v0 = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3)
    problem.load(q0, v0, np.zeros(3), np.zeros(3), np.zeros((0, 4, 3)))
    d = problem.description()
    x = rng.uniform(-10, 10, problem.prog.num_vars())
    q, _ = problem.predicted_states(x)
    drift = q0 + 0.05 * np.arange(1, 5)[:, None] * v0
    np.testing.assert_allclose(d.limit_matrix @ x, (q[1:] - drift).ravel(), atol=1e-12)
    np.testing.assert_allclose(d.limit_lower, (limb.q_lower - drift).ravel(), atol=1e-15)
    np.testing.assert_allclose(d.limit_upper, (limb.q_upper - drift).ravel(), atol=1e-15)
    limits = problem.prog.linear_constraints()[0].evaluator()
    np.testing.assert_array_equal(limits.lower_bound(), d.limit_lower)
    lower = np.full(len(x), -np.inf)
    upper = np.full(len(x), np.inf)
    index = problem.prog.FindDecisionVariableIndices
    for box in problem.prog.bounding_box_constraints():
        lower[index(box.variables())] = box.evaluator().lower_bound()
        upper[index(box.variables())] = box.evaluator().upper_bound()
    np.testing.assert_array_equal(d.variable_lower, lower)
    np.testing.assert_array_equal(d.variable_upper, upper)
    assert np.all(np.isfinite(d.variable_lower[np.concatenate(d.layout.tau)]))


def test_relaxed_solve_restores_the_angle_limits(limb, q0):
    problem = MpcProblem(limb)
    problem.load(q0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((0, 2, 3)))
    before = problem.description().limit_lower
    outcome = problem.solve(problem.rollout_guess(np.ones(3)), relax_limits=True)
    assert outcome.success and outcome.relaxed
    bounds = problem.prog.linear_constraints()[0].evaluator()
    np.testing.assert_array_equal(bounds.lower_bound(), before)


class _ScriptedProblem:
    """A fake problem for the retry policy: each solve returns the next scripted outcome
    ("ok", "fail" or "infeasible") and records the guess and whether the limits were relaxed."""

    def __init__(self, script, infeasible_whatever_the_guess=True):
        self.script, self.calls = list(script), []
        self.infeasible_whatever_the_guess = infeasible_whatever_the_guess

    def rollout_guess(self, torque):
        return np.array([10.0 + float(np.sum(torque))])

    def gravity_torque(self):
        return np.array([2.0, 3.0])

    def solve(self, guess, relax_limits=False):
        self.calls.append((float(guess[0]), relax_limits))
        kind = self.script.pop(0)
        if kind == "ok":
            return SolveOutcome(True, np.array([0.5, -0.5]), guess.copy(), 7.0, 4.0, 1.0, 0.25,
                                False, relax_limits)
        return SolveOutcome(False, None, None, np.nan, 9.0, 41.0 if kind == "fail" else 13.0,
                            0.25, kind == "infeasible", relax_limits)


WARM, GRAVITY, ZERO = 1.0, 15.0, 10.0  # the scripted guesses: warm, rollout(2 + 3), rollout(0)
HELD_TORQUE = np.array([9.0, 9.0])


@pytest.mark.parametrize("script, relax, calls, attempt, failures", [
    (["ok"], True, [(WARM, False)], Attempt.WARM_START, 0),
    (["fail", "ok"], True, [(WARM, False), (GRAVITY, False)], Attempt.GRAVITY_RESTART, 1),
    (["fail", "fail", "ok"], False, [(WARM, False), (GRAVITY, False), (ZERO, False)],
     Attempt.ZERO_RESTART, 2),
    (["fail", "fail", "fail", "ok"], True,
     [(WARM, False), (GRAVITY, False), (ZERO, False), (WARM, True)], Attempt.RELAXED, 3),
    # Infeasible limits: no restart can help, straight to the relaxed warm start.
    (["infeasible", "ok"], True, [(WARM, False), (WARM, True)], Attempt.RELAXED, 1),
    (["fail", "infeasible", "ok"], True, [(WARM, False), (GRAVITY, False), (WARM, True)],
     Attempt.RELAXED, 2),
    (["fail", "fail", "fail"], False, [(WARM, False), (GRAVITY, False), (ZERO, False)],
     Attempt.HELD, 3),
    (["infeasible", "fail", "fail"], False, [(WARM, False), (GRAVITY, False), (ZERO, False)],
     Attempt.HELD, 3),
    (["infeasible", "infeasible"], True, [(WARM, False), (WARM, True)], Attempt.HELD, 2),
])
def test_retry_policy_tries_the_attempts_in_order(script, relax, calls, attempt, failures):
    check_policy(_ScriptedProblem(script), script, relax, calls, attempt, failures)


@pytest.mark.parametrize("script, calls, attempt, failures", [
    # The SQP's infeasible warm start is a failed attempt: the gravity restart may keep them.
    (["infeasible", "ok"], [(WARM, False), (GRAVITY, False)], Attempt.GRAVITY_RESTART, 1),
    (["infeasible", "infeasible", "ok"], [(WARM, False), (GRAVITY, False), (WARM, True)],
     Attempt.RELAXED, 2),
    (["fail", "infeasible", "ok"], [(WARM, False), (GRAVITY, False), (WARM, True)],
     Attempt.RELAXED, 2),
    (["infeasible", "fail", "fail", "ok"],
     [(WARM, False), (GRAVITY, False), (ZERO, False), (WARM, True)], Attempt.RELAXED, 3),
])
def test_an_sqp_verdict_of_infeasible_limits_is_heard_from_the_second_guess(script, calls,
                                                                             attempt, failures):
    check_policy(_ScriptedProblem(script, infeasible_whatever_the_guess=False), script, True,
                 calls, attempt, failures)


def check_policy(problem, script, relax, calls, attempt, failures):
    outcome = solve_with_retries(problem, np.array([WARM]), HELD_TORQUE, relax)
    assert problem.calls == calls
    assert outcome.attempt == attempt and outcome.failures == failures
    assert outcome.solve_time == pytest.approx(0.25 * len(calls))
    row = outcome.status_row(1.5)
    assert row[SolverStatus.ATTEMPT] == attempt and row[SolverStatus.TIME] == 1.5
    assert row[SolverStatus.FAILURES] == failures
    if attempt == Attempt.HELD:
        assert not outcome.success and outcome.solution is None
        np.testing.assert_array_equal(outcome.torque, HELD_TORQUE)
        assert row[SolverStatus.SUCCESS] == 0 and np.isnan(row[SolverStatus.OBJECTIVE])
        assert np.isnan(row[SolverStatus.ITERATIONS])
        assert row[SolverStatus.SOLVER_CODE] == (13.0 if script[-1] == "infeasible" else 41.0)
    else:
        assert outcome.success
        np.testing.assert_array_equal(outcome.torque, [0.5, -0.5])
        assert row[SolverStatus.SUCCESS] == 1 and row[SolverStatus.OBJECTIVE] == 7.0
        assert row[SolverStatus.ITERATIONS] == 4.0


def test_status_columns_and_attempt_codes_are_the_saved_layout():
    assert SolverStatus.SIZE == len(SolverStatus) == len(SolverStatus.NAMES) == 8
    assert [c.name.lower() for c in SolverStatus] == [
        "success", "solve_time", "objective", "iterations", "attempt", "solver_code",
        "failures", "time"]
    assert SolverStatus.NAMES[SolverStatus.FAILURES] == "failed_attempts"
    assert [int(a) for a in (Attempt.WARM_START, Attempt.GRAVITY_RESTART, Attempt.ZERO_RESTART,
                             Attempt.HELD, Attempt.RELAXED)] == [0, 1, 2, 3, 4]


def test_description_maps_and_residual_inputs_give_the_programs_residual(limb):
    """A solver that writes the residual itself from the description (its state maps, forces and
    torque offset, and kernels.dynamics_residual) gets the problem's own residual; the offset is
    the observer's estimate less the J^T F of the modelled push at the measured posture."""
    from limb_mpc.systems import kernels

    measured = Disturbance(**CASE1, kind="measured")
    problem = MpcProblem(limb, MpcSettings(window_steps=3), measured=[measured])
    rng = np.random.default_rng(8)
    q0, v0 = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
    forces = rng.uniform(-4, 4, (1, 3, 3))
    estimate = np.array([0.7, -0.2, 0.05])
    problem.load(q0, v0, np.zeros(3), np.zeros(3), forces, estimate)
    d = problem.description()
    push = dynamics.PointForce.at_distance(limb, 1, 0.29827, forces[0, 0])
    np.testing.assert_allclose(d.torque_offset,
                               estimate - dynamics.generalized_force(limb, q0, [push]),
                               atol=1e-12)
    x = rng.uniform(-5, 5, problem.prog.num_vars())
    q, v = problem.predicted_states(x)
    expected = []
    for y in range(3):
        np.testing.assert_allclose(q0 + y * 0.05 * v0 + d.angle_map[y] @ x, q[y], atol=1e-12)
        np.testing.assert_allclose(v0 + d.speed_map[y] @ x, v[y], atol=1e-12)
        expected.extend(kernels.dynamics_residual(limb, q[y], v[y], x[d.layout.a[y]],
                                                  [d.forces[0, y]], [1], [measured.local_point(limb)])
                        - x[d.layout.tau[0]] - d.torque_offset)
    np.testing.assert_allclose(d.residual(x)[0], expected, rtol=1e-10, atol=1e-9)
