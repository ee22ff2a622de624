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
Its residual is the plant's own recursion (``limb_mpc.systems.body.dynamics``) run by a generated,
compiled evaluator (``limb_mpc.systems.codegen.kernels``) with an exact Jacobian, so the
controller's model and its gradients come from the same equations as the plant, for any DH arm, and the solver
crosses into Python once per evaluation whatever the window. This is the same optimisation as the
thesis's single-shooting form (which eliminates ``a`` too, through ``a = M^-1 (tau - h + J^T F)``),
but the dynamics stay constraints, which keeps long windows well conditioned.

Code. :class:`MpcProblem` is built once for an arm, the settings and the modelled disturbances:
the Taylor maps, the cost's Hessian, the limit rows, the residual kernel and, for the SQP, its
curvature kernel and, where it applies, the kernel of one whole SQP iteration
(``limb_mpc.systems.control.condensed_step``). It holds nothing of an update.
:meth:`MpcProblem.describe` gives one update as a :class:`ProblemDescription`, frozen: the measured and desired states, the
modelled forces, the observer's estimate, the torque box and the strength capacity of that
update, the cost's linear terms and the limits' bounds that follow from them, and the residual,
its curvature and the guesses there. The solvers (``limb_mpc.systems.control.mpc_solvers``: SNOPT
and IPOPT through a Drake program of their own, the SQP on the arrays) take a description and solve
it. The description is the seam: the solvers import this module and this module imports no
solver, so the formulation is written once, here, and a problem shared by any number of
controllers, Contexts and runs is never changed by one of them.

