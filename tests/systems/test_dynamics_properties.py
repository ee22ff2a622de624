"""Properties the dynamics must have whatever the oracle: Jacobians are derivatives of positions,
J^T F is the virtual work of F, M is symmetric positive definite, forward and inverse dynamics
invert each other, and the same code runs on AutoDiffXd and symbolic Expression scalars with the
values of the float code."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.symbolic import Evaluate, Expression, Variable

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.dynamics import PointForce
from tests.arms import ARMS, random_states, relative_error

STEP = 1e-6  # central differences: truncation ~ STEP^2, round-off ~ 1e-16 / STEP
# numpy (2.x) reports the floating-point flags pydrake's symbolic arithmetic leaves set as
# "invalid value" RuntimeWarnings on object arrays of Expression; the values are exact.
symbolic_flags_warning = pytest.mark.filterwarnings(
    "ignore:invalid value encountered:RuntimeWarning")


@pytest.fixture(scope="module", params=list(ARMS))
def arm(request):
    params = ARMS[request.param]()
    return params, random_states(params, count=10, seed=7)


def central_difference(function, x: np.ndarray, step: float = STEP) -> np.ndarray:
    """d function / d x by central differences, (output shape..., len(x))."""
    columns = []
    for j in range(len(x)):
        dx = np.zeros_like(x)
        dx[j] = step
        columns.append((np.asarray(function(x + dx)) - np.asarray(function(x - dx))) / (2 * step))
    return np.stack(columns, axis=-1)


def test_point_jacobian_is_derivative_of_point_position_for_every_link(arm):
    params, states = arm
    for x in states:
        for link in range(1, params.num_joints + 1):
            for s in (0.0, 0.5 * params.a[link - 1], params.a[link - 1], 0.13):
                point = dynamics.point_at_distance(params, link, s)
                numeric = central_difference(
                    lambda q: dynamics.point_position(params, q, link, point), x.q)
                analytic = dynamics.point_jacobian(params, x.q, link, point)
                assert relative_error(analytic, numeric) < 1e-8, (link, s, x.q)
            point = (0.05, -0.13, 0.08)  # off every axis
            numeric = central_difference(
                lambda q: dynamics.point_position(params, q, link, point), x.q)
            analytic = dynamics.point_jacobian(params, x.q, link, point)
            assert relative_error(analytic, numeric) < 1e-8, (link, point, x.q)


def test_point_jacobian_has_zero_columns_for_joints_beyond_the_link(arm):
    params, states = arm
    for link in range(1, params.num_joints + 1):
        J = dynamics.point_jacobian(params, states[0].q, link, (0.1, 0.02, -0.03))
        assert np.array_equal(J[:, link:], np.zeros((3, params.num_joints - link)))


def test_generalized_force_equals_virtual_work_of_point_forces(arm):
    """d/d eps of sum_p F_p . p_p(q + eps dq) at eps = 0 equals (sum_p J_p^T F_p) . dq."""
    params, states = arm
    rng = np.random.default_rng(3)
    for x in states:
        direction = rng.normal(size=params.num_joints)

        def work(eps):
            q = x.q + eps[0] * direction
            return sum(np.dot(f.force, dynamics.point_position(params, q, f.link, f.point))
                       for f in x.forces)

        virtual_work = central_difference(work, np.zeros(1))[0]
        generalized = dynamics.generalized_force(params, x.q, x.forces)
        assert generalized @ direction == pytest.approx(virtual_work, rel=1e-8, abs=1e-8)


def test_generalized_force_is_additive_over_point_forces(arm):
    params, states = arm
    x = states[0]
    total = dynamics.generalized_force(params, x.q, x.forces)
    parts = sum(dynamics.generalized_force(params, x.q, [f]) for f in x.forces)
    assert relative_error(total, parts) < 1e-14


def test_point_force_on_missing_link_is_rejected(arm):
    params, states = arm
    bad_link = params.num_joints + 1
    with pytest.raises(ValueError, match=f"link: must be 1..{params.num_joints}, got {bad_link}"):
        dynamics.generalized_force(params, states[0].q,
                                   [PointForce(bad_link, (0.0, 0.0, 0.0), (1, 0, 0))])
    with pytest.raises(ValueError, match="link"):
        dynamics.point_jacobian(params, states[0].q, 0, (0.0, 0.0, 0.0))


def test_mass_matrix_is_symmetric_positive_definite(arm):
    params, _ = arm
    for x in random_states(params, count=100, seed=11, limit_margin=3.0):
        M = dynamics.mass_matrix(params, x.q)
        assert relative_error(M, M.T) < 1e-15
        eigenvalues = np.linalg.eigvalsh(M)
        assert eigenvalues.min() > 1e-6 * eigenvalues.max() > 0


def test_mass_matrix_columns_are_inverse_dynamics_of_unit_accelerations(arm):
    """The batched composite-inertia formula of ``mass_matrix`` against the recursion itself."""
    params, states = arm
    n = params.num_joints
    for x in states:
        columns = np.column_stack([
            dynamics.inverse_dynamics(params, x.q, np.zeros(n), unit, include_gravity=False)
            for unit in np.eye(n)])
        assert relative_error(dynamics.mass_matrix(params, x.q), columns) < 1e-13


def test_inverse_dynamics_splits_into_mass_matrix_bias_and_gravity(arm):
    params, states = arm
    for x in states:
        parts = (dynamics.mass_matrix(params, x.q) @ x.vdot + dynamics.bias(params, x.q, x.v)
                 + dynamics.gravity(params, x.q))
        assert relative_error(dynamics.inverse_dynamics(params, x.q, x.v, x.vdot), parts) < 1e-13


def test_kinetic_energy_is_half_v_mass_matrix_v_and_nonnegative(arm):
    params, states = arm
    for x in states:
        energy = dynamics.kinetic_energy(params, x.q, x.v)
        assert energy > 0
        assert energy == pytest.approx(0.5 * x.v @ dynamics.mass_matrix(params, x.q) @ x.v,
                                       rel=1e-14)


def test_gravity_is_gradient_of_potential_energy(arm):
    params, states = arm
    for x in states:
        numeric = central_difference(lambda q: dynamics.potential_energy(params, q), x.q)
        assert relative_error(dynamics.gravity(params, x.q), numeric) < 1e-8


def test_inverse_dynamics_of_forward_dynamics_returns_the_torque(arm):
    params, states = arm
    for x in states:
        vdot = dynamics.forward_dynamics(params, x.q, x.v, x.tau)
        assert relative_error(dynamics.inverse_dynamics(params, x.q, x.v, vdot), x.tau) < 1e-12


def test_forward_dynamics_adds_generalized_force_to_torque(arm):
    params, states = arm
    for x in states:
        external = dynamics.generalized_force(params, x.q, x.forces)
        vdot = dynamics.forward_dynamics(params, x.q, x.v, x.tau, external)
        assert relative_error(dynamics.inverse_dynamics(params, x.q, x.v, vdot),
                              x.tau + external) < 1e-12


def test_forward_dynamics_of_inverse_dynamics_returns_the_acceleration(arm):
    params, states = arm
    for x in states:
        tau = dynamics.inverse_dynamics(params, x.q, x.v, x.vdot)
        assert relative_error(dynamics.forward_dynamics(params, x.q, x.v, tau), x.vdot) < 1e-11


def test_forward_dynamics_on_autodiff_has_float_value_and_finite_difference_gradient(arm):
    params, states = arm
    n = params.num_joints
    for x in states[:3]:
        point = np.concatenate([x.q, x.v, x.tau])

        def accelerate(z):
            return dynamics.forward_dynamics(params, z[:n], z[n:2 * n], z[2 * n:])

        ad = InitializeAutoDiff(point).flatten()
        result = accelerate(ad)
        assert result.dtype == object
        assert relative_error(ExtractValue(result).flatten(), accelerate(point)) < 1e-14
        assert relative_error(ExtractGradient(result), central_difference(accelerate, point)) < 1e-7


def test_inverse_dynamics_on_autodiff_gives_mass_matrix_as_acceleration_gradient(arm):
    params, states = arm
    n = params.num_joints
    x = states[0]
    vdot = InitializeAutoDiff(x.vdot).flatten()
    tau = dynamics.inverse_dynamics(params, x.q, x.v, vdot)
    assert relative_error(ExtractGradient(tau), dynamics.mass_matrix(params, x.q)) < 1e-14
    assert ExtractGradient(tau).shape == (n, n)


def test_point_jacobian_on_autodiff_matches_autodiff_gradient_of_point_position(arm):
    params, states = arm
    q = InitializeAutoDiff(states[0].q).flatten()
    link = params.num_joints
    point = dynamics.point_at_distance(params, link, 0.05)
    position = dynamics.point_position(params, q, link, point)
    jacobian = dynamics.point_jacobian(params, q, link, point)
    assert relative_error(ExtractGradient(position), ExtractValue(jacobian)) < 1e-14


def test_generalized_force_on_autodiff_forces_is_linear_in_the_force(arm):
    params, states = arm
    x = states[0]
    f = x.forces[0]
    force = InitializeAutoDiff(np.asarray(f.force)).flatten()
    tau = dynamics.generalized_force(params, x.q, [PointForce(f.link, f.point, tuple(force))])
    assert relative_error(ExtractGradient(tau),
                          dynamics.point_jacobian(params, x.q, f.link, f.point).T) < 1e-14


@symbolic_flags_warning
def test_symbolic_mass_matrix_evaluates_to_float_mass_matrix(arm):
    params, states = arm
    q = np.array([Variable(f"q{i + 1}") for i in range(params.num_joints)])
    M = dynamics.mass_matrix(params, q)
    assert M.dtype == object and isinstance(M[0, 0], Expression)
    # A free variable survives: the matrix is a function of q, not a constant.
    assert any(not M[i, j].GetVariables().empty() for i in range(len(q)) for j in range(len(q)))
    for x in states[:2]:
        environment = dict(zip(q, x.q))
        assert relative_error(Evaluate(M, environment), dynamics.mass_matrix(params, x.q)) < 1e-14


@symbolic_flags_warning
def test_symbolic_inverse_dynamics_evaluates_to_float_inverse_dynamics(limb):
    params = limb
    n = params.num_joints
    q, v, vdot = (np.array([Variable(f"{name}{i + 1}") for i in range(n)])
                  for name in ("q", "v", "vdot"))
    tau = dynamics.inverse_dynamics(params, q, v, vdot)
    for x in random_states(params, count=3, seed=5):
        environment = dict(zip(np.concatenate([q, v, vdot]), np.concatenate([x.q, x.v, x.vdot])))
        value = np.array([expression.Evaluate(environment) for expression in tau])
        assert relative_error(value, dynamics.inverse_dynamics(params, x.q, x.v, x.vdot)) < 1e-13
