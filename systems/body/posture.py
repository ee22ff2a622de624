"""Posture prediction: the joint angles with which the hand reaches a target (thesis section 3).

The thesis's controller is fed a desired posture by the posture-prediction model of Marler et al.
(2009), "Use of multi-objective optimization for digital human posture prediction", Engineering
Optimization 41, 925-943: the posture is the minimiser of human performance measures subject to
the hand at the target and the joints within their limits. Here it is one Drake
``MathematicalProgram`` over the joint angles q of any :class:`ArmParameters`:

    minimise    w_JD f_JD(q) + w_D f_D(q) + w_PE f_PE(q)
    subject to  p_hand(q) = target        (within ``tolerance``, checked after the solve)
                q_lower <= q <= q_upper

with Marler et al.'s three performance measures, each relative to a neutral posture q_N:

* joint displacement, ``f_JD = sum_i w_i (q_i - q_N,i)^2`` (rad^2);
* discomfort (Marler et al. 2005, the function of the 2009 study), the displacement normalised
  by each joint's range plus a penalty that grows as a joint nears a limit::

      f_D = (1/G) sum_i [gamma_i dq_i^2 + G QU_i + G QL_i],   dq_i = (q_i - q_N,i) / (q_U,i - q_L,i)
      QU_i = (0.5 sin(5 (q_U,i - q_i) / (q_U,i - q_L,i) + 1.571) + 0.5)^100,  QL_i likewise
             with (q_i - q_L,i)

  ``G = 1e6``; each penalty G Q is G at its limit and negligible (below G 2e-3) outside the
  last 10% of the joint's range, so that a posture at a limit is avoided when another reaches
  the target;
* potential energy, in the variation of the 2009 study: each segment's change in potential energy
  from the neutral posture, squared and summed, ``f_PE = sum_i (m_i g . (c_i(q) - c_i(q_N)))^2``
  (J^2), with c_i the segment's centre of mass. Marler et al. find it "not a significant factor
  in governing human posture", to be combined with the others: off by default.

The default weights and their sources are :class:`PostureWeights`'s and docs/posture.md's. The
gradients are exact: the costs and the hand constraint are evaluated on Drake's ``AutoDiffXd``
through :mod:`limb_mpc.systems.body.dynamics`, the recursion the plant uses.

The program is solved from several starts (the neutral posture and seeded random postures within
the limits, deterministic for a given ``seed``), so that a local minimum on the far side of the
workspace is not returned when a better one exists; the feasible posture of least objective is
returned. A target out of reach raises :class:`TargetOutOfReachError` naming the distance from the
target to the reachable set (found by the same program minimising the distance instead), or, with
``nearest=True``, returns the best posture at the nearest reachable point with a
:class:`TargetOutOfReachWarning`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver, SolverOptions

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters

__all__ = [
    "PostureWeights",
    "PosturePrediction",
    "TargetOutOfReachError",
    "TargetOutOfReachWarning",
    "predict_posture",
    "hand_position",
    "objective_terms",
    "neutral_posture",
    "is_planar",
    "SOLVERS",
]

SOLVERS = ("snopt", "ipopt")
# Marler et al. 2005: the discomfort's displacement term is divided by G so that the limit
# penalties G QU, G QL (between 0 and G) dominate it near a limit.
DISCOMFORT_G = 1.0e6
DEFAULT_TOLERANCE = 1e-7  # m
DEFAULT_STARTS = 8
# The solver's own feasibility tolerance on the hand constraint, far below ``tolerance``, so that
# a converged posture meets the acceptance test with room to spare.
_SOLVER_FEASIBILITY = 1e-10


class TargetOutOfReachError(ValueError):
    """The hand cannot reach the target within the joint limits. ``distance`` (m) is the target's
    distance to the reachable set, ``nearest_hand`` the reachable point nearest it."""

    def __init__(self, message: str, distance: float, nearest_hand: np.ndarray):
        super().__init__(message)
        self.distance = distance
        self.nearest_hand = nearest_hand


class TargetOutOfReachWarning(UserWarning):
    """``predict_posture(..., nearest=True)`` returned the posture at the nearest reachable point
    of a target out of reach."""


@dataclass(frozen=True)
class PostureWeights:
    """The weights of the objective sum: one per term, and per joint within a term.

    Term weights (Marler et al. 2009 combine the measures by an objective sum; equal weights on
    joint displacement and discomfort, potential energy off, as the study recommends it only in
    combination):

    * ``joint_displacement`` 1, ``discomfort`` 1, ``potential_energy`` 0.

    Per-joint weights, ``None`` for 1 on every joint:

    * ``joint``: w_i of the joint displacement;
    * ``discomfort_joint``: gamma_i of the discomfort. Marler et al. weight the spine and torso
      joints above the others (they set how the body shares a reach between torso and arm); the
      arm's joints carry 1, and every joint here is an arm joint;
    * ``segment``: a factor on each segment's squared energy change (the potential energy's
      sum runs over the links; 1 each).
    """

    joint_displacement: float = 1.0
    discomfort: float = 1.0
    potential_energy: float = 0.0
    joint: tuple | None = None
    discomfort_joint: tuple | None = None
    segment: tuple | None = None

    def per_joint(self, name: str, n: int) -> np.ndarray:
        """The per-joint weights ``name`` (``joint``, ``discomfort_joint``, ``segment``), (n,)."""
        value = getattr(self, name)
        if value is None:
            return np.ones(n)
        array = np.asarray(value, dtype=float).reshape(-1)
        if array.size == 1:
            array = np.full(n, array[0])
        if array.shape != (n,):
            raise ValueError(f"weights.{name}: must be 1 or one per joint ({n}), got "
                             f"{np.asarray(value).tolist()}")
        if not np.all(np.isfinite(array)) or np.any(array < 0):
            raise ValueError(f"weights.{name}: must be finite and >= 0, got {array.tolist()}")
        return array

    def validate(self, n: int) -> None:
        for name in ("joint_displacement", "discomfort", "potential_energy"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"weights.{name}: must be a finite number >= 0, got {value}")
        if self.joint_displacement == self.discomfort == self.potential_energy == 0:
            raise ValueError("weights: joint_displacement, discomfort and potential_energy must "
                             "not all be 0, got all 0")
        for name in ("joint", "discomfort_joint", "segment"):
            self.per_joint(name, n)


@dataclass
class PosturePrediction:
    """What :func:`predict_posture` found.

    ``q`` (n,) rad, the posture; ``success``: the hand is within ``tolerance`` of the target with
    every joint within its limits; ``distance`` (m) from the hand to the target; ``hand`` (3,) m,
    the hand's world position; ``terms``: each objective term at ``q``, unweighted
    (``joint_displacement`` rad^2, ``discomfort``, ``potential_energy`` J^2); ``objective``, their
    weighted sum; ``feasible_starts`` of ``starts`` tried reached the target; ``nearest``: the
    target was out of reach and ``q`` is the posture at the nearest reachable point.
    """

    q: np.ndarray
    success: bool
    distance: float
    hand: np.ndarray
    target: np.ndarray
    terms: dict
    objective: float
    feasible_starts: int
    starts: int
    solver: str
    nearest: bool = False
    neutral: np.ndarray = field(default_factory=lambda: np.zeros(0))


def is_planar(params: ArmParameters) -> bool:
    """Every joint axis along world z (every DH twist a multiple of pi): the arm moves in the
    x-y plane."""
    return bool(np.allclose(np.sin(params.alpha), 0.0, atol=1e-12))


def neutral_posture(params: ArmParameters) -> np.ndarray:
    """The default neutral posture q_N: each joint at the middle of its range.

    Marler et al. measure from an anatomical neutral posture (standing, the arms relaxed); an
    :class:`ArmParameters` names no such posture, so the middle of the range stands in for it, the
    one posture every arm has and the one the discomfort's limit penalties favour. Give
    ``neutral=`` for another.
    """
    return 0.5 * (params.q_lower + params.q_upper)


def hand_position(params: ArmParameters, q, hand_point=(0.0, 0.0, 0.0)) -> np.ndarray:
    """World position (3,) of ``hand_point`` of the last link's DH frame (default its origin)."""
    return dynamics.point_position(params, q, params.num_joints, hand_point)


