"""The thesis's own equations (Sheth 2010, ch. 2) as oracles for systems/body/dynamics.py.

* Eq 2.20, the printed closed-form torques of the 3-link planar limb. Its tau_3 is complete; its
  tau_1 and tau_2 are the two-link arm's torques: link 3 (the hand) is missing from them, so they
  are checked against the recursion with the hand made (almost) massless, and a test documents the
  size of the omission with the real hand.
* Eqs 2.6-2.17, the recursive Lagrangian in the thesis's local-frame form (A_i, B_i, C_i forward;
  H_i, E_i backward), transcribed literally below. The production code runs an algebraically
  equivalent world-frame form; the test pins the equivalence for every arm of ARMS.

Symbols follow the thesis: L_i link lengths, l_i = L_i / 2 the distance from joint i to link i's
centre of mass, I_i the planar (z) moment of inertia about the centre of mass, g = 9.81 m/s^2.
"""

from __future__ import annotations

import numpy as np
import pytest

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from tests.arms import ARMS, random_states, relative_error

G = 9.81
RESIDUAL_MASS = 1e-12  # kg: "massless" link 3 (ArmParameters requires mass > 0)


def closed_form_torques(params: ArmParameters, theta, theta_dot, theta_ddot) -> np.ndarray:
    """Thesis eq 2.20 transcribed term by term, without the external-force terms d_i."""
    L1, L2, L3 = params.a
    l1, l2, l3 = params.a / 2
    m1, m2, m3 = params.mass
    I1, I2, I3 = params.inertia[:, 2, 2]
    t1, t2, t3 = theta
    dt1, dt2, dt3 = theta_dot
    ddt1, ddt2, ddt3 = theta_ddot
    cos, sin = np.cos, np.sin
    tau1 = ((I1 + I2 + m1 * l1**2 + m2 * (L1**2 + l2**2 + 2 * L1 * l2 * cos(t2))) * ddt1
            + (I2 + m2 * l2**2 + m2 * L1 * l2 * cos(t2)) * ddt2
            - 2 * m2 * L1 * l2 * dt1 * dt2 * sin(t2) - m2 * L1 * l2 * dt2**2 * sin(t2)
            + m2 * G * l2 * cos(t1 + t2) + m1 * G * l1 * cos(t1)
            + m2 * G * L1 * cos(t1))
    tau2 = ((I2 + m2 * l2**2) * ddt2 + (I2 + m2 * l2**2 + m2 * L1 * l2 * cos(t2)) * ddt1
            + m2 * L1 * l2 * dt1**2 * sin(t2)
            + m2 * G * l2 * cos(t1 + t2))
    tau3 = ((I3 + m3 * l3**2) * ddt3 + (I3 + m3 * l3**2 + m3 * L2 * l3 * cos(t3)) * ddt2
            + (I3 + m3 * l3**2 + m3 * L2 * l3 * cos(t3) + m3 * L1 * l3 * cos(t2 + t3)) * ddt1
            + (m3 * L2 * l3 * sin(t3)) * dt2**2
            + (m3 * L2 * l3 * sin(t3) + m3 * L1 * l3 * sin(t2 + t3)) * dt1**2
            + 2 * m3 * L2 * l3 * dt1 * dt2 * sin(t3)
            + m3 * G * l3 * cos(t3) * cos(t1 + t2) - m3 * G * l3 * sin(t3) * sin(t1 + t2))
    del L3  # eq 2.20 never uses the hand's length, only l_3 = L_3 / 2
    return np.array([tau1, tau2, tau3])


def link_three_torque_bound(params: ArmParameters, theta_dot, theta_ddot) -> float:
    """An upper bound on any joint torque link 3 can cause: its mass times (|gravity| + an upper
    bound on its centre of mass's acceleration) times its farthest lever arm, plus its moment of
    inertia times an upper bound on its angular acceleration."""
    reach = params.a.sum()
    speed, acceleration = np.abs(theta_dot).sum(), np.abs(theta_ddot).sum()
    centre_acceleration = reach * (acceleration + speed**2)
    return (params.mass[2] * (G + centre_acceleration) * reach
            + params.inertia[2, 2, 2] * acceleration)


def with_massless_hand(params: ArmParameters) -> ArmParameters:
    """Link 3 with RESIDUAL_MASS kg and its inertia scaled by the same factor."""
    scale = RESIDUAL_MASS / params.mass[2]
    return params.replace(mass=[params.mass[0], params.mass[1], RESIDUAL_MASS],
                          inertia=[params.inertia[0], params.inertia[1], params.inertia[2] * scale])


@pytest.fixture(scope="module")
def limb_states(limb):
    """The thesis's limb and 100 random states on it."""
    return limb, random_states(limb, count=100, seed=2010)


def test_thesis_limb_uses_standard_gravity(limb):
    assert np.array_equal(limb.gravity, [0.0, -G, 0.0])


