"""ArmParameters: the thesis's 50th-percentile limb in the conventions of docs/formulation.md, and
validation that rejects every malformed table with a ValueError naming the field, the joint and the
value."""

from __future__ import annotations

import re

import numpy as np
import pytest

from limb_mpc.systems.body.arm_parameters import ArmParameters

LENGTH = [0.29827, 0.247374, 0.1717]  # m
MASS = [2.8, 0.6, 0.1]  # kg
PLANAR_INERTIA = [0.233, 0.00305, 0.0002]  # kg m^2, about the centre of mass, z
Q_LOWER, Q_UPPER = [-0.401, -2.58, -0.9861], [2.155, -0.218, 1.2042]  # rad
TAU_LOWER, TAU_UPPER = [-47.0, -58.7, -6.0], [66.0, 60.3, 12.2]  # N m


def raises_naming(message: str):
    """pytest.raises(ValueError) whose message contains ``message`` literally."""
    return pytest.raises(ValueError, match=re.escape(message))


# --- The 50th-percentile limb (docs/formulation.md "Conventions", thesis Tables 3-4) -----------

def test_upper_limb_has_three_planar_revolute_joints(limb):
    assert limb.num_joints == 3
    assert np.array_equal(limb.d, np.zeros(3))
    assert np.array_equal(limb.alpha, np.zeros(3))
    assert np.array_equal(limb.theta_offset, np.zeros(3))


def test_upper_limb_lengths_masses_and_planar_inertias_match_spec(limb):
    assert limb.a.tolist() == LENGTH
    assert limb.mass.tolist() == MASS
    assert limb.inertia[:, 2, 2].tolist() == PLANAR_INERTIA


def test_upper_limb_centres_of_mass_sit_at_link_midpoints(limb):
    expected = np.array([[-L / 2, 0.0, 0.0] for L in LENGTH])
    assert np.array_equal(limb.com, expected)


def test_upper_limb_joint_and_torque_limits_match_spec(limb):
    assert limb.q_lower.tolist() == Q_LOWER
    assert limb.q_upper.tolist() == Q_UPPER
    assert limb.tau_lower.tolist() == TAU_LOWER
    assert limb.tau_upper.tolist() == TAU_UPPER


def test_upper_limb_has_standard_gravity_along_minus_y(limb):
    assert limb.gravity.tolist() == [0.0, -9.81, 0.0]


def test_upper_limb_inertia_tensors_are_physical(limb):
    for inertia in limb.inertia:
        principal = np.linalg.eigvalsh(inertia)
        assert np.array_equal(inertia, inertia.T)
        assert principal.min() > 0
        assert principal[0] + principal[1] >= principal[2]


def test_thesis_desired_posture_is_outside_joint_two_range(limb):
    """Thesis Table 5's own qd_2 = 0 is above joint 2's upper limit (-0.218 rad)."""
    assert not limb.q_lower[1] <= 0.0 <= limb.q_upper[1]


def test_thesis_arm_inertia_is_eleven_uniform_rods_while_forearm_is_one(limb):
    """Table 4 says the inertias come from modelling the segments as rods. The forearm's 0.00305
    kg m^2 is a uniform rod's m L^2 / 12 to 0.5%; the arm's 0.233 is 11.2 times it (and 2.8 times
    a rod's inertia about its end, m L^2 / 3), which looks like a misprint (0.0233?). It is used
    as printed (docs/formulation.md, "Where the thesis contradicts itself")."""
    rod = limb.mass * limb.a**2 / 12
    ratio = limb.inertia[:, 2, 2] / rod
    assert ratio[1] == pytest.approx(1.0, abs=0.005)
    assert ratio[0] == pytest.approx(11.2, abs=0.05)


def test_pseudo_inertia_holds_mass_first_moment_and_second_moment(limb):
    for J, m, c, inertia in zip(limb.pseudo_inertia, limb.mass, limb.com, limb.inertia):
        assert J[3, 3] == m
        assert np.allclose(J[:3, 3], m * c, rtol=1e-15) and np.allclose(J[3, :3], m * c, rtol=1e-15)
        # In the plane only J_xx + J_yy = integral(x^2 + y^2) dm enters: I_z + m |c|^2.
        assert J[0, 0] + J[1, 1] == pytest.approx(inertia[2, 2] + m * c @ c, rel=1e-14)


def test_spatial_arm_has_seven_joints_and_the_limb_segments(limb):
    arm = ArmParameters.spatial_arm_7dof()
    assert arm.num_joints == 7
    assert {2.8, 0.6, 0.1} <= set(arm.mass.tolist())
    assert arm.d[2] == LENGTH[0] and arm.d[4] == LENGTH[1] and arm.a[6] == LENGTH[2]
    assert (arm.q_lower < arm.q_upper).all() and (arm.tau_lower < arm.tau_upper).all()


# --- replace -----------------------------------------------------------------------------------

def test_replace_returns_a_changed_copy_and_leaves_the_original(limb):
    heavier = limb.replace(mass=[2.8, 0.6, 0.5])
    assert heavier.mass.tolist() == [2.8, 0.6, 0.5]
    assert limb.mass.tolist() == MASS
    assert heavier.pseudo_inertia[2, 3, 3] == 0.5
    assert limb.pseudo_inertia[2, 3, 3] == 0.1


def test_replace_validates_the_copy(limb):
    with raises_naming("mass[2]: must be > 0 kg, got -1.0"):
        limb.replace(mass=[2.8, 0.6, -1.0])