def _segment_centres(params: ArmParameters, q) -> np.ndarray:
    """World centres of mass (n, 3) of the links at q."""
    A = dynamics.link_poses(params, q)
    return np.einsum("iab,ib->ia", A[:, :3, :3], params.com) + A[:, :3, 3]


def _terms(params, q, neutral, weights: PostureWeights, neutral_centres) -> dict:
    """The three measures of the module docstring at q (floats or AutoDiffXd). The potential
    energy is evaluated when it is weighted or ``neutral_centres`` (the neutral posture's
    centres of mass) are given, else left 0 (the program skips what it does not weigh)."""
    n = params.num_joints
    displacement = q - neutral
    span = params.q_upper - params.q_lower
    terms = {"joint_displacement": np.sum(weights.per_joint("joint", n) * displacement ** 2)}
    gamma = weights.per_joint("discomfort_joint", n)
    to_upper, to_lower = (params.q_upper - q) / span, (q - params.q_lower) / span
    penalty = ((0.5 * np.sin(5.0 * to_upper + 1.571) + 0.5) ** 100
               + (0.5 * np.sin(5.0 * to_lower + 1.571) + 0.5) ** 100)
    terms["discomfort"] = (np.sum(gamma * (displacement / span) ** 2) / DISCOMFORT_G
                           + np.sum(penalty))
    if weights.potential_energy > 0 or neutral_centres is not None:
        centres = _segment_centres(params, q)
        if neutral_centres is None:
            neutral_centres = _segment_centres(params, neutral)
        change = -(params.mass * ((centres - neutral_centres) @ params.gravity))
        terms["potential_energy"] = np.sum(weights.per_joint("segment", n) * change ** 2)
    else:
        terms["potential_energy"] = 0.0
    return terms


