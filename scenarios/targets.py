"""A scenario's hand targets turned into desired postures, once per load.

``desired: {target: [x, y], ...}`` (or ``desired.reaches``, a reaching task) is resolved here
into joint angles by :func:`limb_mpc.systems.body.posture.predict_posture` on the simulated arm:
``desired_q`` becomes the first posture, and each target's posture is recorded in its
``predicted_q``, which the resolved ``scenario.yaml`` keeps. The prediction runs again on every
load (it is seeded, so a rerun gets the same bits), so an edited target, arm or weight never runs
with a stale posture; identical predictions within one process are reused.

Errors name the key path: a target out of reach is ``desired.target: ... out of reach ...``
(``desired.reaches[1].target`` in a task), with the distance to the reachable set.
"""

import math
import warnings
from typing import Mapping

import numpy as np

from limb_mpc.scenarios.errors import ScenarioError, fail
from limb_mpc.scenarios.schema import DesiredConfig, Scenario
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.posture import (SOLVERS, PostureWeights, TargetOutOfReachError,
                                           TargetOutOfReachWarning, predict_posture)

__all__ = ["resolve_desired", "MAX_STARTS"]

MAX_STARTS = 100
_CACHE: dict = {}
_CACHE_SIZE = 256


def _check_options(desired: DesiredConfig, n: int) -> None:
    for key in ("joint_displacement", "discomfort", "potential_energy"):
        value = getattr(desired, key)
        if not (math.isfinite(value) and value >= 0):
            fail(f"desired.{key}", "must be a finite number >= 0", value)
    if desired.joint_displacement == desired.discomfort == desired.potential_energy == 0:
        fail("desired.joint_displacement", "must not be 0 with desired.discomfort and "
             "desired.potential_energy 0 too (the objective would be empty)", 0.0)
    for key in ("joint_weights", "discomfort_weights", "segment_weights"):
        values = getattr(desired, key)
        if values is None:
            continue
        if len(values) not in (1, n):
            fail(f"desired.{key}", f"must be 1 or one per joint ({n}) weight", values)
        for i, value in enumerate(values):
            if not (math.isfinite(value) and value >= 0):
                fail(f"desired.{key}[{i}]", "must be a finite number >= 0", value)
    if len(desired.hand_point) != 3 or not all(map(math.isfinite, desired.hand_point)):
        fail("desired.hand_point", "must be [x, y, z], finite (m, in the last link's "
             "DH frame)", desired.hand_point)
    if desired.neutral_q is not None:
        if len(desired.neutral_q) != n or not all(map(math.isfinite, desired.neutral_q)):
            fail("desired.neutral_q", f"must be one finite angle per joint ({n}, rad)",
                 desired.neutral_q)
    if not (math.isfinite(desired.tolerance) and desired.tolerance > 0):
        fail("desired.tolerance", "must be a finite number > 0 m", desired.tolerance)
    if not 1 <= desired.starts <= MAX_STARTS:
        fail("desired.starts", f"must be an integer 1..{MAX_STARTS}", desired.starts)
    if desired.seed < 0:
        fail("desired.seed", "must be an integer >= 0", desired.seed)
    if desired.solver not in SOLVERS:
        fail("desired.solver", f"must be one of {', '.join(SOLVERS)}", desired.solver)


def _weights(desired: DesiredConfig) -> PostureWeights:
    def tuple_or_none(values):
        return None if values is None else tuple(float(v) for v in values)

    return PostureWeights(joint_displacement=desired.joint_displacement,
                          discomfort=desired.discomfort,
                          potential_energy=desired.potential_energy,
                          joint=tuple_or_none(desired.joint_weights),
                          discomfort_joint=tuple_or_none(desired.discomfort_weights),
                          segment=tuple_or_none(desired.segment_weights))


def _arm_key(arm: ArmParameters) -> tuple:
    return tuple(np.asarray(getattr(arm, name)).tobytes()
                 for name in ("a", "d", "alpha", "theta_offset", "mass", "com", "q_lower",
                              "q_upper", "gravity"))


