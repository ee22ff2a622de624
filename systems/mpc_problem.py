"""The condensed optimal-control problem of thesis ch. 3, apart from any Drake system.

Every ``dt`` the controller solves, over a window of ``k = window_steps`` steps,

    minimise   sum_{y=1..k} sum_i  W1_i (qd_i - q_yi)^2 + W2_i (vd_i - v_yi)^2 + W3_i tau_{y-1,i}^2
    subject to q_{y+1} = q_y + dt v_y + dt^2/2 a_y,   v_{y+1} = v_y + dt a_y        (eq 3.8)
               M(q_y) a_y + bias(q_y, v_y) + gravity(q_y) = tau_y + sum_p J_p(q_y)^T F_{p,y}
               q_lower <= q_y <= q_upper (y = 1..k),   tau_lower <= tau_y <= tau_upper
               (q_0, v_0) = the measured state

with ``tau_y`` one torque held over the window (``torque_mode="constant"``, the thesis's eq 3.5) or
one per step (``"per_step"``). The thesis's objective J_y carries a running sum J_{y-1}; it is read
as the plain sum (docs/formulation.md, "The optimal-control problem").

Transcription. The Taylor steps are linear, so the predicted states are linear maps of the
measured state and the accelerations, ``q_y = q_0 + y dt v_0 + S_y a`` and ``v_y = v_0 + R_y a``,
and are substituted: the decision variables are the accelerations ``a_0 .. a_{k-1}`` and the
torques, the joint limits one linear constraint, the angle and speed costs one quadratic, and the
dynamics ``M a + h - J^T F - tau = 0`` (no inverse of M) one nonlinear constraint over all steps.
Its residual is the plant's own recursion (``limb_mpc.systems.dynamics``) run by a generated,
compiled evaluator (``limb_mpc.systems.kernels``) with an exact Jacobian, so the controller's model
and its gradients come from the same equations as the plant, for any DH arm, and the solver
crosses into Python once per evaluation whatever the window. This is the same optimisation as the
thesis's single-shooting form (which eliminates ``a`` too, through ``a = M^-1 (tau - h + J^T F)``),
but the dynamics stay constraints, which keeps long windows well conditioned.

:class:`MpcProblem` is built once for an arm, the settings and the modelled disturbances. Each
update loads its data with :meth:`MpcProblem.load` (the measured and desired states, the modelled
forces, the observer's estimate), which changes only bounds, the cost's coefficients and the
residual's parameters, and solves from a guess with :meth:`MpcProblem.solve`. :meth:`MpcProblem.description` hands
any other solver the same problem as matrices and one residual call (:class:`ProblemDescription`),
so that nobody writes the cost or the limits again.

What the model knows of each disturbance kind (docs/formulation.md, "What each kind of
disturbance gives the model"): ``unknown`` never enters; ``measured`` enters with its current
value held over the window; ``known`` enters with its true future value at every predicted step,
either its mean over the step (``known_force_sampling="mean"``, the default) or its value at the
step's start (``"point"``). A 10 Hz sinusoid sampled every 0.05 s is zero at every step start when
its phase is zero (thesis Case 2), so ``"point"`` previews nothing there while ``"mean"`` previews
the average push over each step (which is also zero over a whole period: see
systems.disturbances).
"""

import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import (
    IpoptSolver,
    MathematicalProgram,
    SnoptSolver,
    SolutionResult,
    SolverOptions,
)

from limb_mpc.systems import condensed_step, dynamics, kernels, sqp
from limb_mpc.systems.arm_parameters import ArmParameters
from limb_mpc.systems.disturbances import Disturbance, force_vector, mean_force_vector
from limb_mpc.systems.joint_stops import (JointStops, passive_moment, passive_moment_curvature,
                                          passive_moment_derivatives)
from limb_mpc.systems.mpc_settings import MpcSettings
from limb_mpc.systems.strength import Strength

__all__ = ["MpcProblem", "ProblemDescription", "ProgramLayout", "SolveOutcome"]

# The largest window (k n accelerations) whose SQP iteration is generated as one kernel
# (systems.condensed_step). Its code grows with the window and the arm (each step's residual
# derivatives): on the thesis arm at k = 10 (30) it builds in ~18 s and runs in ~35 us; on the
# 7-joint arm at k = 5 (35) it takes ~90 s to build and ~0.6 ms a call, no less than the
# generic iteration's own kernel calls (docs/formulation.md, "The SQP path").
CONDENSED_KERNEL_MAX_ACCELERATIONS = 30


@dataclass
class ProgramLayout:
    """The positions of the decision variables in the problem's decision vector: the
    accelerations over each step and the torques. The predicted states are not variables: they
    follow linearly from the measured state and the accelerations
    (:meth:`MpcProblem.predicted_states`)."""

    a: list[np.ndarray]  # accelerations over steps 0..k-1, n each
    tau: list[np.ndarray]  # one torque (constant mode) or one per step (per_step mode)


@dataclass
class ProblemDescription:
    """The loaded problem over the decision vector ``x`` (:class:`ProgramLayout`) as plain arrays:

        minimise   1/2 x^T cost_hessian x + cost_linear^T x + cost_constant
        subject to residual(x) = 0,
                   limit_lower <= limit_matrix x <= limit_upper      (the predicted angles)
                   variable_lower <= x <= variable_upper             (the torque limits)

    The predicted states are ``q_y = q_0 + y dt v_0 + angle_map[y] x`` and
    ``v_y = v_0 + speed_map[y] x``, y = 0..k (eq 3.8), so ``limit_matrix`` is ``angle_map[1:]``
    stacked. ``cost_hessian``, the maps and ``limit_matrix`` never change; the rest follow each
    :meth:`MpcProblem.load`. ``residual(x)`` returns the dynamics residual (k n,) and its exact
    Jacobian (k n, len(x)) from one kernel call; it reads the problem's loaded data, so it
    describes the last load."""

    layout: ProgramLayout
    angle_map: np.ndarray  # (k + 1, n, len(x))
    speed_map: np.ndarray  # (k + 1, n, len(x))
    cost_hessian: np.ndarray
    cost_linear: np.ndarray
    cost_constant: float
    limit_matrix: np.ndarray
    limit_lower: np.ndarray
    limit_upper: np.ndarray
    variable_lower: np.ndarray
    variable_upper: np.ndarray
    residual: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    # What the residual holds of the loaded update, for a solver that writes the residual
    # itself from kernels.dynamics_residual: the modelled forces (m, k, 3) at the points of
    # MpcProblem.measured + known, and the observer's torque beyond them (n), held over the
    # window: r_y = dynamics_residual(q_y, v_y, a_y, forces[:, y]) - tau_y - torque_offset.
    forces: np.ndarray
    torque_offset: np.ndarray
    tolerance: float
    max_iterations: int


