"""Recursive Lagrangian dynamics of a serial arm of revolute DH joints (thesis ch. 2).

The equation of motion, with every term named as here:

    tau = M(q) vdot + bias(q, v) + gravity(q) - sum_p J_p(q)^T F_p

``bias`` holds the Coriolis and centrifugal terms, ``gravity`` the torque that holds the arm still
against gravity, and ``F_p`` are world-frame point forces on the arm with the physical sign: a
force pushing the arm enters as ``+J^T F`` on the right of ``M vdot = ...``. (The thesis's eq 2.12
subtracts its D from tau while its eq 3.9 subtracts it from the acceleration; with D = J^T (-F) of
eq 2.18 the latter, eq 3.9, is the physical one, and it is the one followed here: see
docs/formulation.md, "The sign of an external force".)

The recursion follows Hollerbach (1980) and Xiang et al. (2007) as printed in the thesis:
forward recursion of the position, velocity and acceleration matrices A_i, B_i, C_i (eqs 2.6-2.10),
backward recursion of H_i and E_i (eqs 2.15-2.17), and tau_i = tr(dA_i/dq_i H_i) - g^T dA_i/dq_i E_i
(eq 2.12). The mass matrix is the same recursion's response to unit accelerations with v = 0 and
g = 0; because C_k is linear in vdot it collapses to M_ij = sum_k tr(dA_k/dq_i J_k dA_k/dq_j^T),
which is evaluated from the same A_i and pseudo-inertias J_k in one batched pass (see
``mass_matrix``).

Every function takes numpy arrays of floats, or object arrays of Drake ``AutoDiffXd`` or symbolic
``Expression`` scalars: the controller derives its model from this code. Links are numbered 1..n.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from limb_mpc.systems.body.arm_parameters import ArmParameters

__all__ = [
    "PointForce",
    "point_at_distance",
    "link_poses",
    "inverse_dynamics",
    "mass_matrix",
    "bias",
    "gravity",
    "forward_dynamics",
    "point_position",
    "point_jacobian",
    "end_effector_position",
    "generalized_force",
    "kinetic_energy",
    "potential_energy",
]


@dataclass(frozen=True)
class PointForce:
    """A world-frame force applied at a point fixed on a link.

    ``link`` is 1..n and ``point`` (m) the point's coordinates r in DH frame ``link``, the link's
    body frame at its distal end (eq 2.11: its world position is A_link r). ``force`` (N) is the
    world-frame force, floats or Drake scalars. The point at distance ``s`` along the link's DH x
    axis from its proximal joint, the way the planar limb's pushes are placed, is
    :meth:`at_distance`.
    """

    link: int
    point: tuple[float, float, float]
    force: tuple

    def __post_init__(self):
        object.__setattr__(self, "point", _local_point(self.point, self.link))

    @classmethod
    def at_distance(cls, params: ArmParameters, link: int, s: float, force) -> "PointForce":
        """The force at distance ``s`` (m) from link ``link``'s proximal joint along its DH x
        axis: the point :func:`point_at_distance`."""
        return cls(link, point_at_distance(params, link, s), force)


def point_at_distance(params: ArmParameters, link: int, s: float) -> np.ndarray:
    """The point (s - a_link, 0, 0) of DH frame ``link`` (m), at distance ``s`` from the link's
    proximal joint along its DH x axis: frame ``link`` sits a_link along x beyond frame link-1's
    origin, so s = 0 is the proximal joint (for d_link = 0) and s = a_link the distal one."""
    _check_link(params, link)
    return np.array([float(s) - params.a[link - 1], 0.0, 0.0])


def _local_point(point, link: int) -> tuple[float, float, float]:
    """``point`` as 3 floats, or a ``ValueError`` that says what a point is. An object array of
    3 symbols passes, as three one-entry object arrays (numpy then multiplies them entry by
    entry, where a bare CasADi symbol would take over the whole product): the compiled kernels
    take the point as an input (``systems.codegen.kernels``)."""
    if isinstance(point, np.ndarray) and point.dtype == object and point.shape == (3,):
        return tuple(point[i:i + 1] for i in range(3))
    if type(point) is tuple and len(point) == 3 \
            and all(type(x) is float and math.isfinite(x) for x in point):
        return point  # already 3 finite floats: the plant's pushes, built at every stage
    try:
        r = np.array(point, dtype=float)
    except (TypeError, ValueError):
        r = None
    if r is None or r.shape != (3,) or not np.isfinite(r).all():
        raise ValueError(
            f"point: must be 3 finite coordinates (m) in DH frame {link} (for a distance s "
            f"along the link use PointForce.at_distance(params, link, s, force)), got {point!r}")
    return tuple(r.tolist())


def _check_link(params: ArmParameters, link: int) -> None:
    if not 1 <= link <= params.num_joints:
        raise ValueError(f"link: must be 1..{params.num_joints}, got {link}")


class _Constants:
    """Arrays derived once per ``ArmParameters`` (in its ``derived`` cache) for the batched passes.

    * ``rotation_basis``: Rz(theta) = Z + cos(theta) P + sin(theta) Q with Z = diag(0, 0, 1, 1),
      P = diag(1, 1, 0, 0) and Q = dRz/dtheta at 0, so T_i = Rz(theta_i) K_i of eq 2.2 is
      (1, cos(theta_i), sin(theta_i)) times the rows (Z K_i, P K_i, Q K_i), (n, 3, 16).
      For floats the same sum for all joints at once, flattened with A_0 = I in front:
      [I, T_1, ..., T_n] = ``pose_constant`` + (cos theta_1, sin theta_1, ...) ``pose_basis``,
      with sin theta = cos(theta - pi/2) from the angles q[``angle_index``] + ``angle_offset``.
    * ``chain``: the (n + 1, 4, 4) array that receives A_0 = I, A_1..A_n (object scalars).
    * ``twist_index``: where each entry of D_i = [[skew(z), o x z], [0, 0]] (see
      ``_joint_twists``) reads z and o in the flattened ``chain``, each entry as x y - u w.
    * ``mass_index``: flat index of N[min(i, j), max(i, j)] (see ``_mass_matrix``).
    """

    def __init__(self, params: ArmParameters):
        n = params.num_joints
        K = params.fixed_transforms
        self.fixed_transforms, self.gravity_source = K, params.gravity
        Z, P, Q = np.zeros((4, 4)), np.zeros((4, 4)), np.zeros((4, 4))
        Z[2, 2] = Z[3, 3] = P[0, 0] = P[1, 1] = Q[1, 0] = 1.0
        Q[0, 1] = -1.0
        self.rotation_basis = np.stack([Z @ K, P @ K, Q @ K], axis=1).reshape(n, 3, 16)
        self.angle_index = np.repeat(np.arange(n), 2)
        self.angle_offset = np.repeat(params.theta_offset, 2) - np.tile([0.0, np.pi / 2], n)
        self.pose_constant = np.concatenate([np.eye(4).ravel(), self.rotation_basis[:, 0].ravel()])
        self.pose_basis = np.zeros((2 * n, 16 * (n + 1)))
        for i in range(n):
            self.pose_basis[2 * i:2 * i + 2, 16 * (i + 1):16 * (i + 2)] = self.rotation_basis[i, 1:]
        chain = np.zeros((n + 1, 4, 4))
        chain[0] = np.eye(4)
        self.chain_object = chain.astype(object)
        self.twist_index = _twist_index(n).reshape(2, 2 * n * 16)
        rows, columns = np.indices((n, n))
        self.mass_index = np.minimum(rows, columns) * n + np.maximum(rows, columns)
        # forward_dynamics's products R (n, 2n) = [N_ij, <D_i, (A_j H_j)^T>]: M's entries, then
        # the diagonal R[i, n + i].
        self.fused_index = np.concatenate([
            (np.minimum(rows, columns) * 2 * n + np.maximum(rows, columns)).ravel(),
            np.arange(n) * 2 * n + n + np.arange(n)])


def _twist_index(n: int) -> np.ndarray:
    # In a flattened 4x4 pose, z = entries (2, 6, 10), o = (3, 7, 11), and entries 12 and 15 are
    # the constants 0 and 1 of the last row. Entry e of D_i is x_e y_e - u_e w_e, listed row-major
    # as ((x, y), (u, w)): skew(z) = [[0, -z2, z1], [z2, 0, -z0], [-z1, z0, 0]], o x z =
    # (o1 z2 - o2 z1, o2 z0 - o0 z2, o0 z1 - o1 z0), and a zero last row.
    zero, one = 12, 15
    z0, z1, z2, o0, o1, o2 = 2, 6, 10, 3, 7, 11
    nil = ((zero, one), (zero, one))
    entries = [
        nil, ((zero, one), (z2, one)), ((z1, one), (zero, one)), ((o1, z2), (o2, z1)),
        ((z2, one), (zero, one)), nil, ((zero, one), (z0, one)), ((o2, z0), (o0, z2)),
        ((zero, one), (z1, one)), ((z0, one), (zero, one)), nil, ((o0, z1), (o1, z0)),
        nil, nil, nil, nil,
    ]
    table = np.array(entries).transpose(2, 1, 0)  # (factor x|y, term +|-, entry)
    offsets = 16 * np.arange(n)  # pose A_{i-1} for joint i = 1..n
    return table[:, :, None, :] + offsets[None, None, :, None]  # (x|y, +|-, joint, entry)


def _constants(params: ArmParameters) -> _Constants:
    """The ``_Constants`` of ``params``, kept in its ``derived`` cache (rebuilt if its arrays
    were replaced)."""
    constants = params.derived.get("dynamics")
    if (constants is None or constants.fixed_transforms is not params.fixed_transforms
            or constants.gravity_source is not params.gravity):
        constants = params.derived["dynamics"] = _Constants(params)
    return constants


def _transforms(params: ArmParameters, q) -> np.ndarray:
    """The (n + 1, 4, 4) array [I, T_1, ..., T_n] (eq 2.2), ready to be chained in place."""
    constants = _constants(params)
    q = np.asarray(q)
    n = len(constants.rotation_basis)
    if q.dtype != object:
        weights = np.cos(q.take(constants.angle_index) + constants.angle_offset)
        return (weights @ constants.pose_basis + constants.pose_constant).reshape(n + 1, 4, 4)
    chain = constants.chain_object.copy()
    theta = q + params.theta_offset
    weights = np.empty((n, 1, 3), dtype=object)
    weights[:, 0, 0], weights[:, 0, 1], weights[:, 0, 2] = 1.0, np.cos(theta), np.sin(theta)
    np.matmul(weights, constants.rotation_basis, out=chain[1:].reshape(n, 1, 16))
    return chain


def _chain(params: ArmParameters, q) -> np.ndarray:
    """The (n + 1, 4, 4) array [A_0 = I, A_1, ..., A_n] of eq 2.6, A_i = A_{i-1} T_i."""
    chain = _transforms(params, q)
    for i in range(2, len(chain)):
        chain[i] = chain[i - 1] @ chain[i]
    return chain


def link_poses(params: ArmParameters, q) -> np.ndarray:
    """The position matrices A_i = A_{i-1} T_i (eq 2.6): world poses of DH frames 1..n, (n, 4, 4)."""
    return _chain(params, q)[1:]


def _kinematics(params: ArmParameters, q) -> tuple[np.ndarray, np.ndarray]:
    """A_i (eq 2.6) and the joint twists D_i, shared by every quantity below."""
    chain = _chain(params, q)
    return chain[1:], _joint_twists(params, chain)


def _joint_twists(params: ArmParameters, chain: np.ndarray) -> np.ndarray:
    """D_i = A_{i-1} Q A_{i-1}^-1, i = 1..n, with Q = dRz/dtheta at 0, from ``_chain``'s poses.

    It is joint i's axis z through the origin o of frame i-1 as a world-frame twist matrix
    [[skew(z), o x z], [0, 0]], and it turns the thesis's local derivatives into world ones:
    dT_i/dq_i = Q T_i, so A_{i-1} dT_i/dq_i = D_i A_i, and dA_k/dq_i = D_i A_k for k >= i.
    Every entry is read off A_{i-1} (z its third column, o its fourth) in one gather.
    """
    factors = chain.take(_constants(params).twist_index)
    terms = (factors[0] * factors[1]).reshape(2, len(chain) - 1, 4, 4)
    return terms[0] - terms[1]


def _reverse_cumsum(x: np.ndarray) -> np.ndarray:
    """sum_{k >= i} x_k along the first axis."""
    return np.add.accumulate(x[::-1])[::-1]


def _world_inertia(params: ArmParameters, A: np.ndarray) -> np.ndarray:
    """A_k J_k A_k^T: each link's pseudo-inertia about the world origin (symmetric)."""
    return A @ params.pseudo_inertia @ A.transpose(0, 2, 1)