def _predict(arm: ArmParameters, target, desired: DesiredConfig, path: str,
             notes: list) -> list[float]:
    """The posture for one target, or a ScenarioError naming ``path``."""
    if len(target) not in (2, 3) or not all(map(math.isfinite, target)):
        fail(path, "must be [x, y] or [x, y, z], finite (m)", target)
    key = (_arm_key(arm), tuple(target), tuple(desired.hand_point),
           None if desired.neutral_q is None else tuple(desired.neutral_q), _weights(desired),
           desired.tolerance, desired.starts, desired.seed, desired.solver, desired.nearest)
    if key not in _CACHE:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", TargetOutOfReachWarning)
                result = predict_posture(arm, target, hand_point=desired.hand_point,
                                         neutral=desired.neutral_q, weights=_weights(desired),
                                         tolerance=desired.tolerance, starts=desired.starts,
                                         seed=desired.seed, solver=desired.solver,
                                         nearest=desired.nearest)
        except TargetOutOfReachError as error:
            raise ScenarioError(f"{path}: {str(error).removeprefix('target: ')} "
                                f"(desired.nearest: true takes the nearest posture)") from None
        except (ValueError, RuntimeError) as error:
            raise ScenarioError(f"{path}: {error}") from None
        messages = [str(w.message).removeprefix("target: ") for w in caught
                    if issubclass(w.category, TargetOutOfReachWarning)]
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.clear()
        _CACHE[key] = ([float(x) for x in result.q], messages)
    posture, messages = _CACHE[key]
    notes += [f"{path}: {message}" for message in messages]
    return list(posture)


def resolve_desired(s: Scenario, data: Mapping) -> list[str]:
    """Fill ``s.desired_q`` (the first desired posture) and each target's ``predicted_q`` from
    ``s.desired``; ``data`` is the scenario's plain data (to tell a ``desired_q`` given from
    the default). Returns the warnings (a target out of reach taken as the nearest posture).
    Raises :class:`ScenarioError` naming the key path."""
    desired = s.desired
    if desired is None:
        return []
    if "desired_q" in data:
        fail("desired", "not with desired_q: give the posture (desired_q) or the hand "
             "target (desired.target, desired.reaches), not both", data["desired"])
    try:
        arm = s.plant()
    except ValueError:
        return []  # a bad arm: validate_scenario names it
    n = arm.num_joints
    _check_options(desired, n)
    notes: list[str] = []
    if desired.target is not None and desired.reaches:
        fail("desired.target", "not with desired.reaches: give one target or a "
             "reaching task", desired.target)
    if desired.target is not None:
        desired.predicted_q = _predict(arm, desired.target, desired, "desired.target", notes)
        s.desired_q = list(desired.predicted_q)
    elif desired.reaches:
        desired.predicted_q = None
        previous = None
        for i, reach in enumerate(desired.reaches):
            path = f"desired.reaches[{i}]"
            if not math.isfinite(reach.start) or reach.start < 0:
                fail(f"{path}.start", "must be a finite time >= 0 s", reach.start)
            if i == 0 and reach.start != 0:
                fail(f"{path}.start", "must be 0 s: the first reach is the desired "
                     "posture from the start of the run", reach.start)
            if previous is not None and reach.start <= previous:
                fail(f"{path}.start", f"must be after the previous reach's start "
                     f"{previous} s", reach.start)
            previous = reach.start
            if (reach.target is None) == (reach.q is None):
                fail(path, "must give a target (m) or a posture q (rad), one of them",
                     {key: value for key, value in (("target", reach.target), ("q", reach.q))
                      if value is not None} or None)
            if reach.q is not None:
                if len(reach.q) != n or not all(map(math.isfinite, reach.q)):
                    fail(f"{path}.q", f"must be one finite angle per joint ({n}, rad)",
                         reach.q)
                reach.predicted_q = None
            else:
                reach.predicted_q = _predict(arm, reach.target, desired, f"{path}.target",
                                             notes)
        first = desired.reaches[0]
        s.desired_q = list(first.q if first.q is not None else first.predicted_q)
    else:
        fail("desired", "must give target or reaches", data.get("desired"))
    return notes
