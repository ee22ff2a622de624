"""What a process that simulates many closed loops builds once: the kernels and the controller's
problem, handed to every diagram built from the same values, and whole diagrams, run again
from a fresh Context.

A sweep's points mostly share the arm and the controller's settings and differ in the push, the
start or the target. A :class:`BuiltParts` (one per worker process, :mod:`limb_mpc.diagrams.
sweep_engines`) keeps what building a diagram would otherwise make again for each of them:

* the diagram's kernels (:func:`limb_mpc.diagrams.simulation.compile_kernels`: the plant's
  forward dynamics and push Jacobians, the controller's residual, the observer's momentum),
  which would otherwise be looked up in the kernel cache and loaded anew;
* the controller's :class:`~limb_mpc.systems.control.mpc_problem.MpcProblem`: its Taylor maps, the
  cost's Hessian, the limits' rows, its residual kernel and, for the SQP, its curvature kernel
  and the kernel of one whole iteration (each controller builds its own solver on it).

Both are keyed by everything they are built from (:func:`part_key`), so two arguments share a
part only when they hold the same values (a point whose push the controller models gets a
problem of its own). Reuse gives the same arrays, to the bit, as building afresh: the kernels
are functions of their inputs alone, and nothing changes a problem once built (each update is
a description of its own; the warm start and the held torque live in the Context).

A System belongs to one Diagram, so the LeafSystems are built for each diagram, and Drake 1.51
never frees one written in Python (docs/performance.md has what a diagram leaves). Where the
code allows, the whole diagram is run again instead (:meth:`BuiltParts.diagram`): every value a
run starts from lives in its Context (tests/diagrams/test_contexts.py), so a point whose closed loop
(:class:`~limb_mpc.scenarios.closed_loop.ClosedLoop`) differs from an earlier one's only in
its initial state, duration, integrator or speed bound (:func:`diagram_key`) runs on that
point's diagram with a fresh Context holding its own initial state; nothing is built and
nothing is leaked. That is a sweep of the initial posture, the duration, the integrator's settings or
the speed bound; a sweep of the push, the target, the arm or the controller's settings builds
a diagram a point (the disturbance source, the desired posture and the systems hold those as
built), with the kernels and the problem reused as above. With sensing or an observer the
initial state is part of the diagram's key too (they start from it).

The last :data:`KEPT` parts of each kind are kept, so a sweep that alternates variants (one
problem each) reuses every one of them.
"""

import dataclasses
import enum
import os
import pickle
from collections import OrderedDict

import numpy as np

from limb_mpc.diagrams.simulation import build_diagram, compile_kernels
from limb_mpc.systems.control.mpc_problem import MpcProblem
from limb_mpc.systems.control.mpc_solvers import make_solver

__all__ = ["KEPT", "BuiltParts", "diagram_key", "part_key"]

# Parts kept of each kind: a sweep's variants at a point (three bundled at most) and a few more.
KEPT = 8


def part_key(value) -> str:
    """A text equal for two values exactly when they hold the same data: a dataclass by its
    type and the fields it compares (a cache a field keeps, such as ``ArmParameters.derived``,
    is left out), a Drake config struct by its fields, an array by its type, shape and bytes, a
    float by its exact repr, containers item by item; any other object by its pickled
    bytes."""
    return repr(_canonical(value))


def _canonical(value):
    if value is None or isinstance(value, (bool, int, float, str, bytes, enum.Enum)):
        return value
    if isinstance(value, np.ndarray):
        return ("ndarray", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, np.generic):
        return ("scalar", value.dtype.str, value.tobytes())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (type(value).__module__, type(value).__qualname__,
                tuple((f.name, _canonical(getattr(value, f.name)))
                      for f in dataclasses.fields(value) if f.compare))
    if isinstance(getattr(type(value), "__fields__", None), tuple):
        # A Drake config struct (SimulatorConfig): its serialised fields, as yaml writes them.
        return (type(value).__qualname__, tuple((f.name, _canonical(getattr(value, f.name)))
                                                for f in type(value).__fields__))
    if isinstance(value, (list, tuple)):
        return (type(value).__name__, tuple(_canonical(item) for item in value))
    if isinstance(value, dict):
        return ("dict", tuple((_canonical(k), _canonical(v)) for k, v in value.items()))
    return ("pickled", pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))


