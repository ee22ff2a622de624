"""The controller's settings (thesis Table 5) and the checks that name a bad field.

:class:`MpcSettings` configures :class:`limb_mpc.systems.control.mpc_problem.MpcProblem` (the
optimal-control problem) and :class:`limb_mpc.systems.control.mpc.ModelPredictiveController` (the
LeafSystem around it); the optional disturbance observer, PD quick action and sensing model are
fields of it.
"""

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from limb_mpc.systems.codegen import kernels
from limb_mpc.systems.estimation.sensing import SensingSettings, check_joint_gains
from limb_mpc.systems.field_doc import doc

__all__ = ["MpcSettings", "ObserverSettings", "QuickActionSettings"]

TORQUE_MODES = ("constant", "per_step")
SOLVERS = ("snopt", "ipopt", "sqp")
KNOWN_FORCE_SAMPLING = ("mean", "point")
RESIDUAL_EVALUATORS = ("auto",) + kernels.BACKENDS
INFEASIBLE_LIMITS = ("relax", "hold")
MAX_WINDOW_STEPS = 200


@dataclass
class ObserverSettings:
    """The disturbance observer (systems.estimation.observer) that makes the controller offset-free:
    its estimate of the external joint torque enters the model as a generalised force held over the
    window. ``gain`` (1/s) is the observer's bandwidth: the estimate follows a step of the
    external torque as 1 - exp(-gain t) (95% after 3/gain s)."""

    gain: float = field(default=20.0, metadata=doc(
        "1/s", "> 0, finite", "the observer's bandwidth: a step of external torque is estimated "
        "as 1 - exp(-gain t), 95% after 3 / gain s"))


@dataclass
class QuickActionSettings:
    """The PD quick action between re-plans (the thesis's chapter 5, after Silva et al. 2008):
    tau = tau_mpc + kp (q_pred(t) - q) + kd (v_pred(t) - v), clipped to the torque limits, where
    q_pred, v_pred continue the controller's own plan from its last update (the first predicted
    step, q_0 + s v_0 + s^2/2 a_0 at s = t - t_update). When the arm follows the plan it adds
    nothing; a push the plan did not expect is resisted at once instead of at the next update.
    One gain for every joint or one per joint. Stiff gains on the light hand make the plant
    stiff: the integrator then takes smaller steps."""

    kp: list[float] = field(default_factory=lambda: [20.0], metadata=doc(
        "N m/rad", "1 or one per joint, finite, >= 0",
        "the quick action's stiffness toward the controller's plan between updates"))
    kd: list[float] = field(default_factory=lambda: [1.0], metadata=doc(
        "N m s/rad", "1 or one per joint, finite, >= 0",
        "its damping toward the plan's joint velocities"))


