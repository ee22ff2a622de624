"""The SQP iteration generated whole (limb_mpc.systems.control.condensed_step): its condensed QP and
multipliers against the generic iteration's (``sqp._step`` on the residual and curvature
kernels, condensed densely), and its solves against the generic SQP's on a closed loop's
states. Where no C compiler is found these skip: the generic iteration is then the only one."""

import numpy as np
import pytest

from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.control import condensed_step, sqp
from limb_mpc.systems.control.mpc_problem import MpcProblem
from limb_mpc.systems.control.mpc_settings import MpcSettings
from limb_mpc.systems.control.mpc_solvers import SqpSolver
from limb_mpc.systems.plant.disturbances import Disturbance

# The bundled case1 push as the model knows it (kind "known"): a force enters the residual.
KNOWN_PUSH = dict(profile="constant", magnitude=4.0, direction_deg=90.0, link=1,
                  distance=0.29827, start=0.0, end=4.5, kind="known")


def loaded_problem(k: int, known: bool, seed: int = 3):
    """A problem with the SQP, its solver and the description of an update."""
    limb = ArmParameters.upper_limb_50th()
    problem = MpcProblem(limb, MpcSettings(window_steps=k, solver="sqp"),
                         known=[Disturbance(**KNOWN_PUSH)] if known else [])
    if problem.condensed_kernel is None:
        pytest.skip("the condensed kernel needs a C compiler")
    rng = np.random.default_rng(seed)
    q0 = np.clip(rng.normal(size=3), limb.q_lower + 0.2, limb.q_upper - 0.2)
    update = problem.describe(q0, rng.normal(size=3), np.zeros(3), np.zeros(3),
                              problem.modelled_forces(0.0),
                              disturbance_estimate=rng.normal(size=3))
    return problem, SqpSolver(problem), update


def kernel_point(solver: SqpSolver, update, x, multipliers):
    """The kernel's outputs at ``x`` with ``multipliers`` on ``update``, the input row filled
    as the solve fills it."""
    captured = {}

    def evaluate_once(evaluate, x0, warm, tolerance, max_iterations):
        captured["point"] = evaluate(x0, warm)
        return sqp.Handover(np.asarray(x0), 0)

    solve_condensed, sqp.solve_condensed = sqp.solve_condensed, evaluate_once
    try:
        solver._solve_condensed(update, x, False, multipliers)
    finally:
        sqp.solve_condensed = solve_condensed
    return captured["point"]


@pytest.mark.parametrize("k, known", [(2, False), (3, True)])
def test_condensed_qp_and_multipliers_are_the_generic_steps(k, known):
    """At an arbitrary iterate and multipliers: the kernel's P, q, limit rows and bounds are
    Z^T B Z and the rest of ``sqp._step``'s condensing of the same problem (B = H + the
    curvature kernel's term); DAQP's step from them is the generic step, and the multipliers'
    affine map gives the generic step's multipliers."""
    problem, solver, update = loaded_problem(k, known)
    n, kn = problem.n, k * problem.n
    rng = np.random.default_rng(11)
    x = update.rollout_guess(update.gravity_torque()) + 0.05 * rng.normal(size=kn + n)
    multipliers = rng.normal(size=kn)
    point = kernel_point(solver, update, x, multipliers)

    program = solver.sqp_problem(update)
    condensing = sqp.Condensing(program)
    r, J = program.residual(x)
    B = program.hessian + program.curvature(x, multipliers)
    gradient = program.hessian @ x + program.gradient
    np.testing.assert_allclose(point.r, r, atol=1e-12)
    np.testing.assert_allclose(point.cost, program.cost(x), rtol=1e-12)
    np.testing.assert_allclose(point.violation, program.linear_violation(x), atol=1e-12)

    recorded = {}

    class Recording(sqp.QpSolver):
        def solve(self, P, q, lb, ub, C, l, h):
            recorded.update(P=P, q=q, lb=lb, ub=ub, C=C, l=l, h=h)
            return sqp.DaqpSolver().solve(P, q, lb, ub, C, l, h)

    d, status, expected_multipliers = sqp._step(program, condensing, x, B, gradient, r, J,
                                                Recording())
    assert status == "optimal"
    scale = np.max(np.abs(recorded["P"]))
    np.testing.assert_allclose(point.P, recorded["P"], atol=1e-9 * scale)
    np.testing.assert_allclose(point.q, recorded["q"], atol=1e-9 * np.max(np.abs(recorded["q"])))
    np.testing.assert_allclose(point.rows, recorded["C"], atol=1e-12)
    np.testing.assert_allclose(point.upper, np.concatenate([recorded["ub"], recorded["h"]]),
                               atol=1e-12)
    np.testing.assert_allclose(point.lower, np.concatenate([recorded["lb"], recorded["l"]]),
                               atol=1e-12)

    import daqp
    u, _, flag, info = daqp.solve(point.P, point.q, point.rows, point.upper, point.lower,
                                  np.zeros(len(point.upper), np.int32), primal_tol=1e-10)
    assert flag >= 1
    np.testing.assert_allclose(point.z0 + point.G @ u, d, atol=1e-9 * (1 + np.max(np.abs(d))))
    ours = point.lambda0 + point.by_u @ u + point.by_nu @ info["lam"][n:]
    np.testing.assert_allclose(ours, expected_multipliers,
                               atol=1e-7 * np.max(np.abs(expected_multipliers)))
    # grad f^T d and d^T B d from the kernel's scalars, as the line search reads them.
    slope = point.slope0 + point.gradient_u @ u
    np.testing.assert_allclose(slope, gradient @ d, rtol=1e-9, atol=1e-9)
    value = 0.5 * u @ point.P @ u + point.q @ u
    np.testing.assert_allclose(2 * (value + point.offset - slope), d @ B @ d, rtol=1e-8)