def test_thesis_tau3_matches_inverse_dynamics(limb_states):
    params, states = limb_states
    for x in states:
        thesis = closed_form_torques(params, x.q, x.v, x.vdot)[2]
        ours = dynamics.inverse_dynamics(params, x.q, x.v, x.vdot)[2]
        assert ours == pytest.approx(thesis, rel=1e-12, abs=1e-12), x


def test_thesis_tau1_and_tau2_match_inverse_dynamics_of_limb_with_massless_hand(limb_states):
    """Eq 2.20's tau_1, tau_2 are those of the two-link arm. With I_1 = 0.233 kg m^2 read as the
    moment about the centre of mass (the term I_1 + m_1 l_1^2 is the parallel-axis theorem), they
    agree with the recursion once link 3 carries no mass: the only allowed difference is the
    1e-12 kg residual hand's own bounded contribution, plus round-off."""
    params, states = limb_states
    massless_hand = with_massless_hand(params)
    for x in states:
        thesis = closed_form_torques(params, x.q, x.v, x.vdot)[:2]
        ours = dynamics.inverse_dynamics(massless_hand, x.q, x.v, x.vdot)[:2]
        residual = link_three_torque_bound(massless_hand, x.v, x.vdot)
        assert residual < 1e-9
        tolerance = residual + 1e-13 * max(1.0, np.abs(thesis).max())
        assert np.abs(ours - thesis).max() <= tolerance, (x, ours, thesis)


def test_thesis_tau1_and_tau2_omit_the_hand_gravity_torque_at_rest(limb_states, q0):
    """Documents the omission (docs/formulation.md: the recursion is the truth): at rest the
    recursion's tau_1 exceeds eq 2.20's by exactly the hand's gravity torque about the shoulder,
    m_3 g (L_1 cos t1 + L_2 cos(t1 + t2) + l_3 cos(t1 + t2 + t3)), and tau_2 by its torque about
    the elbow. At the thesis's initial posture that is 0.265 N m at the shoulder."""
    params, states = limb_states
    L1, L2, L3 = params.a
    m3 = params.mass[2]
    zero = np.zeros(3)
    for q in [q0] + [x.q for x in states]:
        t1, t12, t123 = np.cumsum(q)
        hand_about_elbow = m3 * G * (L2 * np.cos(t12) + L3 / 2 * np.cos(t123))
        hand_about_shoulder = hand_about_elbow + m3 * G * L1 * np.cos(t1)
        omission = dynamics.inverse_dynamics(params, q, zero, zero)[:2] - closed_form_torques(
            params, q, zero, zero)[:2]
        assert omission == pytest.approx([hand_about_shoulder, hand_about_elbow],
                                         rel=1e-12, abs=1e-13)
    at_initial_posture = (dynamics.gravity(params, q0)[0]
                          - closed_form_torques(params, q0, zero, zero)[0])
    assert at_initial_posture == pytest.approx(0.265, abs=5e-4)


def test_thesis_tau1_differs_from_recursion_with_the_real_hand(limb_states):
    """With the real 0.1 kg hand eq 2.20's tau_1 is wrong by far more than round-off: by up to
    about a newton metre over these states (a few percent of the shoulder torque)."""
    params, states = limb_states
    differences = np.array([
        dynamics.inverse_dynamics(params, x.q, x.v, x.vdot)[0]
        - closed_form_torques(params, x.q, x.v, x.vdot)[0] for x in states])
    assert np.abs(differences).max() > 0.5
    assert np.median(np.abs(differences)) > 0.05


# --- The thesis's local-frame recursion, eqs 2.6-2.17, literally -------------------------------

# dT_i/dq_i = Q T_i for a revolute DH joint, T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
Q = np.array([[0.0, -1.0, 0.0, 0.0],
              [1.0, 0.0, 0.0, 0.0],
              [0.0, 0.0, 0.0, 0.0],
              [0.0, 0.0, 0.0, 0.0]])
THESIS_GRAVITY = np.array([0.0, -G, 0.0, 0.0])  # g = (0 -g 0 0)^T, below eq 2.17


