"""Strength surfaces (systems/body/strength.py): biorbd's Gauss3p torque generator against the
equations of ``ActuatorGauss3p::torqueMax`` transcribed here on their own, the directions'
signs, the plant's clip, bad input, and the feature from a scenario file and --set."""

import math

import numpy as np
import pytest

from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.loading import load_and_validate
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.strength import Gauss3p, JointStrength, StrengthConfig, gauss3p_torque
from limb_mpc.systems.plant.arm_system import RecursiveLagrangianArm
from limb_mpc.systems.plant.disturbances import Disturbance

# biorbd's test model pyomecaman_withActuators.bioMod, BrasD RotX (the shoulder), positive.
SHOULDER = dict(T0=89.0611, Tmax=112.8107, wmax=1000.0, wc=400.0, amin=0.8780, wr=40.0,
                w1=-6.2750, r=109.6679, qopt=-41.0307)


def biorbd_torque_max(p, pos, speed):
    """ActuatorGauss3p::torqueMax, line by line (k = 4.3, amax = 1)."""
    k = 4.3
    Tc = p["T0"] * p["wc"] / p["wmax"]
    C = Tc * (p["wmax"] + p["wc"])
    we = (p["Tmax"] - p["T0"]) * p["wmax"] * p["wc"] / (k * p["T0"] * (p["wmax"] + p["wc"]))
    E = -(p["Tmax"] - p["T0"]) * we
    Tw = C / (p["wc"] + speed) - Tc if speed >= 0 else E / (we - speed) + p["Tmax"]
    A = p["amin"] + (1 - p["amin"]) / (1 + math.exp(-(speed - p["w1"]) / p["wr"]))
    Ta = math.exp(-(p["qopt"] - pos) * (p["qopt"] - pos) / (2 * p["r"] * p["r"]))
    return Tw * A * Ta


def test_gauss3p_matches_biorbds_equations():
    g = Gauss3p(**SHOULDER)
    rng = np.random.default_rng(0)
    for _ in range(200):
        pos, speed = rng.uniform(-180, 180), rng.uniform(-900, 900)
        assert gauss3p_torque(g, pos, speed) == pytest.approx(
            biorbd_torque_max(SHOULDER, pos, speed), rel=1e-12)


def test_gauss3p_is_t0_isometric_zero_at_wmax_and_tmax_eccentrically():
    g = Gauss3p(**SHOULDER)
    activation = g.amin + (1 - g.amin) / (1 + math.exp(g.w1 / g.wr))
    assert gauss3p_torque(g, g.qopt, 0.0) == pytest.approx(g.T0 * activation, rel=1e-12)
    assert gauss3p_torque(g, g.qopt, g.wmax) == pytest.approx(0.0, abs=1e-9)
    assert gauss3p_torque(g, g.qopt, 2 * g.wmax) == 0.0  # never negative
    assert gauss3p_torque(g, g.qopt, -1e7) == pytest.approx(g.Tmax * g.amin, rel=1e-3)
    assert gauss3p_torque(g, g.qopt + g.r, 0.0) == pytest.approx(
        math.exp(-0.5) * gauss3p_torque(g, g.qopt, 0.0), rel=1e-12)


def planar_strength(zero=0.0) -> StrengthConfig:
    joint = JointStrength(positive=Gauss3p(**SHOULDER), negative=Gauss3p(**SHOULDER), zero=zero)
    return StrengthConfig([joint, joint, joint])


def test_each_direction_shortens_in_its_own_sense_and_the_plant_applies_no_more():
    arm = ArmParameters.upper_limb_50th()
    strength = planar_strength().resolve(arm)
    q, v = np.array([0.1, -1.0, 0.2]), np.array([2.0, -1.0, 0.0])
    lower, upper = strength.limits(q, v)
    degrees = 180 / math.pi
    for i in range(3):
        assert upper[i] == pytest.approx(biorbd_torque_max(SHOULDER, q[i] * degrees,
                                                           v[i] * degrees))
        assert lower[i] == pytest.approx(-biorbd_torque_max(SHOULDER, q[i] * degrees,
                                                            -v[i] * degrees))
    # Joint 1 moves positively: its positive muscles shorten (weaker), its negative ones
    # lengthen (stronger).
    assert upper[0] < -lower[0]
    plant = RecursiveLagrangianArm(arm, strength_limited=True, strength=strength)
    demanded = np.array([500.0, -500.0, 1.0])
    capacity = np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])
    applied = plant.applied_torque(q, v, demanded, capacity)
    assert applied == pytest.approx([upper[0], 0.5 * lower[1], 1.0])