def _recursion_torque(params, D, world_inertia, composite, v, vdot) -> np.ndarray:
    """tau = M vdot + bias (+ gravity) by the recursion of eqs 2.7-2.17 in world-frame form.

    The thesis's recursion, multiplied through by A_i^-1 (forward) or A_i (backward) so that each
    step is a running sum and all joints go in one batched pass:

    * eq 2.7, B_i = B_{i-1} T_i + A_{i-1} dT_i/dq_i v_i, is W_i = W_{i-1} + D_i v_i for
      W_i = B_i A_i^-1;
    * eq 2.9 is G_i = G_{i-1} + 2 v_i W_{i-1} D_i + v_i^2 D_i^2 + vdot_i D_i for G_i = C_i A_i^-1;
    * eq 2.15, H_i = J_i C_i^T + T_{i+1} H_{i+1}, is A_i H_i = sum_{k >= i} A_k J_k A_k^T G_k^T,
      and eq 2.16 is A_i E_i = sum_{k >= i} A_k m_k r_k = Jc_i e_4, the last column of the
      composite pseudo-inertia Jc_i = sum_{k >= i} A_k J_k A_k^T (J_k's last column is m_k r_k
      and A_k^T e_4 = e_4);
    * eq 2.12 then reads tau_i = tr(D_i A_i H_i) - g^T D_i A_i E_i.

    ``world_inertia`` is A_k J_k A_k^T and ``composite`` Jc_i, or None to drop the gravity term;
    ``v=None`` means zero velocity (and needs vdot=None), ``vdot=None`` zero acceleration.
    The steps are ``_backward_sums`` and ``_gravity_term``; ``forward_dynamics`` runs the same
    two and takes the trace together with the mass matrix's.
    """
    n = len(D)
    tau = 0.0
    if v is not None:
        tau = (D.reshape(n, 1, 16) @ _backward_sums(D, world_inertia, v, vdot).reshape(n, 16, 1))
        tau = tau.reshape(n)  # tr(D_i A_i H_i) = <D_i, (A_i H_i)^T>
    if composite is not None:
        tau = tau - _gravity_term(params, (D @ composite[:, :, 3:]).reshape(n, 4))
    return tau


