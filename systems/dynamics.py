"""Recursive Lagrangian dynamics of a serial arm of revolute DH joints (thesis ch. 2).

The equation of motion, with every term named as here:

    tau = M(q) vdot + bias(q, v) + gravity(q) - sum_p J_p(q)^T F_p

``bias`` holds the Coriolis and centrifugal terms, ``gravity`` the torque that holds the arm still
against gravity, and ``F_p`` are world-frame point forces on the arm with the physical sign: a
force pushing the arm enters as ``+J^T F`` on the right of ``M vdot = ...``. (The thesis's eq 2.12
subtracts its D from tau while its eq 3.9 subtracts it from the acceleration; with D = J^T (-F) of
eq 2.18 the former is the physical one, and it is the one followed here.)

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

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from systems.arm_parameters import ArmParameters

__all__ = [
    "PointForce",
    "link_transforms",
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
    """A world-frame force applied at a point on a link, the point ``(s - a_link, 0, 0)`` of DH
    frame ``link``: ``link`` is 1..n and ``s`` (m) the distance from the link's proximal joint."""

    link: int
    s: float
    force: tuple[float, float, float]


def _dtype(*arrays) -> type:
    return object if any(np.asarray(x).dtype == object for x in arrays) else float


def _check_link(params: ArmParameters, link: int) -> None:
    if not 1 <= link <= params.num_joints:
        raise ValueError(f"link: must be 1..{params.num_joints}, got {link}")


def link_transforms(params: ArmParameters, q) -> np.ndarray:
    """The DH transforms T_i = Rz(q_i + theta_offset_i) K_i of eq 2.2, (n, 4, 4)."""
    q = np.asarray(q)
    n = params.num_joints
    theta = q + params.theta_offset
    c, s = np.cos(theta), np.sin(theta)
    rotation = np.zeros((n, 4, 4), dtype=_dtype(q))
    rotation[:, 0, 0], rotation[:, 0, 1] = c, -s
    rotation[:, 1, 0], rotation[:, 1, 1] = s, c
    rotation[:, 2, 2] = rotation[:, 3, 3] = 1.0
    return rotation @ params.fixed_transforms


def link_poses(params: ArmParameters, q) -> np.ndarray:
    """The position matrices A_i = A_{i-1} T_i (eq 2.6): world poses of DH frames 1..n, (n, 4, 4)."""
    return _chain(link_transforms(params, q))


def _chain(T: np.ndarray) -> np.ndarray:
    A = np.empty_like(T)
    A[0] = T[0]
    for i in range(1, len(T)):
        A[i] = A[i - 1] @ T[i]
    return A


def _kinematics(params: ArmParameters, q) -> tuple[np.ndarray, np.ndarray]:
    """A_i (eq 2.6) and the joint twists D_i, shared by every quantity below."""
    A = link_poses(params, q)
    return A, _joint_twists(A)


def _joint_twists(A: np.ndarray) -> np.ndarray:
    """D_i = A_{i-1} Q A_{i-1}^-1, i = 1..n, with Q = dRz/dtheta at 0.

    It is joint i's axis z through the origin o of frame i-1 as a world-frame twist matrix
    [[skew(z), o x z], [0, 0]], and it turns the thesis's local derivatives into world ones:
    dT_i/dq_i = Q T_i, so A_{i-1} dT_i/dq_i = D_i A_i, and dA_k/dq_i = D_i A_k for k >= i.
    """
    n = len(A)
    axis = np.empty((n, 3), dtype=A.dtype)
    axis[0] = (0.0, 0.0, 1.0)
    axis[1:] = A[:-1, :3, 2]
    D = np.zeros((n, 16), dtype=A.dtype)
    # skew(z) laid out row-major in the 4x4: entries (0,1) (0,2) (1,0) (1,2) (2,0) (2,1).
    D[:, _SKEW_ENTRIES] = axis[:, _SKEW_AXES] * _SKEW_SIGNS
    D = D.reshape(n, 4, 4)
    D[1:, :3, 3] = -(D[1:, :3, :3] @ A[:-1, :3, 3:])[:, :, 0]  # o x z = -z x o; o_0 = 0
    return D


_SKEW_ENTRIES = np.array([1, 2, 4, 6, 8, 9])
_SKEW_AXES = np.array([2, 1, 2, 0, 1, 0])
_SKEW_SIGNS = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product that also works on object arrays."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _cumsum(x: np.ndarray) -> np.ndarray:
    return np.add.accumulate(x, axis=0)


