"""Fatigue (systems/body/fatigue.py, systems/plant/fatigue_system.py): the three-compartment model
against its closed-form solution, the Drake system against the model, the endurance times against the
published curves (Frey-Law, Looft & Heitsman 2012; Frey-Law & Avin 2010), the muscles' metrics,
bad input, and the feature from YAML, --set, the command line and Python."""

import json
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from limb_mpc.cli import main
from limb_mpc.diagrams.human_metrics import human_metrics
from limb_mpc.diagrams.simulation import simulate
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.loading import load_and_validate
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.fatigue import (
    FREY_LAW_2012, FatigueConfig, endurance_time, power_model_endurance)
from limb_mpc.systems.plant.disturbances import Disturbance
from limb_mpc.systems.plant.fatigue_system import MuscleFatigue

INTENSITIES = np.arange(1, 10) / 10
L = 10.0


def closed_form_endurance(F, R, target) -> float:
    """While the resting pool can supply the target, C = L (TL - MA), so from rest
    MA = MA_s (1 - exp(-k t)) with k = L + F, MA_s = L TL / k, and
    MF = F MA_s [(1 - exp(-R t)) / R + (exp(-k t) - exp(-R t)) / (k - R)];
    that regime ends exactly when MF = 1 - TL, the endurance time (bisection)."""
    k = L + F
    steady = L * target / k

    def fatigued(t):
        return F * steady * ((1 - math.exp(-R * t)) / R
                             + (math.exp(-k * t) - math.exp(-R * t)) / (k - R))

    low, high = 0.0, 1.0
    while fatigued(high) < 1 - target:
        high *= 2
    for _ in range(200):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if fatigued(middle) < 1 - target else (low, middle)
    return 0.5 * (low + high)


@pytest.mark.slow
@pytest.mark.parametrize("region", list(FREY_LAW_2012))
def test_endurance_times_match_the_closed_form_solution(region):
    F, R = FREY_LAW_2012[region]
    ours = endurance_time(F, R, INTENSITIES)
    exact = [closed_form_endurance(F, R, f) for f in INTENSITIES]
    assert ours == pytest.approx(exact, rel=1e-3)


def test_the_drake_system_tires_as_the_model_does():
    """The shoulder pool driven at 40% of the fresh maximum: its capacity reaches 0.4 at the
    model's endurance time (the logged capacity crosses within one log period)."""
    arm = ArmParameters.upper_limb_50th()
    parameters = FatigueConfig().resolve(3)
    builder = DiagramBuilder()
    muscles = builder.AddSystem(MuscleFatigue(arm, parameters))
    torque = 0.4 * np.array(arm.tau_upper) * np.array([1.0, 0.0, 0.0])
    builder.Connect(builder.AddSystem(ConstantVectorSource(torque)).get_output_port(),
                    muscles.actuation_port)
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(6))).get_output_port(),
                    muscles.state_port)
    logger = LogVectorOutput(muscles.capacity_port, builder, 0.1)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(150.0)
    log = logger.FindLog(simulator.get_context())
    t, capacity = log.sample_times(), log.data()[0]
    expected = endurance_time(*FREY_LAW_2012["shoulder"], 0.4)[0]
    crossing = t[np.argmax(capacity < 0.4)]
    assert abs(crossing - expected) <= 0.1 + 1e-9
    assert np.all(log.data()[1:] == 1.0)  # untouched pools stay fresh


def validation_table():
    """(region, intensity, ours s, power model s, relative error) rows."""
    rows = []
    for region, (F, R) in FREY_LAW_2012.items():
        ours = endurance_time(F, R, INTENSITIES)
        theirs = power_model_endurance(region, INTENSITIES)
        rows += [(region, f, a, b, (a - b) / b) for f, a, b in zip(INTENSITIES, ours, theirs)]
    return rows


