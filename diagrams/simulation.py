"""Wire the arm, the disturbances and the controller in a DiagramBuilder and run them headless.

Both take a :class:`~limb_mpc.scenarios.closed_loop.ClosedLoop`, everything the loop is built
from, resolved once; ``simulate`` also keeps a keyword form for scripts
(``simulate(arm, q0, v0, qd, duration, ...)``, the arguments of :meth:`ClosedLoop.of`).
"""

import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from limb_mpc.scenarios.closed_loop import (ClosedLoop, UnreachableTargetWarning,
                                            unreachable_targets, warn_unreachable)
from limb_mpc.scenarios.schema import default_simulator_config
from limb_mpc.scenarios.work import RunBudget, run_budget
from limb_mpc.systems.codegen import kernels
from limb_mpc.systems.control.mpc import ModelPredictiveController
from limb_mpc.systems.control.mpc_settings import MpcSettings
from limb_mpc.systems.control.mpc_status import SolverStatus
from limb_mpc.systems.estimation.observer import DisturbanceObserver
from limb_mpc.systems.estimation.sensing import SensedState
from limb_mpc.systems.plant.arm_system import RecursiveLagrangianArm
from limb_mpc.systems.plant.desired_state import DesiredStateSchedule
from limb_mpc.systems.plant.disturbances import DisturbanceSource
from limb_mpc.systems.plant.fatigue_system import MuscleFatigue

__all__ = ["ArmDiagram", "ClosedLoop", "SimulationResult", "UnreachableTargetWarning",
           "unreachable_targets", "default_simulator_config", "PROGRESS_PERIOD_S",
           "build_diagram", "compile_kernels", "simulate", "state_divergence"]

# A simulation's ``progress`` is called at most this often (s of wall time): often enough for
# a line that moves, rare enough to cost nothing beside the integrator's steps.
PROGRESS_PERIOD_S = 0.2


@dataclass
class ArmDiagram:
    """The built diagram and the handles a caller needs to run and read it."""

    diagram: Diagram
    arm: RecursiveLagrangianArm
    disturbances: DisturbanceSource
    controller: ModelPredictiveController
    loggers: dict


