"""The semantic checks of a loaded scenario: everything a run needs before it starts.

The types were checked when the scenario was loaded; here the values are checked against each
other and against the arm (a joint angle within its limits, a push on a link that exists). The
arm's, the controller's and each disturbance's own ``validate`` do their part, and their
messages are kept, prefixed by the key path.
"""

import math
import re
from contextlib import contextmanager
from typing import Sequence

import numpy as np
from pydrake.systems.analysis import GetIntegrationSchemes

from limb_mpc.scenarios.closed_loop import unreachable_targets
from limb_mpc.scenarios.errors import ScenarioError, fail, labelled
from limb_mpc.scenarios.schema import Scenario

from limb_mpc.systems.body.dynamics import PointForce
from limb_mpc.systems.plant.disturbances import force_vector
from limb_mpc.systems.plant.fatigue_system import hold_beyond_strength

__all__ = ["validate_scenario", "check_file_name", "ACCURACY_FLOOR", "STIFFNESS_LIMIT"]

# Below this the local error asked of a step is within ~1e4 machine epsilons of a state of
# order 1: round-off, not the integrator, sets it, and the error control shrinks the step
# towards nothing (1e-300 would take ~1e98 times Case 1's steps).
ACCURACY_FLOOR = 1e-12

# An explicit error-controlled step cannot follow a loop much faster than a few times 1 / step
# (Runge-Kutta 3 is stable for rate * h up to about 2.5): a loop of rate r 1/s takes steps of
# about 1 / r. A rate above this many times 1 / simulator.max_step_size makes every step that
# much shorter than max_step_size, about 40 times the run's estimated steps, near the run's
# budget of steps (scenarios.work.run_budget).
STIFFNESS_LIMIT = 100.0

# A scenario's and a variant's name become file names (runs/<name>, "<variant>/q" in the npz):
# one plain name, no separator, no "." or ".." and nothing hidden.
_FILE_NAME = re.compile(r"[A-Za-z0-9_+-][A-Za-z0-9_.+-]{0,99}")


def check_file_name(path: str, value) -> None:
    """Raise :class:`ScenarioError` unless ``value`` is a plain file name (see _FILE_NAME)."""
    if not isinstance(value, str) or not _FILE_NAME.fullmatch(value):
        fail(path, "must be a plain file name: 1 to 100 letters, digits and _ . + -, not "
             "starting with a dot", value)


def _finite_list(path: str, values: Sequence[float], n: int, unit: str) -> np.ndarray:
    if len(values) != n:
        fail(path, f"must have one value per joint ({n}, {unit})", values)
    for i, value in enumerate(values):
        if not math.isfinite(value):
            fail(f"{path}[{i}]", f"must be a finite number ({unit})", value)
    return np.asarray(values, dtype=float)


def _positive(path: str, value: float, unit: str) -> None:
    if not (math.isfinite(value) and value > 0):
        fail(path, f"must be a finite number > 0 {unit}".rstrip(), value)


@contextmanager
def _key_path_errors(prefix: str = ""):
    """The ``ValueError`` of a check of systems/ (its message starts with the key path below
    ``prefix``) as a :class:`ScenarioError`. ArmParameters' index is put in key-path form:
    ``inertia[0, 2, 2]`` (numpy's) becomes ``inertia[0][2][2]``, the path ``--set`` takes."""
    try:
        yield
    except ValueError as error:
        problem = re.sub(r"^(\w+)\[(\d+(?:, \d+)*)\]",
                         lambda m: m[1] + "".join(f"[{i}]" for i in m[2].split(", ")),
                         str(error), count=1)
        raise ScenarioError(prefix + problem) from None