@pytest.mark.slow
def test_three_compartment_endurance_follows_the_power_models_up_to_70_percent():
    """Frey-Law et al. 2012 fit F and R to the 2010 power models; up to 70% of maximum the
    model stays within 40% of them (docs/human.md's table: at most 39% at the elbow, 50%)."""
    for region, f, ours, theirs, error in validation_table():
        if f <= 0.7:
            assert abs(error) < 0.40, (region, f, ours, theirs)


@pytest.mark.slow
def test_both_models_part_above_80_percent_as_the_2012_paper_says():
    for region, f, ours, theirs, error in validation_table():
        if f >= 0.9:
            assert error < -0.4, (region, f, ours, theirs)


@pytest.mark.slow
def test_the_shoulder_is_the_most_fatigable_region_at_every_intensity():
    ours = {region: endurance_time(F, R, INTENSITIES) for region, (F, R) in FREY_LAW_2012.items()}
    assert np.all(ours["shoulder"] < ours["elbow"]) and np.all(ours["shoulder"] < ours["hand"])
    for times in ours.values():
        assert np.all(np.diff(times) < 0)


def test_muscle_metrics_from_known_arrays():
    t = np.arange(0.0, 10.0, 1.0)
    tau = np.zeros((10, 2))
    tau[:, 0] = 5.0  # half of the fresh 10 N m
    tau[:, 1] = -2.0  # a fifth of the fresh 10 N m the other way
    capacity = np.ones((10, 4))
    capacity[:, 0] = np.linspace(1.0, 0.1, 10)  # joint 1's positive pool tires
    arrays = {"t": t, "tau": tau, "capacity": capacity,
              "strength_lower": np.full((10, 2), -10.0), "strength_upper": np.full((10, 2), 10.0)}
    metrics = human_metrics(arrays)
    used = 0.5 / capacity[:, 0]
    assert metrics["strength_used_peak"] == pytest.approx([used.max(), 0.2])
    # 0.5 / capacity > 1 once capacity < 0.5: first at t = 6 (capacity 0.4).
    assert metrics["endurance_time"] == [6.0, None]
    # Above 90% from t = 5 (capacity 0.5, used 1.0); each sample counts for the next second,
    # the last for none.
    assert metrics["time_above_90pct"] == pytest.approx([4.0, 0.0])
    assert metrics["capacity_at_end"] == pytest.approx([0.1, 1.0])


@pytest.mark.parametrize("key, value, problem", [
    ("arm.fatigue.fatigue_rate", [-0.01], "must be within 0..10"),
    ("arm.fatigue.recovery_rate", [0.1, 0.2], "must have 1 or 3 entries"),
    ("arm.fatigue.joints", ["shoulder", "knee", "hand"], "must be one of shoulder, elbow, hand"),
    ("arm.fatigue.joints", ["shoulder"], "must have 3 entries"),
    ("arm.fatigue.awareness", "psychic", "must be one of unaware, aware"),
    ("arm.fatigue.activation_gain", float("inf"), "must be a finite number"),
])
def test_bad_fatigue_parameters_are_refused_naming_the_key_path(key, value, problem):
    with pytest.raises(ScenarioError) as caught:
        load_and_validate("hold_fatigue", variants=["unaware"], sets=[(key, value)])
    message = str(caught.value)
    assert key.split(".", 1)[1] in message and problem in message and "\n" not in message


def test_a_hold_beyond_the_fresh_strength_is_a_warning_not_a_crash():
    _, _, [(_, _, warnings)] = load_and_validate(
        "hold_fatigue", variants=["unaware"], sets=[("disturbances[0].magnitude", 200.0)])
    assert any("initial_q[0]" in w and "cannot hold it from the first instant" in w
               for w in warnings)


def test_fatigue_reaches_the_scenario_from_yaml_and_set():
    _, _, resolved = load_and_validate("hold_fatigue")
    aware = {name: scenario.fatigue().aware for name, scenario, _ in resolved}
    assert aware == {"unaware": False, "aware": True, "female_5th": False}
    _, _, [(_, scenario, _)] = load_and_validate(
        "hold_fatigue", variants=["unaware"], sets=[("arm.fatigue.recovery_rate", [0.002])])
    assert scenario.fatigue().recovery_rate == pytest.approx([0.002] * 3)
    _, _, [(_, scenario, _)] = load_and_validate("case1", variants=["unknown"])
    assert scenario.fatigue() is None