def objective_terms(params: ArmParameters, q, neutral=None,
                    weights: PostureWeights | None = None) -> dict:
    """Each term of the objective at posture ``q`` (floats), unweighted, and ``objective``, the
    weighted sum."""
    weights = weights or PostureWeights()
    neutral = neutral_posture(params) if neutral is None else np.asarray(neutral, float)
    q = np.asarray(q, float)
    terms = {k: float(v) for k, v in _terms(params, q, neutral, weights,
                                            _segment_centres(params, neutral)).items()}
    terms["objective"] = _weighted_sum(weights, terms)
    return terms


def _weighted_sum(weights: PostureWeights, terms: dict):
    """The objective sum of Marler et al.: each term times its weight."""
    return (weights.joint_displacement * terms["joint_displacement"]
            + weights.discomfort * terms["discomfort"]
            + weights.potential_energy * terms["potential_energy"])


def _target(params: ArmParameters, target) -> np.ndarray:
    try:
        target = np.array(target, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"target: must be [x, y] or [x, y, z] in m, got {target!r}") from None
    if target.size not in (2, 3):
        raise ValueError(f"target: must be [x, y] or [x, y, z] in m, got {target.tolist()}")
    if not np.all(np.isfinite(target)):
        raise ValueError(f"target: must be finite (m), got {target.tolist()}")
    if target.size == 2 and not is_planar(params):
        raise ValueError(f"target: [x, y] is a target in the plane of a planar arm; "
                         f"{params.name} moves in 3-D, give [x, y, z] (m), got {target.tolist()}")
    return target


def _starts(params: ArmParameters, neutral: np.ndarray, count: int, seed: int) -> np.ndarray:
    """The neutral posture (clipped into the limits), then seeded uniform random postures
    within the limits: (count, n)."""
    rng = np.random.default_rng(seed)
    random = rng.uniform(params.q_lower, params.q_upper, size=(max(count - 1, 0),
                                                                params.num_joints))
    return np.vstack([np.clip(neutral, params.q_lower, params.q_upper)[None], random])


def _solver(name: str):
    if name not in SOLVERS:
        raise ValueError(f"solver: must be one of {', '.join(SOLVERS)}, got {name!r}")
    solver = SnoptSolver() if name == "snopt" else IpoptSolver()
    if not solver.available() or not solver.enabled():
        raise ValueError(f"solver: {name} is not available in this Drake build")
    return solver


def _options() -> SolverOptions:
    options = SolverOptions()
    snopt, ipopt = SnoptSolver().solver_id(), IpoptSolver().solver_id()
    options.SetOption(snopt, "Major feasibility tolerance", _SOLVER_FEASIBILITY)
    options.SetOption(snopt, "Major optimality tolerance", 1e-9)
    options.SetOption(snopt, "Major iterations limit", 500)
    options.SetOption(ipopt, "tol", 1e-10)
    options.SetOption(ipopt, "constr_viol_tol", _SOLVER_FEASIBILITY)
    options.SetOption(ipopt, "max_iter", 1000)
    options.SetOption(ipopt, "print_level", 0)
    return options