@pytest.mark.parametrize("change, key, problem", [
    ({"Tmax": 80.0}, "joints[0].positive.Tmax", "must be > T0"),
    ({"wmax": -1.0}, "joints[0].positive.wmax", "must be > 0"),
    ({"amin": 1.5}, "joints[0].positive.amin", "must be <= 1"),
    ({"T0": float("nan")}, "joints[0].positive.T0", "must be a finite number"),
    ({"qopt": 3000.0, "r": 1.0}, "joints[0].positive", "must be positive over the joint's range"),
])
def test_bad_strength_parameters_are_refused_naming_the_key_path(tmp_path, change, key,
                                                                  problem):
    config = planar_strength()
    config.joints[0] = JointStrength(positive=Gauss3p(**{**SHOULDER, **change}),
                                     negative=Gauss3p(**SHOULDER))
    arm = ArmParameters.upper_limb_50th()
    with pytest.raises(ValueError) as caught:
        config.validate(arm.q_lower, arm.q_upper)
    assert f"arm.strength.{key}" in str(caught.value) and problem in str(caught.value)


def test_a_strength_of_the_wrong_length_is_refused_before_anything_runs():
    with pytest.raises(ScenarioError, match=r"arm\.strength\.joints: must have 3 entries"):
        load_and_validate("strength_push", variants=["unknown"],
                          sets=[("arm.strength", {"joints": [{"positive": SHOULDER,
                                                              "negative": SHOULDER}]})])


@pytest.mark.slow
def test_a_scenario_with_strength_surfaces_runs_and_reports_their_use(tmp_path):
    joint = {"positive": SHOULDER, "negative": SHOULDER, "zero": 0.0}
    from limb_mpc.diagrams.runner import run_scenario

    out = tmp_path / "run"
    summary = run_scenario("strength_push", out=out, variants=["unknown"], jobs=1, plots=False,
                           sets=[("duration", 0.5), ("arm.strength", {"joints": [joint] * 3})])
    metrics = summary.metrics["variants"]["unknown"]
    assert len(metrics["strength_used_peak"]) == 3
    from limb_mpc.diagrams.run_folder import load_run

    arrays = load_run(out).variants["unknown"]
    arm = ArmParameters.upper_limb_50th()
    strength = planar_strength().resolve(arm)
    expected = strength.limits(arrays["q"][10], arrays["v"][10])
    assert arrays["strength_upper"][10] == pytest.approx(expected[1])
    assert arrays["strength_lower"][10] == pytest.approx(expected[0])
    _, _, [(_, rerun, _)] = load_and_validate(out / "scenario.yaml")
    assert rerun.strength() is not None


def test_the_controllers_strength_constraint_is_the_surfaces_with_exact_gradients():
    """MpcProblem's strength rows at random decision vectors: tau_y - c+ U(q_y, v_y) and
    c- L(q_y, v_y) - tau_y at the Taylor states, and a gradient that matches central
    differences (the surfaces' derivatives chained through the maps)."""
    from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

    from limb_mpc.systems.control.mpc_problem import MpcProblem
    from limb_mpc.systems.control.mpc_settings import MpcSettings
    from limb_mpc.systems.control.mpc_solvers import NlpSolver

    arm = ArmParameters.upper_limb_50th()
    strength = planar_strength(zero=0.3).resolve(arm)
    for mode in ("constant", "per_step"):
        problem = MpcProblem(arm, MpcSettings(window_steps=3, torque_mode=mode),
                             strength=strength)
        capacity = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4])
        update = problem.describe(np.array([0.2, -1.0, 0.1]), np.array([0.5, -0.8, 2.0]),
                                  np.zeros(3), np.zeros(3), np.zeros((0, 3, 3)),
                                  strength_capacity=capacity)
        solver = NlpSolver(problem)
        solver.write(update)
        evaluator = solver.strength_constraint.evaluator()
        rng = np.random.default_rng(7)
        x = rng.uniform(-3, 3, evaluator.num_vars())
        q, v = update.predicted_states(x)
        expected_upper, expected_lower = [], []
        for y in range(3):
            lower, upper = strength.limits(q[y], v[y])
            torque = x[problem.layout.tau[min(y, len(problem.layout.tau) - 1)]]
            expected_upper.extend(torque - capacity[:3] * upper)
            expected_lower.extend(capacity[3:] * lower - torque)
        np.testing.assert_allclose(evaluator.Eval(x), expected_upper + expected_lower,
                                   rtol=1e-12, atol=1e-10)
        gradient = ExtractGradient(evaluator.Eval(InitializeAutoDiff(x)))
        step = 1e-6
        numeric = np.array([(evaluator.Eval(x + step * e) - evaluator.Eval(x - step * e))
                            / (2 * step) for e in np.eye(len(x))]).T
        np.testing.assert_allclose(gradient, numeric, rtol=1e-6, atol=1e-6)