def _disturbance_warnings(disturbance, s: Scenario, prefix: str) -> list[str]:
    """A push that is valid but cannot act as written: it never acts within the run, pushes with
    no force, changes faster than the controller can see, or is turned more than a full turn."""
    warnings = []
    if disturbance.start >= s.duration:
        warnings.append(f"{prefix}.start: at or after the end of the run (duration "
                        f"{s.duration} s), so it never acts, got {disturbance.start}")
    elif disturbance.end == disturbance.start:
        warnings.append(f"{prefix}.end: equal to start, so the push acts for no time, "
                        f"got {disturbance.end}")
    if disturbance.magnitude == 0:
        warnings.append(f"{prefix}.magnitude: 0 N, so it never pushes, got 0")
    nyquist = 1 / (2 * s.controller.dt)
    if disturbance.profile == "sinusoidal" and disturbance.frequency_hz > nyquist:
        warnings.append(
            f"{prefix}.frequency_hz: above the controller's Nyquist rate 1/(2 dt) = {nyquist:g} "
            f"Hz (controller.dt = {s.controller.dt} s), so its updates see the vibration "
            f"aliased, got {disturbance.frequency_hz}")
    if disturbance.direction_deg is not None and abs(disturbance.direction_deg) > 360:
        warnings.append(f"{prefix}.direction_deg: beyond +-360 deg, more than a full turn "
                        f"(kept as given, the same as {math.fmod(disturbance.direction_deg, 360):g}"
                        f" deg), got {disturbance.direction_deg}")
    return warnings


def validate_scenario(s: Scenario, where: str | None = None) -> list[str]:
    """Check everything a run needs before it starts and return the warnings (one-line strings
    in the error format). Raises :class:`ScenarioError` at the first error. Errors and warnings
    name ``where`` first when given (the loader names the source itself)."""
    with labelled(where):
        warnings = _checked(s)
    return warnings if where is None else [f"{where}: {warning}" for warning in warnings]