What the model knows of each disturbance kind (docs/formulation.md, "What each kind of
disturbance gives the model"): ``unknown`` never enters; ``measured`` enters with its current
value held over the window; ``known`` enters with its true future value at every predicted step,
either its mean over the step (``known_force_sampling="mean"``, the default) or its value at the
step's start (``"point"``). A 10 Hz sinusoid sampled every 0.05 s is zero at every step start when
its phase is zero (thesis Case 2), so ``"point"`` previews nothing there while ``"mean"`` previews
the average push over each step (which is also zero over a whole period: see
systems.plant.disturbances).
"""

from dataclasses import dataclass, field
from functools import cached_property
from typing import Sequence

import numpy as np

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.joint_stops import (JointStops, passive_moment, passive_moment_curvature,
                                               passive_moment_derivatives)
from limb_mpc.systems.body.strength import Strength
from limb_mpc.systems.codegen import kernels
from limb_mpc.systems.control import condensed_step
from limb_mpc.systems.control.mpc_settings import MpcSettings
from limb_mpc.systems.plant.disturbances import Disturbance, force_vector, mean_force_vector

__all__ = ["MpcProblem", "ProblemDescription", "ProgramLayout"]

# The largest window (k n accelerations) whose SQP iteration is generated as one kernel
# (systems.control.condensed_step). Its code grows with the window and the arm (each step's residual
# derivatives): past this bound its build takes minutes and a call costs no less than the
# generic iteration's own kernel calls (the build and call times: docs/formulation.md, "The SQP
# path").
CONDENSED_KERNEL_MAX_ACCELERATIONS = 30


def _frozen(array) -> np.ndarray:
    """``array`` as a float array no one writes to (a copy where it is not one already)."""
    array = np.array(array, dtype=float, order="C")
    array.flags.writeable = False
    return array


@dataclass(frozen=True)
class ProgramLayout:
    """The positions of the decision variables in the problem's decision vector: the
    accelerations over each step and the torques. The predicted states are not variables: they
    follow linearly from the measured state and the accelerations
    (:meth:`ProblemDescription.predicted_states`)."""

    a: tuple[np.ndarray, ...]  # accelerations over steps 0..k-1, n each
    tau: tuple[np.ndarray, ...]  # one torque (constant mode) or one per step (per_step mode)


@dataclass(frozen=True, eq=False)
class ProblemDescription:
    """One update of an :class:`MpcProblem` over the decision vector ``x``
    (:class:`ProgramLayout`), made by :meth:`MpcProblem.describe` and never changed after:

        minimise   1/2 x^T cost_hessian x + cost_linear^T x + cost_constant
        subject to residual(x) = 0,
                   limit_lower <= limit_matrix x <= limit_upper      (the predicted angles)
                   variable_lower <= x <= variable_upper             (the torque box)
                   strength_rows(x) <= 0                             (with strength surfaces)

    The predicted states are ``q_y = q_0 + y dt v_0 + angle_map[y] x`` and
    ``v_y = v_0 + speed_map[y] x``, y = 0..k (eq 3.8), so ``limit_matrix`` is ``angle_map[1:]``
    stacked. ``cost_hessian``, the maps and ``limit_matrix`` are the problem's (the same for
    every update); the fields are this update's. ``residual(x)`` returns the dynamics residual
    (k n) and its exact Jacobian (k n, len(x)) from one kernel call.

    For a solver that writes the residual itself from ``kernels.dynamics_residual``: ``forces``
    are the modelled forces (m, k, 3) at the points of ``problem.measured + problem.known``, and
    ``torque_offset`` the observer's torque beyond them (n), held over the window:
    r_y = dynamics_residual(q_y, v_y, a_y, forces[:, y]) - tau_y - torque_offset.
    """

    problem: "MpcProblem" = field(repr=False)
    q0: np.ndarray  # the measured state (n each)
    v0: np.ndarray
    qd: np.ndarray  # the desired state (n each)
    vd: np.ndarray
    forces: np.ndarray  # (m, k, 3), MpcProblem.modelled_forces
    forces_by_step: np.ndarray  # (k, m, 3), as the kernels read them
    disturbance_estimate: np.ndarray | None  # the observer's estimate (n; None without one)
    torque_offset: np.ndarray  # that estimate less the modelled pushes' J^T F now (n)
    torque_lower: np.ndarray  # the torque box of this update (n each)
    torque_upper: np.ndarray
    strength_capacity: np.ndarray  # the scale of the strength surfaces (2n: c+, then c-)
    drift: np.ndarray  # q_0 + y dt v_0, the predicted angles at a = 0, y = 0..k: (k + 1, n)

    # ------------------------------------------------------------------ the problem's, shared
    @property
    def layout(self) -> ProgramLayout:
        return self.problem.layout

    @property
    def angle_map(self) -> np.ndarray:
        """(k + 1, n, len(x))."""
        return self.problem.angle_map

    @property
    def speed_map(self) -> np.ndarray:
        """(k + 1, n, len(x))."""
        return self.problem.speed_map

    @property
    def cost_hessian(self) -> np.ndarray:
        return self.problem.cost_hessian

    @property
    def limit_matrix(self) -> np.ndarray:
        return self.problem.limit_matrix

    @property
    def tolerance(self) -> float:
        return float(self.problem.settings.tolerance)

    @property
    def max_iterations(self) -> int:
        return int(self.problem.settings.max_iterations)

    # ------------------------------------------------------------------ this update's
    @cached_property
    def state_cost_terms(self) -> tuple[np.ndarray, float]:
        """The linear (over the accelerations, k n) and constant terms of the angle and speed
        cost at this update's measured and desired states:
        sum_y (S_y a + c_y - qd)^T W1 (...) + (R_y a + v0 - vd)^T W2 (...), c_y the drift."""
        problem = self.problem
        n, k = problem.n, problem.k
        S, R, W1, W2 = problem.stacked_maps
        angle_offset = (self.drift[1:].reshape(k, n) - self.qd).ravel()
        speed_offset = np.broadcast_to(self.v0 - self.vd, (k, n)).ravel()
        linear = 2 * (S.T @ (W1 * angle_offset) + R.T @ (W2 * speed_offset))
        constant = float(angle_offset @ (W1 * angle_offset) + speed_offset @ (W2 * speed_offset))
        linear.flags.writeable = False
        return linear, constant

    @cached_property
    def cost_linear(self) -> np.ndarray:
        linear = np.zeros(self.problem.size)
        linear[:len(self.state_cost_terms[0])] = self.state_cost_terms[0]
        linear.flags.writeable = False
        return linear

    @property
    def cost_constant(self) -> float:
        return self.state_cost_terms[1]

    @cached_property
    def limit_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """q_lower <= q_0 + y dt v_0 + S_y a <= q_upper, y = 1..k, as bounds on S a."""
        lower, upper = self.problem.angle_limits
        drift = self.drift[1:].ravel()
        lower, upper = lower - drift, upper - drift
        lower.flags.writeable = upper.flags.writeable = False
        return lower, upper

    @property
    def limit_lower(self) -> np.ndarray:
        return self.limit_bounds[0]

    @property
    def limit_upper(self) -> np.ndarray:
        return self.limit_bounds[1]

    @cached_property
    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The bounds on the whole decision vector: this update's torque box on every torque,
        none on the accelerations."""
        size = self.problem.size
        lower, upper = np.full(size, -np.inf), np.full(size, np.inf)
        for indices in self.layout.tau:
            lower[indices], upper[indices] = self.torque_lower, self.torque_upper
        lower.flags.writeable = upper.flags.writeable = False
        return lower, upper

    @property
    def variable_lower(self) -> np.ndarray:
        return self.variable_bounds[0]

    @property
    def variable_upper(self) -> np.ndarray:
        return self.variable_bounds[1]

    # ------------------------------------------------------------------ functions of x
    def residual(self, x) -> tuple[np.ndarray, np.ndarray]:
        """The dynamics residual (k n,) at the decision vector ``x`` and its exact Jacobian
        (k n, len(x)), from one kernel call."""
        return self.problem.residual_at(self, np.asarray(x, dtype=float), True)

    def kernel_rows(self, x) -> np.ndarray:
        """The kernel's rows ``[q_y, v_y, a_y, F_y]``, y = 0..k-1 (k, width), of ``x``."""
        return self.problem.kernel_rows(self, x)

    def curvature(self, x, multipliers) -> np.ndarray:
        """The Hessian of ``multipliers^T r`` at ``x`` (:meth:`MpcProblem.curvature_at`)."""
        return self.problem.curvature_at(self, x, multipliers)

    def consistent(self, x) -> np.ndarray:
        """The decision vector with ``x``'s torques whose accelerations satisfy the dynamics
        (:meth:`MpcProblem.consistent_at`)."""
        return self.problem.consistent_at(self, x)

    def strength_rows(self, x, jacobian_wanted: bool = True):
        """The strength rows at ``x`` and their Jacobian (None unless ``jacobian_wanted``):
        ``tau_y - c+ U(q_y, v_y)`` then ``c- L(q_y, v_y) - tau_y``, each <= 0
        (:meth:`MpcProblem.strength_rows_at`)."""
        return self.problem.strength_rows_at(self, np.asarray(x, dtype=float), jacobian_wanted)

    def predicted_states(self, x) -> tuple[np.ndarray, np.ndarray]:
        """The predicted joint angles and speeds (k + 1, n) each, steps 0..k, of ``x``."""
        return self.problem.predicted_states(x, self.q0, self.v0)

    # ------------------------------------------------------------------ guesses
    def gravity_torque(self) -> np.ndarray:
        """The torque that holds the model still at the measured posture, within the limits."""
        model = self.problem.model
        return np.clip(dynamics.gravity(model, self.q0), model.tau_lower, model.tau_upper)

    def rollout_guess(self, torque) -> np.ndarray:
        """An initial guess: the model's own accelerations along its Taylor rollout under a held
        ``torque`` from the measured state, a joint that would cross a limit being stopped there
        (its acceleration set to undo its speed). Unstopped, 1 N m held on the 0.1 kg hand over
        10 steps reaches ~1e86 rad and the first solve fails."""
        return self.problem.rollout_guess(torque, self.q0, self.v0, self.forces)