@dataclass
class MpcSettings:
    """Controller settings (thesis Table 5). Weights are one value for every joint or one per
    joint; the defaults are the thesis's W1 = 3282.806, W2 = 10, W3 = 0.1. Each field's
    metadata ``doc`` is its unit, allowed values and meaning (systems.field_doc)."""

    dt: float = field(default=0.05, metadata=doc(
        "s", "> 0, finite", "the controller's update period and prediction step"))
    window_steps: int = field(default=2, metadata=doc(
        "", f"integer 1..{MAX_WINDOW_STEPS}", "prediction window k, in steps of `dt`"))
    w1: list[float] = field(default_factory=lambda: [3282.806], metadata=doc(
        "", "1 or one per joint, >= 0", "joint-angle error weight"))
    w2: list[float] = field(default_factory=lambda: [10.0], metadata=doc(
        "", "1 or one per joint, >= 0", "joint-velocity error weight"))
    w3: list[float] = field(default_factory=lambda: [0.1], metadata=doc(
        "", "1 or one per joint, >= 0 (w1, w2, w3 not all 0)", "torque weight"))
    torque_mode: str = field(default="constant", metadata=doc(
        "", "`constant`, `per_step`",
        "one torque held over the window (thesis eq 3.5) or one per step"))
    solver: str = field(default="snopt", metadata=doc(
        "", "`snopt`, `ipopt`, `sqp`",
        "the nonlinear-program solver: SNOPT, IPOPT, or the project's SQP (exact Hessian, a "
        "dense QP a step; docs/formulation.md)"))
    initial_torque: list[float] = field(default_factory=lambda: [1.0], metadata=doc(
        "N m", "1 or one per joint, finite", "the torque before the first solve, and its first "
        "guess"))
    known_force_sampling: str = field(default="mean", metadata=doc(
        "", "`mean`, `point`",
        "a `known` force previewed as its mean over each step or its value at the step's start"))
    tolerance: float = field(default=1e-6, metadata=doc(
        "", "> 0, finite", "the solver's optimality and feasibility tolerance (`sqp`: its step, "
        "relative, and its residual, N m)"))
    max_iterations: int = field(default=500, metadata=doc(
        "", "integer >= 1", "the solver's iteration limit (`sqp`: SQP iterations)"))
    residual_evaluator: str = field(default="auto", metadata=doc(
        "", "`auto`, `compiled`, `numpy`",
        "how the dynamics residual is evaluated: `auto` compiles it from the recursion where a C "
        "compiler is found, else numpy (same numbers to round-off, slower); `LIMB_MPC_KERNEL` "
        "overrides it"))
    infeasible_limits: str = field(default="relax", metadata=doc(
        "", "`relax`, `hold`",
        "when the predicted angles cannot all be kept within the joint limits: `relax` solves "
        "once more without them (attempt 4), `hold` holds the last torque"))
    observer: ObserverSettings | None = field(default=None, metadata=doc(
        "", "null, or observer settings, below",
        "a disturbance observer whose estimate of the unmodelled external joint torque enters "
        "the model over the window (offset-free control); null: none, the thesis's controller"))
    quick_action: QuickActionSettings | None = field(default=None, metadata=doc(
        "", "null, or quick-action gains, below",
        "a PD term between updates, tau = tau_mpc + kp (q_plan(t) - q) + kd (v_plan(t) - v), "
        "clipped to the torque limits, following the controller's own plan; null: the torque "
        "is held (the thesis)"))
    sensing: SensingSettings | None = field(default=None, metadata=doc(
        "", "null, or sensing settings, below",
        "noise and delay on the state the controller and its observer see; null: the true "
        "state at once"))

    def __post_init__(self):
        for name in ("w1", "w2", "w3", "initial_torque"):
            value = getattr(self, name)
            if np.isscalar(value):
                setattr(self, name, [float(value)])

    def validate(self, num_joints: int, where: str = "controller") -> None:
        """Raise ValueError naming the field, the allowed range and the value."""
        def finite(name, value):
            if not math.isfinite(value):
                raise ValueError(f"{where}.{name}: must be finite, got {value}")

        finite("dt", self.dt)
        if self.dt <= 0:
            raise ValueError(f"{where}.dt: must be > 0 s, got {self.dt}")
        if not _is_whole(self.window_steps) or not 1 <= self.window_steps <= MAX_WINDOW_STEPS:
            # The program grows with the window (a solve at k = 20 takes tens of ms), so a
            # typo such as 1e9 is refused instead of building a program that never finishes.
            raise ValueError(f"{where}.window_steps: must be an integer in 1..{MAX_WINDOW_STEPS}, "
                             f"got {self.window_steps}")
        for name in ("w1", "w2", "w3", "initial_torque"):
            values = getattr(self, name)
            if len(values) not in (1, num_joints):
                raise ValueError(f"{where}.{name}: must have 1 or {num_joints} entries, "
                                 f"got {len(values)}: {list(values)}")
            for j, value in enumerate(values):
                finite(f"{name}[{j}]", value)
                if name != "initial_torque" and value < 0:
                    raise ValueError(f"{where}.{name}[{j}]: must be >= 0, got {value}")
        if not any(value > 0 for name in ("w1", "w2", "w3") for value in getattr(self, name)):
            raise ValueError(f"{where}.w1: the weights w1, w2, w3 must not all be zero, "
                             f"got w1 = {self.w1}, w2 = {self.w2}, w3 = {self.w3}")
        for name, allowed in (("torque_mode", TORQUE_MODES), ("solver", SOLVERS),
                              ("known_force_sampling", KNOWN_FORCE_SAMPLING),
                              ("residual_evaluator", RESIDUAL_EVALUATORS),
                              ("infeasible_limits", INFEASIBLE_LIMITS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{where}.{name}: must be one of {', '.join(allowed)}, "
                                 f"got {getattr(self, name)!r}")
        if self.observer is not None:
            gain = self.observer.gain
            if isinstance(gain, bool) or not isinstance(gain, (int, float)) \
                    or not math.isfinite(gain) or gain <= 0:
                raise ValueError(f"{where}.observer.gain: must be a finite number > 0 1/s, "
                                 f"got {gain}")
        if self.sensing is not None:
            self.sensing.validate(num_joints, where=f"{where}.sensing")
            if self.sensing.delay and self.observer is not None:
                # The observer would pair a delayed state with the torque applied now.
                raise ValueError(f"{where}.sensing.delay: must be 0 with an observer "
                                 f"({where}.observer), got {self.sensing.delay}")
        if self.quick_action is not None:
            for name in ("kp", "kd"):
                check_joint_gains(f"{where}.quick_action.{name}",
                                  getattr(self.quick_action, name), num_joints)
        finite("tolerance", self.tolerance)
        if self.tolerance <= 0:
            raise ValueError(f"{where}.tolerance: must be > 0, got {self.tolerance}")
        if not _is_whole(self.max_iterations) or self.max_iterations < 1:
            raise ValueError(f"{where}.max_iterations: must be an integer >= 1, "
                             f"got {self.max_iterations}")

    def per_joint(self, name: str, num_joints: int) -> np.ndarray:
        values = np.asarray(getattr(self, name), dtype=float)
        return np.broadcast_to(values, (num_joints,)).copy()


def _is_whole(value) -> bool:
    """Whether ``value`` is a whole number (1, 3.0), so that int() of it neither fails (inf,
    nan, text) nor rounds."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        return False
    if isinstance(value, numbers.Integral):  # math.isfinite cannot take an int past 1e308
        return True
    return math.isfinite(value) and int(value) == value

