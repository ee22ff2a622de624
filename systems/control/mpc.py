"""The nonlinear model-predictive controller of thesis ch. 3 as a Drake LeafSystem.

The optimal-control problem it solves every ``dt`` is :class:`~limb_mpc.systems.control.mpc_problem.MpcProblem`
(its formulation and transcription are written there and in docs/formulation.md, "The
optimal-control problem"), built once; each update asks it for that update's description
(:meth:`~limb_mpc.systems.control.mpc_problem.MpcProblem.describe`, the torque box narrowed by
tiring muscles) and hands the description to its solver (:func:`~limb_mpc.systems.control.mpc_solvers.make_solver`)
through :func:`~limb_mpc.systems.control.mpc_policy.solve_with_retries`, what an update does when a
solve fails. This module is the shell around them: ports, the discrete state that carries an update's
memory (the held torque, the warm start, whether a solve has succeeded, the status row, the plan
the quick action follows, the torques set during the sensing delay), one periodic update, the PD
quick action and the compensation of the sensing delay. Neither the problem nor the solver keeps
anything of an update, so one controller (and one problem shared by many) serves any number of
Contexts and runs.
"""

from typing import Sequence

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.joint_stops import JointStops
from limb_mpc.systems.body.strength import Strength
from limb_mpc.systems.control.mpc_policy import UpdateOutcome, solve_with_retries
from limb_mpc.systems.control.mpc_problem import MpcProblem
from limb_mpc.systems.control.mpc_settings import MpcSettings, ObserverSettings, QuickActionSettings
from limb_mpc.systems.control.mpc_solvers import make_solver
from limb_mpc.systems.control.mpc_status import SolverStatus
from limb_mpc.systems.plant.disturbances import Disturbance

# The settings and the status columns are defined beside the problem (mpc_settings, mpc_status)
# and named here too, as the controller's configuration and output.
__all__ = ["MpcSettings", "ObserverSettings", "QuickActionSettings", "ModelPredictiveController",
           "SolverStatus"]