@dataclass
class SimulationResult:
    """Logged arrays of one run.

    ``t``, ``q``, ``v``, ``tau``, ``force`` are samples every ``log_period``; ``force`` holds each
    disturbance's world force vector, 3 columns each. ``tau`` is the torque held from each sample
    time on (at an update instant, the torque that update set). ``solver_status`` has one row per controller update
    (columns ``SolverStatus``), taken at the times ``solver_t``.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    force: np.ndarray
    solver_t: np.ndarray
    solver_status: np.ndarray
    wall_time_s: float
    diverged_at: float | None = None
    divergence_reason: str = ""
    # With controller.observer: its estimate of the external joint torque (N, n), sampled
    # with the state; None without.
    disturbance_estimate: np.ndarray | None = None
    # With fatigue: the residual capacity (N, 2n: positive-direction pools, then negative) and
    # the compartments [MA+, MA-, MF+, MF-] (N, 4n), sampled with the state; None without.
    capacity: np.ndarray | None = None
    compartments: np.ndarray | None = None


def build_diagram(loop: ClosedLoop, solver=None, parts=None) -> ArmDiagram:
    """The closed loop of thesis Figure 1, every subsystem and port named, built from ``loop``.

    The desired posture is a constant, or with ``loop.desired_times`` a reaching task fed by a
    :class:`DesiredStateSchedule`. ``loop.model`` is the controller's own arm (the plant when
    None, so model mismatch can be studied). Disturbances of kind ``measured`` are fed to the
    controller's ``measured_disturbance`` port, ``known`` ones are handed to it as a schedule to
    preview, ``unknown`` ones only push the plant. With ``loop.fatigue`` the muscles tire (a
    :class:`MuscleFatigue` driven by the controller's torque) and the plant applies at most what
    they can still give; ``fatigue.aware`` feeds their capacity to the controller too. With
    ``loop.strength`` (systems.body.strength) the plant applies at most the muscles' fresh strength
    at each angle and speed, tiring or not, and the controller bounds every predicted torque by
    it.

    ``solver`` replaces the controller's solver (any object with ``Solve(prog, initial_guess,
    options)``, to inject faults in tests). ``parts`` (a
    :class:`limb_mpc.diagrams.reuse.BuiltParts`) hands out the kernels, the controller's
    problem and its solver built by an earlier diagram of the same loop, instead of building
    them again
    (:func:`simulate` with ``parts`` runs a whole diagram again where it can).
    """
    arm, model, settings = loop.arm, loop.controller_model, loop.controller
    n = arm.num_joints
    start = np.concatenate([loop.initial_q, loop.initial_v])
    builder = DiagramBuilder()
    source = DisturbanceSource(loop.disturbances, arm)  # validates them first
    if parts is None:
        compiled, problem = compile_kernels(arm, source, settings, loop.model), None
    else:
        compiled = parts.kernels(arm, source, settings, loop.model)
        problem = None if solver is not None else parts.problem(
            model, settings, source.measured_disturbances, source.known_disturbances,
            compiled.residual, loop.model_joint_stops, loop.strength)
    problem_solver = None if problem is None else parts.solver(problem)
    fatigue, strength = loop.fatigue, loop.strength
    plant = builder.AddNamedSystem("arm", RecursiveLagrangianArm(
        arm, start, kernels=compiled, joint_stops=loop.joint_stops,
        strength_limited=fatigue is not None or strength is not None, strength=strength,
        pushes=source.applied_forces))
    builder.AddNamedSystem("disturbances", source)
    controller = builder.AddNamedSystem("controller", ModelPredictiveController(
        model, settings, measured=source.measured_disturbances,
        known=source.known_disturbances, solver=solver, residual_evaluator=compiled.residual,
        joint_stops=loop.model_joint_stops,
        fatigue_aware=fatigue is not None and fatigue.aware, strength=strength,
        problem=problem, problem_solver=problem_solver))
    if loop.desired_times is None:
        desired = builder.AddNamedSystem("desired_state", ConstantVectorSource(
            np.concatenate([loop.desired_q, loop.desired_v]).astype(float)))
    else:
        desired = builder.AddNamedSystem("desired_state", DesiredStateSchedule(
            loop.desired_times, loop.desired_q, loop.desired_v))
    # The arm reads the pushes from the source directly (pushes= above), not through its
    # applied_force port: they are functions of time alone, needed at every integrator stage.
    sensed = plant.state_port
    if controller.settings.sensing is not None:
        # What the controller and its observer see: the state, delayed and noisy.
        sensor = builder.AddNamedSystem("sensing", SensedState(
            controller.settings.sensing, n, controller.dt, start))
        builder.Connect(plant.state_port, sensor.state_port)
        sensed = sensor.sensed_state_port
    builder.Connect(sensed, controller.estimated_state_port)
    builder.Connect(desired.get_output_port(), controller.desired_state_port)
    builder.Connect(controller.actuation_port, plant.actuation_port)
    muscles = None
    if fatigue is None and strength is not None:
        fresh = builder.AddNamedSystem("fresh_muscles", ConstantVectorSource(np.ones(2 * n)))
        builder.Connect(fresh.get_output_port(), plant.capacity_port)
    if fatigue is not None:
        muscles = builder.AddNamedSystem("fatigue", MuscleFatigue(arm, fatigue, strength))
        builder.Connect(controller.actuation_port, muscles.actuation_port)
        builder.Connect(plant.state_port, muscles.state_port)
        builder.Connect(muscles.capacity_port, plant.capacity_port)
        if controller.capacity_port is not None:
            builder.Connect(muscles.capacity_port, controller.capacity_port)
    if controller.measured_disturbance_port is not None:
        builder.Connect(source.GetOutputPort("measured_disturbance"),
                        controller.measured_disturbance_port)
    observer = None
    if controller.estimated_disturbance_port is not None:
        # The observer sees what the controller sees and the torque actually applied.
        observer = builder.AddNamedSystem("observer", DisturbanceObserver(
            model, controller.settings.observer.gain, start, momentum=compiled.momentum,
            joint_stops=loop.model_joint_stops))
        builder.Connect(sensed, observer.estimated_state_port)
        builder.Connect(controller.actuation_port, observer.actuation_port)
        builder.Connect(observer.estimate_port, controller.estimated_disturbance_port)
    log_period = loop.log_period
    loggers = {
        "state": LogVectorOutput(plant.state_port, builder, log_period),
        "tau": LogVectorOutput(controller.actuation_port, builder, log_period),
        "force": LogVectorOutput(source.GetOutputPort("forces"), builder, log_period),
        "solver_status": LogVectorOutput(controller.solver_status_port, builder,
                                         controller.dt),
    }
    if muscles is not None:
        loggers["capacity"] = LogVectorOutput(muscles.capacity_port, builder, log_period)
        loggers["compartments"] = LogVectorOutput(muscles.compartments_port, builder,
                                                  log_period)
    if observer is not None:
        loggers["disturbance_estimate"] = LogVectorOutput(observer.estimate_port, builder,
                                                          log_period)
    for name, logger in loggers.items():
        logger.set_name(f"{name}_logger")
    return ArmDiagram(builder.Build(), plant, source, controller, loggers)


def compile_kernels(arm, source: DisturbanceSource, settings: MpcSettings,
                    model=None) -> kernels.DiagramKernels:
    """Every compiled kernel of one diagram, in one call before any system is built: the plant's
    forward dynamics and the Jacobians of the links its pushes act on, the controller's residual
    for the forces its model holds (the measured ones, then the known ones, the controller's
    order) and, with an observer, the momentum terms."""
    model = model or arm
    modelled = source.measured_disturbances + source.known_disturbances
    return kernels.compile_for(
        arm, [(d.link, d.local_point(arm)) for d in source.disturbances],
        model=model, modelled=[(d.link, d.local_point(model)) for d in modelled],
        residual_backend=settings.residual_evaluator, observer=settings.observer is not None)


def _right_limit_at_updates(times, torque, update_times) -> np.ndarray:
    """The held torque with each sample at an update instant replaced by the torque that update
    set: Drake publishes a logger at t before it runs the discrete updates due at t, so those
    samples would otherwise show the torque being replaced (at t = 0, the 1 N m first guess that
    is never applied). The next sample, at most one update period later, holds the new torque."""
    torque = torque.copy()
    at_update = np.isin(np.round(times, 9), np.round(update_times, 9))
    rows = np.flatnonzero(at_update[:-1])
    torque[rows] = torque[rows + 1]
    return torque


def state_divergence(state: list[float], n: int, max_speed: float) -> str:
    """Why the arm's state ``[q, v]`` (2n floats) ends a run: ``"non-finite state"``, or
    ``"joint speed above {max_speed} rad/s"``; "" if neither. :func:`simulate` asks after every
    integrator step, so the common case is decided on Python floats (numpy's reductions cost
    more on 2n entries): a finite sum means finite entries."""
    if math.isfinite(sum(state)) and max(map(abs, state[n:])) <= max_speed:
        return ""
    x = np.asarray(state, dtype=float)
    if not np.isfinite(x).all():
        return "non-finite state"
    if np.abs(x[n:]).max() > max_speed:
        return f"joint speed above {max_speed} rad/s"
    return ""  # finite entries whose sum overflows


def simulate(loop, *arguments, progress=None, budget: RunBudget | None = None, parts=None,
             solver=None, **keywords) -> SimulationResult:
    """Run the closed loop ``loop`` (a :class:`ClosedLoop`) for ``loop.duration`` seconds and
    return the logged arrays. Scripts may give the loop's arguments instead, the keyword form
    ``simulate(arm, q0, v0, qd, duration, vd=None, disturbances=(), settings=None, ...)`` of
    :meth:`ClosedLoop.of`.

    The plant is integrated by the Drake Simulator with error control (``loop.simulator``,
    Runge-Kutta 3 at accuracy 1e-6 by default; the thesis used SUNDIALS IDA). A plant whose
    state turns non-finite or whose joint speed exceeds ``loop.max_speed`` rad/s is stopped
    there, its arrays kept up to that time and the result marked with ``diverged_at``. So is a
    run that spends more integrator steps or wall time than ``budget`` (a
    :class:`limb_mpc.scenarios.work.RunBudget`; by default
    :func:`~limb_mpc.scenarios.work.run_budget` of the run): an integration that crawls (a
    stiff loop, an accuracy near round-off) ends with the reason instead of running for hours.

    A desired angle outside the joint limits is kept as given and warned of
    (:class:`UnreachableTargetWarning`, naming the joint, the value and the limits).
    ``solver`` and ``parts`` are :func:`build_diagram`'s.

    ``progress(simulated_s, wall_s)``, if given, is called from the Simulator's monitor every
    :data:`PROGRESS_PERIOD_S` of wall time, and once at the end; it only watches, so the
    arrays are the same with or without it.
    """
    if not isinstance(loop, ClosedLoop):
        loop = ClosedLoop.of(loop, *arguments, **keywords)
    elif arguments or keywords:
        raise TypeError(f"simulate(loop): a ClosedLoop carries every argument, got "
                        f"{len(arguments)} more positional and {sorted(keywords)} besides it")
    duration = loop.duration
    if not duration > 0:
        raise ValueError(f"duration: must be > 0 s, got {duration}")
    warn_unreachable(loop)
    dt = loop.controller.dt
    if not 0 < loop.log_period <= dt:
        raise ValueError(f"log_period: must be in (0, controller dt = {dt}] s, got "
                         f"{loop.log_period}")
    if parts is None or solver is not None:
        handles = build_diagram(loop, solver=solver)
    else:
        handles = parts.diagram(loop)
    simulator = Simulator(handles.diagram)
    if parts is not None:
        # A diagram built for an earlier run starts from that run's state: this run's.
        arm_state = handles.arm.GetMyMutableContextFromRoot(simulator.get_mutable_context())
        handles.arm.set_state(arm_state, loop.initial_q, loop.initial_v)
    config = loop.simulator
    ApplySimulatorConfig(config, simulator)
    if budget is None:
        budget = run_budget(duration, config.max_step_size, dt, config.target_realtime_rate)
    max_speed = loop.max_speed
    n = loop.arm.num_joints
    divergence = {}
    calls = [0]  # the monitor runs once at initialisation and once after every step
    start = time.perf_counter()
    reported = [-float("inf")]  # when progress was last called (perf_counter s)
    # The monitor runs after every integrator step, always on the simulator's own context:
    # find the arm's subcontext once.
    arm_context = handles.arm.GetMyContextFromRoot(simulator.get_context())
    succeeded = EventStatus.Succeeded()

    def monitor(root_context):
        if progress is not None:
            now = time.perf_counter()
            if now - reported[0] >= PROGRESS_PERIOD_S:
                reported[0] = now
                progress(root_context.get_time(), now - start)
        calls[0] += 1
        reason = state_divergence(
            arm_context.get_continuous_state_vector().CopyToVector().tolist(), n, max_speed)
        if reason:
            divergence["reason"] = reason
        elif calls[0] > budget.integrator_steps:
            divergence["reason"] = (
                f"integrator took more than {budget.integrator_steps} steps (the run's budget: "
                f"a stiff loop or an accuracy near round-off makes the integration crawl)")
        elif time.perf_counter() - start > budget.wall_time_s:
            divergence["reason"] = (f"run took more than {budget.wall_time_s:g} s of wall time "
                                    f"(the run's budget)")
        else:
            return succeeded
        divergence["time"] = root_context.get_time()
        return EventStatus.ReachedTermination(handles.arm, divergence["reason"])

    simulator.set_monitor(monitor)
    simulator.Initialize()
    try:
        simulator.AdvanceTo(duration)
    except RuntimeError as error:
        # An integrator that cannot take a step (e.g. a state blown up between monitor calls).
        divergence.setdefault("time", simulator.get_context().get_time())
        divergence.setdefault("reason", f"integration failed: {error}")
    wall = time.perf_counter() - start
    if progress is not None:
        progress(simulator.get_context().get_time(), wall)

    context = simulator.get_context()
    # The status logger samples every dt, just before each update; one forced sample at the
    # end catches the last update. Rows are then keyed by the update time each one carries.
    status_logger = handles.loggers["solver_status"]
    status_logger.ForcedPublish(status_logger.GetMyContextFromRoot(context))
    logs = {name: logger.FindLog(context) for name, logger in handles.loggers.items()}
    status = logs["solver_status"].data().T
    status = status[~np.isnan(status[:, SolverStatus.TIME])]
    _, first = np.unique(status[:, SolverStatus.TIME], return_index=True)
    status = status[np.sort(first)]
    state = logs["state"].data().T
    return SimulationResult(
        t=logs["state"].sample_times().copy(),
        q=state[:, :n].copy(), v=state[:, n:].copy(),
        tau=_right_limit_at_updates(logs["tau"].sample_times(), logs["tau"].data().T,
                                    status[:, SolverStatus.TIME]),
        force=logs["force"].data().T.copy(),
        solver_t=status[:, SolverStatus.TIME].copy(),
        solver_status=status.copy(),
        wall_time_s=wall,
        diverged_at=divergence.get("time"),
        divergence_reason=divergence.get("reason", ""),
        disturbance_estimate=(logs["disturbance_estimate"].data().T.copy()
                              if "disturbance_estimate" in logs else None),
        capacity=logs["capacity"].data().T.copy() if "capacity" in logs else None,
        compartments=(logs["compartments"].data().T.copy() if "compartments" in logs
                      else None),
    )