@dataclass
class SolveOutcome:
    """One solve of the loaded problem from one guess."""

    success: bool
    # The first torque of the solution clipped to the torque limits (None if not solved).
    torque: np.ndarray | None
    solution: np.ndarray | None  # the decision vector (None if not solved)
    objective: float  # the optimal cost (NaN if not solved)
    iterations: float  # the solver's iterations where it reports them (NaN otherwise)
    solver_code: float  # the solver's own status: SNOPT's info code, IPOPT's status
    solve_time: float  # wall-clock seconds in the solver
    infeasible: bool  # the solver reported the constraints infeasible
    relaxed: bool  # solved without the joint-angle limits
    # The SQP's multipliers of the dynamics rows at the solution (k n), where its one-kernel
    # iteration solved it (None otherwise): the next update's warm start with the solution.
    multipliers: np.ndarray | None = None


class MpcProblem:
    """The condensed problem for one arm, built once; loaded and solved at every update.

    ``model`` is the controller's arm, ``settings`` (validated here) its window, weights, torque
    mode, solver and tolerance, ``measured`` and ``known`` the disturbances its model holds.
    ``solver`` may be any object with ``Solve(prog, initial_guess, options)``, to inject faults
    in tests; by default SNOPT, IPOPT or the SQP of ``limb_mpc.systems.sqp`` (the cost's exact
    Hessian plus the residual's :meth:`curvature`, a QP in the torques alone; docs/formulation.md,
    "The SQP path") as ``settings.solver`` says. ``residual_evaluator`` is
    the model's residual kernel for the measured then known disturbances (``build_diagram``
    compiles it with ``kernels.compile_for``); without one, it is had from
    ``kernels.residual_evaluator``. ``joint_stops`` are the body's joint stops as the model
    knows them (systems.joint_stops; None: none): their passive moment enters the residual at
    every predicted step with its exact derivatives, and the rollout guesses.
    :meth:`set_torque_limits` replaces the torque box of an update (today's strength of tiring
    muscles). With ``strength`` (systems.strength) every predicted torque is bounded by the
    surfaces at its predicted state too, ``c- L(q_y, v_y) <= tau_y <= c+ U(q_y, v_y)``
    (``strength_constraint``, exact gradients through the Taylor maps), with the capacities
    ``c`` of :meth:`set_strength_capacity` (1 by default). ``condensed_kernel`` False keeps
    the SQP on its generic iteration where the whole iteration could be one kernel
    (:meth:`_condensed_kernel`; benchmarks and tests compare the two).

    The Drake program (``prog``) has the decision variables of :class:`ProgramLayout`
    (``layout``); its one linear constraint is the joint-angle limits, whose bounds follow the
    measured state; ``dynamics_constraint`` is the binding of the dynamics residual; the costs
    are the angle-and-speed quadratic and the torque penalty.
    """

    def __init__(self, model: ArmParameters, settings: MpcSettings | None = None,
                 measured: Sequence[Disturbance] = (), known: Sequence[Disturbance] = (),
                 solver=None, residual_evaluator: kernels.ResidualEvaluator | None = None,
                 joint_stops: JointStops | None = None, strength: Strength | None = None,
                 condensed_kernel: bool = True):
        settings = settings or MpcSettings()
        self.model, self.settings = model, settings
        self.joint_stops = joint_stops
        self.strength = strength
        n = model.num_joints
        settings.validate(n)
        for group, disturbances in (("measured", measured), ("known", known)):
            for i, disturbance in enumerate(disturbances):
                disturbance.validate(model, where=f"{group}[{i}]")
        self.measured = list(measured)
        self.known = list(known)
        self.n = n
        self.k = int(settings.window_steps)
        self.dt = float(settings.dt)
        self._w1 = settings.per_joint("w1", n)
        self._w2 = settings.per_joint("w2", n)
        self._w3 = settings.per_joint("w3", n)
        self._given_residual_evaluator = residual_evaluator
        self._build_program()
        own_solver = solver is None
        if solver is None:
            solver = (SnoptSolver() if settings.solver == "snopt"
                      else IpoptSolver() if settings.solver == "ipopt"
                      else sqp.ProgramSolver(self.prog, self.residual, curvature=self.curvature,
                                             dependent=np.concatenate(self.layout.a),
                                             tolerance=settings.tolerance,
                                             max_iterations=settings.max_iterations,
                                             consistent=self.consistent))
        self._solver = solver
        self.solver_options = self._solver_options()
        # The SQP's verdict that the limits are infeasible is the linearisation's at its guess
        # (systems.sqp), SNOPT's and IPOPT's their own infeasibility phases': the retry policy
        # (systems.mpc_policy) hears the SQP out from a second guess before relaxing.
        self.infeasible_whatever_the_guess = settings.solver != "sqp"
        self._condensed = self._condensed_kernel() if own_solver and condensed_kernel else None
        # The multipliers of the solve in progress (the kernel's iteration gives them), and the
        # shifted guess made with multipliers shifted alike (:meth:`shifted_guess`): both live
        # for one update only, the caller (the controller's Context) keeps them between.
        self._solved_multipliers: np.ndarray | None = None
        self._warm: tuple[np.ndarray, np.ndarray] | None = None

    # ----------------------------------------------------------------------------- program
    def _build_program(self) -> None:
        """The program over ``[a_0 .. a_{k-1}, tau]``, built once.

        The Taylor steps (eq 3.8) are linear, so the predicted states are linear maps of the
        measured state and the accelerations, q_y = q_0 + y dt v_0 + S_y a and
        v_y = v_0 + R_y a (``_taylor_maps``), and are substituted rather than kept as variables:
        the joint limits become linear inequalities on a, the angle and speed costs one quadratic
        cost in a, and only the dynamics remain nonlinear (``_add_dynamics_constraint``). The
        measured state, the modelled forces and the desired state change the bounds, the cost's
        coefficients and the residual's parameters at each update; the structure never changes.
        """
        n, k, model = self.n, self.k, self.model
        prog = MathematicalProgram()
        a = [prog.NewContinuousVariables(n, f"a{y}") for y in range(k)]
        tau_count = 1 if self.settings.torque_mode == "constant" else k
        tau = [prog.NewContinuousVariables(n, f"tau{y}") for y in range(tau_count)]
        where = prog.FindDecisionVariableIndices
        self.layout = ProgramLayout([np.array(where(x)) for x in a],
                                    [np.array(where(x)) for x in tau])
        accelerations = np.concatenate(a)
        self._angle_map, self._speed_map = _taylor_maps(n, k, self.dt)
        # The loaded update: measured q_0, v_0, the modelled forces (m, k, 3) and the observer's
        # external torque beyond them.
        self.q0, self.v0 = np.zeros(n), np.zeros(n)
        self._estimate = np.zeros(n)
        modelled = self.measured + self.known
        self.forces = np.zeros((len(modelled), k, 3))
        self._forces = np.zeros((k, len(modelled), 3))  # by step, as the residual reads them
        self._state_linear, self._state_constant = np.zeros(k * n), 0.0
        # y dt for y = 0..k, and the joint limits of every predicted step y = 1..k: what each
        # load's drift q_0 + y dt v_0 and limit bounds are made of.
        self._step_times = self.dt * np.arange(k + 1)[:, None]
        self._drift = np.zeros(k * n)  # q_y at a = 0, y = 1..k
        self._angle_limits = np.tile(model.q_lower, k), np.tile(model.q_upper, k)

        # q_lower <= q_y <= q_upper for y = 1..k, bounds shifted by q_0 + y dt v_0 each update.
        self._limit_matrix = np.vstack(self._angle_map[1:])
        self._limits = prog.AddLinearConstraint(
            self._limit_matrix, np.full(k * n, -np.inf), np.full(k * n, np.inf), accelerations)
        self._add_dynamics_constraint(prog, accelerations, tau, modelled)
        self._torque_bounds = [prog.AddBoundingBoxConstraint(model.tau_lower, model.tau_upper,
                                                             torque) for torque in tau]
        self._torque_box = (np.array(model.tau_lower, float), np.array(model.tau_upper, float))
        self._qd, self._vd = np.zeros(n), np.zeros(n)
        self.strength_constraint = (self._add_strength_constraint(prog, accelerations, tau)
                                    if self.strength is not None else None)

        # sum_y W1 |qd - q_y|^2 + W2 |vd - v_y|^2 as one quadratic in a: its Hessian is fixed,
        # its linear and constant terms follow the measured and desired states.
        S, R = np.vstack(self._angle_map[1:]), np.vstack(self._speed_map[1:])
        W1, W2 = np.tile(self._w1, k), np.tile(self._w2, k)
        self._stacked_maps = S, R, W1, W2  # each load's linear cost term uses them
        self._state_cost_hessian = 2 * (S.T @ (W1[:, None] * S) + R.T @ (W2[:, None] * R))
        self._state_cost = prog.AddQuadraticCost(self._state_cost_hessian, np.zeros(k * n), 0.0,
                                                 accelerations, is_convex=True)
        # The torque applied over step y-1 is penalised at every y = 1..k (in constant mode the
        # one torque k times, as in the thesis's sum).
        self._torque_weight = np.diag(self._w3) * (k if tau_count == 1 else 1)
        for torque in tau:
            prog.AddQuadraticErrorCost(self._torque_weight, np.zeros(n), torque)
        # Conditioning: the solvers work on a / (2 / dt), so that the accelerations of a reach
        # (tens of rad/s^2 at dt = 0.05 s) are of order one like the torques. Unscaled, the
        # thesis cases' closed loops at the 1e-6 tolerance are up to 8e-5 rad away from the
        # same loops solved to 1e-10, and the resting arm's limit cycle 6e-4 rad wide; scaled,
        # within 4e-5 rad, and 1.3e-5 rad.
        for variable in accelerations:
            prog.SetVariableScaling(variable, 2.0 / self.dt)
        if tau_count > 1:
            # One torque per step: SNOPT needs 138 evaluations a solve on the thesis arm at
            # k = 10 with the torques unscaled, 73 with them seen as tau / 10 (3, 30 and 100
            # do less well); the one held torque of constant mode is not helped.
            for torque in tau:
                for variable in torque:
                    prog.SetVariableScaling(variable, 10.0)
        self._prog, self._size = prog, prog.num_vars()
        self._program_stale = False
        self._condensed = None

    @property
    def prog(self) -> MathematicalProgram:
        """The Drake program, holding the last :meth:`load`'s data."""
        if self._program_stale:
            self._write_program()
        return self._prog

    def _add_dynamics_constraint(self, prog, accelerations, tau, modelled) -> None:
        """``M(q_y) a_y + h(q_y, v_y) - sum_p J_p^T F_p,y - tau_y = 0`` for every step y as one
        constraint binding over ``[a, tau]`` (:meth:`residual`), evaluated by ``systems.kernels``
        (compiled where a C compiler is found) with its exact Jacobian. One binding keeps the
        solver's crossings into Python to one per evaluation.
        """
        n, k = self.n, self.k
        links = tuple(d.link for d in modelled)
        points = tuple(tuple(float(x) for x in d.local_point(self.model)) for d in modelled)
        evaluator = self._given_residual_evaluator or kernels.residual_evaluator(
            self.model, links, points, backend=self.settings.residual_evaluator)
        if (evaluator.links, evaluator.points) != (links, points):
            raise ValueError(f"residual_evaluator: must model the forces at {list(points)} of "
                             f"links {list(links)}, got {list(evaluator.points)} of links "
                             f"{list(evaluator.links)}")
        self.residual_evaluator = evaluator
        # The SQP's curvature kernel, where the residual's is compiled (the differences of the
        # residual's Jacobian otherwise): one exact row per step where the differences take
        # 2 n + 1 rows of the Jacobian (on the 7-joint arm at k = 5, 0.13 ms for 0.54 ms).
        self.curvature_evaluator = None
        if self.settings.solver == "sqp" and evaluator.backend == "compiled":
            curvature = kernels.ResidualCurvatureEvaluator(self.model, links, points)
            self.curvature_evaluator = curvature if curvature.backend == "compiled" else None
        variables = np.concatenate([accelerations, *tau])
        size = len(variables)
        self._tau_of_step = np.array([min(y, len(tau) - 1) for y in range(k)])
        # Per-step coefficients of the maps: S_y = kron(angle_weights[y], I), likewise R_y.
        self._angle_weights = self._angle_map[:k, :, ::n][:, 0, :]  # (k, k)
        self._speed_weights = self._speed_map[:k, :, ::n][:, 0, :]
        self._jacobian_template = np.zeros((k * n, size))
        tau_columns = (k * n + n * self._tau_of_step[:, None] + np.arange(n)[None, :]).ravel()
        self._jacobian_template[np.arange(k * n), tau_columns] = -1.0
        self._steps = np.zeros((k, self.residual_evaluator.width))
        # What the kernel's rows hold of the loaded update alone (load writes it): the drift
        # q_0 + y dt v_0 of the angles; the forces' columns of _steps are written there too.
        self._angle_drift = np.zeros((k, n))
        identity = np.eye(size)

        def constraint(x):
            if x.dtype != object:
                return self._residual(x, False)[0]
            values, gradient = ExtractValue(x).ravel(), ExtractGradient(x)
            r, jacobian = self._residual(values, True)
            # The solvers seed the binding's variables with the identity: skip that product.
            if gradient.shape != identity.shape or not np.array_equal(gradient, identity):
                jacobian = jacobian @ gradient
            return InitializeAutoDiff(r, jacobian).ravel()

        binding = prog.AddConstraint(constraint, np.zeros(k * n), np.zeros(k * n), variables,
                                     description="dynamics_residual")
        pattern = [(y * n + i, j * n + c) for y in range(k) for i in range(n)
                   for j in range(y + 1) for c in range(n)]
        pattern += [(row, int(column)) for row, column in enumerate(tau_columns)]
        binding.evaluator().SetGradientSparsityPattern(pattern)
        self.dynamics_constraint = binding

    def _add_strength_constraint(self, prog, accelerations, tau):
        """``tau_y - c+ U(q_y, v_y) <= 0`` and ``c- L(q_y, v_y) - tau_y <= 0`` for every step
        y, one binding over ``[a, tau]``; the Jacobian is chained through the Taylor maps as the
        residual's is."""
        n, k = self.n, self.k
        self._capacity = np.ones(2 * n)
        variables = np.concatenate([accelerations, *tau])
        size = len(variables)
        identity = np.eye(size)
        tau_columns = (k * n + n * self._tau_of_step[:, None] + np.arange(n)[None, :]).ravel()
        rows = np.arange(k * n)
        template = np.zeros((2 * k * n, size))
        template[rows, tau_columns] = 1.0
        template[k * n + rows, tau_columns] = -1.0

        def evaluate(values, jacobian_wanted):
            a = values[:k * n]
            q = self.q0 + self.dt * np.arange(k)[:, None] * self.v0 + self._angle_map[:k] @ a
            v = self.v0 + self._speed_map[:k] @ a
            lower, dl_dq, dl_dv, upper, du_dq, du_dv = self.strength.limits_derivatives(q, v)
            torque = values[k * n:].reshape(-1, n)[self._tau_of_step]
            low, high = self._capacity[n:], self._capacity[:n]
            g = np.concatenate([(torque - high * upper).ravel(),
                                (low * lower - torque).ravel()])
            if not jacobian_wanted:
                return g, None
            jacobian = template.copy()
            for block, d_q, d_v, scale in ((0, du_dq, du_dv, -high), (1, dl_dq, dl_dv, low)):
                # d g_y,i / d a_j,c = scale_i (dX/dq_i S_yj + dX/dv_i R_yj) for c = i.
                chained = (self._angle_weights[:, None, :] * (scale * d_q)[:, :, None]
                           + self._speed_weights[:, None, :] * (scale * d_v)[:, :, None])
                dense = np.zeros((k, n, k, n))
                joints = np.arange(n)
                dense[:, joints, :, joints] = chained.transpose(1, 0, 2)
                jacobian[block * k * n:(block + 1) * k * n, :k * n] = dense.reshape(k * n, k * n)
            return g, jacobian

        def constraint(x):
            if x.dtype != object:
                return evaluate(x, False)[0]
            values, gradient = ExtractValue(x).ravel(), ExtractGradient(x)
            g, jacobian = evaluate(values, True)
            if gradient.shape != identity.shape or not np.array_equal(gradient, identity):
                jacobian = jacobian @ gradient
            return InitializeAutoDiff(g, jacobian).ravel()

        return prog.AddConstraint(constraint, np.full(2 * k * n, -np.inf),
                                  np.zeros(2 * k * n), variables, description="strength")

    def set_strength_capacity(self, capacity) -> None:
        """The residual capacity (2n: positive-torque pools, then negative) that scales the
        strength surfaces from now on."""
        self._capacity = np.asarray(capacity, float).copy()

    def kernel_rows(self, values) -> np.ndarray:
        """The kernel's rows ``[q_y, v_y, a_y, F_y]``, y = 0..k-1 (k, width), of a decision
        vector at the loaded update (a buffer reused by the next call)."""
        n, k, steps = self.n, self.k, self._steps
        a = values[:k * n]
        steps[:, :n] = self._angle_drift + (self._angle_map[:k] @ a)
        steps[:, n:2 * n] = self.v0 + self._speed_map[:k] @ a
        steps[:, 2 * n:3 * n] = a.reshape(k, n)
        return steps

    def _residual(self, values, jacobian_wanted):
        """The residual at every step from one kernel call, its Jacobian chained through the
        Taylor maps: block (y, j) is dr_y/dq S_yj + dr_y/dv R_yj, plus dr_y/da on the diagonal,
        so it is block lower triangular."""
        n, k = self.n, self.k
        steps = self.kernel_rows(values)
        r, blocks = self.residual_evaluator.evaluate(steps)
        stops = self.joint_stops
        if stops is not None and not stops.inside(steps[:, :n]):
            # The stops' moment is a generalised force on the arm: r = ... - P(q_y, v_y).
            moment, by_angle, by_speed = passive_moment_derivatives(
                stops, steps[:, :n], steps[:, n:2 * n])
            joints = np.arange(n)
            r, blocks = r - moment, blocks.copy()
            blocks[:, joints, joints] -= by_angle
            blocks[:, joints, n + joints] -= by_speed
        r = (r - values[k * n:].reshape(-1, n)[self._tau_of_step] - self._estimate).ravel()
        if not jacobian_wanted:
            return r, None
        by_angle, by_speed = blocks[:, :, :n], blocks[:, :, n:2 * n]
        chained = (self._angle_weights[:, None, :, None] * by_angle[:, :, None, :]
                   + self._speed_weights[:, None, :, None] * by_speed[:, :, None, :])  # (k,n,k,n)
        diagonal = np.arange(k)
        chained[diagonal, :, diagonal, :] += blocks[:, :, 2 * n:3 * n]
        jacobian = self._jacobian_template.copy()
        jacobian[:, :k * n] = chained.reshape(k * n, k * n)
        return r, jacobian

    def consistent(self, x) -> np.ndarray:
        """The decision vector with ``x``'s torques whose accelerations satisfy the dynamics at
        the loaded update: the model's rollout of those torques from the measured state, step
        by step (r_y is linear in a_y once the earlier steps fix q_y and v_y, so one solve with
        its block dr_y/da_y = M(q_y) zeroes it to round-off), k residual evaluations."""
        x = np.array(x, dtype=float)
        n = self.n
        for y in range(self.k):
            r, jacobian = self._residual(x, True)
            rows = slice(y * n, (y + 1) * n)
            x[rows] -= np.linalg.solve(jacobian[rows, rows], r[rows])
        return x

    def residual(self, x) -> tuple[np.ndarray, np.ndarray]:
        """The dynamics residual (k n,) at the decision vector ``x`` of the loaded update and
        its exact Jacobian (k n, len(x)), from one kernel call."""
        return self._residual(np.asarray(x, dtype=float), True)

    def curvature(self, x, multipliers) -> np.ndarray:
        """The Hessian of ``multipliers^T r`` at the decision vector ``x`` of the loaded update,
        ``sum_y (d z_y/dx)^T [sum_i lambda_yi d^2 r_yi/dz^2] (d z_y/dx)``, for the SQP's
        exact-Hessian steps.

        r_y depends on x only through z_y = [q_y, v_y, a_y], an affine map of a (the Taylor
        maps S_y = kron(s_y, I), R_y = kron(r_y, I), and a_y = kron(e_y, I); the torques enter
        linearly and add no curvature), and is linear in a_y, so its Hessian W_y in z_y has no
        a-a block. W_y comes from the compiled curvature kernel
        (:class:`~limb_mpc.systems.kernels.ResidualCurvatureEvaluator`, exact, one row per
        step) where the residual kernel is compiled, else from forward differences of the
        residual kernel's exact Jacobian (:meth:`_curvature_by_differences`). The chain through
        the maps is C^T blockdiag(W_y) C with C the maps stacked, (3 n k, k n), two products."""
        n, k = self.n, self.k
        size = len(x)
        if not hasattr(self, "_curvature_maps"):
            coefficients = np.zeros((k, 3, k))  # s_y, r_y, e_y
            coefficients[:, 0] = self._angle_map[:k, 0, ::n]
            coefficients[:, 1] = self._speed_map[:k, 0, ::n]
            coefficients[:, 2] = np.eye(k)
            # d z_y / d a = kron(c_y, I) for the rows c_y = s_y, r_y, e_y: (k, 3 n, k n).
            self._curvature_maps = np.einsum("ycj,ab->ycajb", coefficients,
                                             np.eye(n)).reshape(k, 3 * n, k * n)
        maps = self._curvature_maps
        rows = self.kernel_rows(np.asarray(x, dtype=float))
        weights = np.asarray(multipliers).reshape(k, n)
        hessian = (self._curvature_by_differences(rows, weights)
                   if self.curvature_evaluator is None
                   else self.curvature_evaluator.evaluate(rows, weights))
        stops = self.joint_stops
        if stops is not None and not stops.inside(rows[:, :n]):
            # r_y holds -P(q_y, v_y), each joint's own: -lambda_yi times its second
            # derivatives (the kernels hold the arm's terms alone). Stiff past a stop, without
            # them the steps there crawl (hold_fatigue's arm giving way: 500 iterations).
            by_angle, across = passive_moment_curvature(stops, rows[:, :n], rows[:, n:2 * n])
            hessian = hessian.copy()
            joints = np.arange(n)
            hessian[:, joints, joints] -= weights * by_angle
            hessian[:, joints, n + joints] -= weights * across
            hessian[:, n + joints, joints] -= weights * across
        result = np.zeros((size, size))
        result[:k * n, :k * n] = maps.reshape(3 * n * k, k * n).T @ (
            hessian @ maps).reshape(3 * n * k, k * n)
        return result

    def _curvature_by_differences(self, rows, weights) -> np.ndarray:
        """W_y (k, 3 n, 3 n) at the kernel rows: the q and v columns are forward differences of
        the residual kernel's exact Jacobian (all 2 n k perturbed rows in one kernel call, a
        relative error of ~1e-6, ample for a step), the a-q and a-v blocks their transposes."""
        n, k = self.n, self.k
        width = 3 * n
        if not hasattr(self, "_curvature_batch"):
            self._curvature_batch = np.zeros((k * (2 * n + 1), self.residual_evaluator.width))
        batch = self._curvature_batch
        perturbed = np.arange(2 * n)
        step = 1e-6 * np.maximum(1.0, np.abs(rows[:, :2 * n]))  # (k, 2n)
        batch[:k] = rows
        shifted = np.repeat(rows[:, None, :], 2 * n, axis=1)  # (k, 2n, width of a row)
        shifted[:, perturbed, perturbed] += step
        batch[k:] = shifted.reshape(k * 2 * n, -1)
        _, jacobians = self.residual_evaluator.evaluate(batch)
        # lambda_y^T J_y over z_y: (k, width) at the rows, (k, 2n, width) at the shifts.
        at_rows = np.einsum("yi,yiw->yw", weights, jacobians[:k, :, :width])
        at_shifts = np.einsum("yi,yjiw->yjw", weights,
                              jacobians[k:, :, :width].reshape(k, 2 * n, n, width))
        columns = (at_shifts - at_rows[:, None, :]) / step[:, :, None]  # (k, 2n, width)
        hessian = np.zeros((k, width, width))
        hessian[:, :, :2 * n] = columns.transpose(0, 2, 1)
        hessian[:, :2 * n, 2 * n:] = hessian[:, 2 * n:, :2 * n].transpose(0, 2, 1)
        hessian[:, :2 * n, :2 * n] = 0.5 * (hessian[:, :2 * n, :2 * n]
                                            + hessian[:, :2 * n, :2 * n].transpose(0, 2, 1))
        return hessian  # the a-a block stays zero: r_y is linear in a_y

    def _solver_options(self) -> SolverOptions:
        options = SolverOptions()
        tol, cap = self.settings.tolerance, int(self.settings.max_iterations)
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

    # ----------------------------------------------------------------------------- an update
    def modelled_forces(self, t: float, measured_values=()) -> np.ndarray:
        """(num modelled points, k, 3): what the model assumes of each disturbance per step of
        the window starting at ``t``; ``measured_values`` (3 per measured disturbance) are the
        measured ones' current force vectors."""
        k, dt = self.k, self.dt
        result = np.zeros((len(self.measured) + len(self.known), k, 3))
        if self.measured:
            result[:len(self.measured)] = np.asarray(measured_values).reshape(-1, 1, 3)
        mean = self.settings.known_force_sampling == "mean"
        for p, disturbance in enumerate(self.known, start=len(self.measured)):
            for y in range(k):
                t0 = t + y * dt
                result[p, y] = (mean_force_vector(disturbance, t0, t0 + dt) if mean
                                else force_vector(disturbance, t0))
        return result

    def load(self, q0, v0, qd, vd, forces, disturbance_estimate=None) -> None:
        """Load one update: the measured state ``q0``, ``v0``, the desired state ``qd``, ``vd``,
        the modelled forces (m, k, 3, see :meth:`modelled_forces`) and the observer's estimate
        of the external joint torque (n), or None without an observer. The model holds the
        estimate over the window less what it already holds of the pushes now (their J^T F at
        the measured posture, the first step's forces), so that a measured or known push is not
        counted twice."""
        n, k = self.n, self.k
        self.q0[:], self.v0[:] = q0, v0
        self._qd[:], self._vd[:] = qd, vd
        self.forces[:] = forces
        self._forces[:] = np.asarray(forces).transpose(1, 0, 2)
        drift = self.q0 + self._step_times * self.v0  # q_y at a = 0, y = 0..k
        self._angle_drift[:] = drift[:k]
        self._drift = drift[1:].ravel()
        self._steps[:, 3 * n:] = self._forces.reshape(k, -1)
        if disturbance_estimate is None:
            self._estimate[:] = 0.0
        else:
            estimate = np.asarray(disturbance_estimate, dtype=float)
            modelled = self.measured + self.known
            if modelled:
                now = [dynamics.PointForce(d.link, d.local_point(self.model), self.forces[p, 0])
                       for p, d in enumerate(modelled)]
                estimate = estimate - dynamics.generalized_force(self.model, self.q0, now)
            self._estimate[:] = estimate
        if self._condensed is None:
            self._write_program()
        else:  # the kernel reads the arrays above; the program is written when it is read
            self._program_stale = True

    def _write_program(self) -> None:
        """The loaded update's limit bounds and cost coefficients into the Drake program."""
        n, k, drift, vd = self.n, self.k, self._drift, self._vd
        self._program_stale = False
        self._set_limit_bounds()
        # sum_y (S_y a + c_y - qd)^T W1 (...) + (R_y a + v0 - vd)^T W2 (...) with c_y = drift_y
        S, R, W1, W2 = self._stacked_maps
        angle_offset = (drift.reshape(k, n) - self._qd).ravel()
        speed_offset = np.broadcast_to(self.v0 - vd, (k, n)).ravel()
        linear = 2 * (S.T @ (W1 * angle_offset) + R.T @ (W2 * speed_offset))
        constant = float(angle_offset @ (W1 * angle_offset) + speed_offset @ (W2 * speed_offset))
        self._state_linear, self._state_constant = linear, constant
        self._state_cost.evaluator().UpdateCoefficients(self._state_cost_hessian, linear,
                                                        constant)

    def _limit_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """q_lower <= q_0 + y dt v_0 + S_y a <= q_upper, y = 1..k, as bounds on S a."""
        lower, upper = self._angle_limits
        return lower - self._drift, upper - self._drift

    def _set_limit_bounds(self) -> None:
        self._limits.evaluator().set_bounds(*self._limit_bounds())

    def solve(self, guess: np.ndarray, relax_limits: bool = False) -> SolveOutcome:
        """Solve the loaded problem from ``guess`` (a decision vector); with ``relax_limits``,
        without the joint-angle limits (the torque limits stay), which are back afterwards."""
        start = time.perf_counter()
        self._solved_multipliers = None
        if self._condensed_applies():
            result = self._solve_condensed(guess, relax_limits)
        else:
            result = self._solve_program(guess, relax_limits)
        solve_time = time.perf_counter() - start
        code = _solver_code(result)
        # SNOPT and IPOPT do not report their iterations through Drake.
        iterations = float(getattr(result, "iterations", math.nan))
        solution = result.GetSolution() if result.is_success() else np.zeros(0)
        if len(solution) == self._size and np.all(np.isfinite(solution)):
            # np.clip's values, without its dispatch (a tenth of a fast update).
            torque = np.minimum(np.maximum(solution[self.layout.tau[0]], self.model.tau_lower),
                                self.model.tau_upper)
            return SolveOutcome(True, torque, solution, result.get_optimal_cost(), iterations,
                                code, solve_time, False, relax_limits, self._solved_multipliers)
        return SolveOutcome(False, None, None, math.nan, iterations, code, solve_time,
                            _infeasible(result), relax_limits)

    def _solve_program(self, guess: np.ndarray, relax_limits: bool, **options):
        """The solver on the Drake program, its angle limits lifted for the solve with
        ``relax_limits``."""
        prog = self.prog
        if relax_limits:
            self._limits.evaluator().set_bounds(np.full(self.k * self.n, -np.inf),
                                                np.full(self.k * self.n, np.inf))
        try:
            return self._solver.Solve(prog, guess, self.solver_options, **options)
        finally:
            if relax_limits:
                self._set_limit_bounds()

    def _condensed_kernel(self) -> condensed_step.CondensedStepEvaluator | None:
        """The SQP iteration as one kernel (systems.condensed_step) where it applies: the SQP
        with one torque over the window, no strength surfaces, a compiled residual and at most
        :data:`CONDENSED_KERNEL_MAX_ACCELERATIONS` accelerations; else None."""
        settings, residual = self.settings, self.residual_evaluator
        if (settings.solver != "sqp" or settings.torque_mode != "constant"
                or self.strength is not None or residual.backend != "compiled"
                or self.k * self.n > CONDENSED_KERNEL_MAX_ACCELERATIONS):
            return None
        kernel = condensed_step.CondensedStepEvaluator(self.model, self.k, residual.links,
                                                       residual.points)
        if kernel.backend != "compiled":
            return None
        kernel.set_parameters(self.dt, self._w1, self._w2, self._w3)
        return kernel

    def _condensed_applies(self) -> bool:
        """Whether this solve runs the kernel's iteration: it calls DAQP directly, so another
        QP solver set on the SQP (benchmarks compare them) runs the generic one."""
        return self._condensed is not None and self._solver.qp.name == "daqp"

    def _solve_condensed(self, guess: np.ndarray, relax_limits: bool) -> sqp.ProgramResult:
        """``sqp.solve_condensed`` on the loaded update, the kernel's input row filled from the
        arrays this problem holds; where it hands over (joint stops reached, a QP infeasible or
        failed), the generic SQP continues from its iterate."""
        kernel, n, size = self._condensed, self.n, self._size
        row, inputs = kernel.row, kernel.inputs
        row[inputs["q0"]], row[inputs["v0"]] = self.q0, self.v0
        row[inputs["qd"]], row[inputs["vd"]] = self._qd, self._vd
        row[inputs["forces"]] = self._forces.reshape(-1)
        row[inputs["estimate"]] = self._estimate
        if relax_limits:
            row[inputs["lo"]], row[inputs["hi"]] = -np.inf, np.inf
        else:
            row[inputs["lo"]], row[inputs["hi"]] = self._limit_bounds()
        row[inputs["lb"]], row[inputs["ub"]] = self._torque_box
        weights = inputs["lambda"]
        stops = self.joint_stops

        def evaluate(x, multipliers):
            if stops is not None and not stops.inside(self.kernel_rows(x)[:, :n]):
                return None  # the stops' moment is not in the kernel: the generic SQP has it
            row[:size] = x  # the input row starts with the decision vector
            row[weights] = 0.0 if multipliers is None else multipliers
            return kernel.evaluate()

        warm = self._warm[1] if self._warm is not None and guess is self._warm[0] else None
        settings = self.settings
        outcome = sqp.solve_condensed(evaluate, guess, warm, settings.tolerance,
                                      int(settings.max_iterations))
        if isinstance(outcome, sqp.Handover):
            return self._solve_program(outcome.x, relax_limits,
                                       iterations_used=outcome.iterations)
        result, multipliers = outcome
        if result.success:
            self._solved_multipliers = multipliers
        return sqp.ProgramResult(result)

    def description(self) -> ProblemDescription:
        """The loaded problem as arrays (:class:`ProblemDescription`), the same cost, limits and
        residual the Drake program holds."""
        if self._program_stale:
            self._write_program()
        n, k, size = self.n, self.k, self._size
        hessian = np.zeros((size, size))
        hessian[:k * n, :k * n] = self._state_cost_hessian
        lower, upper = np.full(size, -np.inf), np.full(size, np.inf)
        for indices in self.layout.tau:
            # tau^T Q tau is 1/2 tau^T (2 Q) tau.
            hessian[np.ix_(indices, indices)] = 2 * self._torque_weight
            lower[indices], upper[indices] = self.model.tau_lower, self.model.tau_upper
        linear = np.zeros(size)
        linear[:k * n] = self._state_linear
        angle_map, speed_map = np.zeros((k + 1, n, size)), np.zeros((k + 1, n, size))
        angle_map[:, :, :k * n] = self._angle_map
        speed_map[:, :, :k * n] = self._speed_map
        return ProblemDescription(self.layout, angle_map, speed_map, hessian, linear,
                                  self._state_constant, angle_map[1:].reshape(k * n, size),
                                  *self._limit_bounds(), lower, upper,
                                  self.residual, self.forces.copy(), self._estimate.copy(),
                                  float(self.settings.tolerance),
                                  int(self.settings.max_iterations))

    def gravity_torque(self) -> np.ndarray:
        """The torque that holds the model still at the loaded posture, within the limits."""
        return np.clip(dynamics.gravity(self.model, self.q0), self.model.tau_lower,
                       self.model.tau_upper)

    # ----------------------------------------------------------------------------- guesses
    def set_torque_limits(self, lower, upper) -> None:
        """Bound every torque variable by ``lower <= tau <= upper`` (n each) from now on."""
        lower, upper = np.array(lower, float), np.array(upper, float)
        self._torque_box = (lower, upper)
        for binding in self._torque_bounds:
            binding.evaluator().set_bounds(lower, upper)

    def rollout_guess(self, torque, q0=None, v0=None, forces=None) -> np.ndarray:
        """An initial guess: the model's own accelerations along its Taylor rollout under a held
        ``torque`` from the loaded state (or ``q0``, ``v0``, ``forces`` as given), a joint that
        would cross a limit being stopped there (its acceleration set to undo its speed).
        Unstopped, 1 N m held on the 0.1 kg hand over 10 steps reaches ~1e86 rad and the first
        solve fails."""
        forces = self.forces if forces is None else np.asarray(forces)
        guess = np.zeros(self._size)
        q = np.array(self.q0 if q0 is None else q0, float)
        v = np.array(self.v0 if v0 is None else v0, float)
        modelled = self.measured + self.known
        points = [d.local_point(self.model) for d in modelled]
        for y in range(self.k):
            point_forces = [dynamics.PointForce(d.link, point, forces[p, y])
                            for p, (d, point) in enumerate(zip(modelled, points))]
            passive = (passive_moment(self.joint_stops, q, v)
                       if self.joint_stops is not None else None)
            a = dynamics.forward_dynamics(self.model, q, v, torque, generalized_force=passive,
                                          point_forces=point_forces)
            q_next = q + self.dt * v + 0.5 * self.dt ** 2 * a
            stopped = (q_next < self.model.q_lower) | (q_next > self.model.q_upper)
            a[stopped] = -v[stopped] / self.dt
            guess[self.layout.a[y]] = a
            q, v = q + self.dt * v + 0.5 * self.dt ** 2 * a, v + self.dt * a
        for torque_indices in self.layout.tau:
            guess[torque_indices] = torque
        return guess

    def shifted_guess(self, solution: np.ndarray, multipliers=None) -> np.ndarray:
        """The last solution moved one step earlier (the receding horizon's warm start). With
        that solution's ``multipliers`` (:attr:`SolveOutcome.multipliers`), they are shifted
        alike and warm-start the SQP's first iteration from this guess (its curvature term: the
        iteration is then Newton's, not Gauss-Newton's)."""
        guess = np.array(solution, dtype=float)
        for series in (self.layout.a, self.layout.tau):
            for y in range(len(series) - 1):
                guess[series[y]] = solution[series[y + 1]]
        self._warm = None
        if multipliers is not None and np.all(np.isfinite(multipliers)):
            by_step = np.asarray(multipliers, float).reshape(self.k, self.n)
            self._warm = (guess, np.concatenate([by_step[1:], by_step[-1:]]).reshape(-1))
        return guess

    def predicted_states(self, solution: np.ndarray, q0=None, v0=None):
        """The predicted joint angles and speeds (k + 1, n) each, steps 0..k, of a decision
        vector from the measured state (by default the loaded one)."""
        q0 = self.q0 if q0 is None else np.asarray(q0, float)
        v0 = self.v0 if v0 is None else np.asarray(v0, float)
        a = np.asarray(solution)[np.concatenate(self.layout.a)]
        steps = np.arange(self.k + 1)[:, None] * self.dt
        return (q0 + steps * v0 + self._angle_map @ a, v0 + self._speed_map @ a)


def _taylor_maps(n: int, k: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """S and R, (k + 1, n, k n) each, with q_y = q_0 + y dt v_0 + S_y a and v_y = v_0 + R_y a
    for the Taylor steps q_{y+1} = q_y + dt v_y + dt^2/2 a_y, v_{y+1} = v_y + dt a_y (eq 3.8):
    S_yj = dt^2 (y - j - 1/2) I and R_yj = dt I for j < y, else 0."""
    angle_weights = np.zeros((k + 1, k))
    speed_weights = np.zeros((k + 1, k))
    for y in range(k + 1):
        for j in range(y):
            angle_weights[y, j] = dt * dt * (y - j - 0.5)
            speed_weights[y, j] = dt
    eye = np.eye(n)
    return (np.einsum("yj,ab->yajb", angle_weights, eye).reshape(k + 1, n, k * n),
            np.einsum("yj,ab->yajb", speed_weights, eye).reshape(k + 1, n, k * n))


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