def _checked(s: Scenario) -> list[str]:
    """:func:`validate_scenario` without the source."""
    warnings = []
    if s.name:
        check_file_name("name", s.name)
    with _key_path_errors("arm."):
        plant = s.plant()
    n = plant.num_joints
    model = plant
    if s.controller_arm is not None:
        for key in ("strength", "fatigue"):
            if getattr(s.controller_arm, key) is not None:
                # The controller's model bounds its torques by the plant's own muscles.
                fail(f"controller_arm.{key}", f"must be null: the controller's model takes the "
                     f"muscles of the plant (give them as arm.{key})",
                     getattr(s.controller_arm, key))
        if s.controller_arm.a is not None and len(s.controller_arm.a) != n:
            fail("controller_arm.a", f"must have the plant's {n} joints", s.controller_arm.a)
        with _key_path_errors("controller_arm."):
            model = s.model()
        if model.num_joints != n:
            given = "preset" if s.controller_arm.preset is not None else "a"
            fail(f"controller_arm.{given}", f"must have the plant's {n} joints",
                 s.controller_arm.preset if given == "preset" else list(model.a))
    with _key_path_errors():
        s.controller.validate(n, where="controller")
        for key, arm in (("arm", s.arm), ("controller_arm", s.controller_arm)):
            if arm is not None and arm.joint_stops is not None:
                arm.joint_stops.validate(n, where=f"{key}.joint_stops")
        if s.arm.strength is not None:
            s.arm.strength.validate(plant.q_lower, plant.q_upper)
    if s.arm.strength is not None and s.controller.solver == "sqp":
        # The SQP handles one nonlinear equality (the dynamics); the surfaces' torque limits
        # depend on the predicted state, a second nonlinear constraint it would drop.
        fail("controller.solver", "must be snopt or ipopt with arm.strength (the sqp path does "
             "not bound torques by the strength surfaces)", "sqp")
    if s.arm.fatigue is not None:
        with _key_path_errors():
            s.arm.fatigue.validate(n)
    if s.arm.fatigue is not None or s.arm.strength is not None:
        pushes = [PointForce(d.link, d.local_point(plant), force_vector(d, 0.0))
                  for d in s.disturbances if d.start <= 0.0 < d.end]
        for j, needed, lower, upper in hold_beyond_strength(plant, s.initial_q, pushes,
                                                            s.strength()):
            warnings.append(
                f"initial_q[{j}]: holding the initial posture against gravity and the pushes at "
                f"t = 0 needs {needed:.4g} N m at joint {j + 1}, beyond its fresh strength "
                f"[{lower:.4g}, {upper:.4g}] N m: the muscles cannot hold it from the first "
                f"instant, got {float(s.initial_q[j])}")

    _positive("duration", s.duration, "s")
    _positive("log_period", s.log_period, "s")
    _positive("max_speed", s.max_speed, "rad/s")
    if s.log_period > s.duration:
        fail("log_period", f"must be <= duration = {s.duration} s", s.log_period)
    if s.controller.dt > s.duration:
        warnings.append(f"controller.dt: longer than the run (duration {s.duration} s), so the "
                        f"controller solves once, at t = 0, got {s.controller.dt}")
    if s.log_period > s.controller.dt:
        # The logs must see every controller update (diagrams.simulation.simulate).
        fail("log_period", f"must be <= controller.dt = {s.controller.dt} s, the controller's "
             f"update period", s.log_period)

    q0 = _finite_list("initial_q", s.initial_q, n, "rad")
    v0 = _finite_list("initial_v", s.initial_v, n, "rad/s")
    qd = _finite_list("desired_q", s.desired_q, n, "rad")
    _finite_list("desired_v", s.desired_v, n, "rad/s")
    warnings += unreachable_targets(plant, qd, "desired_q")
    for i in range(n):
        lower, upper = plant.q_lower[i], plant.q_upper[i]
        if not lower <= q0[i] <= upper:
            fail(f"initial_q[{i}]", f"must be within joint {i + 1}'s limits [{lower}, {upper}] "
                 f"rad (arm.q_lower, arm.q_upper)", float(q0[i]))
        if abs(v0[i]) > s.max_speed:
            fail(f"initial_v[{i}]", f"must be within max_speed = {s.max_speed} rad/s",
                 float(v0[i]))
        if model is not plant and not model.q_lower[i] <= q0[i] <= model.q_upper[i]:
            warnings.append(
                f"initial_q[{i}]: outside the controller_arm's limits [{model.q_lower[i]}, "
                f"{model.q_upper[i]}] rad, so its first solves are infeasible, "
                f"got {float(q0[i])}")

    if s.desired is not None:
        warnings += _reach_warnings(s, plant)
    for i, disturbance in enumerate(s.disturbances):
        with _key_path_errors():
            disturbance.validate(plant, where=f"disturbances[{i}]")
        warnings += _disturbance_warnings(disturbance, s, f"disturbances[{i}]")

    config = s.simulator
    schemes = GetIntegrationSchemes()
    if config.integration_scheme not in schemes:
        fail("simulator.integration_scheme", f"must be one of {', '.join(schemes)}",
             config.integration_scheme)
    _positive("simulator.max_step_size", config.max_step_size, "s")
    _positive("simulator.accuracy", config.accuracy, "")
    if config.start_time != 0:
        fail("simulator.start_time", "must be 0 (every run starts at t = 0)", config.start_time)
    if not (math.isfinite(config.target_realtime_rate) and config.target_realtime_rate >= 0):
        fail("simulator.target_realtime_rate", "must be a finite number >= 0",
             config.target_realtime_rate)
    if config.accuracy < ACCURACY_FLOOR:
        fail("simulator.accuracy", f"must be >= {ACCURACY_FLOOR:g}: below it round-off, not the "
             f"integrator, sets the error and the steps shrink towards nothing", config.accuracy)
    _check_stiffness(s, plant, q0)
    return warnings