class ModelPredictiveController(LeafSystem):
    """Thesis ch. 3 MPC, a periodic discrete update every ``dt`` with a zero-order-hold torque.

    .. code-block:: text

                                  ┌───────────────────────────┐
        estimated_state ─────────►│                           ├──► actuation
        desired_state ───────────►│ ModelPredictiveController │
        measured_disturbance ────►│                           ├──► solver_status
        estimated_disturbance ───►│                           │
                                  └───────────────────────────┘

    * ``estimated_state`` (2n): ``[q, v]`` of the plant (full state feedback), or as sensed.
    * ``desired_state`` (2n): ``[qd, vd]``.
    * ``measured_disturbance`` (3m, only when ``measured`` disturbances are given): their current
      world-frame force vectors, in order; unconnected means zero.
    * ``estimated_disturbance`` (n, only with ``settings.observer``): the observer's estimate of
      the external joint torque (systems.estimation.observer); unconnected means zero.
    * ``actuation`` (n): the held torque, plus the PD quick action between updates with
      ``settings.quick_action``. ``solver_status`` (SolverStatus.SIZE): the last update's
      statistics.

    ``problem`` is the :class:`MpcProblem` it describes every update by and ``solver`` (built
    here, :func:`~limb_mpc.systems.control.mpc_solvers.make_solver`) what solves the descriptions;
    neither holds anything of an update, so one controller serves any number of Contexts.
    Passing ``problem`` in shares one already built for the same arguments (a sweep's worker
    builds one for all its points of the same settings, limb_mpc.diagrams.reuse), and
    ``problem_solver`` a solver built for it before (``make_solver(problem)``), which keeps no
    more of an update than the problem does: what it writes into its program at a solve is the
    description it is solving.
    ``model`` is the controller's own arm (the plant's by default, so model mismatch can be
    studied). ``solver`` may be any object with ``Solve(prog, initial_guess, options)`` to inject
    faults in tests (run on the program of an
    :class:`~limb_mpc.systems.control.mpc_solvers.NlpSolver`). ``residual_evaluator`` is handed to
    the problem (see :class:`MpcProblem`).
    ``joint_stops`` are the body's joint stops as the model knows them (None: none;
    :class:`~limb_mpc.systems.control.mpc_problem.MpcProblem` puts them in the residual).
    ``fatigue_aware`` adds the input ``capacity`` (2n, the muscles' residual capacity,
    systems.plant.fatigue_system.MuscleFatigue): each update then bounds the torques by today's
    strength, ``tau_lower capacity- <= tau <= tau_upper capacity+``, instead of the fresh one,
    and scales the ``strength`` surfaces (systems.body.strength; None: none) the problem bounds
    every predicted torque by.
    """

    def __init__(self, model: ArmParameters, settings: MpcSettings | None = None,
                 measured: Sequence[Disturbance] = (), known: Sequence[Disturbance] = (),
                 solver=None, residual_evaluator=None, joint_stops: JointStops | None = None,
                 fatigue_aware: bool = False, strength: Strength | None = None,
                 problem: MpcProblem | None = None, problem_solver=None):
        super().__init__()
        if problem is None:
            problem = MpcProblem(model, settings, measured, known, residual_evaluator,
                                 joint_stops=joint_stops, strength=strength)
        self.problem = problem
        self.solver = problem_solver or make_solver(problem, solver)
        self.joint_stops = joint_stops
        self.model, self.settings = model, problem.settings  # validated by the problem
        settings, n = problem.settings, problem.n
        self.measured, self.known = problem.measured, problem.known
        self.n, self.k, self.dt = n, problem.k, problem.dt

        initial_torque = np.clip(settings.per_joint("initial_torque", n),
                                 model.tau_lower, model.tau_upper)
        self._torque_index = self.DeclareDiscreteState(BasicVector(initial_torque))
        # The last accepted solution (the next warm start) and whether there is one yet.
        self._guess_index = self.DeclareDiscreteState(problem.size)
        self._solved_index = self.DeclareDiscreteState(1)
        # The SQP's multipliers at that solution (NaN where the solve gave none): the warm
        # start is the Context's, so one diagram serves any number of Contexts.
        self._multipliers_index = self.DeclareDiscreteState(
            BasicVector(np.full(problem.k * n, np.nan)))
        status = np.full(SolverStatus.SIZE, np.nan)
        self._status_index = self.DeclareDiscreteState(BasicVector(status))
        # With a sensing delay of d periods: the torques set at the last d updates, oldest first,
        # with which the model is rolled forward from the delayed state (_compensated_state).
        self._delay = int(settings.sensing.delay) if settings.sensing is not None else 0
        # Before the first updates no torque has been set: NaN entries, skipped (the sensed
        # samples from before the start are the initial state itself).
        self._history_index = (self.DeclareDiscreteState(BasicVector(
            np.full(self._delay * n, np.nan))) if self._delay else None)
        self.estimated_state_port = self.DeclareVectorInputPort("estimated_state", 2 * n)
        self.desired_state_port = self.DeclareVectorInputPort("desired_state", 2 * n)
        self.measured_disturbance_port = (
            self.DeclareVectorInputPort("measured_disturbance", 3 * len(self.measured))
            if self.measured else None)
        self.estimated_disturbance_port = (
            self.DeclareVectorInputPort("estimated_disturbance", n)
            if settings.observer is not None else None)
        self.capacity_port = (self.DeclareVectorInputPort("capacity", 2 * n)
                              if fatigue_aware else None)
        # The plan the quick action follows: [q_0, v_0, a_0, update time, 1 if valid].
        self._plan_index = self.DeclareDiscreteState(3 * n + 2)
        if settings.quick_action is None:
            self.actuation_port = self.DeclareStateOutputPort("actuation", self._torque_index)
        else:
            self._kp = np.broadcast_to(np.asarray(settings.quick_action.kp, float), (n,)).copy()
            self._kd = np.broadcast_to(np.asarray(settings.quick_action.kd, float), (n,)).copy()
            self.actuation_port = self.DeclareVectorOutputPort(
                "actuation", n, self._calc_quick_action,
                {self.xd_ticket(), self.time_ticket(), self.estimated_state_port.ticket()})
        self.solver_status_port = self.DeclareStateOutputPort("solver_status", self._status_index)
        self.DeclarePeriodicDiscreteUpdateEvent(self.dt, 0.0, self._update)

    def last_solution(self, context) -> np.ndarray | None:
        """The decision vector the last successful update accepted (None before one)."""
        if context.get_discrete_state(self._solved_index).get_value()[0] <= 0:
            return None
        return context.get_discrete_state(self._guess_index).get_value().copy()

    # ----------------------------------------------------------------------------- update
    def _update(self, context, discrete_state) -> None:
        self._solve_update(context, discrete_state)
        if self._delay:
            history = context.get_discrete_state(self._history_index).get_value()
            torque = discrete_state.get_vector(self._torque_index).get_value()
            discrete_state.set_value(self._history_index,
                                     np.concatenate([history[self.n:], torque]))

    def _solve_update(self, context, discrete_state) -> None:
        n, problem, t = self.n, self.problem, context.get_time()
        x = self._compensated_state(context, self.estimated_state_port.Eval(context))
        desired = self.desired_state_port.Eval(context)
        solved_before = context.get_discrete_state(self._solved_index).get_value()[0] > 0
        # np.minimum/np.maximum: np.clip's checks cost more than the clipping on n entries.
        last_torque = np.minimum(np.maximum(
            context.get_discrete_state(self._torque_index).get_value(), self.model.tau_lower),
            self.model.tau_upper)
        if not (np.isfinite(x).all() and np.isfinite(desired).all()):
            # A broken measurement is not solved on: hold the last torque and record it.
            self._write(discrete_state, UpdateOutcome.held(last_torque), x, t)
            return
        q0, v0 = x[:n], x[n:]
        port = self.measured_disturbance_port
        measured = (port.Eval(context) if port is not None and port.HasValue(context)
                    else np.zeros(3 * len(self.measured)))
        estimate_port = self.estimated_disturbance_port
        estimate = (np.asarray(estimate_port.Eval(context), dtype=float)
                    if estimate_port is not None and estimate_port.HasValue(context) else None)
        # Tiring muscles give today's strength: the torque box and the strength surfaces
        # scaled by the residual capacity (the fresh ones without it).
        box, capacity = (None, None), None
        if self.capacity_port is not None and self.capacity_port.HasValue(context):
            capacity = self.capacity_port.Eval(context)
            box = (self.model.tau_lower * capacity[n:], self.model.tau_upper * capacity[:n])
        update = problem.describe(q0, v0, desired[:n], desired[n:],
                                  problem.modelled_forces(t, np.asarray(measured)), estimate,
                                  *box, strength_capacity=capacity)
        # If nothing solves, the last good torque is held; before any solve has succeeded, the
        # torque that holds the model still against gravity (the thesis's 1 N m first guess
        # would fling the 0.1 kg hand).
        held = last_torque if solved_before else update.gravity_torque()
        # The first update starts from the initial torque (thesis Table 5: 1 N m), later ones
        # from the last solution shifted one step, with its multipliers shifted alike.
        if solved_before:
            warm = problem.shifted_guess(
                context.get_discrete_state(self._guess_index).get_value())
            multipliers = problem.shifted_multipliers(
                context.get_discrete_state(self._multipliers_index).get_value())
        else:
            warm = update.rollout_guess(context.get_discrete_state(self._torque_index).get_value())
            multipliers = None
        outcome = solve_with_retries(self.solver, update, warm, held,
                                     relax=self.settings.infeasible_limits == "relax",
                                     warm_multipliers=multipliers)
        self._write(discrete_state, outcome, x, t)

    def _write(self, discrete_state, outcome: UpdateOutcome, x, t: float) -> None:
        # DiscreteValues.set_value: one call, a fifth of get_mutable_vector + SetFromVector.
        n = self.n
        discrete_state.set_value(self._torque_index, outcome.torque)
        discrete_state.set_value(self._status_index, outcome.status_row(t))
        if outcome.solution is None:
            # No plan to follow: the quick action rests.
            discrete_state.set_value(self._plan_index, np.zeros(3 * n + 2))
            return
        discrete_state.set_value(self._guess_index, outcome.solution)
        discrete_state.set_value(self._multipliers_index, np.full(self.k * n, np.nan)
                                 if outcome.multipliers is None else outcome.multipliers)
        discrete_state.set_value(self._solved_index, [1.0])
        discrete_state.set_value(self._plan_index, np.concatenate(
            [x[:n], x[n:], outcome.solution[self.problem.layout.a[0]], [t, 1.0]]))

    def _compensated_state(self, context, x) -> np.ndarray:
        """The sensed state brought forward over the sensing delay: the model's own Taylor steps
        (eq 3.8) under the torques the controller set since (the last ``delay`` updates), with
        no push; without a delay, ``x`` itself."""
        if not self._delay or not np.all(np.isfinite(x)):
            return x
        n = self.n
        q, v = x[:n].copy(), x[n:].copy()
        history = context.get_discrete_state(self._history_index).get_value().reshape(-1, n)
        for torque in history[np.all(np.isfinite(history), axis=1)]:
            a = dynamics.forward_dynamics(self.model, q, v, torque)
            q, v = q + self.dt * v + 0.5 * self.dt ** 2 * a, v + self.dt * a
        return np.concatenate([q, v])

    def _calc_quick_action(self, context, output) -> None:
        """The held torque plus the PD term toward the plan's first step (QuickActionSettings)."""
        n = self.n
        torque = context.get_discrete_state(self._torque_index).get_value()
        plan = context.get_discrete_state(self._plan_index).get_value()
        x = self.estimated_state_port.Eval(context)
        if plan[-1] > 0 and np.all(np.isfinite(x)):
            q0, v0, a0 = plan[:n], plan[n:2 * n], plan[2 * n:3 * n]
            s = context.get_time() - plan[3 * n]
            q_plan, v_plan = q0 + s * v0 + 0.5 * s * s * a0, v0 + s * a0
            torque = torque + self._kp * (q_plan - x[:n]) + self._kd * (v_plan - x[n:])
        output.SetFromVector(np.clip(torque, self.model.tau_lower, self.model.tau_upper))
