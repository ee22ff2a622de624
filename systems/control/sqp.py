"""Sequential quadratic programming for a quadratic cost under linear limits and one nonlinear
equality, the shape of the controller's condensed problem (systems.control.mpc_problem, solved with
this module by systems.control.mpc_solvers.SqpSolver; nothing here knows of the controller):

    minimise   f(x) = 1/2 x^T H x + g^T x + c
    subject to r(x) = 0                       (nonlinear, r and its Jacobian J from one call)
               lo <= A x <= hi                (the limits)
               lb <= x <= ub                  (box bounds)

Each iteration linearises the equality at the iterate and solves the quadratic program of the
step d (Nocedal and Wright 2006, eq 18.11)

    minimise   1/2 d^T B d + (H x + g)^T d
    subject to r(x) + J(x) d = 0,   lo <= A (x + d) <= hi,   lb <= x + d <= ub,

with B = H + sum_i lambda_i nabla^2 r_i(x), the Lagrangian's Hessian, when the problem gives
the curvature of its equality and the last QP gave the multipliers lambda (Newton's method on
the KKT conditions, quadratically convergent), else B = H (Gauss-Newton: exact in the cost,
linearly convergent at the rate the equality's curvature sets); where B is not positive
definite on the QP's feasible directions the iteration falls back to H. It
then steps to x + alpha d with alpha from a backtracking line search on the l1 merit function

    phi(x; mu) = f(x) + mu (||r(x)||_1 + ||A x - clip(A x, lo, hi)||_1 + ||x - clip(x, lb, ub)||_1)

(Nocedal and Wright, eq 18.27). The penalty ``mu`` grows as their eq 18.36 asks,
mu >= (grad f^T d + 1/2 d^T B d) / ((1 - rho) ||violation||_1), which makes d a descent
direction of phi without the QP's multipliers. The QP's step satisfies the linear constraints
exactly, so along d their violation falls linearly and phi's directional derivative is
grad f^T d - mu ||violation||_1 (their eq 18.29).

Condensing. When the equality determines some of the variables (``dependent``: J restricted to
those columns is square and invertible, as the dynamics residual determines the accelerations
given the torques), the linearised equality is solved for them, d_D = -J_D^-1 (r + J_I d_I), and
the QP is posed in the remaining variables alone: for the controller's constant torque a QP of n
variables whatever the window, solved by a dense active-set method in microseconds. Without
``dependent`` the QP keeps every variable and the equality as equality rows.

Termination: the QP's step ||d||_inf <= tolerance (1 + ||x||_inf) at an iterate whose equality
||r||_inf <= tolerance; that step is taken. (Its fixed point is a KKT point of the problem: the
QP's optimality conditions at d = 0 are the problem's.)

Infeasible limits. Linearised far from the equality (a poor first guess), the QP's limits may
admit no step although the problem's do: the iterate is then moved to the nearest point that
satisfies the equality (steps of the QP without the limits and without the cost's gradient)
and linearised again; if that stalls, or the QP's limits admit no step there either, the
iterate moves once to the problem's ``consistent`` point of the guess (its free variables kept),
where there is one. If every move stalls, the solve ends with ``RESTORATION_FAILED``, a failed
attempt, not a verdict on the limits. A QP infeasible at a point that satisfies the equality,
with no move left, ends the solve with ``INFEASIBLE`` (the controller then relaxes its angle
limits, as it does when SNOPT reports its constraints infeasible).

:func:`solve_condensed` is the same iteration for a problem that hands over each iterate's
condensed QP, residual and merit terms whole from one call (the controller's, generated as one
kernel by ``limb_mpc.systems.control.condensed_step``), with DAQP called directly on those arrays:
no per-iteration assembly in Python. Where it would restore or declare the limits infeasible it
hands its iterate over to :func:`solve` (:class:`Handover`).

The QP solvers (``QP_SOLVERS``): DAQP (Arnstrom, Bemporad and Axehill 2022, a dual active-set
method made for MPC), quadprog (Goldfarb and Idnani 1983, dense dual active set) and Drake's
Clarabel on a MathematicalProgram whose coefficients are updated in place.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["SqpProblem", "SqpResult", "SqpStatus", "solve", "solve_condensed", "Handover",
           "Condensing", "QP_SOLVERS", "QpSolver", "qp_solver"]

QP_SOLVERS = ("daqp", "quadprog", "clarabel")


class SqpStatus:
    """The SQP solve's outcome, its ``status`` (the controller's solver_code column)."""

    CONVERGED = 1
    INFEASIBLE = 2        # the linearised constraints admit no step (the limits cannot be kept)
    ITERATION_LIMIT = 3
    LINE_SEARCH_FAILED = 4  # no step along d lowered the merit function
    QP_FAILED = 5         # the QP solver failed for another reason (numerics)
    NOT_FINITE = 6        # the residual or its Jacobian was not finite
    RESTORATION_FAILED = 7  # no point that satisfies the equality was reached from the guess
    NAMES = {1: "converged", 2: "infeasible", 3: "iteration limit", 4: "line search failed",
             5: "QP failed", 6: "not finite", 7: "restoration failed"}


@dataclass
class SqpProblem:
    """The problem of the module docstring. ``residual(x)`` returns ``(r, J)``, r (p,) and
    J (p, N), in one call. ``dependent``: indices of variables the equality determines, or None
    (``searchsorted`` order: ascending). ``curvature(x, lambda)``, if given, is the Hessian of
    lambda^T r at x, added to H in the QP once the equality's multipliers lambda are known (an
    exact-Hessian SQP, quadratically convergent), else the iteration is Gauss-Newton (linear
    convergence at the rate the equality's curvature times its multipliers sets).
    ``consistent(x)``, if given, is the point with x's free variables where the equality holds
    (for the controller, the rollout of x's torques from the measured state).
    ``lo``, ``hi``, ``lb``, ``ub`` may hold infinities."""

    hessian: np.ndarray
    gradient: np.ndarray
    residual: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    limits: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    constant: float = 0.0
    dependent: np.ndarray | None = None
    curvature: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
    consistent: Callable[[np.ndarray], np.ndarray] | None = None
    _stacked: tuple | None = field(default=None, repr=False, compare=False)

    def cost(self, x: np.ndarray) -> float:
        return float(0.5 * x @ (self.hessian @ x) + self.gradient @ x + self.constant)

    def linear_violation(self, x: np.ndarray) -> float:
        """||A x - clip(A x, lo, hi)||_1 + ||x - clip(x, lb, ub)||_1."""
        if self._stacked is None:  # [A; I] and its bounds, for one product and one clip
            self._stacked = (np.vstack([self.limits, np.eye(len(x))]),
                             np.concatenate([self.lo, self.lb]), np.concatenate([self.hi, self.ub]))
        rows, lower, upper = self._stacked
        values = rows @ x
        return float(np.abs(values - np.clip(values, lower, upper)).sum())


@dataclass
class SqpResult:
    x: np.ndarray
    status: int
    iterations: int
    objective: float
    residual_norm: float  # ||r(x)||_inf

    @property
    def success(self) -> bool:
        return self.status == SqpStatus.CONVERGED


class QpSolver:
    """Solves  min 1/2 u^T P u + q^T u  s.t.  lb <= u <= ub,  l <= C u <= h  (rows with l == h
    are equalities). ``solve`` returns ``(u, status, multipliers)``: status ``"optimal"``,
    ``"infeasible"`` or ``"failed"``; multipliers ``(of the bounds, of the rows)`` with
    P u + q + of_the_bounds + C^T of_the_rows = 0 (positive where an upper bound is active), or
    None where the solver does not give them."""

    name = ""

    def solve(self, P, q, lb, ub, C, l, h):
        raise NotImplementedError


class DaqpSolver(QpSolver):
    name = "daqp"

    def __init__(self):
        import daqp
        self._solve = daqp.solve

    def solve(self, P, q, lb, ub, C, l, h):
        sense = np.zeros(len(lb) + len(l), np.int32)
        sense[len(lb):][l == h] = 5
        x, _, flag, info = self._solve(P, q, C, np.concatenate([ub, h]),
                                       np.concatenate([lb, l]), sense, primal_tol=1e-10)
        if flag >= 1:
            lam = info["lam"]
            return np.asarray(x), "optimal", (lam[:len(lb)], lam[len(lb):])
        return None, "infeasible" if flag == -1 else "failed", None


class QuadprogSolver(QpSolver):
    name = "quadprog"

    def __init__(self):
        import quadprog
        self._solve = quadprog.solve_qp

    def solve(self, P, q, lb, ub, C, l, h):
        size = len(q)
        eye = np.eye(size)
        equal = l == h
        finite_l, finite_h = np.isfinite(l) & ~equal, np.isfinite(h) & ~equal
        finite_lb, finite_ub = np.isfinite(lb), np.isfinite(ub)
        rows = np.vstack([C[equal], C[finite_l], -C[finite_h], eye[finite_lb], -eye[finite_ub]])
        bounds = np.concatenate([l[equal], l[finite_l], -h[finite_h], lb[finite_lb],
                                 -ub[finite_ub]])
        try:
            if not len(rows):  # quadprog wants at least one constraint
                return np.linalg.solve(P, -q), "optimal", (np.zeros(size), np.zeros(len(l)))
            u, _, _, _, lagrangian, _ = self._solve(P, -q, rows.T, bounds, int(np.sum(equal)))
        except np.linalg.LinAlgError:
            return None, "failed", None
        except ValueError as error:  # quadprog's own messages
            return None, "infeasible" if "inconsistent" in str(error) else "failed", None
        # quadprog's P u - (-q) = rows^T lagrangian: a row c^T u >= b carries -lagrangian.
        parts = np.split(-lagrangian, np.cumsum([equal.sum(), finite_l.sum(), finite_h.sum(),
                                                 finite_lb.sum()]))
        of_rows, of_bounds = np.zeros(len(l)), np.zeros(size)
        of_rows[equal] = parts[0]
        of_rows[finite_l] += parts[1]
        of_rows[finite_h] -= parts[2]
        of_bounds[finite_lb] += parts[3]
        of_bounds[finite_ub] -= parts[4]
        return u, "optimal", (of_bounds, of_rows)


class ClarabelQpSolver(QpSolver):
    """Drake's ClarabelSolver on a MathematicalProgram built at the first call of each size and
    updated in place after (cost coefficients, the constraint matrix and its bounds)."""

    name = "clarabel"

    def __init__(self):
        from pydrake.solvers import ClarabelSolver, SolverOptions
        self._solver = ClarabelSolver()
        self._programs = {}
        # Its defaults (1e-8) leave the step's error above the SQP's own tolerances.
        self._options = SolverOptions()
        for name in ("tol_gap_abs", "tol_gap_rel", "tol_feas"):
            self._options.SetOption(self._solver.solver_id(), name, 1e-11)

    def _program(self, size, rows):
        from pydrake.solvers import MathematicalProgram
        if (size, rows) not in self._programs:
            prog = MathematicalProgram()
            u = prog.NewContinuousVariables(size, "u")
            cost = prog.AddQuadraticCost(np.eye(size), np.zeros(size), u, is_convex=True)
            box = prog.AddBoundingBoxConstraint(np.full(size, -np.inf), np.full(size, np.inf), u)
            linear = (prog.AddLinearConstraint(np.zeros((rows, size)), np.full(rows, -np.inf),
                                               np.full(rows, np.inf), u) if rows else None)
            self._programs[size, rows] = prog, cost, box, linear
        return self._programs[size, rows]

    def solve(self, P, q, lb, ub, C, l, h):
        from pydrake.solvers import SolutionResult
        prog, cost, box, linear = self._program(len(q), len(l))
        cost.evaluator().UpdateCoefficients(P, q, 0.0, is_convex=True)
        box.evaluator().set_bounds(lb, ub)
        if linear is not None:
            linear.evaluator().UpdateCoefficients(C, l, h)
        result = self._solver.Solve(prog, None, self._options)
        if result.is_success():
            return result.GetSolution(), "optimal", None
        infeasible = result.get_solution_result() in (SolutionResult.kInfeasibleConstraints,
                                                      SolutionResult.kInfeasibleOrUnbounded)
        return None, "infeasible" if infeasible else "failed", None


def qp_solver(name: str) -> QpSolver:
    """The QP solver ``name`` of ``QP_SOLVERS``."""
    solvers = {"daqp": DaqpSolver, "quadprog": QuadprogSolver, "clarabel": ClarabelQpSolver}
    if name not in solvers:
        raise ValueError(f"qp_solver: must be one of {', '.join(QP_SOLVERS)}, got {name!r}")
    return solvers[name]()


_ARMIJO = 1e-4        # sufficient decrease of the merit function, a fraction of its slope
_RHO = 0.5            # the share of the violation's decrease the penalty must guarantee (eq 18.36)
_SHRINK = 0.5
_MAX_BACKTRACKS = 30
_MAX_RESTORATION_STEPS = 20


def solve(problem: SqpProblem, x0: np.ndarray, qp: QpSolver, tolerance: float = 1e-8,
          max_iterations: int = 50, condensing: Condensing | None = None) -> SqpResult:
    """The SQP of the module docstring from ``x0`` (``condensing``: the problem's, if already
    built for its structure)."""
    x = np.array(x0, dtype=float)
    H, g = problem.hessian, problem.gradient
    if condensing is None and problem.dependent is not None:
        condensing = Condensing(problem)
    r, J = problem.residual(x)
    mu, multipliers = 0.0, None
    iterations = 0
    unrestored, fallback_left = None, problem.consistent is not None
    cost, outside = problem.cost(x), problem.linear_violation(x)  # at x, kept from the trial

    def finish(status):
        return SqpResult(x, status, iterations, problem.cost(x), _max_abs(r))

    if not (np.isfinite(r).all() and np.isfinite(J).all()):
        return finish(SqpStatus.NOT_FINITE)
    for iterations in range(1, max_iterations + 1):
        gradient = H @ x + g
        B = H
        if problem.curvature is not None and multipliers is not None:
            # Refreshed every iteration: held from the first, the step is no longer Newton's
            # and takes more than twice the iterations (docs/performance.md).
            B = H + problem.curvature(x, multipliers)
        d, qp_status, multipliers = _step(problem, condensing, x, B, gradient, r, J, qp)
        if d is None and B is not H:
            # The Lagrangian's Hessian is not convex on the QP's feasible set: the cost's alone.
            B = H
            d, qp_status, multipliers = _step(problem, condensing, x, B, gradient, r, J, qp)
        if d is None and qp_status == "infeasible":
            # Linearised far from the equality (a poor first guess), the limits may look
            # infeasible when they are not: move to the nearest point that satisfies the
            # equality, then linearise again. If that stalls, or the limits look infeasible
            # there too, move once to the point with the guess's own free variables
            # (``consistent``). Infeasible there, they are (the controller then relaxes them).
            restored = None
            if _max_abs(r) > tolerance:
                unrestored = x if unrestored is None else unrestored
                restored = _restore(problem, condensing, x, H, g, r, J, qp, tolerance)
            if restored is None and unrestored is not None and fallback_left:
                fallback_left = False
                restored = _consistent(problem, unrestored, tolerance)
            if restored is None:
                if _max_abs(r) <= tolerance:
                    return finish(SqpStatus.INFEASIBLE)
                # No evidence that the limits cannot be kept, only that this guess is too far
                # from the equality: a failed attempt, which the controller's restarts follow.
                return finish(SqpStatus.RESTORATION_FAILED)
            x, r, J = restored
            mu, multipliers = 0.0, None
            cost, outside = problem.cost(x), problem.linear_violation(x)
            continue
        if d is None:
            return finish(SqpStatus.INFEASIBLE if qp_status == "infeasible"
                          else SqpStatus.QP_FAILED)
        if _max_abs(r) <= tolerance and _max_abs(d) <= tolerance * (1.0 + _max_abs(x)):
            # A step this small changes the merit function by less than its round-off, so the
            # line search could not judge it: take it and stop.
            x = x + d
            r, J = problem.residual(x)
            return finish(SqpStatus.CONVERGED)
        violation = float(np.abs(r).sum()) + outside
        slope_of_cost = float(gradient @ d)
        if violation > 0:
            curvature = max(float(d @ (B @ d)), 0.0)
            mu = max(mu, (slope_of_cost + 0.5 * curvature) / ((1 - _RHO) * violation))
        slope = slope_of_cost - mu * violation
        merit = cost + mu * violation
        alpha = 1.0
        for _ in range(_MAX_BACKTRACKS):
            trial = x + alpha * d
            r_trial, J_trial = problem.residual(trial)
            if np.isfinite(r_trial).all() and np.isfinite(J_trial).all():
                trial_cost, trial_outside = problem.cost(trial), problem.linear_violation(trial)
                trial_merit = trial_cost + mu * (float(np.abs(r_trial).sum()) + trial_outside)
                # The slack of round-off: a step that changes phi by less than its last digits
                # is no worse.
                if trial_merit <= merit + _ARMIJO * alpha * slope \
                        + 1e-14 * max(1.0, abs(merit)):
                    break
            alpha *= _SHRINK
        else:
            return finish(SqpStatus.LINE_SEARCH_FAILED)
        x, r, J, cost, outside = trial, r_trial, J_trial, trial_cost, trial_outside
    return finish(SqpStatus.ITERATION_LIMIT)


@dataclass
class Handover:
    """Where :func:`solve_condensed` stops without an answer: the iterate ``x`` to continue
    from with :func:`solve`, after ``iterations`` of its own."""

    x: np.ndarray
    iterations: int


def solve_condensed(evaluate, x0: np.ndarray, multipliers: np.ndarray | None,
                    tolerance: float = 1e-8, max_iterations: int = 50
                    ) -> tuple[SqpResult, np.ndarray] | Handover:
    """The iteration of :func:`solve` on a problem whose condensed QP comes whole from one call:
    ``evaluate(x, multipliers)`` returns the QP of the step at ``x`` with the Hessian of the
    Lagrangian at those multipliers (zero: the cost's alone), its residual, the step's affine
    map and the multipliers' (``limb_mpc.systems.control.condensed_step.CondensedPoint``), or None
    where it cannot (then this hands over). The QP is solved by DAQP, called directly on the
    point's arrays. ``multipliers`` may warm-start the first iteration's curvature (None: the
    first iteration is Gauss-Newton, as in :func:`solve`).

    The same steps, merit function, penalty and termination as :func:`solve`. Where that one
    restores dynamic consistency or ends infeasible, this hands the iterate over
    (:class:`Handover`) for :func:`solve` to continue from; otherwise it returns
    ``(SqpResult, multipliers)`` with the multipliers at the solution."""
    from daqp import solve as daqp_solve

    x = np.array(x0, dtype=float)
    point = evaluate(x, multipliers)
    if point is None:
        return Handover(x, 0)
    kn = len(point.r)
    zero = np.zeros(kn)
    lam = zero if multipliers is None else np.asarray(multipliers, float)
    sense = np.zeros(len(point.upper), np.int32)
    mu, iterations = 0.0, 0

    def finished(status, at):
        return SqpResult(x, status, iterations, at.cost, at.residual_max), lam

    if not point.finite:
        return finished(SqpStatus.NOT_FINITE, point)
    for iterations in range(1, max_iterations + 1):
        u, fval, flag, info = daqp_solve(point.P, point.q, point.rows, point.upper, point.lower,
                                         sense, primal_tol=1e-10)
        if flag < 1 and lam is not zero:
            # The Lagrangian's Hessian is not convex on the QP's feasible set: the cost's alone.
            lam = zero
            point = evaluate(x, lam)
            if point is None:
                return Handover(x, iterations - 1)
            u, fval, flag, info = daqp_solve(point.P, point.q, point.rows, point.upper,
                                             point.lower, sense, primal_tol=1e-10)
        if flag < 1:  # infeasible or failed: :func:`solve` restores, or says which
            return Handover(x, iterations - 1)
        u = np.asarray(u)
        d = point.z0 + point.G @ u
        step_multipliers = point.lambda0 + point.by_u @ u + point.by_nu @ info["lam"][len(u):]
        if point.residual_max <= tolerance \
                and float(np.abs(d).max()) <= tolerance * (1.0 + point.x_max):
            x = x + d
            lam = step_multipliers
            final = evaluate(x, lam)
            if final is None:
                return Handover(x, iterations)
            return finished(SqpStatus.CONVERGED, final)
        violation = point.residual_l1 + point.violation
        slope_of_cost = point.slope0 + float(point.gradient_u @ u)
        if violation > 0:
            # d^T B d from the QP's value: 1/2 u^T P u + q^T u = grad^T d + 1/2 d^T B d - offset.
            curvature = max(2.0 * (float(fval) + point.offset - slope_of_cost), 0.0)
            mu = max(mu, (slope_of_cost + 0.5 * curvature) / ((1 - _RHO) * violation))
        slope = slope_of_cost - mu * violation
        merit = point.cost + mu * violation
        alpha = 1.0
        for _ in range(_MAX_BACKTRACKS):
            trial = x + alpha * d
            trial_point = evaluate(trial, step_multipliers)
            if trial_point is None:
                return Handover(x, iterations)
            if trial_point.finite:
                trial_merit = trial_point.cost + mu * (trial_point.residual_l1
                                                       + trial_point.violation)
                if trial_merit <= merit + _ARMIJO * alpha * slope \
                        + 1e-14 * max(1.0, abs(merit)):
                    break
            alpha *= _SHRINK
        else:
            return finished(SqpStatus.LINE_SEARCH_FAILED, point)
        x, point, lam = trial, trial_point, step_multipliers
    return finished(SqpStatus.ITERATION_LIMIT, point)


def _restore(problem: SqpProblem, condensing, x, H, g, r, J, qp: QpSolver, tolerance: float,
             steps: int = _MAX_RESTORATION_STEPS):
    """The nearest point (in the H norm) that satisfies the equality: steps of the QP without
    the limits and without the cost's gradient (min 1/2 d^T H d s.t. r + J d = 0 and the
    bounds), each shortened until ||r||_1 falls, until ||r||_inf <= tolerance. Returns the point
    ``(x, r, J)`` reached, or None if it stalls."""
    for _ in range(steps):
        d, _, _ = _step(problem, condensing, x, H, np.zeros(len(x)), r, J, qp,
                        with_limits=False)
        if d is None:
            return None
        norm, alpha = float(np.abs(r).sum()), 1.0
        for _ in range(_MAX_BACKTRACKS):
            trial = x + alpha * d
            r_trial, J_trial = problem.residual(trial)
            if np.isfinite(r_trial).all() and np.isfinite(J_trial).all() \
                    and float(np.abs(r_trial).sum()) <= (1 - _ARMIJO * alpha) * norm:
                break
            alpha *= _SHRINK
        else:
            return None
        x, r, J = trial, r_trial, J_trial
        if _max_abs(r) <= tolerance:
            return x, r, J
    return None


def _consistent(problem: SqpProblem, x, tolerance: float):
    """The problem's ``consistent`` point of ``x`` as ``(x, r, J)``, or None if the equality
    does not hold there (to ``tolerance``) or is not finite."""
    x = problem.consistent(x)
    r, J = problem.residual(x)
    if np.isfinite(r).all() and np.isfinite(J).all() and _max_abs(r) <= tolerance:
        return x, r, J
    return None


def _max_abs(values: np.ndarray) -> float:
    return float(np.abs(values).max()) if len(values) else 0.0


class Condensing:
    """The fixed part of condensing a problem onto the variables its equality leaves free: its
    structure alone (which variables, the limits' columns on the dependent ones, which of them
    are bounded), so one serves every problem of that structure (:func:`solve`'s
    ``condensing``)."""

    def __init__(self, problem: SqpProblem):
        size = len(problem.gradient)
        self.dependent = np.asarray(problem.dependent)
        self.free = np.setdiff1d(np.arange(size), self.dependent)
        self.Z = np.zeros((size, len(self.free)))
        self.Z[self.free, np.arange(len(self.free))] = 1.0
        bounded = np.isfinite(problem.lb[self.dependent]) | np.isfinite(problem.ub[self.dependent])
        self.bounded = self.dependent[bounded]
        self.limits_on_dependent = problem.limits[:, self.dependent]


def _step(problem: SqpProblem, condensing, x, B, gradient, r, J, qp: QpSolver,
          with_limits: bool = True):
    """The QP's step d, its status and the equality's multipliers (None where the QP solver
    gives none); d None if the QP fails. ``with_limits`` False drops the limits."""
    A = problem.limits
    Ax = A @ x
    lo, hi = problem.lo - Ax, problem.hi - Ax  # lo <= A d <= hi
    lb, ub = problem.lb - x, problem.ub - x
    if condensing is None:
        p = len(r)
        if not with_limits:
            A, lo, hi = A[:0], lo[:0], hi[:0]
        d, status, multipliers = qp.solve(B, gradient, lb, ub, np.vstack([J, A]),
                                          np.concatenate([-r, lo]), np.concatenate([-r, hi]))
        return d, status, None if multipliers is None else multipliers[1][:p]
    c = condensing
    dependent, free, bounded = c.dependent, c.free, c.bounded
    # d = z0 + Z u: d_D = -J_D^-1 (r + J_I u), d_I = u.
    J_D = J[:, dependent]
    try:
        # One inverse for both systems the step needs (k n is small): this one and the
        # multipliers' transposed one below.
        inverse = np.linalg.inv(J_D)
    except np.linalg.LinAlgError:
        return None, "failed", None
    solved = inverse @ np.column_stack([r, J[:, free]])
    Z = c.Z.copy()
    Z[dependent] = -solved[:, 1:]
    z0 = np.zeros(len(x))
    z0[dependent] = -solved[:, 0]
    BZ = B @ Z
    P = Z.T @ BZ
    q = Z.T @ (B @ z0 + gradient)
    # Bounds on dependent variables become rows; the free ones stay simple bounds.
    AZ, Az0 = A @ Z, A @ z0
    if len(bounded):
        rows = np.vstack([AZ, Z[bounded]])
        l = np.concatenate([lo - Az0, lb[bounded] - z0[bounded]])
        h = np.concatenate([hi - Az0, ub[bounded] - z0[bounded]])
    else:
        rows, l, h = AZ, lo - Az0, hi - Az0
    if not with_limits:
        rows, l, h = rows[len(lo):], l[len(lo):], h[len(lo):]
    u, status, multipliers = qp.solve(0.5 * (P + P.T), q, lb[free], ub[free], rows, l, h)
    if u is None:
        return None, status, None
    d = z0 + Z @ u
    if multipliers is None or not with_limits:
        return d, status, None
    # The full QP's stationarity on the dependent rows, B d + grad + J^T lambda + A^T nu +
    # (bounds) = 0, gives the equality's multipliers lambda.
    of_rows = multipliers[1]
    stationary = (B @ d + gradient)[dependent] + c.limits_on_dependent.T @ of_rows[:len(lo)]
    if len(bounded):
        stationary[np.searchsorted(dependent, bounded)] += of_rows[len(lo):]
    return d, status, -(inverse.T @ stationary)