def test_condensed_kernel_matches_its_dense_reference_with_a_modelled_force():
    """The compiled kernel against its numpy path (the dense condensing of the same
    equations, the residual's derivatives by complex steps and differences) on a loaded row."""
    problem, solver, update = loaded_problem(3, known=True)
    kernel = problem.condensed_kernel
    point = kernel_point(solver, update, update.rollout_guess(np.ones(3)), np.linspace(-1, 1, 9))
    (expected,) = kernel._numpy(kernel.row.copy(), kernel._parameter_values.copy())
    scale = np.max(np.abs(expected[np.isfinite(expected)]))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(point.buffer[finite], expected[finite], atol=1e-9 * scale)
    np.testing.assert_array_equal(point.buffer[~finite], expected[~finite])


def test_condensed_and_generic_iterations_solve_a_closed_loops_updates_alike():
    """Case 1's push on the thesis arm at k = 2, replayed update by update from the shifted
    solutions: the kernel's iteration and the generic one reach the same solutions (both to
    the SQP's tolerance, 1e-8 here), converged."""
    limb = ArmParameters.upper_limb_50th()
    settings = MpcSettings(window_steps=2, solver="sqp", tolerance=1e-8)
    problem = MpcProblem(limb, settings)
    ours, generic = SqpSolver(problem), SqpSolver(problem, condensed=False)
    if ours.condensed_kernel is None:
        pytest.skip("the condensed kernel needs a C compiler")
    assert generic.condensed_kernel is None
    q, v = np.array([1.39623, -0.6108, 0.26179]), np.zeros(3)
    last = {}
    for _ in range(12):
        solutions = {}
        update = problem.describe(q, v, np.zeros(3), np.zeros(3), problem.modelled_forces(0.0))
        for name, solver in (("ours", ours), ("generic", generic)):
            guess = (problem.shifted_guess(last[name]) if name in last
                     else update.rollout_guess(np.ones(3)))
            outcome = solver.solve(update, guess)
            assert outcome.success and outcome.solver_code == sqp.SqpStatus.CONVERGED
            solutions[name] = last[name] = outcome.solution
        np.testing.assert_allclose(solutions["ours"], solutions["generic"], atol=1e-6)
        # The model's own first step, to the next update's state.
        a = solutions["ours"][:3]
        q, v = q + settings.dt * v + 0.5 * settings.dt ** 2 * a, v + settings.dt * a


def test_the_numpy_residual_runs_the_generic_iteration():
    """``residual_evaluator: numpy`` (what a machine without a C compiler gets) builds no
    condensed kernel and still solves."""
    limb = ArmParameters.upper_limb_50th()
    problem = MpcProblem(limb, MpcSettings(solver="sqp", residual_evaluator="numpy"))
    assert problem.condensed_kernel is None
    update = problem.describe(np.array([1.0, -0.5, 0.2]), np.zeros(3), np.zeros(3), np.zeros(3),
                              problem.modelled_forces(0.0))
    assert SqpSolver(problem).solve(update, update.rollout_guess(update.gravity_torque())).success