class _Program:
    """The posture program (``mode="posture"``) or the nearest-reach program (``"distance"``:
    minimise |p_hand - target|^2 within the limits), built once and solved from each start."""

    def __init__(self, params, target, hand_point, neutral, weights, mode):
        self.params, self.target = params, target
        dims = target.size
        prog = MathematicalProgram()
        q = prog.NewContinuousVariables(params.num_joints, "q")
        prog.AddBoundingBoxConstraint(params.q_lower, params.q_upper, q)

        def hand(x):
            return hand_position(params, x, hand_point)[:dims]

        if mode == "posture":
            neutral_centres = (_segment_centres(params, neutral)
                               if weights.potential_energy > 0 else None)

            def cost(x):
                return _weighted_sum(weights, _terms(params, x, neutral, weights,
                                                     neutral_centres))

            prog.AddCost(cost, q)
            prog.AddConstraint(hand, target, target, q, description="hand_at_target")
        else:
            prog.AddCost(lambda x: np.sum((hand(x) - target) ** 2), q)
        self.prog, self.q = prog, q

    def solve(self, solver, options, start):
        result = solver.Solve(self.prog, start, options)
        return np.clip(result.GetSolution(self.q), self.params.q_lower, self.params.q_upper)


def _distance(params, q, target, hand_point) -> tuple[float, np.ndarray]:
    """The hand's distance from the target (inf for a non-finite posture) and its position."""
    hand = hand_position(params, q, hand_point)
    distance = float(np.linalg.norm(hand[:target.size] - target))
    return (distance if np.isfinite(distance) else math.inf), hand


def predict_posture(params: ArmParameters, target, *, hand_point=(0.0, 0.0, 0.0),
                    neutral=None, weights: PostureWeights | None = None,
                    tolerance: float = DEFAULT_TOLERANCE, starts: int = DEFAULT_STARTS,
                    seed: int = 0, solver: str = "snopt", nearest: bool = False
                    ) -> PosturePrediction:
    """The posture that puts the hand at ``target``, by the program of the module docstring.

    ``target`` is [x, y, z] m in the world frame, or [x, y] for a planar arm (the plane of its
    motion). ``hand_point`` is the hand point in the last link's DH frame (m; default the frame's
    origin, the tip of the thesis limb's hand). ``neutral`` (n,) rad is q_N (default
    :func:`neutral_posture`). ``tolerance`` (m) is how far from the target the hand may end.
    ``starts`` postures are tried (the neutral one and ``starts - 1`` random ones drawn with
    ``seed``); ``solver`` is ``"snopt"`` or ``"ipopt"``.

    Raises :class:`TargetOutOfReachError` when no posture within the limits puts the hand within
    ``tolerance`` of the target, naming the distance to the reachable set; with ``nearest=True``
    the posture at the nearest reachable point is returned instead (``success`` False,
    ``nearest`` True) with a :class:`TargetOutOfReachWarning`.
    """
    n = params.num_joints
    target = _target(params, target)
    weights = weights or PostureWeights()
    weights.validate(n)
    neutral = neutral_posture(params) if neutral is None else np.asarray(neutral, float)
    if neutral.shape != (n,) or not np.all(np.isfinite(neutral)):
        raise ValueError(f"neutral: must be {n} finite joint angles (rad), got "
                         f"{np.asarray(neutral).tolist()}")
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance: must be a finite number > 0 m, got {tolerance}")
    if int(starts) != starts or starts < 1:
        raise ValueError(f"starts: must be an integer >= 1, got {starts}")
    starts = int(starts)
    hand_point = _hand_point(hand_point)
    chosen, options = _solver(solver), _options()
    initial = _starts(params, neutral, starts, seed)

    program = _Program(params, target, hand_point, neutral, weights, "posture")
    best, feasible = None, 0
    if np.linalg.norm(target) <= _reach_bound(params, hand_point) + tolerance:
        best, feasible = _best_feasible(program, chosen, options, initial, params, target,
                                        hand_point, neutral, weights, tolerance)
    if best is None:
        # No start reached the target: how far is it from what the arm can reach?
        reach = _Program(params, target, hand_point, neutral, weights, "distance")
        closest = min((reach.solve(chosen, options, start) for start in initial),
                      key=lambda q: _distance(params, q, target, hand_point)[0])
        gap, nearest_hand = _distance(params, closest, target, hand_point)
        if gap <= tolerance:
            # Reachable, but no start converged onto it: start from the nearest posture.
            best, feasible = _best_feasible(program, chosen, options, closest[None], params,
                                            target, hand_point, neutral, weights, tolerance)
        if best is None and gap > tolerance:
            where = ", ".join(f"{x:.6g}" for x in nearest_hand[:target.size])
            message = (f"target: {target.tolist()} m is out of reach of {params.name}: "
                       f"{gap:.6g} m from the nearest point the hand ({_point_name(hand_point)}) "
                       f"reaches within the joint limits, [{where}] m")
            if not nearest:
                raise TargetOutOfReachError(message, gap, nearest_hand)
            warnings.warn(message + "; returning the posture that reaches that point",
                          TargetOutOfReachWarning, stacklevel=2)
            return _nearest_prediction(params, nearest_hand[:target.size], target, hand_point,
                                       neutral, weights, tolerance, starts, seed, solver,
                                       closest)
        if best is None:
            raise RuntimeError(f"target: {target.tolist()} m: the hand reaches it within the "
                               f"limits (posture {closest.tolist()}) but the {solver} posture "
                               f"program did not converge from {starts + 1} starts")
    return _prediction(params, best, target, hand_point, neutral, weights, tolerance, feasible,
                       starts, solver)