def dh_transform(theta, d, a, alpha) -> np.ndarray:
    """Eq 2.2."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -ca * st, sa * st, a * ct],
                     [st, ca * ct, -sa * ct, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def thesis_pseudo_inertia(mass, com, inertia_about_com) -> np.ndarray:
    """Eq 2.13 about the frame origin: the inertias there come from the parallel-axis theorem; the
    thesis's I_xy is the product of inertia integral(x y dm), the negative of the tensor's entry."""
    c = np.asarray(com)
    I = inertia_about_com + mass * (c @ c * np.eye(3) - np.outer(c, c))
    Ixx, Iyy, Izz = I[0, 0], I[1, 1], I[2, 2]
    Pxy, Pxz, Pyz = -I[0, 1], -I[0, 2], -I[1, 2]
    mx, my, mz = mass * c
    return np.array([[(-Ixx + Iyy + Izz) / 2, Pxy, Pxz, mx],
                     [Pxy, (Ixx - Iyy + Izz) / 2, Pyz, my],
                     [Pxz, Pyz, (Ixx + Iyy - Izz) / 2, mz],
                     [mx, my, mz, mass]])


def thesis_planar_pseudo_inertia(params: ArmParameters) -> list[np.ndarray]:
    """Eq 2.14 for the planar limb: only the in-plane second moment along the link is kept."""
    result = []
    for L, m, I in zip(params.a, params.mass, params.inertia[:, 2, 2]):
        offset = L / 2 - L  # l_i - L_i
        J = np.zeros((4, 4))
        J[0, 0], J[0, 3], J[3, 0], J[3, 3] = I + m * offset**2, m * offset, m * offset, m
        result.append(J)
    return result


def thesis_recursive_torques(params: ArmParameters, q, v, vdot, pseudo_inertia=None):
    """tau_i = tr(dA_i/dq_i H_i) - g^T dA_i/dq_i E_i (eq 2.12 without D_i)."""
    n = params.num_joints
    if pseudo_inertia is None:
        pseudo_inertia = [thesis_pseudo_inertia(params.mass[i], params.com[i], params.inertia[i])
                          for i in range(n)]
    T = [dh_transform(q[i] + params.theta_offset[i], params.d[i], params.a[i], params.alpha[i])
         for i in range(n)]
    # Forward recursion, eqs 2.6, 2.7 and 2.9, from A_0 = identity, B_0 = C_0 = 0.
    A_prev, B_prev, C_prev = np.eye(4), np.zeros((4, 4)), np.zeros((4, 4))
    C, dA = [], []
    for i in range(n):
        dT, d2T = Q @ T[i], Q @ Q @ T[i]
        A_i = A_prev @ T[i]
        B_i = B_prev @ T[i] + A_prev @ dT * v[i]
        C_i = (C_prev @ T[i] + 2 * B_prev @ dT * v[i] + A_prev @ d2T * v[i]**2
               + A_prev @ dT * vdot[i])
        dA.append(A_prev @ dT)  # dA_i/dq_i
        C.append(C_i)
        A_prev, B_prev, C_prev = A_i, B_i, C_i
    # Backward recursion, eqs 2.15 and 2.16, from H_{n+1} = 0, E_{n+1} = 0.
    H_next, E_next = np.zeros((4, 4)), np.zeros(4)
    tau = np.zeros(n)
    for i in reversed(range(n)):
        T_next = T[i + 1] if i + 1 < n else np.zeros((4, 4))
        H_i = pseudo_inertia[i] @ C[i].T + T_next @ H_next
        E_i = params.mass[i] * np.append(params.com[i], 1.0) + T_next @ E_next
        tau[i] = np.trace(dA[i] @ H_i) - THESIS_GRAVITY @ dA[i] @ E_i
        H_next, E_next = H_i, E_i
    return tau


@pytest.fixture(scope="module", params=list(ARMS))
def arm(request):
    params = ARMS[request.param]()
    return params, random_states(params, count=100, seed=217)


def test_arms_use_the_thesis_gravity_vector(arm):
    params, _ = arm
    assert np.array_equal(np.append(params.gravity, 0.0), THESIS_GRAVITY)


def test_inverse_dynamics_matches_thesis_local_frame_recursion(arm):
    params, states = arm
    for x in states:
        assert relative_error(dynamics.inverse_dynamics(params, x.q, x.v, x.vdot),
                              thesis_recursive_torques(params, x.q, x.v, x.vdot)) < 1e-12, x


def test_pseudo_inertia_matches_thesis_eq_2_13(arm):
    params, _ = arm
    for i in range(params.num_joints):
        expected = thesis_pseudo_inertia(params.mass[i], params.com[i], params.inertia[i])
        assert relative_error(params.pseudo_inertia[i], expected) < 1e-15


def test_inverse_dynamics_matches_thesis_recursion_with_planar_pseudo_inertias_eq_2_14(limb_states):
    """Eq 2.14 drops every second moment but the one along the link, J_xx = I_i + m_i(l_i-L_i)^2;
    in the plane only J_xx + J_yy matters, so this is exact for the planar limb (and shows I_i is
    meant about the centre of mass)."""
    params, states = limb_states
    planar = thesis_planar_pseudo_inertia(params)
    for x in states:
        assert relative_error(dynamics.inverse_dynamics(params, x.q, x.v, x.vdot),
                              thesis_recursive_torques(params, x.q, x.v, x.vdot, planar)) < 1e-12


def test_thesis_closed_form_tau3_matches_thesis_recursion(limb_states):
    params, states = limb_states
    for x in states[:20]:
        assert (closed_form_torques(params, x.q, x.v, x.vdot)[2]
                == pytest.approx(thesis_recursive_torques(params, x.q, x.v, x.vdot)[2],
                                 rel=1e-12, abs=1e-12))