class BuiltParts:
    """The kernels, problems and diagrams built so far in this process, by their arguments
    (module docstring). ``built`` and ``reused`` count, by kind (``kernels``, ``problem``,
    ``diagram``), the parts built and those handed out again."""

    def __init__(self, kept: int = KEPT):
        self.kept = kept
        self._parts: dict = {"kernels": OrderedDict(), "problem": OrderedDict(),
                             "solver": OrderedDict(), "diagram": OrderedDict()}
        self.built = {kind: 0 for kind in self._parts}
        self.reused = {kind: 0 for kind in self._parts}

    def _get(self, kind: str, arguments: tuple, build):
        # The process's kernel choice (LIMB_MPC_KERNEL) is part of what a kernel is built from.
        key = part_key((arguments, os.environ.get("LIMB_MPC_KERNEL", "")))
        parts = self._parts[kind]
        if key in parts:
            parts.move_to_end(key)
            self.reused[kind] += 1
            return parts[key]
        part = parts[key] = build()
        self.built[kind] += 1
        while len(parts) > self.kept:
            parts.popitem(last=False)
        return part

    def kernels(self, arm, source, settings, model=None):
        """:func:`~limb_mpc.diagrams.simulation.compile_kernels` of these arguments."""
        modelled = source.measured_disturbances + source.known_disturbances
        plant_model = model or arm
        arguments = (arm, [(d.link, d.local_point(arm)) for d in source.disturbances],
                     plant_model, [(d.link, d.local_point(plant_model)) for d in modelled],
                     settings.residual_evaluator, settings.observer is not None)
        return self._get("kernels", arguments,
                         lambda: compile_kernels(arm, source, settings, model))

    def problem(self, model, settings, measured, known, residual_evaluator, joint_stops=None,
                strength=None) -> MpcProblem:
        """An :class:`MpcProblem` of these arguments, its residual kernel ``residual_evaluator``
        (the one :meth:`kernels` gave for them)."""
        arguments = (model, settings, list(measured), list(known), joint_stops, strength,
                     residual_evaluator.backend, residual_evaluator.links,
                     residual_evaluator.points)
        return self._get("problem", arguments, lambda: MpcProblem(
            model, settings, measured, known, residual_evaluator=residual_evaluator,
            joint_stops=joint_stops, strength=strength))

    def solver(self, problem: MpcProblem):
        """The solver of ``problem`` (:func:`~limb_mpc.systems.control.mpc_solvers.make_solver`),
        built once for each problem this object keeps: a SNOPT or IPOPT solver builds its Drake
        program, which every diagram of the problem can share, solving one description at a
        time."""
        return self._get("solver", ("solver-of", id(problem)), lambda: (problem,
                                                                        make_solver(problem)))[1]

    def diagram(self, loop):
        """The :class:`~limb_mpc.diagrams.simulation.ArmDiagram` that ``build_diagram(loop)``
        would build (its kernels and problem from this object), or one built before from a loop
        that differs only in what a run's Context holds (:func:`diagram_key`): the caller sets
        the arm's state in the Context it makes (module docstring)."""
        return self._get("diagram", diagram_key(loop), lambda: build_diagram(loop, parts=self))


def diagram_key(loop):
    """The part of a :class:`~limb_mpc.scenarios.closed_loop.ClosedLoop` its diagram is built
    from: the loop less its duration, its integrator's settings, its speed bound and what the
    run reports (these are the Simulator's and the monitor's), and less its initial state,
    which a fresh Context takes, unless sensing or an observer start from it."""
    settings = loop.controller
    starts_from_state = settings.sensing is not None or settings.observer is not None
    kept = {} if starts_from_state else {"initial_q": None, "initial_v": None}
    return dataclasses.replace(loop, duration=0.0, simulator=None, max_speed=0.0,
                               hand_point=None, desired_targets=None, **kept)