def _backward_sums(D, world_inertia, v, vdot) -> np.ndarray:
    """(A_i H_i)^T, (n, 4, 4), from the forward sums W_i and G_i (eqs 2.7, 2.9, 2.15).

    G_i's increment 2 v_i W_{i-1} D_i + v_i^2 D_i^2 is evaluated as (2 W_i - D_i v_i) D_i v_i,
    and (A_i H_i)^T = sum_{k >= i} G_k A_k J_k A_k^T, as A_k J_k A_k^T is symmetric.
    """
    velocity = D * v[:, None, None]
    increments = (2 * np.add.accumulate(velocity) - velocity) @ velocity  # W_i = running sum
    if vdot is not None:
        increments = increments + D * vdot[:, None, None]
    return _reverse_cumsum(np.add.accumulate(increments) @ world_inertia)  # G_i = running sum


def _gravity_term(params, moment_twists) -> np.ndarray:
    """g^T D_i A_i E_i of eq 2.12 from the rows D_i A_i E_i = D_i Jc_i e_4, (n, 4)."""
    return moment_twists[:, :3] @ params.gravity


def _mass_matrix(params, D, composite) -> np.ndarray:
    """M_ij = tr(D_i Jc_max(i,j) D_j^T), from N_ij = tr(D_i Jc_j D_j^T) = <D_i, D_j Jc_j>
    (Jc symmetric), which is M_ij for i <= j."""
    n = len(D)
    N = D.reshape(n, 16) @ (D @ composite).reshape(n, 16).T
    return N.take(_constants(params).mass_index)


