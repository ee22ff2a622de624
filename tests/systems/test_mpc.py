"""The model-predictive controller: its problem (MpcProblem) and the descriptions of its updates,
its solvers, its retry policy, its update and its fault handling."""

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, InitializeAutoDiff
from pydrake.solvers import MathematicalProgramResult

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.control.mpc import ModelPredictiveController, MpcSettings
from limb_mpc.systems.control.mpc_policy import solve_with_retries
from limb_mpc.systems.control.mpc_problem import MpcProblem
from limb_mpc.systems.control.mpc_solvers import NlpSolver, SolveOutcome, make_solver
from limb_mpc.systems.control.mpc_status import Attempt, SolverStatus
from limb_mpc.systems.plant.disturbances import Disturbance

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
    solver = NlpSolver(problem)
    prog, layout = solver.prog, problem.layout
    rng = np.random.default_rng(3)
    q0, v0 = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3)
    forces = rng.uniform(-5, 5, (1, 3, 3))
    update = problem.describe(q0, v0, np.zeros(3), np.zeros(3), forces)
    solver.write(update)
    x = rng.uniform(-20, 20, prog.num_vars())
    binding = solver.dynamics_constraint
    residuals = binding.evaluator().Eval(x[prog.FindDecisionVariableIndices(binding.variables())])
    # The description's residual is the same function as the program's constraint.
    np.testing.assert_array_equal(update.residual(x)[0], residuals)
    accelerations = [x[indices] for indices in layout.a]
    q, v = taylor_rollout(q0, v0, accelerations)
    expected = []
    for y in range(3):
        force = dynamics.PointForce.at_distance(limb, 1, 0.29827, forces[0, y])
        tau = x[layout.tau[min(y, len(layout.tau) - 1)]]
        expected.extend(dynamics.inverse_dynamics(limb, q[y], v[y], accelerations[y])
                        - dynamics.generalized_force(limb, q[y], [force]) - tau)
    np.testing.assert_allclose(residuals, expected, rtol=1e-10, atol=1e-9)
    predicted_q, predicted_v = update.predicted_states(x)
    np.testing.assert_allclose(predicted_q, q, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(predicted_v, v, rtol=1e-12, atol=1e-12)


def test_constraint_gradients_match_finite_differences(limb):
    measured = Disturbance(**CASE1, kind="measured")
    problem = MpcProblem(limb, MpcSettings(window_steps=3), measured=[measured])
    solver = NlpSolver(problem)
    rng = np.random.default_rng(4)
    update = problem.describe(rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3), np.zeros(3),
                              np.zeros(3), rng.uniform(-4, 4, (1, 3, 3)))
    solver.write(update)
    evaluator = solver.dynamics_constraint.evaluator()
    x = rng.uniform(-5, 5, evaluator.num_vars())
    gradient = ExtractGradient(evaluator.Eval(InitializeAutoDiff(x)))
    step = 1e-6
    numeric = np.array([(evaluator.Eval(x + step * e) - evaluator.Eval(x - step * e)) / (2 * step)
                        for e in np.eye(len(x))]).T
    np.testing.assert_allclose(gradient, numeric, rtol=1e-6, atol=1e-6)
    # The description's residual Jacobian, the one an SQP step linearises with, is the same.
    np.testing.assert_allclose(update.residual(x)[1], numeric, rtol=1e-6, atol=1e-6)
    # A gradient seed other than the identity is chained through (as any caller may pass).
    seed = rng.normal(size=(len(x), 2))
    chained = ExtractGradient(evaluator.Eval(InitializeAutoDiff(x, seed)))
    np.testing.assert_allclose(chained, numeric @ seed, rtol=1e-6, atol=1e-6)