def test_parameter_arrays_are_read_only(limb):
    for array in (limb.a, limb.mass, limb.inertia, limb.q_upper, limb.pseudo_inertia):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1.0


# --- Validation: every error names the field, the joint and the value ---------------------------

def test_mismatched_length_names_the_field_and_its_shape(limb):
    with raises_naming("d: must have shape (3,) (3 joints, the length of a), got shape (2,)"):
        limb.replace(d=[0.0, 0.0])
    with raises_naming("tau_upper: must have shape (3,) (3 joints, the length of a), got shape (4,)"):
        limb.replace(tau_upper=[1.0, 2.0, 3.0, 4.0])
    with raises_naming("com: must have shape (3, 3) (3 joints, the length of a), got shape (2, 3)"):
        limb.replace(com=np.zeros((2, 3)))
    with raises_naming("inertia: must have shape (3, 3, 3) (3 joints, the length of a), got shape (3, 3)"):
        limb.replace(inertia=np.eye(3))
    with raises_naming("gravity: must have shape (3,), got shape (2,)"):
        limb.replace(gravity=[0.0, -9.81])


def test_empty_arm_is_rejected():
    with raises_naming("a: the arm needs at least one joint"):
        ArmParameters(a=[], d=[], alpha=[], theta_offset=[], mass=[], com=np.zeros((0, 3)),
                      inertia=np.zeros((0, 3, 3)), q_lower=[], q_upper=[], tau_lower=[],
                      tau_upper=[])


def test_non_numeric_value_names_the_field_and_the_value(limb):
    with raises_naming("mass: must be numbers of shape (3,), got 'heavy'"):
        limb.replace(mass="heavy")
    with raises_naming("a: must be a list of link lengths, got 5.0"):
        limb.replace(a=5.0)


@pytest.mark.parametrize("field, bad, message", [
    ("mass", [2.8, np.nan, 0.1], "mass[1]: must be finite, got nan"),
    ("a", [np.inf, 0.2, 0.1], "a[0]: must be finite, got inf"),
    ("q_upper", [2.0, -0.2, -np.inf], "q_upper[2]: must be finite, got -inf"),
    ("com", [[0, 0, 0], [0, np.nan, 0], [0, 0, 0]], "com[1, 1]: must be finite, got nan"),
    ("gravity", [0.0, np.nan, 0.0], "gravity[1]: must be finite, got nan"),
])
def test_nan_or_infinite_value_names_field_joint_and_value(limb, field, bad, message):
    with raises_naming(message):
        limb.replace(**{field: bad})


@pytest.mark.parametrize("mass, message", [
    ([2.8, 0.0, 0.1], "mass[1]: must be > 0 kg, got 0.0"),
    ([-2.8, 0.6, 0.1], "mass[0]: must be > 0 kg, got -2.8"),
])
def test_non_positive_mass_names_joint_and_value(limb, mass, message):
    with raises_naming(message):
        limb.replace(mass=mass)


def with_inertia(limb, index, inertia):
    tensors = [np.array(t) for t in limb.inertia]
    tensors[index] = np.asarray(inertia, float)
    return limb.replace(inertia=tensors)


def test_non_symmetric_inertia_names_link_and_tensor(limb):
    bad = [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    with raises_naming(f"inertia[1]: must be symmetric, got {bad}"):
        with_inertia(limb, 1, bad)


def test_not_positive_definite_inertia_names_link_and_principal_moments(limb):
    with raises_naming("inertia[0]: must be positive definite (principal moments > 0 kg m^2), "
                       "got principal moments [-1.0, 1.0, 1.0]"):
        with_inertia(limb, 0, np.diag([1.0, 1.0, -1.0]))
    with raises_naming("inertia[2]: must be positive definite"):
        with_inertia(limb, 2, np.zeros((3, 3)))


def test_inertia_violating_triangle_inequality_names_link_and_principal_moments(limb):
    with raises_naming("inertia[2]: principal moments must obey the triangle inequality "
                       "I1 + I2 >= I3, got [1.0, 1.0, 3.0]"):
        with_inertia(limb, 2, np.diag([1.0, 3.0, 1.0]))


def test_thin_rod_on_the_triangle_inequality_boundary_is_accepted(limb):
    """I_x -> 0, I_y = I_z is the limit of a physical rod: I1 + I2 = I3 exactly is allowed."""
    with_inertia(limb, 1, np.diag([1e-9, 1.0, 1.0]))
    with_inertia(limb, 1, np.diag([0.5, 0.5, 1.0]))


@pytest.mark.parametrize("lower, upper, message", [
    ([-0.401, -0.218, -0.9861], Q_UPPER,
     "q_lower[1]: must be < q_upper[1] = -0.218 rad, got -0.218"),
    ([3.0, -2.58, -0.9861], Q_UPPER, "q_lower[0]: must be < q_upper[0] = 2.155 rad, got 3.0"),
])
def test_joint_lower_limit_not_below_upper_names_joint_and_values(limb, lower, upper, message):
    with raises_naming(message):
        limb.replace(q_lower=lower, q_upper=upper)


@pytest.mark.parametrize("lower, upper, message", [
    ([-47.0, -58.7, 12.2], TAU_UPPER, "tau_lower[2]: must be < tau_upper[2] = 12.2 N m, got 12.2"),
    (TAU_LOWER, [66.0, -60.0, 12.2], "tau_lower[1]: must be < tau_upper[1] = -60.0 N m, got -58.7"),
])
def test_torque_lower_limit_not_below_upper_names_joint_and_values(limb, lower, upper, message):
    with raises_naming(message):
        limb.replace(tau_lower=lower, tau_upper=upper)