def test_a_controller_with_strength_surfaces_plans_within_them():
    """A 1 s hold against a 300 N push down at the elbow (89 N m at the shoulder, beyond its
    surface of about 77 N m there) with the torque box opened to 500 N m: at every update the
    planned torque is within the strength at the measured state."""
    from limb_mpc.diagrams.simulation import simulate

    arm = ArmParameters.upper_limb_50th().replace(tau_lower=[-500.0] * 3, tau_upper=[500.0] * 3)
    strength = planar_strength().resolve(arm)
    push = Disturbance(
        magnitude=300.0, direction_deg=-90.0, link=1, distance=0.29827, start=0.0, end=5.0,
        kind="known")
    q0 = np.array([0.0, -0.5, 0.0])
    result = simulate(arm, q0, np.zeros(3), q0, 1.0, disturbances=[push], strength=strength)
    at_updates = np.isin(np.round(result.t, 9), np.round(result.solver_t, 9))
    at_updates[-1] = False
    for q, v, tau in zip(result.q[at_updates], result.v[at_updates], result.tau[at_updates]):
        lower, upper = strength.limits(q, v)
        assert np.all(tau <= upper + 1e-5) and np.all(tau >= lower - 1e-5)
    assert np.max(result.tau[:, 0]) > 30.0  # the shoulder works near its strength


# Frey-Law et al. (2012)'s published elbow torques (30 men), the targets of the bundled preset.
from limb_mpc.systems.body.strength import FREY_LAW_2012_ELBOW_MEN as FREY_LAW  # noqa: E402


def frey_law_elbow(arm=None):
    arm = arm or ArmParameters.upper_limb_50th()
    return StrengthConfig(preset="frey_law_2012_men").resolve(arm), arm


def test_the_preset_holds_frey_law_2012s_isometric_elbow_torques_within_10_percent():
    """63.0 N m flexion and 52.8 N m extension at 65 deg, and every tabulated angle (15-110 deg),
    at rest; flexion is -q on the thesis limb and its torque negative."""
    strength, _ = frey_law_elbow()
    assert math.degrees(-ArmParameters.upper_limb_50th().q_upper[1]) < 15.0  # the table's range
    for angle, flexion, extension in zip(FREY_LAW["angles"], FREY_LAW["flexion_isometric"],
                                         FREY_LAW["extension_isometric"]):
        lower, upper = strength.limits(np.array([0.5, -math.radians(angle), 0.0]), np.zeros(3))
        assert -lower[1] == pytest.approx(flexion, rel=0.10)
        assert upper[1] == pytest.approx(extension, rel=0.10)
    lower, upper = strength.limits(np.array([0.5, -math.radians(65.0), 0.0]), np.zeros(3))
    assert -lower[1] == pytest.approx(63.0, rel=0.02) and upper[1] == pytest.approx(52.8, rel=0.02)


def test_the_preset_holds_frey_law_2012s_concentric_elbow_torques_60_to_300_deg_s():
    """The peak over the tested angles at each isokinetic speed, within 10%: flexing is moving
    toward negative q, so the flexors shorten at v < 0 and the extensors at v > 0."""
    strength, _ = frey_law_elbow()
    angles = -np.radians(np.linspace(15.0, 110.0, 96))
    for speed, flexion, extension in zip(FREY_LAW["speeds"], FREY_LAW["flexion_concentric"],
                                         FREY_LAW["extension_concentric"]):
        w = math.radians(speed)
        flex = max(-strength.limits(np.array([0.5, q, 0.0]), np.array([0.0, -w, 0.0]))[0][1]
                   for q in angles)
        ext = max(strength.limits(np.array([0.5, q, 0.0]), np.array([0.0, w, 0.0]))[1][1]
                  for q in angles)
        assert flex == pytest.approx(flexion, rel=0.10), speed
        assert ext == pytest.approx(extension, rel=0.10), speed
    # Lengthening is stronger than holding (the eccentric side of the same surfaces).
    at_65 = np.array([0.5, -math.radians(65.0), 0.0])
    assert -strength.limits(at_65, np.array([0.0, 1.0, 0.0]))[0][1] > 63.0


