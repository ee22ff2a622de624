"""Every run ends: a budget of integrator steps and wall time stops a crawling integration as a
diverged variant with its reason, and gains or accuracies that would make it crawl are refused
before the run, naming the key."""

import numpy as np
import pytest

from limb_mpc.cli import main
from limb_mpc.diagrams.runner import simulate_scenario
from limb_mpc.diagrams.simulation import simulate
from limb_mpc.diagrams.sweep import read_results, run_sweep
from limb_mpc.scenarios.checks import STIFFNESS_LIMIT
from limb_mpc.scenarios.loading import load_and_validate
from limb_mpc.scenarios.work import RunBudget, run_budget
from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.control.mpc import MpcSettings

Q0 = np.array([1.39623, -0.6108, 0.26179])
QD = np.array([0.0, -0.218, 0.0])


def _case1(*sets):
    _, _, [(_, scenario, _)] = load_and_validate(
        "case1", ["unknown"], [("duration", 0.3), *sets])
    return scenario


def test_a_run_past_its_step_budget_stops_as_diverged_with_the_reason():
    result = simulate(ArmParameters.upper_limb_50th(), Q0, np.zeros(3), QD, 0.3,
                      settings=MpcSettings(),
                      budget=RunBudget(integrator_steps=40, wall_time_s=1e9))
    assert result.divergence_reason.startswith("integrator took more than 40 steps")
    # Stopped after 40 steps of at most max_step_size = 0.01 s: well before the end.
    assert 0 < result.diverged_at <= 0.4 and result.diverged_at < 0.3
    assert result.t[-1] <= result.diverged_at + 1e-12


def test_a_run_past_its_wall_time_budget_stops_at_once():
    result = simulate(ArmParameters.upper_limb_50th(), Q0, np.zeros(3), QD, 0.3,
                      settings=MpcSettings(),
                      budget=RunBudget(integrator_steps=10**9, wall_time_s=0.0))
    assert result.divergence_reason.startswith("run took more than 0 s of wall time")
    assert result.diverged_at < 0.05


def test_the_budget_leaves_the_bundled_runs_alone_and_scales_with_the_run():
    # Case 1 takes about 1200 steps for 5 s (2.4 per max_step_size), the quick action's stiffest
    # variant about 4100 for 2 s; the budget is 20 000 and 100 per max_step_size beyond.
    assert run_budget(5.0, 0.01, 0.05).integrator_steps == 50_000
    assert run_budget(0.3, 0.01, 0.05).integrator_steps == 20_000
    assert run_budget(2.0, 0.01, 0.05, target_realtime_rate=0.5).wall_time_s == 60 + 40 + 4


@pytest.mark.slow
def test_an_accuracy_near_round_off_ends_as_a_diverged_run_not_an_endless_one():
    # 1e-12 is allowed (the floor) but makes Runge-Kutta 3 crawl: the run's budget ends it.
    run = simulate_scenario(_case1(("simulator.accuracy", 1e-12)), "unknown")
    assert run.diverged_at is not None and run.diverged_at < 0.3
    assert run.divergence_reason.startswith("integrator took more than 20000 steps")


@pytest.mark.parametrize("setting, path", [
    ("controller.observer={gain: 1e12}", "controller.observer.gain: must be <= 100 / "
                                         "simulator.max_step_size = 1e+04 1/s"),
    ("controller.quick_action={kp: [1e300]}", "controller.quick_action.kp[0]: must be <= "),
    ("controller.quick_action={kp: [1, 1, 1], kd: [0, 0, 1e9]}",
     "controller.quick_action.kd[2]: must be <= "),
    ("simulator.accuracy=1e-300", "simulator.accuracy: must be >= 1e-12"),
])
def test_the_issue_s_endless_runs_are_refused_before_they_start(tmp_path, capsys, setting,
                                                                 path):
    out = tmp_path / "out"
    code = main(["run", "case1", "--variant", "unknown", "--set", "duration=0.3", "--set",
                 setting, "--out", str(out), "--jobs", "1"])
    error = capsys.readouterr().err
    assert code == 2
    assert error.startswith(f"error: --set {setting}: {path}")
    assert error.count("\n") == 1
    assert not out.exists()


def test_the_quick_action_bound_is_a_lower_bound_of_the_loop_s_true_rate():
    # The check uses sqrt(kp (M^-1)_jj); the loop's fastest natural frequency is
    # sqrt(lambda_max(M^-1 Kp)), never smaller (Rayleigh quotient on the unit vector e_j).
    arm = ArmParameters.upper_limb_50th()
    mass = dynamics.mass_matrix(arm, Q0)
    inverse = np.linalg.inv(mass)
    for kp in ([60.0, 30.0, 2.0], [1.0, 1.0, 1e4], [5e4, 5e4, 5e4]):
        stiffness = np.diag(kp)
        fastest = np.sqrt(np.max(np.linalg.eigvals(inverse @ stiffness).real))
        bound = max(np.sqrt(k * inverse[j, j]) for j, k in enumerate(kp))
        assert fastest >= bound * (1 - 1e-12)
    # And the largest accepted single gain sits at the limit for the lightest joint.
    limit = STIFFNESS_LIMIT / 0.01
    accepted = float(limit ** 2 / np.max(np.diag(inverse)))
    _case1(("controller.quick_action", {"kp": [accepted * 0.999], "kd": [0.0]}))
    with pytest.raises(ValueError, match=r"controller\.quick_action\.kp\[0\]"):
        _case1(("controller.quick_action", {"kp": [accepted * 1.001], "kd": [0.0]}))


@pytest.mark.slow
def test_a_stopped_point_of_a_sweep_is_recorded_and_the_others_go_on(tmp_path):
    spec = tmp_path / "sweep.yaml"
    spec.write_text("base: case1\ngrid:\n  simulator.accuracy: [1.0e-6, 1.0e-12]\n"
                    "  duration: [0.3]\nvariants: [unknown]\n")
    summary = run_sweep(spec, tmp_path / "out", jobs=1)
    assert (summary.ran, summary.failed, summary.lost) == (2, 1, 0)
    rows = read_results(tmp_path / "out")
    assert [row["status"] for row in rows] == ["ok", "diverged"]
    assert "integrator took more than 20000 steps" in rows[1]["error"]
