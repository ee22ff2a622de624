"""The solvers of the controller's problem: each takes one update's description and solves it.

:class:`~limb_mpc.systems.control.mpc_problem.MpcProblem` is the formulation, built once;
:class:`~limb_mpc.systems.control.mpc_problem.ProblemDescription` one update of it, frozen. A solver
here is built once for a problem and solved once per attempt of an update
(``solve(description, guess, relax_limits, multipliers)``, a :class:`SolveOutcome`):

* :class:`NlpSolver`, SNOPT or IPOPT (or any object with ``Solve(prog, initial_guess,
  options)``, which tests use to inject faults) on a Drake ``MathematicalProgram`` it builds once
  and owns: the accelerations and torques as variables, the joint-angle limits one linear
  constraint, the dynamics residual one constraint binding (and the strength rows another), the
  cost's quadratic and the torque penalty. Each solve writes the description's limit bounds,
  cost coefficients and torque box into it, and its constraints evaluate the description's
  residual, so the program holds nothing that outlives a solve.
* :class:`SqpSolver`, the SQP of ``limb_mpc.systems.control.sqp`` on the description's arrays (the
  cost's Hessian plus the residual's curvature, a QP in the torques alone; docs/formulation.md,
  "The SQP path"): where the problem has the kernel of one whole iteration
  (``MpcProblem.condensed_kernel``) it runs ``sqp.solve_condensed`` on it, filling the kernel's
  input row from the description, and hands the iterate over to the generic ``sqp.solve``
  where the kernel cannot go (joint stops reached, a QP infeasible or failed).

:func:`make_solver` chooses one from the problem's settings. The description is the seam: this
module imports the problem's types and the problem imports nothing of this one, so a problem
shared by many controllers (a sweep's worker reuses one, limb_mpc.diagrams.reuse) is read by
their solvers and never changed by them.
"""

import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import (
    IpoptSolver,
    MathematicalProgram,
    SnoptSolver,
    SolutionResult,
    SolverOptions,
)

from limb_mpc.systems.control import sqp
from limb_mpc.systems.control.mpc_problem import MpcProblem, ProblemDescription

__all__ = ["NlpSolver", "SolveOutcome", "SqpSolver", "make_solver"]


@dataclass
class SolveOutcome:
    """One solve of an update's description from one guess."""

    success: bool
    # The first torque of the solution clipped to the torque limits (None if not solved).
    torque: np.ndarray | None
    solution: np.ndarray | None  # the decision vector (None if not solved)
    objective: float  # the optimal cost (NaN if not solved)
    iterations: float  # the solver's iterations where it reports them (NaN otherwise)
    solver_code: float  # the solver's own status: SNOPT's info code, IPOPT's status, SqpStatus
    solve_time: float  # wall-clock seconds in the solver
    infeasible: bool  # the solver reported the constraints infeasible
    relaxed: bool  # solved without the joint-angle limits
    # The SQP's multipliers of the dynamics rows at the solution (k n), where its one-kernel
    # iteration solved it (None otherwise): the next update's warm start with the solution.
    multipliers: np.ndarray | None = None


def make_solver(problem: MpcProblem, solver=None):
    """The solver of ``problem`` its settings name (``settings.solver``): an :class:`NlpSolver`
    with SNOPT or IPOPT, or the :class:`SqpSolver`. ``solver``, any object with
    ``Solve(prog, initial_guess, options)`` (tests inject faults with one), is run on an
    :class:`NlpSolver`'s program instead."""
    if solver is not None:
        return NlpSolver(problem, solver,
                         infeasible_whatever_the_guess=problem.settings.solver != "sqp")
    if problem.settings.solver == "sqp":
        return SqpSolver(problem)
    return NlpSolver(problem)


