"""Body sizes (ArmParameters.from_anthropometry): de Leva's (1996) segment table scaled to a
stature and a body mass, for the planar limb and the 7-joint arm, and in a scenario's ``arm``."""

import numpy as np
import pytest

from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.loading import load_and_validate
from limb_mpc.systems.body.arm_parameters import DE_LEVA_SEGMENTS, ArmParameters

SEGMENTS = ("upper arm", "forearm", "hand")
# de Leva (1996) Table 4, read independently of the module's table: (length mm over the mean
# stature mm, mass %, CoM % from the proximal joint, transverse radius of gyration %).
TABLE_4 = {
    "male": {"upper arm": (281.7, 1741, 2.71, 57.72, 26.9),
             "forearm": (268.9, 1741, 1.62, 45.74, 26.5),
             "hand": (86.2, 1741, 0.61, 79.00, 51.3)},
    "female": {"upper arm": (275.1, 1735, 2.55, 57.54, 26.0),
               "forearm": (264.3, 1735, 1.38, 45.59, 25.7),
               "hand": (78.0, 1735, 0.56, 74.74, 45.4)},
}


def _fractions(sex):
    rows = [TABLE_4[sex][s] for s in SEGMENTS]
    return (np.array([r[0] / r[1] for r in rows]), np.array([r[2] / 100 for r in rows]),
            np.array([r[3] / 100 for r in rows]), np.array([r[4] / 100 for r in rows]))


@pytest.mark.parametrize("sex, stature, mass", [("female", 1.62, 55.0), ("male", 1.76, 84.0),
                                                ("male", 1.87, 107.0)])
def test_planar_segment_lengths_and_masses_are_the_table_fractions(sex, stature, mass):
    arm = ArmParameters.from_anthropometry(stature, mass, sex, model="planar")
    length_fraction, mass_fraction, com_fraction, gyration = _fractions(sex)
    np.testing.assert_allclose(arm.a, length_fraction * stature, rtol=1e-12)
    np.testing.assert_allclose(arm.mass, mass_fraction * mass, rtol=1e-12)
    assert arm.mass.sum() == pytest.approx(mass_fraction.sum() * mass, rel=1e-12)
    assert arm.a.sum() == pytest.approx(length_fraction.sum() * stature, rel=1e-12)
    # The centre of mass lies com_fraction of the way from the proximal joint; DH frame i sits
    # at the distal joint, so at x = -(1 - fraction) L.
    np.testing.assert_allclose(arm.com[:, 0], -(1 - com_fraction) * arm.a, rtol=1e-12)
    # The planar moment (about z, the flexion axis) is m (r L)^2 with the transverse radius.
    np.testing.assert_allclose(arm.inertia[:, 2, 2], arm.mass * (gyration * arm.a) ** 2,
                               rtol=1e-12)
    assert arm.num_joints == 3
    np.testing.assert_array_equal(arm.q_lower, ArmParameters.upper_limb_50th().q_lower)


def test_the_seven_joint_arm_carries_the_segments_in_links_3_5_and_7():
    arm = ArmParameters.from_anthropometry(1.62, 55.0, "female", model="spatial_7dof")
    length_fraction, mass_fraction, com_fraction, _ = _fractions("female")
    np.testing.assert_allclose([arm.d[2], arm.d[4], arm.a[6]], length_fraction * 1.62,
                               rtol=1e-12)
    np.testing.assert_allclose(arm.mass[[2, 4, 6]], mass_fraction * 55.0, rtol=1e-12)
    base = ArmParameters.spatial_arm_7dof()
    np.testing.assert_array_equal(arm.mass[[0, 1, 3, 5]], base.mass[[0, 1, 3, 5]])
    # The upper arm's centre of mass sits along -y of DH frame 3, back from the elbow.
    assert arm.com[2, 1] == pytest.approx(-(1 - com_fraction[0]) * arm.d[2], rel=1e-12)


def test_the_module_table_matches_the_reading_of_de_leva_table_4():
    for sex in ("female", "male"):
        length_fraction, mass_fraction, com_fraction, gyration = _fractions(sex)
        rows = [DE_LEVA_SEGMENTS[sex][s] for s in SEGMENTS]
        np.testing.assert_allclose([r[0] for r in rows], length_fraction, rtol=1e-12)
        np.testing.assert_allclose([r[1] for r in rows], mass_fraction, rtol=1e-12)
        np.testing.assert_allclose([r[2] for r in rows], com_fraction, rtol=1e-12)
        np.testing.assert_allclose([r[3][1] for r in rows], gyration, rtol=1e-12)


@pytest.mark.parametrize("arguments, message", [
    ((1.62, 55.0, "other"), "sex: must be one of male, female, got 'other'"),
    ((3.0, 55.0, "female"), r"stature: must be within 0.5..2.5 m, got 3.0"),
    ((1.62, -1.0, "female"), r"mass: must be within 10..300 kg, got -1.0"),
    ((1.62, 55.0, "female", "quadruped"), "model: must be one of planar, spatial_7dof"),
])
def test_bad_body_sizes_name_the_argument(arguments, message):
    with pytest.raises(ValueError, match=message):
        ArmParameters.from_anthropometry(*arguments)


def test_a_scenario_arm_takes_a_body_size(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text("arm: {anthropometry: {stature: 1.62, mass: 55.0, sex: female}}\n"
                    "desired_q: [1.0, -1.0, 0.0]\n")
    _, _, [(_, scenario, _)] = load_and_validate(path)
    expected = ArmParameters.from_anthropometry(1.62, 55.0, "female")
    np.testing.assert_array_equal(scenario.plant().a, expected.a)
    np.testing.assert_array_equal(scenario.plant().inertia, expected.inertia)
    path.write_text("arm: {anthropometry: {stature: 1.62, mass: 55.0, sex: Female}}\n")
    with pytest.raises(ScenarioError, match=r"arm.anthropometry.sex: must be one of male, "
                                            r"female, got 'Female'"):
        load_and_validate(path)