def _reach_warnings(s: Scenario, plant) -> list[str]:
    """A reach that never acts, or that no controller update (or only one) sees, and a reach's
    posture out of the arm's limits."""
    warnings = []
    reaches = s.desired.reaches
    for k, reach in enumerate(reaches):
        path = f"desired.reaches[{k}]"
        if reach.start >= s.duration:
            warnings.append(f"{path}.start: at or after the end of the run (duration "
                            f"{s.duration} s), so it never acts, got {reach.start}")
        else:
            end = min(reaches[k + 1].start if k + 1 < len(reaches) else s.duration, s.duration)
            if not _an_update_within(reach.start, end, s.controller.dt):
                warnings.append(
                    f"{path}.start: no controller update (every controller.dt = "
                    f"{s.controller.dt} s) falls between it and {end} s, when the "
                    f"{'next reach starts' if end < s.duration else 'run ends'}, so the "
                    f"controller never steers to this reach, got {reach.start}")
            elif end < s.duration and end - reach.start < s.controller.dt - 1e-9:
                warnings.append(
                    f"{path}.start: less than controller.dt = {s.controller.dt} s before the "
                    f"next reach's start {end} s, so the controller plans for this reach once "
                    f"at most, got {reach.start}")
        warnings += unreachable_targets(plant, reach.q or [], f"{path}.q")
    return warnings


def _an_update_within(start: float, end: float, dt: float) -> bool:
    """Whether an update time m * dt (m = 0, 1, ...) lies in [start, end): the controller reads
    the desired state only then. The rounding slack keeps 0.1 = 2 * 0.05 an update time."""
    first = math.ceil(start / dt - 1e-9) * dt
    return first < end - 1e-12


def _check_stiffness(s: Scenario, plant, q0: np.ndarray) -> None:
    """Refuse a loop faster than STIFFNESS_LIMIT / simulator.max_step_size (see there).

    The observer's estimate obeys dr/dt = K (tau_ext - r) (systems.estimation.observer): its rate is
    its gain K. The quick action's joint j adds a spring kp_j and a damper kd_j on an inertia whose
    (M^-1)_jj at initial_q bounds the loop's rates from below: the largest eigenvalue of
    M^-1 diag(kp) is at least kp_j (M^-1)_jj, so sqrt(kp_j (M^-1)_jj) (1/s, the natural
    frequency) and kd_j (M^-1)_jj (1/s) are rates the integrator must follow.
    """
    from limb_mpc.systems.body import dynamics

    limit = STIFFNESS_LIMIT / s.simulator.max_step_size
    why = (f"{STIFFNESS_LIMIT:g} / simulator.max_step_size = {limit:.3g} 1/s: past it the "
           f"integrator must take steps {STIFFNESS_LIMIT:g} times shorter than max_step_size")
    observer = s.controller.observer
    if observer is not None and observer.gain > limit:
        fail("controller.observer.gain", f"must be <= {why}", observer.gain)
    action = s.controller.quick_action
    if action is None:
        return
    inverse_inertia = np.diag(np.linalg.inv(dynamics.mass_matrix(plant, q0)))
    for name, rate in (("kp", lambda k, m: math.sqrt(k * m)), ("kd", lambda k, m: k * m)):
        gains = list(getattr(action, name))
        for j, gain in enumerate(gains):
            joints = range(len(inverse_inertia)) if len(gains) == 1 else [j]
            worst = max(joints, key=lambda i: inverse_inertia[i])
            if rate(gain, inverse_inertia[worst]) > limit:
                bound = (limit ** 2 if name == "kp" else limit) / inverse_inertia[worst]
                unit = "N m/rad" if name == "kp" else "N m s/rad"
                fail(f"controller.quick_action.{name}[{j}]",
                     f"must be <= {bound:.3g} {unit} for joint {worst + 1} at initial_q, whose "
                     f"rate ({'sqrt(kp (M^-1)_jj)' if name == 'kp' else 'kd (M^-1)_jj'}) must "
                     f"be <= {why}", gain)