def _outcome(problem: MpcProblem, success: bool, solution, objective: float, iterations: float,
             code: float, solve_time: float, infeasible: bool, relaxed: bool,
             multipliers=None) -> SolveOutcome:
    if success and len(solution) == problem.size and np.all(np.isfinite(solution)):
        model = problem.model
        # np.clip's values, without its dispatch (a tenth of a fast update).
        torque = np.minimum(np.maximum(solution[problem.layout.tau[0]], model.tau_lower),
                            model.tau_upper)
        return SolveOutcome(True, torque, solution, objective, iterations, code, solve_time,
                            False, relaxed, multipliers)
    return SolveOutcome(False, None, None, math.nan, iterations, code, solve_time, infeasible,
                        relaxed)


class NlpSolver:
    """SNOPT or IPOPT (``backend``: by default the one ``problem.settings.solver`` names) on a
    Drake program built once for ``problem`` (module docstring). ``backend`` may be any object
    with ``Solve(prog, initial_guess, options)``. ``infeasible_whatever_the_guess``: whether the
    backend's verdict of infeasible limits holds from any guess (SNOPT's and IPOPT's
    infeasibility phases; the retry policy, systems.control.mpc_policy, relaxes on it at once).

    ``prog`` has the decision variables of the problem's layout; its one linear constraint is
    the joint-angle limits, ``dynamics_constraint`` the binding of the dynamics residual,
    ``strength_constraint`` that of the strength rows (None without strength surfaces); the
    costs are the angle-and-speed quadratic and the torque penalty. :meth:`write` puts an
    update's data into it (each solve does).
    """

    def __init__(self, problem: MpcProblem, backend=None,
                 infeasible_whatever_the_guess: bool = True):
        self.problem = problem
        if backend is None:
            backend = IpoptSolver() if problem.settings.solver == "ipopt" else SnoptSolver()
        self.backend = backend
        self.infeasible_whatever_the_guess = infeasible_whatever_the_guess
        self._update: ProblemDescription | None = None  # the one the constraints evaluate
        self._build_program()
        self.options = self._solver_options()

    def _build_program(self) -> None:
        problem = self.problem
        n, k, model = problem.n, problem.k, problem.model
        prog = MathematicalProgram()
        a = [prog.NewContinuousVariables(n, f"a{y}") for y in range(k)]
        tau = [prog.NewContinuousVariables(n, f"tau{y}") for y in range(len(problem.layout.tau))]
        where = prog.FindDecisionVariableIndices
        if ([list(where(x)) for x in a] != [list(i) for i in problem.layout.a]
                or [list(where(x)) for x in tau] != [list(i) for i in problem.layout.tau]):
            raise AssertionError("the program's variables are not the problem's layout")
        accelerations = np.concatenate(a)
        # q_lower <= q_y <= q_upper for y = 1..k, bounds shifted by q_0 + y dt v_0 each update.
        self._limits = prog.AddLinearConstraint(
            problem.limit_rows, np.full(k * n, -np.inf), np.full(k * n, np.inf), accelerations)
        self.dynamics_constraint = self._add_dynamics_constraint(prog, accelerations, tau)
        self._torque_bounds = [prog.AddBoundingBoxConstraint(model.tau_lower, model.tau_upper,
                                                             torque) for torque in tau]
        self.strength_constraint = (self._add_strength_constraint(prog, accelerations, tau)
                                    if problem.strength is not None else None)
        # The angle and speed costs: a fixed Hessian, linear and constant terms per update.
        self._state_cost = prog.AddQuadraticCost(problem.state_cost_hessian, np.zeros(k * n),
                                                 0.0, accelerations, is_convex=True)
        for torque in tau:
            prog.AddQuadraticErrorCost(problem.torque_weight, np.zeros(n), torque)
        # Conditioning: the solvers work on a / (2 / dt), so that the accelerations of a reach
        # (tens of rad/s^2 at dt = 0.05 s) are of order one like the torques. Unscaled, the
        # thesis cases' closed loops at the 1e-6 tolerance are up to 8e-5 rad away from the
        # same loops solved to 1e-10, and the resting arm's limit cycle 6e-4 rad wide; scaled,
        # within 4e-5 rad, and 1.3e-5 rad.
        for variable in accelerations:
            prog.SetVariableScaling(variable, 2.0 / problem.dt)
        if len(tau) > 1:
            # One torque per step: SNOPT needs 138 evaluations a solve on the thesis arm at
            # k = 10 with the torques unscaled, 73 with them seen as tau / 10 (3, 30 and 100
            # do less well); the one held torque of constant mode is not helped.
            for torque in tau:
                for variable in torque:
                    prog.SetVariableScaling(variable, 10.0)
        self.prog = prog

    def _autodiff_constraint(self, evaluate, size: int):
        """A Drake constraint function of ``evaluate(update, values, jacobian_wanted) -> (g, J)``
        at the update being solved, for floats and for AutoDiffXd (its Jacobian chained
        through the seed the solver gives)."""
        identity = np.eye(size)

        def constraint(x):
            if x.dtype != object:
                return evaluate(self._update, x, False)[0]
            values, gradient = ExtractValue(x).ravel(), ExtractGradient(x)
            g, jacobian = evaluate(self._update, values, True)
            # The solvers seed the binding's variables with the identity: skip that product.
            if gradient.shape != identity.shape or not np.array_equal(gradient, identity):
                jacobian = jacobian @ gradient
            return InitializeAutoDiff(g, jacobian).ravel()

        return constraint

    def _add_dynamics_constraint(self, prog, accelerations, tau):
        """``M(q_y) a_y + h(q_y, v_y) - sum_p J_p^T F_p,y - tau_y = 0`` for every step y as one
        constraint binding over ``[a, tau]`` (``MpcProblem.residual_at``), evaluated by
        ``systems.codegen.kernels`` (compiled where a C compiler is found) with its exact Jacobian.
        One binding keeps the solver's crossings into Python to one per evaluation."""
        problem = self.problem
        n, k = problem.n, problem.k
        variables = np.concatenate([accelerations, *tau])
        constraint = self._autodiff_constraint(problem.residual_at, len(variables))
        binding = prog.AddConstraint(constraint, np.zeros(k * n), np.zeros(k * n), variables,
                                     description="dynamics_residual")
        pattern = [(y * n + i, j * n + c) for y in range(k) for i in range(n)
                   for j in range(y + 1) for c in range(n)]
        pattern += [(row, int(column)) for row, column in enumerate(problem.tau_columns)]
        binding.evaluator().SetGradientSparsityPattern(pattern)
        return binding

    def _add_strength_constraint(self, prog, accelerations, tau):
        """``tau_y - c+ U(q_y, v_y) <= 0`` and ``c- L(q_y, v_y) - tau_y <= 0`` for every step
        y, one binding over ``[a, tau]`` (``MpcProblem.strength_rows_at``)."""
        problem = self.problem
        n, k = problem.n, problem.k
        variables = np.concatenate([accelerations, *tau])
        constraint = self._autodiff_constraint(problem.strength_rows_at, len(variables))
        return prog.AddConstraint(constraint, np.full(2 * k * n, -np.inf),
                                  np.zeros(2 * k * n), variables, description="strength")

    def _solver_options(self) -> SolverOptions:
        options = SolverOptions()
        settings = self.problem.settings
        tol, cap = settings.tolerance, int(settings.max_iterations)
        snopt, ipopt = SnoptSolver().solver_id(), IpoptSolver().solver_id()
        options.SetOption(snopt, "Major optimality tolerance", tol)
        options.SetOption(snopt, "Major feasibility tolerance", tol)
        options.SetOption(snopt, "Major iterations limit", cap)
        # The gradients are exact (tested against finite differences): skip SNOPT's check of
        # them, which costs an evaluation per solve.
        options.SetOption(snopt, "Verify level", -1)
        options.SetOption(ipopt, "tol", tol)
        options.SetOption(ipopt, "constr_viol_tol", tol)
        options.SetOption(ipopt, "max_iter", cap)
        options.SetOption(ipopt, "print_level", 0)
        return options

    def write(self, update: ProblemDescription, relax_limits: bool = False) -> None:
        """``update``'s limit bounds (lifted with ``relax_limits``), cost coefficients and
        torque box into the program, and its residual and strength rows into the constraints."""
        self._update = update
        problem = self.problem
        kn = problem.k * problem.n
        self._limits.evaluator().set_bounds(
            *((np.full(kn, -np.inf), np.full(kn, np.inf)) if relax_limits
              else update.limit_bounds))
        linear, constant = update.state_cost_terms
        self._state_cost.evaluator().UpdateCoefficients(problem.state_cost_hessian, linear,
                                                        constant)
        for binding in self._torque_bounds:
            binding.evaluator().set_bounds(update.torque_lower, update.torque_upper)

    def solve(self, update: ProblemDescription, guess: np.ndarray, relax_limits: bool = False,
              multipliers=None) -> SolveOutcome:
        """Solve ``update`` from ``guess`` (a decision vector); with ``relax_limits``, without
        the joint-angle limits (the torque limits stay), which the program holds again
        afterwards. ``multipliers`` (the SQP's warm start) are not read."""
        start = time.perf_counter()
        self.write(update, relax_limits)
        try:
            result = self.backend.Solve(self.prog, guess, self.options)
        finally:
            if relax_limits:
                self._limits.evaluator().set_bounds(*update.limit_bounds)
        solve_time = time.perf_counter() - start
        success = result.is_success()
        # SNOPT and IPOPT do not report their iterations through Drake.
        return _outcome(self.problem, success,
                        result.GetSolution() if success else np.zeros(0),
                        result.get_optimal_cost() if success else math.nan,
                        float(getattr(result, "iterations", math.nan)), _solver_code(result),
                        solve_time, not success and _infeasible(result), relax_limits)