def _reverse_cumsum(x: np.ndarray) -> np.ndarray:
    return np.add.accumulate(x[::-1], axis=0)[::-1]


def _trace_products(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """tr(X_i Y_i) for stacks of 4x4 matrices, as the sum of X_i * Y_i^T."""
    return np.add.reduce((X * np.swapaxes(Y, 1, 2)).reshape(len(X), 16), axis=1)


def _world_inertia(params: ArmParameters, A: np.ndarray) -> np.ndarray:
    """A_k J_k A_k^T: each link's pseudo-inertia about the world origin."""
    return A @ params.pseudo_inertia @ np.swapaxes(A, 1, 2)


def _recursion_torque(params, A, D, world_inertia, v, vdot, include_gravity: bool) -> np.ndarray:
    """tau = M vdot + bias (+ gravity) by the recursion of eqs 2.7-2.17 in world-frame form.

    The thesis's recursion, multiplied through by A_i^-1 (forward) or A_i (backward) so that each
    step is a running sum and all joints go in one batched pass:

    * eq 2.7, B_i = B_{i-1} T_i + A_{i-1} dT_i/dq_i v_i, is W_i = W_{i-1} + D_i v_i for
      W_i = B_i A_i^-1;
    * eq 2.9 is G_i = G_{i-1} + 2 v_i W_{i-1} D_i + v_i^2 D_i^2 + vdot_i D_i for G_i = C_i A_i^-1;
    * eq 2.15, H_i = J_i C_i^T + T_{i+1} H_{i+1}, is A_i H_i = sum_{k >= i} A_k J_k A_k^T G_k^T,
      and eq 2.16 is A_i E_i = sum_{k >= i} A_k m_k r_k;
    * eq 2.12 then reads tau_i = tr(D_i A_i H_i) - g^T D_i A_i E_i.

    ``vdot=None`` means zero acceleration.
    """
    increments = D @ (D * (v * v)[:, None, None])
    velocity_twist = _cumsum(D * v[:, None, None])  # W_i
    increments[1:] += (velocity_twist[:-1] @ D[1:]) * (2 * v[1:])[:, None, None]
    if vdot is not None:
        increments = increments + D * vdot[:, None, None]
    acceleration_twist = _cumsum(increments)  # G_i
    AH = _reverse_cumsum(world_inertia @ np.swapaxes(acceleration_twist, 1, 2))
    tau = _trace_products(D, AH)
    if include_gravity:
        AE = _reverse_cumsum(A @ params.first_moment[:, :, None])[:, :, 0]
        gravity_rows = params.gravity @ D[:, :3, :]  # g^T D_i, (n, 4); g's 4th entry is 0
        tau = tau - np.add.reduce(gravity_rows * AE, axis=1)
    return tau


def _mass_matrix(A, D, world_inertia) -> np.ndarray:
    composite = _reverse_cumsum(world_inertia)  # Jc_m = sum_{k >= m} A_k J_k A_k^T
    n = len(A)
    outer = np.maximum.outer(np.arange(n), np.arange(n))
    left = (D[:, None] @ composite[outer]).reshape(n, n, 16)  # D_i Jc_max(i,j)
    return np.add.reduce(left * D.reshape(1, n, 16), axis=2)  # tr(D_i Jc D_j^T)


def inverse_dynamics(params: ArmParameters, q, v, vdot, include_gravity: bool = True) -> np.ndarray:
    """Joint torques for the motion (q, v, vdot) with no external force: M vdot + bias + gravity.

    ``include_gravity=False`` drops the g^T dA_i/dq_i E_i term of eq 2.12, giving M vdot + bias.
    """
    A, D = _kinematics(params, q)
    return _recursion_torque(params, A, D, _world_inertia(params, A), np.asarray(v),
                             np.asarray(vdot), include_gravity)


def mass_matrix(params: ArmParameters, q) -> np.ndarray:
    """The joint-space mass matrix M(q), (n, n), symmetric positive definite.

    Setting v = 0, g = 0 and vdot = e_j in the recursion gives C_k = sum_j dA_k/dq_j vdot_j and
    hence M_ij = sum_{k >= max(i, j)} tr(dA_k/dq_i J_k dA_k/dq_j^T) = tr(D_i Jc_max(i,j) D_j^T),
    with Jc_m = sum_{k >= m} A_k J_k A_k^T the composite world-frame pseudo-inertia of links
    m..n: the n unit-acceleration passes in one batched pass.
    """
    A, D = _kinematics(params, q)
    return _mass_matrix(A, D, _world_inertia(params, A))


def bias(params: ArmParameters, q, v) -> np.ndarray:
    """Coriolis and centrifugal torques C(q, v) v: the recursion with vdot = 0 and no gravity."""
    A, D = _kinematics(params, q)
    return _recursion_torque(params, A, D, _world_inertia(params, A), np.asarray(v), None,
                             include_gravity=False)


def gravity(params: ArmParameters, q) -> np.ndarray:
    """The torque that holds the arm still against gravity: the recursion with v = vdot = 0."""
    A, D = _kinematics(params, q)
    return _recursion_torque(params, A, D, _world_inertia(params, A),
                             np.zeros(params.num_joints), None, include_gravity=True)


def forward_dynamics(params: ArmParameters, q, v, tau, generalized_force=None,
                     point_forces: Sequence[PointForce] = ()) -> np.ndarray:
    """Joint accelerations M^-1 (tau + generalized_force + sum_p J_p^T F_p - bias - gravity).

    ``point_forces`` are added through their Jacobians at the same kinematics (the plant's path).
    """
    A, D = _kinematics(params, q)
    world_inertia = _world_inertia(params, A)
    rhs = np.asarray(tau) - _recursion_torque(params, A, D, world_inertia, np.asarray(v), None,
                                              include_gravity=True)
    if generalized_force is not None:
        rhs = rhs + np.asarray(generalized_force)
    if point_forces:
        rhs = rhs + _generalized_force_from_poses(params, A, point_forces)
    M = _mass_matrix(A, D, world_inertia)
    if M.dtype == object or rhs.dtype == object:
        return _solve_symmetric_positive_definite(M, rhs)
    return np.linalg.solve(M, rhs)


def _solve_symmetric_positive_definite(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cholesky solve of M x = b for object arrays (AutoDiffXd), where numpy.linalg cannot go."""
    n = len(b)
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


def _local_point(params: ArmParameters, link: int, s) -> np.ndarray:
    return np.array([s - params.a[link - 1], 0.0, 0.0, 1.0], dtype=_dtype(s))


def point_position(params: ArmParameters, q, link: int, s) -> np.ndarray:
    """World position (3,) of the point at distance ``s`` from link ``link``'s proximal joint,
    the point (s - a_link, 0, 0) of DH frame ``link`` (eq 2.11: 0r = A_link r)."""
    _check_link(params, link)
    A = link_poses(params, q)
    return (A[link - 1] @ _local_point(params, link, s))[:3]


def end_effector_position(params: ArmParameters, q) -> np.ndarray:
    """World position (3,) of the origin of the last DH frame."""
    return link_poses(params, q)[-1, :3, 3]


def point_jacobian(params: ArmParameters, q, link: int, s) -> np.ndarray:
    """Translational Jacobian (3, n) of ``point_position`` with respect to q.

    Column j is d(A_link r)/dq_j = D_j A_link r = z_{j-1} x (p - o_{j-1}) for j <= link, else 0.
    """
    _check_link(params, link)
    A = link_poses(params, q)
    point = (A[link - 1] @ _local_point(params, link, s))[:3]
    return _point_jacobian_from_poses(A, link, point)


def _point_jacobian_from_poses(A: np.ndarray, link: int, point: np.ndarray) -> np.ndarray:
    n = len(A)
    dtype = _dtype(A, point)
    axis = np.zeros((link, 3), dtype=dtype)
    origin = np.zeros((link, 3), dtype=dtype)
    axis[0, 2] = 1.0
    axis[1:], origin[1:] = A[:link - 1, :3, 2], A[:link - 1, :3, 3]
    J = np.zeros((3, n), dtype=dtype)
    J[:, :link] = _cross(axis, point[None, :] - origin).T
    return J


def generalized_force(params: ArmParameters, q, forces: Sequence[PointForce]) -> np.ndarray:
    """Generalised joint force sum_p J_p(q)^T F_p of world-frame point forces (thesis eq 2.18,
    with the physical sign: a force on the arm)."""
    return _generalized_force_from_poses(params, link_poses(params, q), forces)


def _generalized_force_from_poses(params, A, forces: Sequence[PointForce]) -> np.ndarray:
    dtype = _dtype(A, *[f.force for f in forces])
    total = np.zeros(params.num_joints, dtype=dtype)
    for force in forces:
        _check_link(params, force.link)
        point = (A[force.link - 1] @ _local_point(params, force.link, force.s))[:3]
        total = total + _point_jacobian_from_poses(A, force.link, point).T @ np.asarray(force.force)
    return total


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