class MpcProblem:
    """The condensed problem for one arm, built once; described at every update
    (:meth:`describe`) and never changed by one.

    ``model`` is the controller's arm, ``settings`` (validated here) its window, weights, torque
    mode, solver and tolerance, ``measured`` and ``known`` the disturbances its model holds.
    ``residual_evaluator`` is the model's residual kernel for the measured then known
    disturbances (``build_diagram`` compiles it with ``kernels.compile_for``); without one, it
    is had from ``kernels.residual_evaluator``. ``joint_stops`` are the body's joint stops as the
    model knows them (systems.body.joint_stops; None: none): their passive moment enters the
    residual at every predicted step with its exact derivatives, and the rollout guesses. With
    ``strength`` (systems.body.strength) every predicted torque is bounded by the surfaces at its
    predicted state too, ``c- L(q_y, v_y) <= tau_y <= c+ U(q_y, v_y)`` (:meth:`strength_rows_at`,
    exact gradients through the Taylor maps), with the capacities ``c`` of the update.

    With ``settings.solver`` ``"sqp"`` the problem holds the SQP's curvature kernel
    (``curvature_evaluator``, None where the residual is not compiled) and, where it applies,
    the kernel of one whole SQP iteration (``condensed_kernel``, :meth:`_condensed_kernel`);
    both are compiled functions of the formulation, their call buffers the only thing a solve
    writes in them.
    """

    def __init__(self, model: ArmParameters, settings: MpcSettings | None = None,
                 measured: Sequence[Disturbance] = (), known: Sequence[Disturbance] = (),
                 residual_evaluator: kernels.ResidualEvaluator | None = None,
                 joint_stops: JointStops | None = None, strength: Strength | None = None):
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
        self.w1 = _frozen(settings.per_joint("w1", n))
        self.w2 = _frozen(settings.per_joint("w2", n))
        self.w3 = _frozen(settings.per_joint("w3", n))
        self._build_formulation(residual_evaluator)
        self.condensed_kernel = self._condensed_kernel()

    # ----------------------------------------------------------------------------- formulation
    def _build_formulation(self, given_evaluator) -> None:
        """The decision vector ``[a_0 .. a_{k-1}, tau]`` and what every update shares.

        The Taylor steps (eq 3.8) are linear, so the predicted states are linear maps of the
        measured state and the accelerations, q_y = q_0 + y dt v_0 + S_y a and
        v_y = v_0 + R_y a (``_taylor_maps``), and are substituted rather than kept as variables:
        the joint limits become linear inequalities on a, the angle and speed costs one quadratic
        in a, and only the dynamics remain nonlinear (:meth:`residual_at`). The measured state,
        the modelled forces and the desired state change the bounds, the cost's linear terms and
        the residual's parameters at each update (:class:`ProblemDescription`); the rest is here.
        """
        n, k, model = self.n, self.k, self.model
        tau_count = 1 if self.settings.torque_mode == "constant" else k
        size = k * n + tau_count * n
        self.size = size
        self.layout = ProgramLayout(
            tuple(np.arange(y * n, (y + 1) * n) for y in range(k)),
            tuple(np.arange(k * n + y * n, k * n + (y + 1) * n) for y in range(tau_count)))
        angle_map, speed_map = _taylor_maps(n, k, self.dt)  # over the accelerations alone
        self._angle_map, self._speed_map = _frozen(angle_map), _frozen(speed_map)
        padded = np.zeros((2, k + 1, n, size))
        padded[0, :, :, :k * n], padded[1, :, :, :k * n] = angle_map, speed_map
        self.angle_map, self.speed_map = _frozen(padded[0]), _frozen(padded[1])
        self.step_times = _frozen(self.dt * np.arange(k + 1)[:, None])
        # q_lower <= q_y <= q_upper for y = 1..k, as bounds on S a shifted by each update's drift.
        self.angle_limits = (_frozen(np.tile(model.q_lower, k)),
                             _frozen(np.tile(model.q_upper, k)))
        self.limit_rows = _frozen(np.vstack(angle_map[1:]))  # (k n, k n): on the accelerations
        self.limit_matrix = _frozen(self.angle_map[1:].reshape(k * n, size))

        # sum_y W1 |qd - q_y|^2 + W2 |vd - v_y|^2 as one quadratic in a: its Hessian is fixed,
        # its linear and constant terms follow the measured and desired states. Held symmetric
        # to the bit ((Q + Q^T) / 2, as a Drake QuadraticCost holds it), so that every solver
        # reads the same numbers.
        S, R = np.vstack(angle_map[1:]), np.vstack(speed_map[1:])
        W1, W2 = np.tile(self.w1, k), np.tile(self.w2, k)
        self.stacked_maps = tuple(_frozen(m) for m in (S, R, W1, W2))
        hessian = 2 * (S.T @ (W1[:, None] * S) + R.T @ (W2[:, None] * R))
        self.state_cost_hessian = _frozen((hessian + hessian.T) / 2)
        # The torque applied over step y-1 is penalised at every y = 1..k (in constant mode the
        # one torque k times, as in the thesis's sum): tau^T Q tau, Q this weight.
        self.torque_weight = _frozen(np.diag(self.w3) * (k if tau_count == 1 else 1))
        cost_hessian = np.zeros((size, size))
        cost_hessian[:k * n, :k * n] = self.state_cost_hessian
        for indices in self.layout.tau:
            # tau^T Q tau is 1/2 tau^T (2 Q) tau.
            cost_hessian[np.ix_(indices, indices)] = 2 * self.torque_weight
        self.cost_hessian = _frozen(cost_hessian)

        # The dynamics residual's kernel and what chains its derivatives through the maps.
        modelled = self.measured + self.known
        links = tuple(d.link for d in modelled)
        points = tuple(tuple(float(x) for x in d.local_point(model)) for d in modelled)
        evaluator = given_evaluator or kernels.residual_evaluator(
            model, links, points, backend=self.settings.residual_evaluator)
        if (evaluator.links, evaluator.points) != (links, points):
            raise ValueError(f"residual_evaluator: must model the forces at {list(points)} of "
                             f"links {list(links)}, got {list(evaluator.points)} of links "
                             f"{list(evaluator.links)}")
        self.residual_evaluator = evaluator
        # The SQP's curvature kernel, where the residual's is compiled (the differences of the
        # residual's Jacobian otherwise): one exact row per step where the differences take
        # 2 n + 1 rows of the Jacobian (the two timed: docs/performance.md).
        self.curvature_evaluator = None
        if self.settings.solver == "sqp" and evaluator.backend == "compiled":
            curvature = kernels.ResidualCurvatureEvaluator(model, links, points)
            self.curvature_evaluator = curvature if curvature.backend == "compiled" else None
        self.tau_of_step = np.array([min(y, tau_count - 1) for y in range(k)])
        self.tau_of_step.flags.writeable = False
        # Per-step coefficients of the maps: S_y = kron(angle_weights[y], I), likewise R_y.
        self._angle_weights = _frozen(angle_map[:k, :, ::n][:, 0, :])  # (k, k)
        self._speed_weights = _frozen(speed_map[:k, :, ::n][:, 0, :])
        self.tau_columns = (k * n + n * self.tau_of_step[:, None] + np.arange(n)[None, :]).ravel()
        self.tau_columns.flags.writeable = False
        jacobian_template = np.zeros((k * n, size))
        jacobian_template[np.arange(k * n), self.tau_columns] = -1.0
        self._jacobian_template = _frozen(jacobian_template)
        # d z_y / d a = kron(c_y, I) for the rows c_y = s_y, r_y, e_y of z_y = [q_y, v_y, a_y]:
        # (k, 3 n, k n), the chain of the curvature through the maps.
        coefficients = np.zeros((k, 3, k))
        coefficients[:, 0] = angle_map[:k, 0, ::n]
        coefficients[:, 1] = speed_map[:k, 0, ::n]
        coefficients[:, 2] = np.eye(k)
        self._curvature_maps = _frozen(np.einsum("ycj,ab->ycajb", coefficients,
                                                 np.eye(n)).reshape(k, 3 * n, k * n))
        if self.strength is not None:
            template = np.zeros((2 * k * n, size))
            rows = np.arange(k * n)
            template[rows, self.tau_columns] = 1.0
            template[k * n + rows, self.tau_columns] = -1.0
            self._strength_template = _frozen(template)

    def _condensed_kernel(self) -> condensed_step.CondensedStepEvaluator | None:
        """The SQP iteration as one kernel (systems.control.condensed_step) where it applies: the
        SQP with one torque over the window, no strength surfaces, a compiled residual and at most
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
        kernel.set_parameters(self.dt, self.w1, self.w2, self.w3)
        return kernel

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

    def describe(self, q0, v0, qd, vd, forces, disturbance_estimate=None, torque_lower=None,
                 torque_upper=None, strength_capacity=None) -> ProblemDescription:
        """One update: the measured state ``q0``, ``v0``, the desired state ``qd``, ``vd``, the
        modelled forces (m, k, 3, see :meth:`modelled_forces`), the observer's estimate of the
        external joint torque (n, or None without an observer), the torque box of this update
        (n each; by default the model's, tiring muscles narrow it) and the capacities that scale
        the strength surfaces (2n: positive-torque pools, then negative; by default 1).

        The model holds the estimate over the window less what it already holds of the pushes
        now (their J^T F at the measured posture, the first step's forces), so that a measured
        or known push is not counted twice."""
        n, k, model = self.n, self.k, self.model
        state = np.zeros((4, n))
        state[0], state[1], state[2], state[3] = q0, v0, qd, vd
        q0, v0, qd, vd = (_frozen(row) for row in state)
        modelled = self.measured + self.known
        held = np.zeros((len(modelled), k, 3))
        held[:] = forces
        if disturbance_estimate is None:
            estimate, offset = None, np.zeros(n)
        else:
            estimate = _frozen(np.asarray(disturbance_estimate, dtype=float))
            offset = estimate
            if modelled:
                now = [dynamics.PointForce(d.link, d.local_point(model), held[p, 0])
                       for p, d in enumerate(modelled)]
                offset = offset - dynamics.generalized_force(model, q0, now)
        box = np.zeros((2, n))
        box[0] = model.tau_lower if torque_lower is None else torque_lower
        box[1] = model.tau_upper if torque_upper is None else torque_upper
        capacity = np.ones(2 * n)
        if strength_capacity is not None:
            capacity[:] = strength_capacity
        return ProblemDescription(
            self, q0, v0, qd, vd, _frozen(held), _frozen(held.transpose(1, 0, 2)), estimate,
            _frozen(offset), _frozen(box[0]), _frozen(box[1]), _frozen(capacity),
            _frozen(q0 + self.step_times * v0))

    # ----------------------------------------------------------------------------- functions
    def kernel_rows(self, update: ProblemDescription, values) -> np.ndarray:
        """The kernel's rows ``[q_y, v_y, a_y, F_y]``, y = 0..k-1 (k, width), of a decision
        vector at ``update``."""
        n, k = self.n, self.k
        steps = np.empty((k, self.residual_evaluator.width))
        a = values[:k * n]
        steps[:, :n] = update.drift[:k] + (self._angle_map[:k] @ a)
        steps[:, n:2 * n] = update.v0 + self._speed_map[:k] @ a
        steps[:, 2 * n:3 * n] = a.reshape(k, n)
        steps[:, 3 * n:] = update.forces_by_step.reshape(k, -1)
        return steps

    def residual_at(self, update: ProblemDescription, values, jacobian_wanted: bool):
        """The residual at every step from one kernel call, its Jacobian chained through the
        Taylor maps: block (y, j) is dr_y/dq S_yj + dr_y/dv R_yj, plus dr_y/da on the diagonal,
        so it is block lower triangular."""
        n, k = self.n, self.k
        steps = self.kernel_rows(update, values)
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
        r = (r - values[k * n:].reshape(-1, n)[self.tau_of_step] - update.torque_offset).ravel()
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

    def consistent_at(self, update: ProblemDescription, x) -> np.ndarray:
        """The decision vector with ``x``'s torques whose accelerations satisfy the dynamics at
        ``update``: the model's rollout of those torques from the measured state, step by step
        (r_y is linear in a_y once the earlier steps fix q_y and v_y, so one solve with its block
        dr_y/da_y = M(q_y) zeroes it to round-off), k residual evaluations."""
        x = np.array(x, dtype=float)
        n = self.n
        for y in range(self.k):
            r, jacobian = self.residual_at(update, x, True)
            rows = slice(y * n, (y + 1) * n)
            x[rows] -= np.linalg.solve(jacobian[rows, rows], r[rows])
        return x

    def curvature_at(self, update: ProblemDescription, x, multipliers) -> np.ndarray:
        """The Hessian of ``multipliers^T r`` at the decision vector ``x`` of ``update``,
        ``sum_y (d z_y/dx)^T [sum_i lambda_yi d^2 r_yi/dz^2] (d z_y/dx)``, for the SQP's
        exact-Hessian steps.

        r_y depends on x only through z_y = [q_y, v_y, a_y], an affine map of a (the Taylor
        maps S_y = kron(s_y, I), R_y = kron(r_y, I), and a_y = kron(e_y, I); the torques enter
        linearly and add no curvature), and is linear in a_y, so its Hessian W_y in z_y has no
        a-a block. W_y comes from the compiled curvature kernel
        (:class:`~limb_mpc.systems.codegen.kernels.ResidualCurvatureEvaluator`, exact, one row per
        step) where the residual kernel is compiled, else from forward differences of the
        residual kernel's exact Jacobian (:meth:`_curvature_by_differences`). The chain through
        the maps is C^T blockdiag(W_y) C with C the maps stacked, (3 n k, k n), two products."""
        n, k = self.n, self.k
        size = len(x)
        maps = self._curvature_maps
        rows = self.kernel_rows(update, np.asarray(x, dtype=float))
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
        batch = np.zeros((k * (2 * n + 1), self.residual_evaluator.width))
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

    def strength_rows_at(self, update: ProblemDescription, values, jacobian_wanted: bool):
        """``tau_y - c+ U(q_y, v_y)`` and ``c- L(q_y, v_y) - tau_y`` (each <= 0) for every step
        y at ``update``'s capacities ``c``, and their Jacobian over ``[a, tau]`` (None unless
        ``jacobian_wanted``), chained through the Taylor maps as the residual's is."""
        n, k = self.n, self.k
        a = values[:k * n]
        q = update.q0 + self.dt * np.arange(k)[:, None] * update.v0 + self._angle_map[:k] @ a
        v = update.v0 + self._speed_map[:k] @ a
        lower, dl_dq, dl_dv, upper, du_dq, du_dv = self.strength.limits_derivatives(q, v)
        torque = values[k * n:].reshape(-1, n)[self.tau_of_step]
        capacity = update.strength_capacity
        low, high = capacity[n:], capacity[:n]
        g = np.concatenate([(torque - high * upper).ravel(), (low * lower - torque).ravel()])
        if not jacobian_wanted:
            return g, None
        jacobian = self._strength_template.copy()
        for block, d_q, d_v, scale in ((0, du_dq, du_dv, -high), (1, dl_dq, dl_dv, low)):
            # d g_y,i / d a_j,c = scale_i (dX/dq_i S_yj + dX/dv_i R_yj) for c = i.
            chained = (self._angle_weights[:, None, :] * (scale * d_q)[:, :, None]
                       + self._speed_weights[:, None, :] * (scale * d_v)[:, :, None])
            dense = np.zeros((k, n, k, n))
            joints = np.arange(n)
            dense[:, joints, :, joints] = chained.transpose(1, 0, 2)
            jacobian[block * k * n:(block + 1) * k * n, :k * n] = dense.reshape(k * n, k * n)
        return g, jacobian

    # ----------------------------------------------------------------------------- guesses
    def rollout_guess(self, torque, q0, v0, forces) -> np.ndarray:
        """The model's own accelerations along its Taylor rollout under a held ``torque`` from
        ``q0``, ``v0`` under the modelled ``forces`` (m, k, 3), a joint that would cross a limit
        being stopped there (:meth:`ProblemDescription.rollout_guess`)."""
        forces = np.asarray(forces)
        guess = np.zeros(self.size)
        q = np.array(q0, float)
        v = np.array(v0, float)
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

    def shifted_guess(self, solution: np.ndarray) -> np.ndarray:
        """The last solution moved one step earlier (the receding horizon's warm start)."""
        guess = np.array(solution, dtype=float)
        for series in (self.layout.a, self.layout.tau):
            for y in range(len(series) - 1):
                guess[series[y]] = solution[series[y + 1]]
        return guess

    def shifted_multipliers(self, multipliers) -> np.ndarray | None:
        """The last solution's dynamics multipliers (:attr:`SolveOutcome.multipliers`, k n)
        moved one step earlier as :meth:`shifted_guess` moves the solution, to warm-start the
        SQP's first iteration from that guess (its curvature term: the iteration is then
        Newton's, not Gauss-Newton's); None where there are none (not all finite)."""
        if multipliers is None or not np.all(np.isfinite(multipliers)):
            return None
        by_step = np.asarray(multipliers, float).reshape(self.k, self.n)
        return np.concatenate([by_step[1:], by_step[-1:]]).reshape(-1)

    def predicted_states(self, solution: np.ndarray, q0, v0):
        """The predicted joint angles and speeds (k + 1, n) each, steps 0..k, of a decision
        vector from the measured state ``q0``, ``v0``."""
        q0, v0 = np.asarray(q0, float), np.asarray(v0, float)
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
