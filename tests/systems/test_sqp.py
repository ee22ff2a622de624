"""The SQP core (limb_mpc.systems.control.sqp) on small problems whose answers are known in closed
form: an equality-constrained QP (its KKT system), a nonlinear equality with an active limit, the
point of a circle nearest a given one, and limits that cannot be met."""

import numpy as np
import pytest

from limb_mpc.systems.control import sqp

INF = np.inf


def problem(hessian, gradient, residual, limits=None, lo=None, hi=None, lb=None, ub=None,
            dependent=None, constant=0.0, curvature=None):
    size = len(gradient)
    limits = np.zeros((0, size)) if limits is None else np.asarray(limits, float)
    rows = len(limits)
    return sqp.SqpProblem(
        hessian=np.asarray(hessian, float), gradient=np.asarray(gradient, float),
        residual=residual, limits=limits,
        lo=np.full(rows, -INF) if lo is None else np.asarray(lo, float),
        hi=np.full(rows, INF) if hi is None else np.asarray(hi, float),
        lb=np.full(size, -INF) if lb is None else np.asarray(lb, float),
        ub=np.full(size, INF) if ub is None else np.asarray(ub, float),
        constant=constant, dependent=None if dependent is None else np.asarray(dependent),
        curvature=curvature)


@pytest.fixture(params=sqp.QP_SOLVERS)
def qp(request):
    return sqp.qp_solver(request.param)


@pytest.mark.parametrize("condensed", [False, True])
def test_equality_constrained_qp_solves_its_kkt_system_in_one_iteration(qp, condensed):
    rng = np.random.default_rng(3)
    size, equalities = 5, 2
    root = rng.normal(size=(size, size))
    H = root @ root.T + size * np.eye(size)
    g = rng.normal(size=size)
    B, b = rng.normal(size=(equalities, size)), rng.normal(size=equalities)
    kkt = np.block([[H, B.T], [B, np.zeros((equalities, equalities))]])
    expected = np.linalg.solve(kkt, np.concatenate([-g, b]))[:size]
    # B's first two columns are invertible (a random Gaussian matrix is, almost surely).
    result = sqp.solve(problem(H, g, lambda x: (B @ x - b, B),
                               dependent=[0, 1] if condensed else None),
                       np.zeros(size), qp, tolerance=1e-10)
    assert result.status == sqp.SqpStatus.CONVERGED
    assert np.max(np.abs(result.x - expected)) < 1e-9
    # One step reaches the optimum; the second only confirms it.
    assert result.iterations <= 2


@pytest.mark.parametrize("condensed", [False, True])
def test_nonlinear_equality_with_an_active_limit(qp, condensed):
    # min (x1 - 2)^2 + (x2 - 2)^2  s.t.  x2 = x1^2,  x1 <= 1. On the parabola the cost falls
    # all the way to x1 = 1 (its derivative 4 x1^3 - 6 x1 - 4 < 0 for x1 <= 1), so the limit
    # is active and the optimum is (1, 1).
    def parabola(x):
        return np.array([x[1] - x[0] ** 2]), np.array([[-2 * x[0], 1.0]])

    result = sqp.solve(problem(2 * np.eye(2), [-4.0, -4.0], parabola, limits=[[1.0, 0.0]],
                               hi=[1.0], dependent=[1] if condensed else None, constant=8.0),
                       np.array([0.3, 0.0]), qp, tolerance=1e-10)
    assert result.status == sqp.SqpStatus.CONVERGED
    assert np.max(np.abs(result.x - [1.0, 1.0])) < 1e-8
    assert result.objective == pytest.approx(2.0, abs=1e-8)


def test_constraint_curvature_beyond_the_cost_hessian_still_converges(qp):
    # min |x - (3/2, 3/2)|^2 s.t. |x|^2 = 2: the nearest point of the circle, (1, 1), where the
    # multiplier is 1/2 and the Lagrangian's Hessian 3 I, half again the cost's 2 I that the
    # Gauss-Newton iteration uses: it converges, linearly (the error halves each step).
    def circle(x):
        return np.array([x @ x - 2.0]), 2 * x[None, :]

    result = sqp.solve(problem(2 * np.eye(2), [-3.0, -3.0], circle), np.array([1.4, 0.2]), qp,
                       tolerance=1e-10, max_iterations=100)
    assert result.status == sqp.SqpStatus.CONVERGED
    assert np.max(np.abs(result.x - [1.0, 1.0])) < 1e-8
    assert 10 < result.iterations < 60