def test_objective_matches_the_thesis_sum_and_its_gradient_finite_differences(limb, q0):
    settings = MpcSettings(window_steps=3, w1=[2.0, 3.0, 4.0], w2=[0.5], w3=[0.1])
    problem = MpcProblem(limb, settings)
    solver = NlpSolver(problem)
    qd = np.array([0.1, -0.3, 0.2])
    v0 = np.array([0.3, -0.2, 0.5])
    d = problem.describe(q0, v0, qd, np.zeros(3), np.zeros((0, 3, 3)))
    solver.write(d)
    prog, layout = solver.prog, problem.layout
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
        update = problem.describe(q0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((0, 3, 3)))
        outcome = make_solver(problem).solve(update, update.rollout_guess(np.ones(3)))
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
    bounds = controller.solver.prog.linear_constraints()[0].evaluator()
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
    solver = NlpSolver(problem)
    rng = np.random.default_rng(6)
    q0, v0 = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3)
    d = problem.describe(q0, v0, np.zeros(3), np.zeros(3), np.zeros((0, 4, 3)))
    solver.write(d)
    x = rng.uniform(-10, 10, solver.prog.num_vars())
    q, _ = d.predicted_states(x)
    drift = q0 + 0.05 * np.arange(1, 5)[:, None] * v0
    np.testing.assert_allclose(d.limit_matrix @ x, (q[1:] - drift).ravel(), atol=1e-12)
    np.testing.assert_allclose(d.limit_lower, (limb.q_lower - drift).ravel(), atol=1e-15)
    np.testing.assert_allclose(d.limit_upper, (limb.q_upper - drift).ravel(), atol=1e-15)
    limits = solver.prog.linear_constraints()[0].evaluator()
    np.testing.assert_array_equal(limits.lower_bound(), d.limit_lower)
    lower = np.full(len(x), -np.inf)
    upper = np.full(len(x), np.inf)
    index = solver.prog.FindDecisionVariableIndices
    for box in solver.prog.bounding_box_constraints():
        lower[index(box.variables())] = box.evaluator().lower_bound()
        upper[index(box.variables())] = box.evaluator().upper_bound()
    np.testing.assert_array_equal(d.variable_lower, lower)
    np.testing.assert_array_equal(d.variable_upper, upper)
    assert np.all(np.isfinite(d.variable_lower[np.concatenate(d.layout.tau)]))


def test_relaxed_solve_restores_the_angle_limits(limb, q0):
    problem = MpcProblem(limb)
    solver = NlpSolver(problem)
    update = problem.describe(q0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((0, 2, 3)))
    before = update.limit_lower
    outcome = solver.solve(update, update.rollout_guess(np.ones(3)), relax_limits=True)
    assert outcome.success and outcome.relaxed
    bounds = solver.prog.linear_constraints()[0].evaluator()
    np.testing.assert_array_equal(bounds.lower_bound(), before)


class _ScriptedUpdate:
    """A fake update for the retry policy: its guesses are numbers that name them."""

    def rollout_guess(self, torque):
        return np.array([10.0 + float(np.sum(torque))])

    def gravity_torque(self):
        return np.array([2.0, 3.0])


class _ScriptedSolver:
    """A fake solver for the retry policy: each solve returns the next scripted outcome
    ("ok", "fail" or "infeasible") and records the guess and whether the limits were relaxed,
    and the multipliers it was given."""

    def __init__(self, script, infeasible_whatever_the_guess=True):
        self.script, self.calls, self.multipliers = list(script), [], []
        self.infeasible_whatever_the_guess = infeasible_whatever_the_guess

    def solve(self, update, guess, relax_limits=False, multipliers=None):
        assert isinstance(update, _ScriptedUpdate)
        self.calls.append((float(guess[0]), relax_limits))
        self.multipliers.append(multipliers)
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
    check_policy(_ScriptedSolver(script), script, relax, calls, attempt, failures)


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
    check_policy(_ScriptedSolver(script, infeasible_whatever_the_guess=False), script, True,
                 calls, attempt, failures)


def check_policy(solver, script, relax, calls, attempt, failures):
    warm_multipliers = np.array([0.5, 0.25])
    outcome = solve_with_retries(solver, _ScriptedUpdate(), np.array([WARM]), HELD_TORQUE, relax,
                                 warm_multipliers)
    assert solver.calls == calls
    # The warm guess's multipliers go with it (its first solve and the relaxed one), never with
    # a restart's guess.
    for (guess, _), multipliers in zip(solver.calls, solver.multipliers):
        assert (multipliers is warm_multipliers) == (guess == WARM)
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
    from limb_mpc.systems.codegen import kernels

    measured = Disturbance(**CASE1, kind="measured")
    problem = MpcProblem(limb, MpcSettings(window_steps=3), measured=[measured])
    rng = np.random.default_rng(8)
    q0, v0 = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
    forces = rng.uniform(-4, 4, (1, 3, 3))
    estimate = np.array([0.7, -0.2, 0.05])
    d = problem.describe(q0, v0, np.zeros(3), np.zeros(3), forces, estimate)
    push = dynamics.PointForce.at_distance(limb, 1, 0.29827, forces[0, 0])
    np.testing.assert_allclose(d.torque_offset,
                               estimate - dynamics.generalized_force(limb, q0, [push]),
                               atol=1e-12)
    x = rng.uniform(-5, 5, problem.size)
    q, v = d.predicted_states(x)
    expected = []
    for y in range(3):
        np.testing.assert_allclose(q0 + y * 0.05 * v0 + d.angle_map[y] @ x, q[y], atol=1e-12)
        np.testing.assert_allclose(v0 + d.speed_map[y] @ x, v[y], atol=1e-12)
        expected.extend(kernels.dynamics_residual(limb, q[y], v[y], x[d.layout.a[y]],
                                                  [d.forces[0, y]], [1], [measured.local_point(limb)])
                        - x[d.layout.tau[0]] - d.torque_offset)
    np.testing.assert_allclose(d.residual(x)[0], expected, rtol=1e-10, atol=1e-9)