def _reach_bound(params: ArmParameters, hand_point) -> float:
    """No hand position lies farther than this from the world origin (m): each joint's frame is
    at most sqrt(a_i^2 + d_i^2) from the previous one, the hand point |hand_point| from the last.
    A target beyond it skips straight to the distance to the reachable set."""
    return float(np.sum(np.hypot(params.a, params.d)) + np.linalg.norm(hand_point))


def _hand_point(hand_point) -> np.ndarray:
    try:
        point = np.array(hand_point, dtype=float)
    except (TypeError, ValueError):
        point = None
    if point is None or point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ValueError(f"hand_point: must be [x, y, z] m in the last link's DH frame, finite, "
                         f"got {hand_point!r}")
    return point


def _point_name(hand_point) -> str:
    if not np.any(hand_point):
        return "the last frame's origin"
    return f"point {np.asarray(hand_point).tolist()} of the last link"


def _best_feasible(program, solver, options, initial, params, target, hand_point, neutral,
                   weights, tolerance):
    """The posture of least objective among the starts' solutions within ``tolerance`` (or
    None), and how many were."""
    best, best_objective, feasible = None, math.inf, 0
    for start in initial:
        q = program.solve(solver, options, start)
        if not _distance(params, q, target, hand_point)[0] <= tolerance:  # NaN: not feasible
            continue
        feasible += 1
        objective = objective_terms(params, q, neutral, weights)["objective"]
        if objective < best_objective:
            best, best_objective = q, objective
    return best, feasible


def _prediction(params, q, target, hand_point, neutral, weights, tolerance, feasible, starts,
                solver, nearest=False) -> PosturePrediction:
    distance, hand = _distance(params, q, target, hand_point)
    terms = objective_terms(params, q, neutral, weights)
    objective = terms.pop("objective")
    within = bool(np.all(q >= params.q_lower) and np.all(q <= params.q_upper))
    return PosturePrediction(q=q, success=bool(distance <= tolerance and within and not nearest),
                             distance=distance, hand=hand, target=target, terms=terms,
                             objective=objective, feasible_starts=feasible, starts=starts,
                             solver=solver, nearest=nearest, neutral=neutral)


def _nearest_prediction(params, reachable, target, hand_point, neutral, weights, tolerance,
                        starts, seed, solver, closest) -> PosturePrediction:
    """The best posture at the reachable point nearest an out-of-reach target; the closest
    posture itself if that program does not converge onto the point."""
    try:
        at_reach = predict_posture(params, reachable, hand_point=hand_point, neutral=neutral,
                                   weights=weights, tolerance=max(tolerance, 1e-9),
                                   starts=starts, seed=seed, solver=solver)
        q, feasible = at_reach.q, at_reach.feasible_starts
    except (TargetOutOfReachError, RuntimeError):
        q, feasible = closest, 0
    return _prediction(params, q, target, hand_point, neutral, weights, tolerance, feasible,
                       starts, solver, nearest=True)