def inverse_dynamics(params: ArmParameters, q, v, vdot, include_gravity: bool = True) -> np.ndarray:
    """Joint torques for the motion (q, v, vdot) with no external force: M vdot + bias + gravity.

    ``include_gravity=False`` drops the g^T dA_i/dq_i E_i term of eq 2.12, giving M vdot + bias.
    """
    A, D = _kinematics(params, q)
    world_inertia = _world_inertia(params, A)
    composite = _reverse_cumsum(world_inertia) if include_gravity else None
    return _recursion_torque(params, D, world_inertia, composite, np.asarray(v), np.asarray(vdot))


def mass_matrix(params: ArmParameters, q) -> np.ndarray:
    """The joint-space mass matrix M(q), (n, n), symmetric positive definite.

    Setting v = 0, g = 0 and vdot = e_j in the recursion gives C_k = sum_j dA_k/dq_j vdot_j and
    hence M_ij = sum_{k >= max(i, j)} tr(dA_k/dq_i J_k dA_k/dq_j^T) = tr(D_i Jc_max(i,j) D_j^T),
    with Jc_m = sum_{k >= m} A_k J_k A_k^T the composite world-frame pseudo-inertia of links
    m..n: the n unit-acceleration passes in one batched pass.
    """
    A, D = _kinematics(params, q)
    return _mass_matrix(params, D, _reverse_cumsum(_world_inertia(params, A)))