def _snapshot(value):
    """What ``value`` holds, comparable with ==: arrays by their bytes, containers and the
    fields of dataclasses (those they compare) item by item, attributes of the problem by
    name; any other object (a kernel, an arm) by identity, the same object held."""
    import dataclasses

    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.ndarray):
        return ("array", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, (list, tuple)):
        return tuple(_snapshot(item) for item in value)
    if isinstance(value, dict):
        return tuple((key, _snapshot(item)) for key, item in value.items())
    if isinstance(value, MpcProblem):
        return tuple((name, _snapshot(item)) for name, item in sorted(vars(value).items()))
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (type(value).__name__, id(value),
                tuple((f.name, _snapshot(getattr(value, f.name)))
                      for f in dataclasses.fields(value) if f.compare))
    return ("object", id(value))


@pytest.mark.parametrize("solver", ["snopt", "sqp"])
def test_a_problem_shared_by_a_tired_controller_and_a_fresh_one_is_never_changed(limb, q0,
                                                                                 solver):
    """One problem taken first by a controller whose muscles have tired (its capacity input at
    0.3: every update a narrower torque box) and then by a fresh one: the fresh one's updates
    are to the bit those of a controller with a problem of its own, with nothing set back in
    between, and the problem's attributes are as built after each."""
    settings = MpcSettings(solver=solver)
    shared = MpcProblem(limb, settings)
    built = _snapshot(shared)
    capacity = 0.3

    def run(controller, tired=False):
        context = controller_context(controller, q0, np.zeros(3))
        if tired:
            controller.capacity_port.FixValue(context, np.full(6, capacity))
        rows = []
        for i in range(4):
            torque, status = update(controller, context, 0.05 * i)
            rows.append(np.concatenate([torque, np.delete(status, SolverStatus.SOLVE_TIME)]))
        return np.array(rows)

    tired = run(ModelPredictiveController(limb, problem=shared, fatigue_aware=True), tired=True)
    assert _snapshot(shared) == built
    again = run(ModelPredictiveController(limb, problem=shared))
    assert _snapshot(shared) == built
    fresh = run(ModelPredictiveController(limb, settings))
    np.testing.assert_array_equal(again, fresh)
    # The tired box bound: its torques stay in it where the fresh ones leave it.
    box = capacity * np.maximum(np.abs(limb.tau_lower), np.abs(limb.tau_upper))
    assert np.all(np.abs(tired[:, :3]) <= box + 1e-9)
    assert np.any(np.abs(fresh[:, :3]) > box)


def test_an_updates_description_is_frozen(limb, q0):
    problem = MpcProblem(limb, MpcSettings(window_steps=3))
    update = problem.describe(q0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((0, 3, 3)),
                              torque_lower=0.5 * np.asarray(limb.tau_lower),
                              torque_upper=0.5 * np.asarray(limb.tau_upper))
    import dataclasses
    with pytest.raises(dataclasses.FrozenInstanceError):
        update.q0 = np.ones(3)
    for array in (update.q0, update.forces, update.limit_lower, update.cost_linear,
                  update.variable_upper, problem.cost_hessian, problem.limit_matrix):
        with pytest.raises(ValueError, match="read-only"):
            array[...] = 0.0
    np.testing.assert_array_equal(update.variable_upper[problem.layout.tau[0]],
                                  0.5 * np.asarray(limb.tau_upper))
    # Another update's description leaves this one as it was.
    problem.describe(-np.asarray(q0), np.ones(3), np.ones(3), np.ones(3), np.zeros((0, 3, 3)))
    np.testing.assert_array_equal(update.q0, q0)