def test_the_kernel_hands_over_to_the_generic_iteration_where_it_cannot_go():
    """A QP whose limits admit no step hands the iterate over (``sqp.Handover``), and the
    problem's solve then reports what the generic SQP finds: infeasible limits."""
    limb = ArmParameters.upper_limb_50th()
    problem = MpcProblem(limb, MpcSettings(solver="sqp"))
    if problem.condensed_kernel is None:
        pytest.skip("the condensed kernel needs a C compiler")
    solver = SqpSolver(problem)
    # Joint 1 just above its lower limit spinning down at 6 rad/s: no torque stops it inside
    # the window (tests/systems/test_sqp_controller.py's infeasible window).
    update = problem.describe(np.array([limb.q_lower[0] + 0.05, -1.0, 0.0]),
                              np.array([-6.0, 0.0, 0.0]), np.zeros(3), np.zeros(3),
                              problem.modelled_forces(0.0))
    guess = update.rollout_guess(update.gravity_torque())
    handed = []
    solve_generic = solver._solve_generic

    def recorded(*arguments, **options):
        handed.append(options)
        return solve_generic(*arguments, **options)

    solver._solve_generic = recorded
    outcome = solver.solve(update, guess)
    assert handed and not outcome.success and outcome.infeasible
    relaxed = solver.solve(update, guess, relax_limits=True)
    assert relaxed.success and relaxed.relaxed
    assert isinstance(solver.condensed_kernel, condensed_step.CondensedStepEvaluator)


def test_past_the_joint_stops_the_generic_iteration_solves_with_the_stops_moment():
    """The kernel holds no joint-stop moment: a measured angle past a stop (the plant's stops
    are soft) hands the guess over at once, and the solve is the generic iteration's, to the
    bit, with the stops' moment in its residual."""
    from limb_mpc.systems.body.joint_stops import JointStopsConfig

    limb = ArmParameters.upper_limb_50th()
    stops = JointStopsConfig().resolve(limb)
    settings = MpcSettings(solver="sqp")
    problem = MpcProblem(limb, settings, joint_stops=stops)
    ours, generic = SqpSolver(problem), SqpSolver(problem, condensed=False)
    if ours.condensed_kernel is None:
        pytest.skip("the condensed kernel needs a C compiler")
    q0 = np.array([1.0, limb.q_upper[1] + 0.02, 0.2])
    outcomes = []
    update = problem.describe(q0, np.zeros(3), np.zeros(3), np.zeros(3),
                              problem.modelled_forces(0.0))
    assert not stops.inside(q0)
    for solver in (ours, generic):
        outcomes.append(solver.solve(update, update.rollout_guess(update.gravity_torque())))
    assert outcomes[0].success
    np.testing.assert_array_equal(outcomes[0].solution, outcomes[1].solution)
    assert outcomes[0].iterations == outcomes[1].iterations


def test_the_shifted_guess_of_the_last_solution_carries_its_multipliers_shifted():
    """The last solution's multipliers (SolveOutcome.multipliers) shifted one step as its
    shifted guess is, none where there are none, and a solve started with them reaches the
    cold start's solution (the thesis arm from its q0, pushed from the fifth update on by what
    the model does not know, so each shifted guess is off)."""
    limb = ArmParameters.upper_limb_50th()
    settings = MpcSettings(window_steps=2, solver="sqp")
    problem = MpcProblem(limb, settings)
    solver = SqpSolver(problem)
    if solver.condensed_kernel is None:
        pytest.skip("the condensed kernel needs a C compiler")
    q, v = np.array([1.39623, -0.6108, 0.26179]), np.zeros(3)
    solutions, multipliers = {}, None
    for update_number in range(12):
        update = problem.describe(q, v, np.zeros(3), np.zeros(3), problem.modelled_forces(0.0))
        for name in ("warm", "cold"):
            warm_multipliers = None
            if name not in solutions:
                guess = update.rollout_guess(np.ones(3))
            elif name == "warm":
                assert problem.shifted_multipliers(None) is None
                assert problem.shifted_multipliers(np.full(6, np.nan)) is None
                guess = problem.shifted_guess(solutions[name])
                warm_multipliers = problem.shifted_multipliers(multipliers)
                by_step = multipliers.reshape(2, 3)
                np.testing.assert_array_equal(
                    warm_multipliers, np.concatenate([by_step[1:], by_step[-1:]]).ravel())
            else:
                guess = problem.shifted_guess(solutions[name])
            outcome = solver.solve(update, guess, multipliers=warm_multipliers)
            assert outcome.success
            if name == "warm":
                assert outcome.multipliers is not None and outcome.multipliers.shape == (6,)
                multipliers = outcome.multipliers
            solutions[name] = outcome.solution
        np.testing.assert_allclose(solutions["warm"], solutions["cold"], atol=1e-6)
        # The arm moves as the model predicts but for a push it does not know.
        a = solutions["warm"][:3] + (np.array([0.0, 3.0, -2.0]) if update_number >= 4 else 0.0)
        q, v = q + settings.dt * v + 0.5 * settings.dt ** 2 * a, v + settings.dt * a