def bias(params: ArmParameters, q, v) -> np.ndarray:
    """Coriolis and centrifugal torques C(q, v) v: the recursion with vdot = 0 and no gravity."""
    A, D = _kinematics(params, q)
    return _recursion_torque(params, D, _world_inertia(params, A), None, np.asarray(v), None)


def gravity(params: ArmParameters, q) -> np.ndarray:
    """The torque that holds the arm still against gravity: the recursion with v = vdot = 0."""
    A, D = _kinematics(params, q)
    composite = _reverse_cumsum(_world_inertia(params, A))
    return _recursion_torque(params, D, None, composite, None, None)


def forward_dynamics(params: ArmParameters, q, v, tau, generalized_force=None,
                     point_forces: Sequence[PointForce] = ()) -> np.ndarray:
    """Joint accelerations M^-1 (tau + generalized_force + sum_p J_p^T F_p - bias - gravity).

    One pass shares A_i, D_i, the world and composite pseudo-inertias and D_i Jc_i between the
    recursion (``_recursion_torque`` with vdot = 0: tr(D_i A_i H_i) - g^T D_i A_i E_i, where
    D_i A_i E_i = D_i Jc_i e_4) and the mass matrix (``_mass_matrix``), and takes the traces
    <D_i, D_j Jc_j> and <D_i, (A_i H_i)^T> in one product. ``point_forces`` are added through
    their Jacobians at the same kinematics (the plant's path): (J_p^T F_p)_i = <D_i, Phi_i>
    (``_subtract_force_moments``) joins the second trace.
    """
    A, D = _kinematics(params, q)
    n = len(D)
    world_inertia = _world_inertia(params, A)
    moment_twists = D @ _reverse_cumsum(world_inertia)  # D_i Jc_i
    backward = _backward_sums(D, world_inertia, np.asarray(v), None)  # (A_i H_i)^T
    if point_forces:  # <D_i, (A_i H_i)^T - Phi_i>: bias minus the point forces' J^T F
        backward = _subtract_force_moments(params, A, point_forces, backward)
    traces = (D.reshape(n, 16) @ np.concatenate((moment_twists, backward)).reshape(2 * n, 16).T)
    traces = traces.take(_constants(params).fused_index)
    rhs = (np.asarray(tau) - traces[n * n:]
           + _gravity_term(params, moment_twists[:, :, 3]))  # tau - bias - gravity
    if generalized_force is not None:
        rhs = rhs + np.asarray(generalized_force)
    return _solve_symmetric_positive_definite(traces[:n * n].reshape(n, n), rhs)