@pytest.mark.slow
def test_an_aware_controller_plans_within_todays_capacity():
    """From Python: a 2 s hold of 65% of the shoulder's fresh maximum (a 120 N push down at
    the elbow, 36 N m, and the arm's weight) with fatigue that runs 100 times faster than the
    shoulder's; at every update the aware controller asks for no more than is left then (the
    capacity falls on while the torque is held), the unaware one asks for more."""
    arm = ArmParameters.upper_limb_50th()
    push = Disturbance(magnitude=120.0, direction_deg=-90.0, link=1, distance=0.29827,
                       start=0.0, end=10.0, kind="known")
    q0 = np.array([0.0, -0.5, 0.0])
    runs = {}
    for awareness in ("unaware", "aware"):
        fatigue = FatigueConfig(fatigue_rate=[1.82], recovery_rate=[0.168],
                                awareness=awareness).resolve(3)
        result = simulate(arm, q0, np.zeros(3), q0, 2.0, disturbances=[push], fatigue=fatigue)
        available = np.where(result.tau >= 0, arm.tau_upper * result.capacity[:, :3],
                             -arm.tau_lower * result.capacity[:, 3:])
        # The last sample is logged before the update due then.
        at_updates = np.isin(np.round(result.t, 9), np.round(result.solver_t, 9))
        at_updates[-1] = False
        runs[awareness] = (np.abs(result.tau) / available)[at_updates]
    assert runs["aware"].max() <= 1.0 + 1e-6
    assert runs["unaware"].max() > 1.05


@pytest.mark.slow
def test_the_command_line_runs_a_tiring_hold_and_reports_the_muscles(tmp_path):
    out = tmp_path / "hold"
    assert main(["run", "hold_fatigue", "--variant", "unaware", "--set", "duration=1.0",
                 "--set", "arm.fatigue.fatigue_rate=[0.5]", "--out", str(out), "--jobs", "1"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())["variants"]["unaware"]
    assert len(metrics["endurance_time"]) == 3 and len(metrics["capacity_at_end"]) == 3
    assert metrics["capacity_at_end"][0] < 1.0
    _, _, [(_, rerun, _)] = load_and_validate(out / "scenario.yaml")
    assert rerun.fatigue().fatigue_rate == pytest.approx([0.5] * 3)


def test_a_sweep_over_the_load_records_endurance_and_strength_use(tmp_path):
    """The columns of an endurance map (results.csv), on 1 s holds with muscles tiring 100 times
    faster than the shoulder's: the heavier load fails, the lighter one holds."""
    from limb_mpc.diagrams.sweep import read_results, run_sweep
    from limb_mpc.scenarios import bundled_sweeps

    assert "hold_endurance" in bundled_sweeps()
    spec = tmp_path / "sweep.yaml"
    spec.write_text("base: hold_fatigue\n"
                    "grid:\n"
                    "  disturbances[0].magnitude: [5.0, 40.0]\n"
                    "  duration: [1.0]\n"
                    "  arm.fatigue.fatigue_rate: [[1.8]]\n"
                    "variants: [unaware]\n")
    out = tmp_path / "out"
    run_sweep(spec, out)
    rows = {float(row["disturbances[0].magnitude"]): row for row in read_results(out)}
    for row in rows.values():
        for column in ("endurance_time_j1", "strength_used_peak_j1", "strength_used_mean_j1",
                       "time_above_90pct_j1", "capacity_at_end_j1"):
            assert column in row
    assert rows[40.0]["endurance_time_j1"] not in ("", None)
    assert rows[5.0]["endurance_time_j1"] in ("", None)
    assert float(rows[40.0]["strength_used_peak_j1"]) > float(rows[5.0]["strength_used_peak_j1"])