def test_the_preset_keeps_the_torque_box_at_the_shoulder_and_wrist_with_zero_derivatives():
    strength, arm = frey_law_elbow()
    rng = np.random.default_rng(3)
    q = rng.uniform(arm.q_lower, arm.q_upper, (20, 3))
    v = rng.uniform(-3, 3, (20, 3))
    lower, dl_dq, dl_dv, upper, du_dq, du_dv = strength.limits_derivatives(q, v)
    for i in (0, 2):
        assert np.all(lower[:, i] == arm.tau_lower[i]) and np.all(upper[:, i] == arm.tau_upper[i])
        for d in (dl_dq, dl_dv, du_dq, du_dv):
            assert np.all(d[:, i] == 0.0)
    # The elbow's derivatives (sign = -1 in the angle map) against central differences.
    step = 1e-6
    for row in range(5):
        for index, (d_dq, d_dv) in ((0, (dl_dq, dl_dv)), (1, (du_dq, du_dv))):
            dq = np.array([0.0, step, 0.0])
            numeric_q = (strength.limits(q[row] + dq, v[row])[index][1]
                         - strength.limits(q[row] - dq, v[row])[index][1]) / (2 * step)
            numeric_v = (strength.limits(q[row], v[row] + dq)[index][1]
                         - strength.limits(q[row], v[row] - dq)[index][1]) / (2 * step)
            assert d_dq[row, 1] == pytest.approx(numeric_q, rel=1e-5, abs=1e-6)
            assert d_dv[row, 1] == pytest.approx(numeric_v, rel=1e-5, abs=1e-6)


def test_the_preset_fits_the_7_joint_arms_elbow_and_is_refused_with_joints_or_a_bad_name():
    strength, arm = frey_law_elbow(ArmParameters.spatial_arm_7dof()
                                   if hasattr(ArmParameters, "spatial_arm_7dof") else None)
    assert sum(joint is not None for joint in strength.joints) == 1
    arm = ArmParameters.upper_limb_50th()
    with pytest.raises(ValueError, match=r"arm\.strength\.preset: must be one of"):
        StrengthConfig(preset="frey_law_2012_women").validate(arm.q_lower, arm.q_upper)
    with pytest.raises(ValueError, match=r"arm\.strength\.joints: must be empty with a preset"):
        StrengthConfig(preset="frey_law_2012_men", joints=planar_strength().joints).validate(
            arm.q_lower, arm.q_upper)
    with pytest.raises(ValueError, match=r"arm\.strength\.joints\[0\]\.sign: must be \+1 or -1"):
        config = planar_strength()
        config.joints[0] = JointStrength(positive=Gauss3p(**SHOULDER),
                                         negative=Gauss3p(**SHOULDER), sign=0.5)
        config.validate(arm.q_lower, arm.q_upper)


def test_the_preset_from_a_file_by_set_from_the_cli_and_a_bad_name_refused(tmp_path, capsys):
    from limb_mpc.cli import main
    from limb_mpc.diagrams.run_folder import load_run

    _, _, [(_, scenario, _)] = load_and_validate("strength_push", variants=["unknown"])
    assert scenario.arm.strength.preset == "frey_law_2012_men"  # the bundled file
    assert scenario.strength().joints[1] is not None
    _, _, [(_, scenario, _)] = load_and_validate(
        "push17n", variants=["unknown"],
        sets=[("arm.strength", {"preset": "frey_law_2012_men"})])
    assert scenario.strength().joints[1] is not None
    with pytest.raises(ScenarioError, match=r"arm\.strength\.preset: must be one of"):
        load_and_validate("strength_push", sets=[("arm.strength.preset", "nobody")])
    code = main(["run", "strength_push", "--set", "arm.strength.preset=nobody", "--out",
                 str(tmp_path / "bad")])
    err = capsys.readouterr().err
    assert code == 2 and "arm.strength.preset: must be one of" in err and err.count("\n") == 1
    assert not (tmp_path / "bad").exists()
    out = tmp_path / "run"
    code = main(["run", "push17n", "--variant", "unknown", "--set", "duration=0.3", "--set",
                 "arm.strength={preset: frey_law_2012_men}", "--jobs", "1", "--no-figures",
                 "--out", str(out)])
    assert code == 0
    arrays = load_run(out).variants["unknown"]
    strength = StrengthConfig(preset="frey_law_2012_men").resolve(
        ArmParameters.upper_limb_50th())
    expected = strength.limits(arrays["q"][10], arrays["v"][10])
    assert arrays["strength_lower"][10] == pytest.approx(expected[0])
    assert arrays["strength_upper"][10] == pytest.approx(expected[1])
