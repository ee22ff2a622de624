"""Fast evaluators of the arm's dynamics, generated from ``systems.body.dynamics``.

The controller's equality constraint at each predicted step is the residual

    r(q, v, a, F) = M(q) a + bias(q, v) + gravity(q) - sum_p J_p(q)^T F_p         (eq 2.12)

of the modelled point forces ``F_p`` (one 3-vector per modelled disturbance, each at a fixed point
of its link), with its Jacobian with respect to ``[q, v, a, F_1, ..., F_m]``. The torque enters
as ``- tau`` and is added by the caller. :func:`dynamics_residual` writes this once, from the
plant's own recursion (:func:`limb_mpc.systems.body.dynamics.inverse_dynamics` and
:func:`~limb_mpc.systems.body.dynamics.generalized_force`); the evaluators below only run it on
other scalar types, so no equation is written twice. The plant's forward dynamics, the Jacobian of a
point where a push acts and the disturbance observer's momentum terms are generated the same way.
All are one family, :class:`Kernel`: :class:`ResidualEvaluator` and
:class:`ResidualCurvatureEvaluator` (which share their modelled forces' set-up),
:class:`ForwardDynamicsEvaluator`, :class:`PointJacobianEvaluator`, :class:`MomentumEvaluator`.

* ``"compiled"``: the recursion runs once on CasADi ``SX`` symbols, CasADi differentiates it and
  generates C code, and the system C compiler builds it into a shared library loaded with
  ``ctypes``. CasADi is used only as a code generator. The points where forces act are inputs of
  the kernels, not constants in them, so an arm needs one library per kind (and per link, or set
  of links, that forces act on) whatever the points.
* ``"numpy"``: the float recursion itself, with the residual's Jacobian by complex-step
  differentiation in q and v (exact to round-off, Squire and Trapp 1998), ``M(q)`` for a, and
  ``-J_p(q)^T`` for the forces. Used when no working C compiler (or no CasADi) is found, with one
  :class:`KernelWarning` saying why; slower (``benchmarks/kernels.py`` times both) but the same
  numbers to round-off, and the reference every compiled library is checked against.

Compiling is one explicit step, :func:`compile_for`, which ``build_diagram`` calls once; the leaf
systems receive the evaluators it returns.

The seam
--------
This module holds the equations and the evaluators; ``systems.codegen.kernel_build`` holds the
compiler, the on-disk cache and the known-answer test, and takes plain inputs: each kernel hands it a
:class:`~limb_mpc.systems.codegen.kernel_build.KernelRecipe` (its sizes, its cache key parts, the
source files its code is derived from, its CasADi function and its known answer from the numpy path)
and gets back a loaded library. ``kernel_build`` imports nothing from here, nor from the
dynamics or the arm. The cache, ``CC`` and ``LIMB_MPC_COMPILE_TIMEOUT`` are described there.

The environment
---------------
``LIMB_MPC_KERNEL=compiled|numpy`` forces a backend for the whole process, over a scenario's
``controller.residual_evaluator``; otherwise the compiled one is used when a compiler works. The
rule depends only on the machine, never on the arm. :func:`check_environment` checks it with the
build's ``CC`` and ``LIMB_MPC_COMPILE_TIMEOUT`` (the command line calls it before anything runs).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from limb_mpc.systems.body import arm_parameters, dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.codegen import kernel_build
from limb_mpc.systems.codegen.kernel_build import KernelEnvironmentError, KernelWarning

__all__ = ["dynamics_residual", "momentum_terms", "Kernel", "ResidualEvaluator",
           "ResidualCurvatureEvaluator", "ForwardDynamicsEvaluator", "PointJacobianEvaluator",
           "MomentumEvaluator", "DiagramKernels", "compile_for", "residual_evaluator",
           "check_environment", "requested_backend", "KernelWarning", "KernelEnvironmentError",
           "BACKENDS", "GENERATOR_SOURCES"]

BACKENDS = ("compiled", "numpy")
# The modules the generated code is derived from: the recursion, the arm it reads and this one
# (the generators); systems.codegen.kernel_build adds its own. tests/systems/test_kernel_cache.py
# checks they import no other limb_mpc module, so an edit anywhere the generated C depends on gives
# a new key.
GENERATOR_SOURCES = (Path(dynamics.__file__), Path(arm_parameters.__file__), Path(__file__))
# The arm's parameters the recursion reads: each one's bytes are part of every key.
_ARM_FIELDS = ("a", "d", "alpha", "theta_offset", "mass", "com", "inertia", "gravity")


# ------------------------------------------------------------------------- the equations
def dynamics_residual(params: ArmParameters, q, v, a, forces=(), links: Sequence[int] = (),
                      points=()) -> np.ndarray:
    """``M(q) a + bias(q, v) + gravity(q) - sum_p J_p(q)^T F_p`` from ``systems.body.dynamics``.

    ``forces[p]`` (3,) acts at the point ``points[p]`` (3,) of DH frame ``links[p]``. Any scalar
    type the recursion takes: floats, complex numbers (for complex-step derivatives), Drake
    AutoDiffXd or Expression, CasADi SX (the points too).
    """
    residual = dynamics.inverse_dynamics(params, q, v, a)
    point_forces = [dynamics.PointForce(link, point, force)
                    for link, point, force in zip(links, points, forces)]
    if point_forces:
        residual = residual - dynamics.generalized_force(params, q, point_forces)
    return residual


def momentum_terms(params: ArmParameters, q, v, mass_velocity_derivative=None):
    """``(M(q) v, C(q, v)^T v - gravity(q))``: the generalised momentum and the known part of its
    rate, dp/dt = tau + tau_ext + C^T v - gravity (De Luca and Mattone 2003), from the
    recursion. C^T v = Mdot v - C v (Mdot = C + C^T): ``mass_velocity_derivative`` is Mdot v,
    or None to take it by a complex step of M along v (exact to round-off for floats)."""
    v = np.asarray(v)
    momentum = dynamics.mass_matrix(params, q) @ v
    if mass_velocity_derivative is None:
        step = 1e-30
        shifted = np.asarray(q, dtype=complex) + 1j * step * v
        mass_velocity_derivative = (dynamics.mass_matrix(params, shifted).imag / step) @ v
    return momentum, (mass_velocity_derivative - dynamics.bias(params, q, v)
                      - dynamics.gravity(params, q))


def _symbols(name: str, size: int):
    """A CasADi SX vector and its entries as a numpy object array (what the recursion takes)."""
    import casadi

    x = casadi.SX.sym(name, size)
    return x, np.array([x[i] for i in range(size)], dtype=object)


# ------------------------------------------------------------------------- the evaluators
class Kernel:
    """One generated function ``(x, p) -> (out0[, out1])`` of an arm's dynamics, evaluated at
    ``k`` rows of ``x`` in one call by a compiled library, or by the numpy recursion.

    ``x`` changes per call (the state), ``p`` is a parameter vector shared by the rows (the
    points where forces act). A subclass says what the function is (:meth:`_function` on CasADi
    symbols, :meth:`_numpy` on floats, the same equations from ``systems.body.dynamics``), its
    sizes, and the call a caller makes; this class hands its :meth:`recipe` to
    ``systems.codegen.kernel_build``, which builds, caches and checks the library, and runs it.
    ``backend`` is ``"compiled"``, ``"numpy"`` or None (compiled where a compiler works); the
    environment's ``LIMB_MPC_KERNEL`` overrides it.
    """

    kind = ""

    def __init__(self, params: ArmParameters, backend: str | None = None):
        self.params, self.n = params, params.num_joints
        self._library = _library_for(self, backend)
        self.backend = "compiled" if self._library is not None else "numpy"
        self._buffers: dict = {}
        if self._library is not None:  # the one-row call of the systems, without indirection
            self._batch = self._library.batch
            arrays, self._addresses = self._buffers_for(1)
            self._input, self._parameter_buffer = arrays[0][0], arrays[1]
            self._outputs = [output[0] for output in arrays[2:]]

    # What a subclass defines.
    input_size = 0
    parameter_size = 0
    output_sizes: tuple[int, ...] = ()

    def _key_parts(self) -> tuple:
        """What besides the arm and the kind selects the library (e.g. the links)."""
        return ()

    def _function(self):
        """The CasADi function ``[x, p] -> outputs``, each output a dense column-major block."""
        raise NotImplementedError

    def _numpy(self, x: np.ndarray, p: np.ndarray) -> list[np.ndarray]:
        """The outputs of one row, flat, in the compiled layout, from the float recursion."""
        raise NotImplementedError

    # The machinery.
    def _run(self, rows: np.ndarray, parameters) -> list[np.ndarray]:
        """The outputs (k, size) of ``rows`` (k, input_size) through the compiled library, with
        the ``parameters`` (parameter_size,)."""
        library = self._library
        if library is None:
            raise RuntimeError(f"the {self.kind} kernel has no compiled library")
        k = len(rows)
        arrays, addresses = self._buffers_for(k)
        arrays[0][:] = rows
        arrays[1][:self.parameter_size] = parameters
        if library.batch(k, *addresses):
            raise self._failed()
        return arrays[2:]

    def _buffers_for(self, k: int):
        """The arrays ``[x (k, input), p, out0 (k, size0)[, out1]]`` of ``k`` rows and their C
        addresses, made once per row count."""
        if k not in self._buffers:
            arrays = [np.empty((k, self.input_size)), np.empty(max(1, self.parameter_size))]
            arrays += [np.empty((k, size)) for size in self.output_sizes]
            addresses = [array.ctypes.data for array in arrays]
            addresses += [None] * (4 - len(addresses))
            self._buffers[k] = arrays, addresses
        return self._buffers[k]

    def _failed(self) -> RuntimeError:
        path = self._library.path if self._library is not None else None
        return RuntimeError(f"compiled {self.kind} kernel {path} failed")

    def known_answer_input(self) -> tuple[np.ndarray, np.ndarray]:
        """The fixed input of the self-test: moderate values in every entry, no special
        structure, so any other function (another kernel's, a stale one) gives other outputs."""
        x = 0.3 * np.sin(1.7 * np.arange(1, self.input_size + 1))
        p = 0.05 * np.cos(2.3 * np.arange(1, self.parameter_size + 1))
        return x, p

    def recipe(self) -> kernel_build.KernelRecipe:
        """This kernel as ``systems.codegen.kernel_build`` takes it: the sizes, the key parts (the
        kind, :meth:`_key_parts` and the arm's every parameter the recursion reads), the sources of
        :data:`GENERATOR_SOURCES`, the CasADi function and the numpy path's known answer."""
        identity = repr((self.kind, self.n, self._key_parts(), self.input_size,
                         self.parameter_size, self.output_sizes)).encode()
        arm = tuple(np.ascontiguousarray(getattr(self.params, name), dtype=float).tobytes()
                    for name in _ARM_FIELDS)
        return kernel_build.KernelRecipe(
            kind=self.kind, joints=self.n, input_size=self.input_size,
            parameter_size=self.parameter_size, output_sizes=tuple(self.output_sizes),
            key_parts=(identity, *arm), sources=GENERATOR_SOURCES, function=self._function,
            known_answer=self._known_answer)

    def _known_answer(self) -> kernel_build.KnownAnswer:
        x, p = self.known_answer_input()
        return kernel_build.KnownAnswer(x, p, self._numpy(x, p))


class _ResidualKernel(Kernel):
    """What the residual's kernels share: the modelled forces at ``points[p]`` (3,) of DH frames
    ``links[p]`` (the points are the parameter vector, so only the links select the library),
    the rows ``[q, v, a, F_1..F_m]`` (``width = 3 n + 3 m``) that begin the input, the residual
    on CasADi symbols and, on floats, the residual and its Jacobian of one row."""

    _COMPLEX_STEP = 1e-30

    def __init__(self, params: ArmParameters, links: Sequence[int], points,
                 backend: str | None, extra_inputs: int = 0):
        """``extra_inputs``: the entries of the input after the residual's row."""
        self.links = tuple(int(link) for link in links)
        self.points = tuple(tuple(float(x) for x in point) for point in points)
        if len(self.links) != len(self.points):
            raise ValueError(f"points: must have one entry per link ({len(self.links)}), "
                             f"got {len(self.points)}")
        n, m = params.num_joints, len(self.links)
        self.width = 3 * n + 3 * m
        self.input_size, self.parameter_size = self.width + extra_inputs, 3 * m
        self.output_sizes = self._output_sizes(n)
        self._parameters = np.array(self.points, dtype=float).reshape(-1)
        super().__init__(params, backend)

    def _output_sizes(self, n: int) -> tuple[int, ...]:
        raise NotImplementedError

    def _key_parts(self):
        return self.links

    def _symbolic_residual(self, entries, point_entries):
        """The residual (n,) of the row ``entries[:width]`` (CasADi SX) with the points
        ``point_entries`` (3 m,)."""
        n, m = self.n, len(self.links)
        with np.errstate(invalid="ignore"):
            return dynamics_residual(self.params, entries[:n], entries[n:2 * n],
                                     entries[2 * n:3 * n],
                                     list(entries[3 * n:self.width].reshape(m, 3)), self.links,
                                     list(point_entries.reshape(m, 3)))

    @staticmethod
    def _points_of(p) -> list[tuple]:
        return [tuple(point) for point in np.asarray(p, float).reshape(-1, 3)]

    def _residual_row(self, row, points) -> tuple[np.ndarray, np.ndarray]:
        """The residual (n,) and its Jacobian (n, width) of one row (width,) on floats: complex
        steps in q and v, ``M(q)`` for a, ``-J_p(q)^T`` for the forces."""
        n, m, params = self.n, len(self.links), self.params
        q, v, a = row[:n], row[n:2 * n], row[2 * n:3 * n]
        forces = row[3 * n:].reshape(m, 3)
        residual = dynamics_residual(params, q, v, a, forces, self.links, points)
        jacobian = np.zeros((n, self.width))
        for j in range(2 * n):  # complex step in q_j, then v_j
            shifted = row[:2 * n].astype(complex)
            shifted[j] += 1j * self._COMPLEX_STEP
            value = dynamics_residual(params, shifted[:n], shifted[n:], a.astype(complex),
                                      forces, self.links, points)
            jacobian[:, j] = value.imag / self._COMPLEX_STEP
        jacobian[:, 2 * n:3 * n] = dynamics.mass_matrix(params, q)
        for p, (link, point) in enumerate(zip(self.links, points)):
            jacobian[:, 3 * n + 3 * p:3 * n + 3 * p + 3] = \
                -dynamics.point_jacobian(params, q, link, point).T
        return residual, jacobian


class ResidualEvaluator(_ResidualKernel):
    """Evaluates :func:`dynamics_residual` and its Jacobian at ``k`` steps in one call.

    ``evaluate(steps)`` takes ``steps`` (k, width) with rows ``[q, v, a, F_1..F_m]``
    (``width = 3 n + 3 m``) and returns the residuals (k, n) and the Jacobians (k, n, width); the
    forces act at ``points[p]`` (3,) of DH frames ``links[p]``.
    """

    kind = "residual"

    def __init__(self, params: ArmParameters, links: Sequence[int] = (), points=(),
                 backend: str | None = None):
        super().__init__(params, links, points, backend)

    def _output_sizes(self, n):
        return (n, n * self.width)

    def _function(self):
        import casadi

        x, entries = _symbols("x", self.width)
        p, point_entries = _symbols("p", self.parameter_size)
        r = casadi.vertcat(*self._symbolic_residual(entries, point_entries))
        jacobian = casadi.densify(casadi.jacobian(r, x))
        return casadi.Function("limb_mpc_kernel", [x, p], [r, jacobian], {"cse": True})

    def _numpy(self, x, p):
        residual, jacobian = self._numpy_row(np.asarray(x, float), self._points_of(p))
        return [residual, jacobian.T.ravel()]

    def _numpy_row(self, row, points):
        """The residual (n,) and its Jacobian (n, width) of one row (width,)."""
        return self._residual_row(row, points)

    def evaluate(self, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        steps = np.asarray(steps, dtype=float)
        if self._library is None:
            rows = [self._numpy_row(row, self.points) for row in steps]
            return (np.array([r for r, _ in rows]).reshape(len(steps), self.n),
                    np.array([j for _, j in rows]).reshape(len(steps), self.n, self.width))
        residuals, columns = self._run(steps, self._parameters)
        # CasADi writes each dense Jacobian column-major: (width, n) in C order is its transpose.
        return (residuals.copy(),
                columns.reshape(len(steps), self.width, self.n).transpose(0, 2, 1).copy())


class ResidualCurvatureEvaluator(_ResidualKernel):
    """The Hessian of ``lambda^T dynamics_residual`` in ``z = [q, v, a]`` at ``k`` steps in one
    call, for the SQP's exact-Hessian steps (``MpcProblem.curvature``).

    ``evaluate(steps, multipliers)`` takes the residual kernel's rows ``steps`` (k, width) and
    the multipliers (k, n) of each step's residual, and returns the Hessians (k, 3 n, 3 n). The
    residual is linear in a, so the a-a block is zero. The numpy path (the reference of the
    compiled one's known-answer test) takes central differences, step 1e-5, of the
    complex-step Jacobian of :class:`ResidualEvaluator`: exact but for the differences'
    truncation, of the order of the step squared.
    """

    kind = "residual_curvature"
    _DIFFERENCE_STEP = 1e-5

    def __init__(self, params: ArmParameters, links: Sequence[int] = (), points=(),
                 backend: str | None = None):
        super().__init__(params, links, points, backend, extra_inputs=params.num_joints)

    def _output_sizes(self, n):
        return (9 * n * n,)

    def _function(self):
        import casadi

        n, width = self.n, self.width
        x, entries = _symbols("x", self.input_size)
        p, point_entries = _symbols("p", self.parameter_size)
        residual = self._symbolic_residual(entries, point_entries)
        weighted = casadi.dot(casadi.vertcat(*residual), x[width:])
        hessian, _ = casadi.hessian(weighted, x[:3 * n])
        return casadi.Function("limb_mpc_kernel", [x, p], [casadi.densify(hessian)],
                               {"cse": True})

    def _numpy(self, x, p):
        return [self._numpy_row(np.asarray(x, float), self._points_of(p)).ravel()]

    def _numpy_row(self, row, points):
        """The Hessian (3 n, 3 n) of one row ``[q, v, a, F_1..F_m, lambda]``."""
        n, width = self.n, self.width
        weights = row[width:]
        hessian = np.zeros((3 * n, 3 * n))
        for j in range(2 * n):  # the q and v columns; the a columns are their transposes
            step = self._DIFFERENCE_STEP * max(1.0, abs(row[j]))
            plus, minus = row[:width].copy(), row[:width].copy()
            plus[j] += step
            minus[j] -= step
            difference = (weights @ self._residual_row(plus, points)[1][:, :3 * n]
                          - weights @ self._residual_row(minus, points)[1][:, :3 * n])
            hessian[:, j] = difference / (2 * step)
        hessian[:2 * n, 2 * n:] = hessian[2 * n:, :2 * n].T
        hessian[:2 * n, :2 * n] = 0.5 * (hessian[:2 * n, :2 * n] + hessian[:2 * n, :2 * n].T)
        hessian[2 * n:, 2 * n:] = 0.0
        return hessian

    def evaluate(self, steps: np.ndarray, multipliers: np.ndarray) -> np.ndarray:
        rows = np.concatenate([np.asarray(steps, float), np.asarray(multipliers, float)], axis=1)
        n = self.n
        if self._library is None:
            return np.array([self._numpy_row(row, self.points) for row in rows])
        (hessians,) = self._run(rows, self._parameters)
        return hessians.reshape(len(rows), 3 * n, 3 * n)  # symmetric: either order


class ForwardDynamicsEvaluator(Kernel):
    """``vdot = forward_dynamics(params, q, v, u)`` for a total generalised force ``u`` (torques
    plus external forces)."""

    kind = "forward_dynamics"

    def __init__(self, params: ArmParameters, backend: str | None = None):
        n = params.num_joints
        self.input_size, self.output_sizes = 3 * n, (n,)
        super().__init__(params, backend)

    def _function(self):
        import casadi

        n = self.n
        x, entries = _symbols("x", 3 * n)
        p, _ = _symbols("p", 0)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            # numpy's sqrt on SX entries (the Cholesky factor) is CasADi's sqrt, as intended.
            warnings.simplefilter("ignore", FutureWarning)
            vdot = dynamics.forward_dynamics(self.params, entries[:n], entries[n:2 * n],
                                             entries[2 * n:])
        return casadi.Function("limb_mpc_kernel", [x, p], [casadi.vertcat(*vdot)], {"cse": True})

    def _numpy(self, x, p):
        n = self.n
        return [np.asarray(dynamics.forward_dynamics(self.params, x[:n], x[n:2 * n], x[2 * n:]),
                           float)]

    def __call__(self, q, v, u) -> np.ndarray:
        if self._library is None:
            return dynamics.forward_dynamics(self.params, q, v, u)
        n, row = self.n, self._input
        row[:n], row[n:2 * n], row[2 * n:] = q, v, u
        if self._batch(1, *self._addresses):
            raise self._failed()
        return self._outputs[0].copy()


class PointJacobianEvaluator(Kernel):
    """``J_p(q)`` (3, n) of a point ``point`` (3,) of DH frame ``link``, the point an input: the
    plant's J^T F of a push on that link."""

    kind = "point_jacobian"

    def __init__(self, params: ArmParameters, link: int, backend: str | None = None):
        dynamics._check_link(params, int(link))
        self.link = int(link)
        n = params.num_joints
        self.input_size, self.parameter_size, self.output_sizes = n, 3, (3 * n,)
        super().__init__(params, backend)
        if self._library is not None:
            self._point = None
            self._jacobian = self._outputs[0].reshape(n, 3).T  # the column-major output

    def _key_parts(self):
        return (self.link,)

    def _function(self):
        import casadi

        n = self.n
        x, entries = _symbols("x", n)
        p, point = _symbols("p", 3)
        with np.errstate(invalid="ignore"):
            jacobian = dynamics.point_jacobian(self.params, entries, self.link, point)
        columns = [jacobian[row, column] for column in range(n) for row in range(3)]
        columns = [entry if isinstance(entry, casadi.SX) else casadi.SX(float(entry))
                   for entry in columns]
        return casadi.Function("limb_mpc_kernel", [x, p], [casadi.vertcat(*columns)],
                               {"cse": True})

    def _numpy(self, x, p):
        return [dynamics.point_jacobian(self.params, x, self.link, tuple(p)).T.ravel()]

    def __call__(self, q, point) -> np.ndarray:
        if self._library is None:
            return dynamics.point_jacobian(self.params, q, self.link, point)
        self._input[:] = q
        if point is not self._point:
            self._parameter_buffer[:] = point
            self._point = point
        if self._batch(1, *self._addresses):
            raise self._failed()
        return self._jacobian.copy()


class MomentumEvaluator(Kernel):
    """:func:`momentum_terms`: ``(M v, C^T v - gravity)`` of ``(q, v)``."""

    kind = "momentum"

    def __init__(self, params: ArmParameters, backend: str | None = None):
        n = params.num_joints
        self.input_size, self.output_sizes = 2 * n, (n, n)
        super().__init__(params, backend)

    def _function(self):
        import casadi

        n = self.n
        x, entries = _symbols("x", 2 * n)
        p, _ = _symbols("p", 0)
        q, v = x[:n], x[n:]
        with np.errstate(invalid="ignore"):
            momentum = casadi.vertcat(*(dynamics.mass_matrix(self.params, entries[:n])
                                        @ entries[n:]))
            # Mdot v = d(M v)/dq v with v held: the directional derivative of the momentum.
            rate_of_mass = casadi.jtimes(momentum, q, v)
            _, known_rate = momentum_terms(self.params, entries[:n], entries[n:],
                                           mass_velocity_derivative=np.array(
                                               [rate_of_mass[i] for i in range(n)], dtype=object))
        return casadi.Function("limb_mpc_kernel", [x, p], [momentum, casadi.vertcat(*known_rate)],
                               {"cse": True})

    def _numpy(self, x, p):
        n = self.n
        return [np.asarray(term, float) for term in momentum_terms(self.params, x[:n], x[n:])]

    def __call__(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        if self._library is None:
            return momentum_terms(self.params, q, v)
        n, row = self.n, self._input
        row[:n], row[n:] = q, v
        if self._batch(1, *self._addresses):
            raise self._failed()
        return self._outputs[0].copy(), self._outputs[1].copy()


def residual_evaluator(params: ArmParameters, links: Sequence[int] = (), points=(),
                       backend: str | None = None) -> ResidualEvaluator:
    """The residual evaluator of ``params`` for modelled forces at the points ``points[p]`` (3,)
    of DH frames ``links[p]`` (see the module docstring for the choice of backend)."""
    return ResidualEvaluator(params, links, points, backend)


@dataclass
class DiagramKernels:
    """Every evaluator one closed-loop diagram needs (see :func:`compile_for`)."""

    forward_dynamics: ForwardDynamicsEvaluator  # the plant's
    point_jacobians: dict = field(default_factory=dict)  # link -> PointJacobianEvaluator
    residual: ResidualEvaluator | None = None  # the controller's, of its model
    momentum: MomentumEvaluator | None = None  # the observer's, of the controller's model


def compile_for(arm: ArmParameters, points=(), backend: str | None = None, *,
                model: ArmParameters | None = None, modelled=None,
                residual_backend: str | None = None, observer: bool = False) -> DiagramKernels:
    """Build (or load from the cache) every kernel a diagram needs, once, before any system.

    ``arm`` is the plant; ``points`` the ``(link, point)`` pairs where pushes act on it (one
    Jacobian kernel per link, the point an input). ``model`` (default ``arm``) is the
    controller's arm: with ``modelled``, the ``(link, point)`` pairs of the forces its model
    holds, its residual kernel is built (``residual_backend`` as its
    ``controller.residual_evaluator``), and with ``observer`` the momentum kernel. ``backend``
    selects the plant's kernels; ``LIMB_MPC_KERNEL`` overrides both.
    """
    model = arm if model is None else model
    links = sorted({int(link) for link, _ in points})
    kernels = DiagramKernels(
        ForwardDynamicsEvaluator(arm, backend),
        {link: PointJacobianEvaluator(arm, link, backend) for link in links})
    if modelled is not None:
        kernels.residual = ResidualEvaluator(model, [link for link, _ in modelled],
                                             [point for _, point in modelled], residual_backend)
    if observer:
        kernels.momentum = MomentumEvaluator(model, backend)
    return kernels


# ------------------------------------------------------------------------- the environment
def requested_backend(requested: str | None = None) -> str | None:
    """``LIMB_MPC_KERNEL`` if set (it forces the whole process), else ``requested``; None or
    ``"auto"`` mean compiled where a compiler works."""
    value = os.environ.get("LIMB_MPC_KERNEL", "").strip()
    if value:
        if value not in BACKENDS:
            raise KernelEnvironmentError(f"LIMB_MPC_KERNEL: must be one of "
                                         f"{', '.join(BACKENDS)} (or unset), got {value!r}")
        return value
    if requested in (None, "auto"):
        return None
    if requested not in BACKENDS:
        raise ValueError(f"backend: must be one of auto, {', '.join(BACKENDS)}, got {requested!r}")
    return requested


def check_environment() -> None:
    """Check ``LIMB_MPC_KERNEL``, ``CC`` and ``LIMB_MPC_COMPILE_TIMEOUT`` before a run starts:
    a :class:`KernelEnvironmentError` naming the variable for a bad value, or for
    ``LIMB_MPC_KERNEL=compiled`` without a working compiler. An unusable cache folder is
    replaced by a private one for this process and those it starts (one notice)."""
    backend = requested_backend()
    kernel_build.check_build_environment(use_cache=backend != "numpy")
    if backend == "compiled":
        reason = kernel_build.compiler_problem(probe=True)
        if reason:
            raise KernelEnvironmentError(f"LIMB_MPC_KERNEL: compiled needs a working C "
                                         f"compiler: {reason}, got 'compiled'")


def _library_for(kernel: Kernel, backend: str | None) -> kernel_build.Library | None:
    """The checked library of ``kernel``, or None for the numpy path (with one notice saying why
    when compiled kernels were wanted and cannot be had)."""
    backend = requested_backend(backend)
    if backend == "numpy":
        return None
    try:
        return kernel_build.load_library(kernel.recipe())
    except kernel_build.KernelUnavailable as failure:
        reason = str(failure)
    if backend == "compiled":
        raise RuntimeError(f"LIMB_MPC_KERNEL=compiled: {reason}")
    kernel_build.notice(f"{reason}; using the slower numpy evaluators of the dynamics")
    return None