def _solve_symmetric_positive_definite(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cholesky solve of M x = b on Python scalars: for object arrays (AutoDiffXd), where
    numpy.linalg cannot go, and for 3x3 floats, where it is cheaper than a LAPACK call."""
    n = len(b)
    if M.dtype != object and b.dtype != object:
        if n == 3:
            return _cholesky_solve_3(M, b)
        return np.linalg.solve(M, b)
    L = np.zeros((n, n), dtype=object)
    for j in range(n):
        L[j, j] = np.sqrt(M[j, j] - sum(L[j, k] * L[j, k] for k in range(j)))
        for i in range(j + 1, n):
            L[i, j] = (M[i, j] - sum(L[i, k] * L[j, k] for k in range(j))) / L[j, j]
    y = np.empty(n, dtype=object)
    for i in range(n):
        y[i] = (b[i] - sum(L[i, k] * y[k] for k in range(i))) / L[i, i]
    x = np.empty(n, dtype=object)
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k, i] * x[k] for k in range(i + 1, n))) / L[i, i]
    return x


def _cholesky_solve_3(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The same Cholesky solve written out for a 3x3 float M (its upper triangle)."""
    (m00, m01, m02), (_, m11, m12), (_, _, m22) = M.tolist()
    b0, b1, b2 = b.tolist()
    l00 = math.sqrt(m00)
    l10, l20 = m01 / l00, m02 / l00
    l11 = math.sqrt(m11 - l10 * l10)
    l21 = (m12 - l20 * l10) / l11
    l22 = math.sqrt(m22 - l20 * l20 - l21 * l21)
    y0 = b0 / l00
    y1 = (b1 - l10 * y0) / l11
    x2 = (b2 - l20 * y0 - l21 * y1) / l22 / l22
    x1 = (y1 - l21 * x2) / l11
    return np.array([(y0 - l10 * x1 - l20 * x2) / l00, x1, x2])


def _point(A: np.ndarray, link: int, point) -> np.ndarray:
    """0r = A_link r (eq 2.11) for r = (x, y, z, 1) of ``point`` in DH frame ``link``: the
    homogeneous world point, (4,). Written out column by column rather than as a matrix product
    so that a point (x, 0, 0) costs and rounds exactly as x times the x column plus the origin,
    and Drake's symbolic scalars drop the zero terms."""
    pose = A[link - 1]
    x, y, z = point
    return pose[:, 0] * x + pose[:, 1] * y + pose[:, 2] * z + pose[:, 3]


def point_position(params: ArmParameters, q, link: int, point) -> np.ndarray:
    """World position (3,) of the point ``point`` (3,) m of DH frame ``link`` (eq 2.11:
    0r = A_link r); :func:`point_at_distance` gives the point at a distance along the link."""
    _check_link(params, link)
    return _point(link_poses(params, q), link, _local_point(point, link))[:3]


def end_effector_position(params: ArmParameters, q) -> np.ndarray:
    """World position (3,) of the origin of the last DH frame."""
    return _chain(params, q)[-1, :3, 3]


def point_jacobian(params: ArmParameters, q, link: int, point) -> np.ndarray:
    """Translational Jacobian (3, n) of ``point_position`` with respect to q.

    Column j is d(A_link r)/dq_j = D_j A_link r = z_{j-1} x (p - o_{j-1}) for j <= link, else 0.
    """
    _check_link(params, link)
    A, D = _kinematics(params, q)
    columns = (D[:link] @ _point(A, link, _local_point(point, link)))[:, :3]  # (link, 3)
    J = np.zeros((3, params.num_joints), dtype=columns.dtype)
    J[:, :link] = columns.T
    return J


def generalized_force(params: ArmParameters, q, forces: Sequence[PointForce]) -> np.ndarray:
    """Generalised joint force sum_p J_p(q)^T F_p of world-frame point forces (thesis eq 2.18,
    with the physical sign: a force on the arm)."""
    A, D = _kinematics(params, q)
    return _generalized_force_from_twists(params, A, D, forces)


def _generalized_force_from_twists(params, A, D, forces: Sequence[PointForce]) -> np.ndarray:
    """sum_p J_p^T F_p = (<D_j, Phi_j>)_j for Phi of ``_subtract_force_moments``."""
    n = params.num_joints
    dtype = A.dtype if A.dtype in (object, complex) else float  # complex: complex-step use
    moments = _subtract_force_moments(params, A, forces, np.zeros((n, 4, 4), dtype=dtype))
    return -(D.reshape(n, 1, 16) @ moments.reshape(n, 16, 1)).reshape(n)


def _subtract_force_moments(params, A, forces: Sequence[PointForce], moments) -> np.ndarray:
    """``moments`` (n, 4, 4) minus Phi_j = sum_{p: link_p >= j} F_p p^T (F_p padded with a 0),
    in place unless object scalars force a copy. (sum_p J_p^T F_p)_j = <D_j, Phi_j>: column j of
    J_p is (D_j p)[:3] for j <= link_p (``point_jacobian``), and F . (D_j p)[:3] =
    sum_ab D_j[a, b] F_a p_b."""
    for force in forces:
        _check_link(params, force.link)
        vector = np.asarray(force.force)
        if vector.dtype == object and moments.dtype != object:
            moments = moments.astype(object)
        moments[:force.link, :3] -= vector[:, None] * _point(A, force.link, force.point)
    return moments


def kinetic_energy(params: ArmParameters, q, v) -> float:
    """1/2 v^T M(q) v."""
    v = np.asarray(v)
    return 0.5 * v @ mass_matrix(params, q) @ v


def potential_energy(params: ArmParameters, q) -> float:
    """-sum_i m_i g . c_i, the gravitational potential of the links' centres of mass."""
    A = link_poses(params, q)
    first_moment = params.first_moment
    world_first_moment = np.einsum("iab,ib->a", A, first_moment)[:3]
    return -params.gravity @ world_first_moment