class SqpSolver:
    """The SQP of ``limb_mpc.systems.control.sqp`` on the description's arrays (module docstring),
    its QPs solved by ``qp`` (``sqp.QP_SOLVERS``). ``condensed`` False keeps it on the generic
    iteration where the problem has the kernel of a whole one (benchmarks and tests compare
    the two); the kernel calls DAQP directly, so another ``qp`` runs the generic one too.

    The SQP's verdict that the limits are infeasible is the linearisation's at its guess
    (systems.control.sqp): the retry policy (systems.control.mpc_policy) hears it out from a second
    guess before relaxing (``infeasible_whatever_the_guess`` False)."""

    infeasible_whatever_the_guess = False

    def __init__(self, problem: MpcProblem, qp: str = "daqp", condensed: bool = True):
        self.problem = problem
        self.qp = sqp.qp_solver(qp)
        self.condensed_kernel = problem.condensed_kernel if condensed else None
        self.dependent = np.concatenate(problem.layout.a)  # the residual determines them
        self.tolerance = float(problem.settings.tolerance)
        self.max_iterations = int(problem.settings.max_iterations)
        self._condensing: sqp.Condensing | None = None

    def sqp_problem(self, update: ProblemDescription,
                    relax_limits: bool = False) -> sqp.SqpProblem:
        """``update`` as the generic SQP's problem (its limits lifted with ``relax_limits``)."""
        problem = self.problem
        linear, constant = update.state_cost_terms
        gradient = np.zeros(problem.size)
        gradient[:len(linear)] += linear
        if relax_limits:
            kn = problem.k * problem.n
            lo, hi = np.full(kn, -np.inf), np.full(kn, np.inf)
        else:
            lo, hi = update.limit_bounds
        return sqp.SqpProblem(hessian=problem.cost_hessian, gradient=gradient,
                              constant=constant, residual=update.residual,
                              limits=problem.limit_matrix, lo=lo, hi=hi,
                              lb=update.variable_lower, ub=update.variable_upper,
                              dependent=self.dependent, curvature=update.curvature,
                              consistent=update.consistent)

    def solve(self, update: ProblemDescription, guess: np.ndarray, relax_limits: bool = False,
              multipliers=None) -> SolveOutcome:
        """Solve ``update`` from ``guess``; with ``relax_limits``, without the joint-angle
        limits. ``multipliers`` (k n), those of the solution ``guess`` was shifted from
        (``MpcProblem.shifted_multipliers``), warm-start the kernel's first iteration."""
        start = time.perf_counter()
        solved_multipliers = None
        if self.condensed_kernel is not None and self.qp.name == "daqp":
            outcome = self._solve_condensed(update, guess, relax_limits, multipliers)
            if isinstance(outcome, sqp.Handover):
                result = self._solve_generic(update, outcome.x, relax_limits,
                                             iterations_used=outcome.iterations)
            else:
                result, lam = outcome
                if result.success:
                    solved_multipliers = lam
        else:
            result = self._solve_generic(update, guess, relax_limits)
        solve_time = time.perf_counter() - start
        success = result.success
        return _outcome(self.problem, success, result.x.copy() if success else np.zeros(0),
                        result.objective if success else math.nan, float(result.iterations),
                        float(result.status), solve_time,
                        result.status == sqp.SqpStatus.INFEASIBLE, relax_limits,
                        solved_multipliers)

    def _solve_generic(self, update: ProblemDescription, guess: np.ndarray, relax_limits: bool,
                       iterations_used: int = 0) -> sqp.SqpResult:
        """``sqp.solve`` on ``update``; ``iterations_used``: iterations already spent on this
        solve (by the kernel's iteration, which hands its iterate over), counted against the
        limit."""
        problem = self.sqp_problem(update, relax_limits)
        if self._condensing is None:  # the problem's structure alone, the same every update
            self._condensing = sqp.Condensing(problem)
        result = sqp.solve(problem, guess, self.qp, self.tolerance,
                           max(1, self.max_iterations - iterations_used), self._condensing)
        result.iterations += iterations_used
        return result

    def _solve_condensed(self, update: ProblemDescription, guess: np.ndarray,
                         relax_limits: bool, multipliers):
        """``sqp.solve_condensed`` on ``update``, the kernel's input row filled from it: an
        ``(SqpResult, multipliers)`` or an ``sqp.Handover``."""
        problem, kernel = self.problem, self.condensed_kernel
        n, size = problem.n, problem.size
        row, inputs = kernel.row, kernel.inputs
        row[inputs["q0"]], row[inputs["v0"]] = update.q0, update.v0
        row[inputs["qd"]], row[inputs["vd"]] = update.qd, update.vd
        row[inputs["forces"]] = update.forces_by_step.reshape(-1)
        row[inputs["estimate"]] = update.torque_offset
        if relax_limits:
            row[inputs["lo"]], row[inputs["hi"]] = -np.inf, np.inf
        else:
            row[inputs["lo"]], row[inputs["hi"]] = update.limit_bounds
        row[inputs["lb"]], row[inputs["ub"]] = update.torque_lower, update.torque_upper
        weights = inputs["lambda"]
        stops = problem.joint_stops

        def evaluate(x, lam):
            if stops is not None and not stops.inside(update.kernel_rows(x)[:, :n]):
                return None  # the stops' moment is not in the kernel: the generic SQP has it
            row[:size] = x  # the input row starts with the decision vector
            row[weights] = 0.0 if lam is None else lam
            return kernel.evaluate()

        return sqp.solve_condensed(evaluate, guess, multipliers, self.tolerance,
                                   self.max_iterations)


def _infeasible(result) -> bool:
    """Whether the solver reported the constraints infeasible (SNOPT 11-16, IPOPT's infeasible
    problem), as opposed to failing to converge."""
    try:
        return result.get_solution_result() == SolutionResult.kInfeasibleConstraints
    except Exception:  # a fake solver in tests may give none
        return False


def _solver_code(result) -> float:
    """The solver's own status number: SNOPT's info code or IPOPT's status."""
    try:
        details = result.get_solver_details()
    except Exception:  # a fake solver in tests may give none
        return math.nan
    for name in ("info", "status"):
        if hasattr(details, name):
            return float(getattr(details, name))
    return math.nan
