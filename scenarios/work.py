"""How much work a scenario asks for, estimated before it runs, and the caps past which a run is
refused unless forced (``limb-mpc run --force``).

Every value of a scenario can be valid and the run still take days or fill the memory:
``duration: 1e9``, ``log_period: 1e-9``, ``simulator.max_step_size: 1e-12``, a ``max_speed``
(and so an ``initial_v``) of 1e6 rad/s. The estimates below are lower bounds read off the
resolved scenario, each with a cap far above any scenario of the thesis's (Case 1: 100
controller updates, at least 500 integrator steps, 501 samples, 5 s paced at real time):

========================  ====================================  ==========
estimate                  from                                  cap
========================  ====================================  ==========
controller updates        duration / controller.dt              200 000
integrator steps          duration / simulator.max_step_size    1 000 000
logged samples            duration / log_period                 1 000 000
joint speed (rad/s)       max_speed, which bounds initial_v     1 000
paced wall time (s)       duration / simulator.target_realtime_rate  86 400
animation frames          fps * the run's simulated time        10 000
========================  ====================================  ==========

(A run at the caps takes hours: a controller update costs milliseconds, an integrator step a
fraction of one.) The joint speed is capped because the error-controlled integrator's step
shrinks as the arm speeds up: an arm turning at 1e6 rad/s takes steps of nanoseconds.

The estimates are lower bounds: a stiff run (an accuracy near its floor, a stiff observer or
quick action) takes far more steps than ``duration / max_step_size``. Every run therefore also
carries a budget (:func:`run_budget`) that the simulation enforces as it goes
(``limb_mpc.diagrams.simulation.simulate``), stopping a run past it as diverged with the reason:

========================  =====================================================================
budget                    value
========================  =====================================================================
integrator steps          max(20 000, 100 * duration / simulator.max_step_size)
wall time (s)             60 + 1 per controller update + the paced wall time
========================  =====================================================================

The bundled runs take a few to a few tens of times the estimate (the stiffest, the quick
action's loop, the most; docs/performance.md), so a run past 100 times it is crawling, not
working; a controller update takes milliseconds, so a second per update is a run that is
stuck.
The budget is not lifted by ``--force``: it bounds the run the caps let through.
"""

import math
from dataclasses import dataclass

from limb_mpc.scenarios.errors import ScenarioError, labelled
from limb_mpc.scenarios.schema import Scenario

__all__ = ["WorkCaps", "CAPS", "RunBudget", "run_budget", "check_work", "check_frames"]


@dataclass(frozen=True)
class WorkCaps:
    """The caps of the module docstring's table."""

    controller_updates: float = 2e5
    integrator_steps: float = 1e6
    logged_samples: float = 1e6
    joint_speed: float = 1e3  # rad/s
    paced_wall_time: float = 86400.0  # s
    animation_frames: float = 1e4


CAPS = WorkCaps()


@dataclass(frozen=True)
class RunBudget:
    """What one run may spend as it goes (the module docstring's second table)."""

    integrator_steps: int
    wall_time_s: float


# The budget's factors (the module docstring's second table).
BUDGET_MIN_STEPS = 20_000
BUDGET_STEPS_PER_ESTIMATE = 100
BUDGET_BASE_WALL_TIME = 60.0  # s
BUDGET_WALL_TIME_PER_UPDATE = 1.0  # s


def run_budget(duration: float, max_step_size: float, controller_dt: float,
               target_realtime_rate: float = 0.0) -> RunBudget:
    """The integrator steps and wall time a run of ``duration`` s may take (module docstring)."""
    steps = max(BUDGET_MIN_STEPS, BUDGET_STEPS_PER_ESTIMATE * duration / max_step_size)
    paced = duration / target_realtime_rate if target_realtime_rate > 0 else 0.0
    wall = (BUDGET_BASE_WALL_TIME + BUDGET_WALL_TIME_PER_UPDATE * duration / controller_dt
            + paced)
    return RunBudget(int(min(steps, 2**62)), float(wall))
_FORCE = "rerun with --force to run it anyway"


def _count(value: float) -> str:
    return f"{value:.3g}"


def _refuse(path: str, what: str, cap: str, value) -> None:
    raise ScenarioError(f"{path}: {what}, past the cap of {cap} ({_FORCE}), got {value}")


def _per_period(s: Scenario, period_path: str, period: float, default: float,
                noun: str, cap: float) -> None:
    """``duration / period`` of ``noun`` against ``cap``; the period is blamed when it is below
    its default, else the duration."""
    count = s.duration / period
    if count <= cap:
        return
    if period < default:
        _refuse(period_path, f"{_count(count)} {noun} in duration = {s.duration} s",
                f"{cap:.0f}", period)
    _refuse("duration", f"{_count(count)} {noun} at {period_path} = {period} s",
            f"{cap:.0f}", s.duration)


def check_work(s: Scenario, caps: WorkCaps | None = CAPS) -> None:
    """Raise :class:`ScenarioError` naming the field if the validated scenario ``s`` asks for
    more work than ``caps`` allow (None: no caps)."""
    if caps is None:
        return
    defaults = Scenario()
    _per_period(s, "controller.dt", s.controller.dt, defaults.controller.dt,
                "controller updates", caps.controller_updates)
    _per_period(s, "simulator.max_step_size", s.simulator.max_step_size,
                defaults.simulator.max_step_size, "integrator steps or more",
                caps.integrator_steps)
    _per_period(s, "log_period", s.log_period, defaults.log_period, "logged samples",
                caps.logged_samples)
    if s.max_speed > caps.joint_speed:
        _refuse("max_speed", "a joint this fast takes the integrator ever smaller steps",
                f"{caps.joint_speed:g} rad/s", s.max_speed)
    rate = s.simulator.target_realtime_rate
    if rate > 0 and s.duration / rate > caps.paced_wall_time:
        _refuse("simulator.target_realtime_rate",
                f"paced to take {_count(s.duration / rate)} s of wall time for duration = "
                f"{s.duration} s", f"{caps.paced_wall_time:.0f} s", rate)


def check_frames(simulated_time: float, fps: float, where: str,
                 caps: WorkCaps | None = CAPS) -> None:
    """Raise :class:`ScenarioError`, naming ``where`` (the run), if an animation at ``fps`` of
    ``simulated_time`` s has more frames than the cap."""
    if caps is None or not math.isfinite(simulated_time):
        return
    frames = math.floor(simulated_time * fps) + 1
    if frames > caps.animation_frames:
        with labelled(where):
            _refuse("--fps", f"{_count(frames)} frames for the run's {simulated_time:g} s",
                    f"{caps.animation_frames:.0f} frames", fps)
