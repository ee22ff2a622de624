"""Property tests over random arms, states and short closed loops (hypothesis)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings, strategies as st
from pydrake.autodiffutils import AutoDiffXd

from limb_mpc.diagrams.simulation import simulate
from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.control.mpc import MpcSettings
from limb_mpc.systems.control.mpc_status import SolverStatus
from limb_mpc.systems.plant.disturbances import Disturbance

# The strategies below are built at import, before any fixture exists, so they read the limb here.
LIMB = ArmParameters.upper_limb_50th()


@st.composite
def dh_arms(draw, max_joints=5):
    """Random revolute DH arms with physical inertias (principal moments from a random box)."""
    n = draw(st.integers(1, max_joints))
    floats = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    vector = lambda lo, hi: np.array(draw(st.lists(floats(lo, hi), min_size=n, max_size=n)))
    inertia = []
    for _ in range(n):
        mass = draw(floats(0.05, 3.0))
        sides = np.array(draw(st.lists(floats(0.01, 0.4), min_size=3, max_size=3)))
        box = mass / 12 * np.array([sides[1] ** 2 + sides[2] ** 2, sides[0] ** 2 + sides[2] ** 2,
                                    sides[0] ** 2 + sides[1] ** 2])
        angle = draw(floats(-np.pi, np.pi))
        rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                             [0, 0, 1]])
        inertia.append((mass, rotation @ np.diag(box) @ rotation.T))
    return ArmParameters(
        a=vector(-0.5, 0.5), d=vector(-0.3, 0.3), alpha=vector(-np.pi, np.pi),
        theta_offset=vector(-np.pi, np.pi), mass=np.array([m for m, _ in inertia]),
        com=np.array(draw(st.lists(st.lists(floats(-0.3, 0.3), min_size=3, max_size=3),
                                   min_size=n, max_size=n))),
        inertia=np.array([I for _, I in inertia]),
        q_lower=-np.ones(n) * 3, q_upper=np.ones(n) * 3,
        tau_lower=-np.ones(n) * 50, tau_upper=np.ones(n) * 50)


def states(n, draw):
    return (np.array(draw(st.lists(st.floats(-3, 3), min_size=n, max_size=n))),
            np.array(draw(st.lists(st.floats(-3, 3), min_size=n, max_size=n))))


def mass_matrix_and_derivatives(params, q):
    """M(q) and dM/dq_k (n, n, n) from AutoDiffXd through the same recursion."""
    n = len(q)
    q_ad = np.array([AutoDiffXd(q[i], np.eye(n)[i]) for i in range(n)])
    M_ad = dynamics.mass_matrix(params, q_ad)
    M = np.array([[entry.value() for entry in row] for row in M_ad])
    dM = np.array([[entry.derivatives() for entry in row] for row in M_ad])  # (i, j, k)
    return M, dM


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_mass_matrix_is_symmetric_positive_definite_and_mdot_minus_2c_is_skew(data):
    params = data.draw(dh_arms())
    q, v = states(params.num_joints, data.draw)
    M, dM = mass_matrix_and_derivatives(params, q)
    np.testing.assert_allclose(M, M.T, atol=1e-12)
    assert np.linalg.eigvalsh(M)[0] > 0
    # Christoffel Coriolis matrix C_ij = sum_k 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) v_k.
    christoffel = 0.5 * (dM + np.swapaxes(dM, 1, 2) - np.transpose(dM, (2, 0, 1)))
    C = christoffel @ v
    np.testing.assert_allclose(C @ v, dynamics.bias(params, q, v),
                               atol=1e-9 * max(1.0, np.abs(C @ v).max()))
    Mdot = dM @ v
    skew = Mdot - 2 * C
    np.testing.assert_allclose(skew, -skew.T, atol=1e-9 * max(1.0, np.abs(Mdot).max()))


@st.composite
def disturbances(draw):
    link = draw(st.integers(1, 3))
    start = draw(st.floats(0.0, 0.3))
    return Disturbance(
        profile=draw(st.sampled_from(["constant", "sinusoidal"])),
        magnitude=draw(st.floats(0.0, 20.0)), frequency_hz=draw(st.floats(0.0, 15.0)),
        phase=draw(st.floats(-np.pi, np.pi)), direction_deg=draw(st.floats(-180, 180)),
        link=link, distance=draw(st.floats(0.0, float(LIMB.a[link - 1]))),
        start=start, end=start + draw(st.floats(0.0, 0.4)),
        kind=draw(st.sampled_from(["unknown", "measured", "known"])))


@pytest.mark.slow
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          phases=[Phase.explicit, Phase.reuse, Phase.generate])  # shrinking closed loops is slow
@given(pushes=st.lists(disturbances(), max_size=3),
       window=st.integers(1, 4), mode=st.sampled_from(["constant", "per_step"]),
       w1=st.floats(10.0, 5000.0), w2=st.floats(0.0, 50.0), w3=st.floats(0.001, 1.0),
       q0=st.tuples(*[st.floats(lo + 0.05, hi - 0.05)
                      for lo, hi in zip(LIMB.q_lower, LIMB.q_upper)]))
def test_random_short_closed_loops_finish_within_torque_limits(pushes, window, mode, w1, w2, w3,
                                                                q0):
    controller = MpcSettings(window_steps=window, torque_mode=mode, w1=[w1], w2=[w2], w3=[w3])
    result = simulate(LIMB, np.array(q0), np.zeros(3), np.zeros(3), 0.3,
                      disturbances=pushes, settings=controller)
    assert np.all(np.isfinite(result.q)) and np.all(np.isfinite(result.tau))
    assert np.all(result.tau >= LIMB.tau_lower) and np.all(result.tau <= LIMB.tau_upper)
    if result.diverged_at is not None:
        # Allowed, but stopped cleanly: e.g. w2 = 0 with a 1-step window lets the 0.1 kg hand
        # reach 90 rad/s within one step, since only the window's end angle is constrained.
        assert result.divergence_reason and result.t[-1] <= result.diverged_at + 1e-9
        return
    # One status row per update at 0, 0.05, ..., 0.25 (the update due at 0.3 ends the run).
    np.testing.assert_allclose(result.solver_t, np.arange(6) * 0.05, atol=1e-12)
    assert np.all(np.isin(result.solver_status[:, SolverStatus.SUCCESS], (0.0, 1.0)))
