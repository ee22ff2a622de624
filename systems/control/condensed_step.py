"""One SQP iteration's data of the controller's condensed problem in one compiled call.

The SQP of ``limb_mpc.systems.control.sqp`` on
:class:`~limb_mpc.systems.control.mpc_problem.MpcProblem` in its constant-torque mode (decision vector ``x = [a_0 .. a_{k-1}, tau]``) needs, at each iterate
``x`` with the equality's multipliers ``lambda`` (k n), the dynamics residual, the QP of the
step condensed onto the torque, and, after the QP, the step and the new multipliers.
:class:`CondensedStepEvaluator` generates all of it as one CasADi function of the iterate and
the loaded update, compiled like the other kernels (``limb_mpc.systems.codegen.kernels``), so that
an iteration crosses into C once for the linearisation and once for the QP.

The equations (docs/formulation.md, "The SQP path"). With the predicted states
``q_y = q_0 + y dt v_0 + (S a)_y``, ``v_y = v_0 + (R a)_y`` (eq 3.8) and the residual
``r_y = rho(q_y, v_y, a_y, F_y) - tau - tau_est`` (``kernels.dynamics_residual``) at
y = 0..k-1, the Jacobian of r in a is block lower triangular with ``M(q_y)`` on its diagonal and
``D_q,y S_yj + D_v,y R_yj`` below (D_q, D_v: the residual's derivatives in q_y and v_y). The
linearised equality ``r + J_a d_a - d_tau = 0`` (every step holds the one torque) gives
``d_a = z0 + G d_tau`` by block forward substitution along the window,

    G_y = M_y^-1 (I - D_q,y (S G)_y - D_v,y (R G)_y),
    z0_y = M_y^-1 (-r_y - D_q,y (S z0)_y - D_v,y (R z0)_y),

where (S G)_y, (R G)_y follow the Taylor steps themselves ((S G)_{y+1} = (S G)_y + dt (R G)_y +
dt^2/2 G_y, (R G)_{y+1} = (R G)_y + dt G_y): n x n solves with M_y and no (k n)^2 matrix. With
the cost f = sum_{y=1..k} |q_y - qd|^2_W1 + |v_y - vd|^2_W2 + k |tau|^2_W3 and the curvature
W_y = sum_i lambda_yi d^2 r_yi / d z_y^2 (z_y = [q_y, v_y, a_y]), the step's QP in the torque
step u is

    minimise  1/2 u^T P u + q^T u   s.t.  lb - tau <= u <= ub - tau,
                                          lo - (S a) - (S z0) <= (S G) u <= hi - (S a) - (S z0)

    P = 2 k W3 + sum_{y=1..k} 2 ((S G)_y^T W1 (S G)_y + (R G)_y^T W2 (R G)_y)
              + sum_{y=0..k-1} (C_y G)^T W_y (C_y G),
    q = 2 k W3 tau + sum_{y=1..k} 2 ((S G)_y^T W1 (e_y + (S z0)_y) + (R G)_y^T W2 (ev_y + (R z0)_y))
              + sum_{y=0..k-1} (C_y G)^T W_y (C_y z0),

with e_y = q_y - qd, ev_y = v_y - vd and C_y G = [(S G)_y; (R G)_y; G_y] (the response of z_y
to the torque step), the condensing Z^T B Z of ``sqp._step`` written along the window. The
equality's multipliers at the QP's solution u with the limit rows' multipliers nu follow from
the stationarity of the full QP in d_a, J_a^T lambda = -(B_aa d_a + grad_a f + S^T nu), by block
back substitution (the adjoint of the Taylor steps); lambda is affine in (u, nu), and the kernel
returns its coefficients ``lambda = lambda_0 + L_u u + L_nu nu``.

The numpy path (the compiled library's known-answer reference) writes the same quantities
densely: the Jacobian, the Hessian H + C^T blockdiag(W_y) C and the condensing Z^T B Z of
``sqp._step``, with the residual's Jacobian and curvature from the numpy kernels.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.codegen import kernels

__all__ = ["CondensedStepEvaluator", "CondensedPoint"]

_SOURCE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()


class _Slices:
    """Named consecutive slices of one flat vector."""

    def __init__(self, parts: Sequence[tuple[str, int]]):
        self.size, self.slices = 0, {}
        for name, size in parts:
            self.slices[name] = slice(self.size, self.size + size)
            self.size += size

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]


class CondensedPoint:
    """The kernel's outputs at one iterate, as views of one buffer: the condensed QP (``P``,
    ``q``, ``rows``; ``upper`` and ``lower`` the torque box then the rows' bounds, the order
    DAQP takes them), the residual ``r``, the step's affine map ``z0``, ``G`` (d = z0 + G u over
    the whole decision vector: the torque's rows are 0 and I),
    the multipliers' ``lambda0``, ``by_u``, ``by_nu``, and the scalars ``cost`` (f),
    ``violation`` (the l1 violation of the limits and the torque box), ``residual_l1``,
    ``residual_max``, ``slope0``, ``gradient_u`` (grad f^T d = slope0 + gradient_u^T u) and
    ``offset`` (grad f^T z0 + 1/2 z0^T B z0), ``x_max`` and ``finite``."""

    def __init__(self, buffer: np.ndarray, layout: _Slices, n: int, kn: int):
        view = lambda name, *shape: buffer[layout[name]].reshape(shape)  # noqa: E731
        self.buffer = buffer
        self.P, self.q, self.rows = view("P", n, n), view("q", n), view("rows", kn, n)
        self.upper, self.lower = view("upper", n + kn), view("lower", n + kn)
        self.r, self.z0, self.G = view("r", kn), view("z0", kn + n), view("G", kn + n, n)
        self.lambda0, self.by_u = view("lambda0", kn), view("by_u", kn, n)
        self.by_nu, self.gradient_u = view("by_nu", kn, kn), view("gradient_u", n)
        self._scalars = view("scalars", 8)

    @property
    def cost(self) -> float:
        return float(self._scalars[0])

    @property
    def violation(self) -> float:
        return float(self._scalars[1])

    @property
    def residual_l1(self) -> float:
        return float(self._scalars[2])

    @property
    def residual_max(self) -> float:
        return float(self._scalars[3])

    @property
    def slope0(self) -> float:
        return float(self._scalars[4])

    @property
    def offset(self) -> float:
        return float(self._scalars[5])

    @property
    def x_max(self) -> float:
        """||x||_inf of the iterate."""
        return float(self._scalars[6])

    @property
    def finite(self) -> bool:
        """Whether every output but the bounds (which hold infinities where a limit is absent)
        is finite: their sum is (NaN and infinities propagate through a sum; a sum that
        overflows marks outputs beyond 1e300, no iterate of this problem)."""
        return math.isfinite(self._scalars[7])


class CondensedStepEvaluator(kernels.Kernel):
    """The condensed SQP iteration of the module docstring for one arm, window ``k`` and the
    modelled forces at ``points[p]`` of DH frames ``links[p]``.

    The input (one row) is ``[a (k n), tau (n), lambda (k n), q0, v0, qd, vd (n each), forces
    (k, m, 3), tau_est (n), lo, hi (k n each: the bounds on S a), lb, ub (n each: the torque
    box)]`` (:attr:`inputs` names the slices); the parameters ``[points (3 m), dt, w1, w2, w3
    (n each)]``. :meth:`evaluate` returns a :class:`CondensedPoint` in one of two buffers it
    alternates, so the point before stays readable while the next is evaluated.
    """

    kind = "condensed_step"

    def __init__(self, params: ArmParameters, window_steps: int, links: Sequence[int] = (),
                 points=(), backend: str | None = None):
        self.links = tuple(int(link) for link in links)
        self.points = tuple(tuple(float(x) for x in point) for point in points)
        if len(self.links) != len(self.points):
            raise ValueError(f"points: must have one entry per link ({len(self.links)}), "
                             f"got {len(self.points)}")
        n, k, m = params.num_joints, int(window_steps), len(self.links)
        self.k, self.m = k, m
        kn = k * n
        self.inputs = _Slices([("a", kn), ("tau", n), ("lambda", kn), ("q0", n), ("v0", n),
                               ("qd", n), ("vd", n), ("forces", 3 * m * k), ("estimate", n),
                               ("lo", kn), ("hi", kn), ("lb", n), ("ub", n)])
        self.parameters = _Slices([("points", 3 * m), ("dt", 1), ("w1", n), ("w2", n),
                                   ("w3", n)])
        self.outputs = _Slices([("P", n * n), ("q", n), ("rows", kn * n), ("upper", n + kn),
                                ("lower", n + kn), ("r", kn), ("z0", kn + n),
                                ("G", (kn + n) * n), ("lambda0", kn), ("by_u", kn * n),
                                ("by_nu", kn * kn), ("gradient_u", n), ("scalars", 8)])
        self.input_size, self.parameter_size = self.inputs.size, self.parameters.size
        self.output_sizes = (self.outputs.size,)
        super().__init__(params, backend)
        if self._library is not None:
            self.row = self._input  # the input row the caller fills
            self._points = [CondensedPoint(np.empty(self.outputs.size), self.outputs, n, kn)
                            for _ in range(2)]
            self._calls = [(self._addresses[0], self._addresses[1], point.buffer.ctypes.data,
                            None) for point in self._points]
            self._parameter_values = self._parameter_buffer
            self._next = 0

    def _key_parts(self):
        return (self.k, self.links, _SOURCE_DIGEST)

    def set_parameters(self, dt: float, w1, w2, w3) -> None:
        """The window's step and the cost's weights (n each), fixed for a problem."""
        p, s = self._parameter_values, self.parameters
        p[s["points"]] = np.array(self.points, dtype=float).reshape(-1)
        p[s["dt"]], p[s["w1"]], p[s["w2"]], p[s["w3"]] = dt, w1, w2, w3

    def evaluate(self) -> CondensedPoint:
        """The outputs at the input row :attr:`row` as it stands."""
        which = self._next
        self._next ^= 1
        if self._batch(1, *self._calls[which]):
            raise self._failed()
        return self._points[which]

    # ------------------------------------------------------------------------- the function
    def _function(self):
        import casadi

        n, k, m, kn = self.n, self.k, self.m, self.k * self.n
        x = casadi.SX.sym("x", self.input_size)
        p = casadi.SX.sym("p", self.parameter_size)
        row = self._row_function()
        part = lambda name: x[self.inputs[name]]  # noqa: E731
        a = casadi.reshape(part("a"), n, k)  # column y: a_y
        lam = casadi.reshape(part("lambda"), n, k)
        forces = casadi.reshape(part("forces"), 3 * m, k) if m else None
        tau, estimate = part("tau"), part("estimate")
        q0, v0, qd, vd = part("q0"), part("v0"), part("qd"), part("vd")
        lo, hi = casadi.reshape(part("lo"), n, k), casadi.reshape(part("hi"), n, k)
        lb, ub = part("lb"), part("ub")
        points = p[self.parameters["points"]]
        dt = p[self.parameters["dt"]]
        W1, W2, W3 = (casadi.diag(p[self.parameters[name]]) for name in ("w1", "w2", "w3"))
        u = casadi.SX.sym("u", n)  # the torque step and the limit rows' multipliers, for the
        nu = casadi.SX.sym("nu", kn)  # multipliers' affine map (differentiated away below)
        nus = casadi.reshape(nu, n, k)
        eye, zero, zero_n = casadi.SX.eye(n), casadi.SX.zeros(n, n), casadi.SX.zeros(n, 1)

        def taylor(s, r_, step):  # (S .)_{y+1}, (R .)_{y+1} from (S .)_y, (R .)_y and step y
            return s + dt * r_ + 0.5 * dt * dt * step, r_ + dt * step

        # The iterate's states, residuals and their derivatives along the window.
        Sa, Ra = [zero_n], [zero_n]  # (S a)_y, (R a)_y, y = 0..k
        for y in range(k):
            s, r_ = taylor(Sa[-1], Ra[-1], a[:, y])
            Sa.append(s)
            Ra.append(r_)
        angles = [q0 + y * dt * v0 + Sa[y] for y in range(k + 1)]
        speeds = [v0 + Ra[y] for y in range(k + 1)]
        residual, by_q, by_v, mass, curvature = [], [], [], [], []
        for y in range(k):
            step_forces = forces[:, y] if m else casadi.SX.zeros(0, 1)
            r_y, jacobian, hessian = row(casadi.vertcat(angles[y], speeds[y], a[:, y]),
                                         step_forces, points, lam[:, y])
            residual.append(r_y - tau - estimate)
            by_q.append(jacobian[:, :n])
            by_v.append(jacobian[:, n:2 * n])
            mass.append(jacobian[:, 2 * n:])
            curvature.append(hessian)
        factors = [_cholesky(M, n) for M in mass]

        # Forward substitution: d_a = z0 + G u.
        SG, RG, Sz, Rz = [zero], [zero], [zero_n], [zero_n]
        G, z0 = [], []
        for y in range(k):
            rhs = casadi.horzcat(eye - by_q[y] @ SG[y] - by_v[y] @ RG[y],
                                 -residual[y] - by_q[y] @ Sz[y] - by_v[y] @ Rz[y])
            solved = _cholesky_solve(factors[y], rhs, n)
            G.append(solved[:, :n])
            z0.append(solved[:, n])
            s, r_ = taylor(SG[y], RG[y], G[y])
            SG.append(s)
            RG.append(r_)
            s, r_ = taylor(Sz[y], Rz[y], z0[y])
            Sz.append(s)
            Rz.append(r_)

        errors = [angles[y] - qd for y in range(k + 1)]
        speed_errors = [speeds[y] - vd for y in range(k + 1)]
        P = 2 * k * W3
        q = 2 * k * W3 @ tau
        gradient_u = 2 * k * W3 @ tau
        slope0 = casadi.SX(0)
        z_curvature = casadi.SX(0)  # z0^T B z0
        cost = k * casadi.dot(tau, W3 @ tau)
        for y in range(1, k + 1):
            P += 2 * (SG[y].T @ W1 @ SG[y] + RG[y].T @ W2 @ RG[y])
            q += 2 * (SG[y].T @ W1 @ (errors[y] + Sz[y])
                      + RG[y].T @ W2 @ (speed_errors[y] + Rz[y]))
            gradient_u += 2 * (SG[y].T @ W1 @ errors[y] + RG[y].T @ W2 @ speed_errors[y])
            slope0 += 2 * (casadi.dot(Sz[y], W1 @ errors[y])
                           + casadi.dot(Rz[y], W2 @ speed_errors[y]))
            z_curvature += 2 * (casadi.dot(Sz[y], W1 @ Sz[y]) + casadi.dot(Rz[y], W2 @ Rz[y]))
            cost += (casadi.dot(errors[y], W1 @ errors[y])
                     + casadi.dot(speed_errors[y], W2 @ speed_errors[y]))
        for y in range(k):
            response = casadi.vertcat(SG[y], RG[y], G[y])
            offset = casadi.vertcat(Sz[y], Rz[y], z0[y])
            P += response.T @ curvature[y] @ response
            q += response.T @ curvature[y] @ offset
            z_curvature += casadi.dot(offset, curvature[y] @ offset)
        P = 0.5 * (P + P.T)

        # The multipliers: J_a^T lambda = -(B_aa d_a + grad_a f + S^T nu) by back substitution
        # along the window (the adjoint of the Taylor steps), with d_a = z0 + G u.
        Sd = [Sz[y] + SG[y] @ u for y in range(k + 1)]
        Rd = [Rz[y] + RG[y] @ u for y in range(k + 1)]
        on_angle = [2 * W1 @ (errors[y] + Sd[y]) + (nus[:, y - 1] if y else 0)
                    for y in range(k + 1)]  # the forcing of q_y, y >= 1 (q_0 is fixed)
        on_speed = [2 * W2 @ (speed_errors[y] + Rd[y]) for y in range(k + 1)]
        on_acceleration = [None] * k
        for y in range(k):
            weighted = curvature[y] @ casadi.vertcat(Sd[y], Rd[y], z0[y] + G[y] @ u)
            on_angle[y] = on_angle[y] + weighted[:n]
            on_speed[y] = on_speed[y] + weighted[n:2 * n]
            on_acceleration[y] = weighted[2 * n:]
        multipliers = [None] * k
        # sum_{y>j} S_yj g_q,y + R_yj g_v,y = dt^2 (B_q + A_q / 2) + dt A_v, with A_q, A_v the
        # sums of the forcings after step j and B_q = sum_{y>j} (y - j - 1) g_q,y.
        A_q, B_q, A_v = on_angle[k], casadi.SX.zeros(n, 1), on_speed[k]
        for j in reversed(range(k)):
            total = dt * dt * (B_q + 0.5 * A_q) + dt * A_v + on_acceleration[j]
            multipliers[j] = -_cholesky_solve(factors[j], total, n)
            angle_forcing = on_angle[j] + by_q[j].T @ multipliers[j]
            speed_forcing = on_speed[j] + by_v[j].T @ multipliers[j]
            B_q = B_q + A_q
            A_q, A_v = A_q + angle_forcing, A_v + speed_forcing
        lam_new = casadi.vertcat(*multipliers)
        unknowns = casadi.vertcat(u, nu)
        at_zero = casadi.substitute(lam_new, unknowns, casadi.SX.zeros(n + kn, 1))

        Sa_rows = casadi.vertcat(*Sa[1:])
        Sz_rows = casadi.vertcat(*Sz[1:])
        lo_rows, hi_rows = casadi.vec(lo), casadi.vec(hi)
        violation = (casadi.sum1(casadi.fmax(lo_rows - Sa_rows, 0)
                                 + casadi.fmax(Sa_rows - hi_rows, 0))
                     + casadi.sum1(casadi.fmax(lb - tau, 0) + casadi.fmax(tau - ub, 0)))
        r = casadi.vertcat(*residual)
        offset = slope0 + 0.5 * z_curvature
        steps = casadi.vertcat(*z0, casadi.SX.zeros(n, 1))
        responses = casadi.vertcat(*G, eye)
        by_u, by_nu = casadi.jacobian(lam_new, u), casadi.jacobian(lam_new, nu)
        checked = [P, q, r, steps, responses, at_zero, by_u, by_nu, gradient_u, cost, offset]
        check = sum((casadi.sum1(casadi.vec(value)) for value in checked), casadi.SX(0))
        outputs = [_row_major(P), q, _row_major(casadi.vertcat(*SG[1:])),
                   casadi.vertcat(ub - tau, hi_rows - Sa_rows - Sz_rows),
                   casadi.vertcat(lb - tau, lo_rows - Sa_rows - Sz_rows),
                   r, steps, _row_major(responses), at_zero, _row_major(by_u), _row_major(by_nu),
                   gradient_u,
                   casadi.vertcat(cost, violation, casadi.sum1(casadi.fabs(r)),
                                  casadi.mmax(casadi.fabs(r)), slope0, offset,
                                  casadi.mmax(casadi.fabs(x[:kn + n])), check)]
        return casadi.Function("limb_mpc_kernel", [x, p],
                               [casadi.densify(casadi.vertcat(*outputs))], {"cse": True})

    def _row_function(self):
        """(z_y, F_y, points, lambda_y) -> (r, dr/dz, d^2 (lambda^T r)/dz^2) of one step."""
        import casadi

        n, m = self.n, self.m
        z, z_entries = kernels._symbols("z", 3 * n)
        f, f_entries = kernels._symbols("f", 3 * m)
        p, p_entries = kernels._symbols("p", 3 * m)
        lam = casadi.SX.sym("lam", n)
        with np.errstate(invalid="ignore"):
            residual = kernels.dynamics_residual(
                self.params, z_entries[:n], z_entries[n:2 * n], z_entries[2 * n:],
                list(f_entries.reshape(m, 3)), self.links, list(p_entries.reshape(m, 3)))
        r = casadi.vertcat(*residual)
        hessian, _ = casadi.hessian(casadi.dot(r, lam), z)
        return casadi.Function("row", [z, f, p, lam], [r, casadi.jacobian(r, z), hessian])

    # ------------------------------------------------------------------------- the reference
    def _numpy(self, x, p):
        n, k, m, kn = self.n, self.k, self.m, self.k * self.n
        x, p = np.asarray(x, float), np.asarray(p, float)
        value = lambda name: x[self.inputs[name]]  # noqa: E731
        dt = float(p[self.parameters["dt"]][0])
        w1, w2, w3 = (p[self.parameters[name]] for name in ("w1", "w2", "w3"))
        points = [tuple(point) for point in p[self.parameters["points"]].reshape(m, 3)]
        a, tau, lam = value("a"), value("tau"), value("lambda")
        q0, v0, qd, vd = value("q0"), value("v0"), value("qd"), value("vd")
        forces = value("forces").reshape(k, 3 * m)
        residual_kernel = kernels.ResidualEvaluator(self.params, self.links, self.points, "numpy")
        curvature_kernel = kernels.ResidualCurvatureEvaluator(self.params, self.links,
                                                              self.points, "numpy")
        # The Taylor maps (eq 3.8) over y = 0..k and the states they give.
        S, R = np.zeros((k + 1, k)), np.zeros((k + 1, k))
        for y in range(k + 1):
            for j in range(y):
                S[y, j], R[y, j] = dt * dt * (y - j - 0.5), dt
        S_full, R_full = np.kron(S, np.eye(n)), np.kron(R, np.eye(n))  # ((k+1) n, k n)
        angles = (q0 + np.arange(k + 1)[:, None] * dt * v0 + (S_full @ a).reshape(k + 1, n))
        speeds = v0 + (R_full @ a).reshape(k + 1, n)
        size = kn + n
        J, B = np.zeros((kn, size)), np.zeros((size, size))
        r = np.zeros(kn)
        for y in range(k):
            row = np.concatenate([angles[y], speeds[y], a[y * n:(y + 1) * n], forces[y]])
            r_y, jacobian = residual_kernel._numpy_row(row, points)
            r[y * n:(y + 1) * n] = r_y - tau - value("estimate")
            # z_y = C_y a: its q and v rows are the maps' rows y, its a rows the unit block.
            C_y = np.vstack([S_full[y * n:(y + 1) * n], R_full[y * n:(y + 1) * n],
                             np.eye(kn)[y * n:(y + 1) * n]])
            J[y * n:(y + 1) * n, :kn] = jacobian[:, :3 * n] @ C_y
            J[y * n:(y + 1) * n, kn:] = -np.eye(n)
            W_y = curvature_kernel._numpy_row(np.concatenate([row, lam[y * n:(y + 1) * n]]),
                                              points)
            B[:kn, :kn] += C_y.T @ W_y @ C_y
        S_rows, R_rows = S_full[n:], R_full[n:]  # y = 1..k
        W1, W2 = np.diag(np.tile(w1, k)), np.diag(np.tile(w2, k))
        B[:kn, :kn] += 2 * (S_rows.T @ W1 @ S_rows + R_rows.T @ W2 @ R_rows)
        B[kn:, kn:] = 2 * k * np.diag(w3)
        errors, speed_errors = (angles[1:] - qd).ravel(), (speeds[1:] - vd).ravel()
        gradient = np.concatenate([2 * (S_rows.T @ (W1 @ errors) + R_rows.T @ (W2 @ speed_errors)),
                                   2 * k * w3 * tau])
        cost = errors @ W1 @ errors + speed_errors @ W2 @ speed_errors + k * tau @ (w3 * tau)
        # Condensing as sqp._step does it: d = z0 + Z u.
        J_a = J[:, :kn]
        Z = np.vstack([np.linalg.solve(J_a, -J[:, kn:]), np.eye(n)])
        z0 = np.concatenate([np.linalg.solve(J_a, -r), np.zeros(n)])
        P = Z.T @ B @ Z
        q = Z.T @ (B @ z0 + gradient)
        A = np.hstack([S_rows, np.zeros((kn, n))])
        Sa = S_rows @ a
        lo, hi, lb, ub = value("lo"), value("hi"), value("lb"), value("ub")
        # lambda = -J_a^-T ((B d + grad)_a + S^T nu), d = z0 + Z u.
        inverse_t = np.linalg.inv(J_a).T
        lambda0 = -inverse_t @ (B @ z0 + gradient)[:kn]
        by_u = -inverse_t @ (B @ Z)[:kn]
        by_nu = -inverse_t @ S_rows.T
        violation = (np.maximum(lo - Sa, 0).sum() + np.maximum(Sa - hi, 0).sum()
                     + np.maximum(lb - tau, 0).sum() + np.maximum(tau - ub, 0).sum())
        slope0 = gradient @ z0
        offset = slope0 + 0.5 * z0 @ B @ z0
        P = 0.5 * (P + P.T)
        checked = [P, q, r, z0, Z, lambda0, by_u, by_nu, Z.T @ gradient, cost, offset]
        scalars = [cost, violation, np.abs(r).sum(), np.abs(r).max(), slope0, offset,
                   np.abs(x[:size]).max(), sum(float(np.sum(value)) for value in checked)]
        return [np.concatenate([
            P.ravel(), q, (A @ Z).ravel(),
            np.concatenate([ub - tau, hi - Sa - A @ z0]),
            np.concatenate([lb - tau, lo - Sa - A @ z0]),
            r, z0, Z.ravel(), lambda0, by_u.ravel(), by_nu.ravel(),
            (Z.T @ gradient), scalars])]


def _row_major(matrix):
    """The entries of a CasADi matrix in row-major order (CasADi's own order is column-major)."""
    import casadi

    return casadi.vec(matrix.T)


def _cholesky(M, n: int):
    """The lower Cholesky factor of the symmetric positive definite SX matrix M (the mass
    matrix), entry by entry."""
    import casadi

    L = casadi.SX.zeros(n, n)
    for j in range(n):
        L[j, j] = casadi.sqrt(M[j, j] - sum((L[j, i] * L[j, i] for i in range(j)), casadi.SX(0)))
        for i in range(j + 1, n):
            L[i, j] = (M[i, j] - sum((L[i, s] * L[j, s] for s in range(j)), casadi.SX(0))) / L[j, j]
    return L


def _cholesky_solve(L, rhs, n: int):
    """M^-1 rhs for M = L L^T, every column of rhs."""
    import casadi

    columns = []
    for c in range(rhs.shape[1]):
        b = rhs[:, c]
        y = [None] * n
        for i in range(n):
            y[i] = (b[i] - sum((L[i, s] * y[s] for s in range(i)), casadi.SX(0))) / L[i, i]
        solution = [None] * n
        for i in reversed(range(n)):
            solution[i] = (y[i] - sum((L[s, i] * solution[s] for s in range(i + 1, n)),
                                      casadi.SX(0))) / L[i, i]
        columns.append(casadi.vertcat(*solution))
    return casadi.horzcat(*columns)