def test_a_step_too_long_for_the_merit_function_is_shortened(qp):
    # The same circle seen from (3, 3): the Lagrangian's Hessian is 6 I, three times the cost's,
    # so every full step overshoots to twice the error on the other side; the line search halves
    # it and the iteration still reaches (1, 1) (to the merit function's resolution, ~1e-7).
    def circle(x):
        return np.array([x @ x - 2.0]), 2 * x[None, :]

    result = sqp.solve(problem(2 * np.eye(2), [-6.0, -6.0], circle), np.array([2.0, 0.5]), qp,
                       tolerance=1e-6, max_iterations=200)
    assert result.status == sqp.SqpStatus.CONVERGED
    assert np.max(np.abs(result.x - [1.0, 1.0])) < 1e-5


@pytest.mark.parametrize("name", ["daqp", "quadprog"])  # the QP solvers that give multipliers
def test_the_lagrangian_curvature_makes_the_iteration_quadratic(name):
    # The circle from (3, 3) again, with the Hessian of lambda (|x|^2 - 2), 2 lambda I, added
    # once the multiplier is known: Newton's method on the KKT conditions, a handful of
    # iterations to 1e-10 where the Gauss-Newton iteration crawls.
    def circle(x):
        return np.array([x @ x - 2.0]), 2 * x[None, :]

    result = sqp.solve(problem(2 * np.eye(2), [-6.0, -6.0], circle,
                               curvature=lambda x, lam: 2 * lam[0] * np.eye(2)),
                       np.array([2.0, 0.5]), sqp.qp_solver(name), tolerance=1e-10)
    assert result.status == sqp.SqpStatus.CONVERGED
    assert np.max(np.abs(result.x - [1.0, 1.0])) < 1e-10
    assert result.iterations <= 8


@pytest.mark.parametrize("name", ["daqp", "quadprog"])
def test_multipliers_of_an_active_limit_enter_the_curvature(name):
    # The parabola with its limit active: the equality's multiplier at (1, 1) follows from
    # stationarity on x2, 2 (x2 - 2) + lambda = 0, lambda = 2, and only with that value (the
    # limit's own multiplier taken out of the x1 row) is the curvature -2 lambda on x1 exact.
    seen = []

    def curvature(x, lam):
        seen.append(lam[0])
        return np.array([[-2 * lam[0], 0.0], [0.0, 0.0]])

    def parabola(x):
        return np.array([x[1] - x[0] ** 2]), np.array([[-2 * x[0], 1.0]])

    result = sqp.solve(problem(2 * np.eye(2), [-4.0, -4.0], parabola, limits=[[1.0, 0.0]],
                               hi=[1.0], dependent=[1], curvature=curvature),
                       np.array([0.3, 0.0]), sqp.qp_solver(name), tolerance=1e-10)
    assert result.status == sqp.SqpStatus.CONVERGED
    assert np.max(np.abs(result.x - [1.0, 1.0])) < 1e-9
    assert seen[-1] == pytest.approx(2.0, abs=1e-6)


def test_limits_that_contradict_the_bounds_are_reported_infeasible(qp):
    # x1 >= 2 by the limits, x1 <= 1 by the bounds.
    result = sqp.solve(problem(np.eye(2), [0.0, 0.0], lambda x: (np.array([x[1]]),
                                                                 np.array([[0.0, 1.0]])),
                               limits=[[1.0, 0.0]], lo=[2.0], ub=[1.0, INF]),
                       np.zeros(2), qp)
    assert result.status == sqp.SqpStatus.INFEASIBLE
    assert not result.success


def test_condensed_bounds_on_determined_variables_are_kept(qp):
    # min (x1 - 1)^2 + x2^2 s.t. x2 = 2 x1 (x2 determined), x2 <= 1: x1 = 1/2 on the bound
    # (unbounded the optimum is x1 = 1/5, x2 = 2/5 < 1, so take x2 <= 0.2: x1 = 0.1).
    result = sqp.solve(problem(2 * np.eye(2), [-2.0, 0.0],
                               lambda x: (np.array([x[1] - 2 * x[0]]), np.array([[-2.0, 1.0]])),
                               ub=[INF, 0.2], dependent=[1]),
                       np.zeros(2), qp, tolerance=1e-10)
    assert result.status == sqp.SqpStatus.CONVERGED
    assert np.max(np.abs(result.x - [0.1, 0.2])) < 1e-8


def test_a_residual_that_is_not_finite_is_reported():
    result = sqp.solve(problem(np.eye(1), [0.0], lambda x: (np.array([np.nan]),
                                                            np.array([[1.0]]))),
                       np.zeros(1), sqp.qp_solver("daqp"))
    assert result.status == sqp.SqpStatus.NOT_FINITE


def test_an_unknown_qp_solver_is_named():
    with pytest.raises(ValueError, match="qp_solver: must be one of daqp, quadprog, clarabel"):
        sqp.qp_solver("osqp")
