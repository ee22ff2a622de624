"""The controller's SQP path (``controller.solver: sqp``) against SNOPT and IPOPT solved to 1e-10:
the same closed loops to 1e-5 rad on the thesis limb and the 7-joint arm at windows of 2, 10 and
20 steps, the same updates relaxed where the angle limits cannot be kept, and its curvature term
against finite differences of the residual's Jacobian. Durations are short: a few updates each
at the large windows, where SNOPT at 1e-10 takes seconds an update on the 7-joint arm."""

import numpy as np
import pytest

from limb_mpc.diagrams.runner import prepare_run, simulate_scenario
from limb_mpc.diagrams.simulation import simulate
from limb_mpc.scenarios.schema import THESIS_INITIAL_Q
from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.joint_stops import JointStopsConfig, passive_moment
from limb_mpc.systems.control import sqp
from limb_mpc.systems.control.mpc import ModelPredictiveController
from limb_mpc.systems.control.mpc_policy import solve_with_retries
from limb_mpc.systems.control.mpc_problem import MpcProblem
from limb_mpc.systems.control.mpc_settings import MpcSettings
from limb_mpc.systems.control.mpc_solvers import make_solver
from limb_mpc.systems.control.mpc_status import Attempt, SolverStatus
from limb_mpc.systems.plant.disturbances import Disturbance

AGREEMENT_RAD = 1e-5
REFERENCE_TOLERANCE = 1e-10

THESIS_PUSH = dict(profile="constant", magnitude=4.0, direction_deg=90.0, link=1,
                   distance=0.29827, end=4.5, kind="unknown")
SPATIAL_Q0 = np.array([0.2, 0.2, 0.0, -0.5, 0.0, 0.0, 0.0])
SPATIAL_QD = np.array([0.6, 0.3, 0.2, -1.2, 0.1, 0.2, 0.0])


def closed_loop(arm_name: str, window_steps: int, solver: str, duration: float,
                push_start: float | None, initial_torque: str = "thesis", q0=None, v0=None,
                qd=None, reference_tolerance: float = REFERENCE_TOLERANCE):
    arm = (ArmParameters.upper_limb_50th() if arm_name == "thesis"
           else ArmParameters.spatial_arm_7dof())
    n = arm.num_joints
    if q0 is None:
        q0 = np.array(THESIS_INITIAL_Q) if arm_name == "thesis" else SPATIAL_Q0
    qd = (np.zeros(3) if arm_name == "thesis" else SPATIAL_QD) if qd is None else qd
    settings = MpcSettings(window_steps=window_steps, solver=solver,
                           tolerance=reference_tolerance if solver != "sqp" else 1e-6)
    if initial_torque == "gravity":
        # From the thesis's 1 N m first guess a 20-step window on the thesis limb is a poor
        # start that SNOPT and IPOPT resolve differently (a restart, another local solution),
        # and the 7-joint arm's light hand spins up; from the torque that holds the arm the
        # solvers meet.
        settings.initial_torque = list(dynamics.gravity(arm, q0))
    pushes = []
    if push_start is not None:
        pushes = [Disturbance(**THESIS_PUSH, start=push_start) if arm_name == "thesis" else
                  Disturbance(profile="constant", magnitude=10.0, direction_deg=90.0, link=7,
                              distance=0.0, start=push_start, end=2.0, kind="unknown")]
    return simulate(arm, q0, np.zeros(n) if v0 is None else v0, qd, duration,
                    disturbances=pushes, settings=settings)


def assert_same_closed_loop(ours, reference):
    assert ours.t.shape == reference.t.shape
    assert np.max(np.abs(ours.q - reference.q)) < AGREEMENT_RAD
    np.testing.assert_array_equal(ours.solver_status[:, SolverStatus.SUCCESS],
                                  reference.solver_status[:, SolverStatus.SUCCESS])
    np.testing.assert_array_equal(
        ours.solver_status[:, SolverStatus.ATTEMPT] == Attempt.RELAXED,
        reference.solver_status[:, SolverStatus.ATTEMPT] == Attempt.RELAXED)


CASES = {
    # arm, k, duration s, push onset s (None: undisturbed), initial torque
    "thesis-k2": ("thesis", 2, 1.0, 0.4, "thesis"),
    "thesis-k10": ("thesis", 10, 0.6, 0.4, "thesis"),
    "thesis-k20": ("thesis", 20, 0.3, 0.1, "gravity"),
    "7joint-k2": ("7joint", 2, 0.5, None, "gravity"),
    # From 1 N m at every joint the light hand spins up: most windows from 0.15 s on cannot
    # keep the limits, and both solvers relax the same ones.
    "7joint-k5-relaxed": ("7joint", 5, 0.5, 0.1, "thesis"),
    "7joint-k10": ("7joint", 10, 0.2, None, "gravity"),
    "7joint-k20": ("7joint", 20, 0.1, None, "gravity"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_sqp_closed_loop_is_snopts_at_1e_10(case):
    arm, k, duration, push, initial = CASES[case]
    ours = closed_loop(arm, k, "sqp", duration, push, initial)
    if case.endswith("relaxed"):
        assert np.sum(ours.solver_status[:, SolverStatus.ATTEMPT] == Attempt.RELAXED) >= 5
    assert np.all(ours.solver_status[:, SolverStatus.SOLVER_CODE][
        ours.solver_status[:, SolverStatus.SUCCESS] == 1] == sqp.SqpStatus.CONVERGED)
    # The SQP reports its iterations (SNOPT and IPOPT through Drake do not).
    assert np.all(ours.solver_status[:, SolverStatus.ITERATIONS] >= 1)
    assert_same_closed_loop(ours, closed_loop(arm, k, "snopt", duration, push, initial))


@pytest.mark.parametrize("arm", ["thesis", "7joint"])
def test_sqp_closed_loop_is_ipopts_at_1e_10(arm):
    push = 0.2 if arm == "thesis" else None
    ours = closed_loop(arm, 2, "sqp", 0.5, push, "gravity")
    assert_same_closed_loop(ours, closed_loop(arm, 2, "ipopt", 0.5, push, "gravity"))


def test_an_infeasible_window_is_relaxed_as_ipopt_and_snopt_relax_it():
    """Joint 1 starts just above its lower limit spinning down at 6 rad/s
    (tests/systems/test_faults.py): no torque stops it inside the window, so every solver finds the
    limits infeasible at the first update and solves again without them, to the same closed loop.
    (SNOPT at 1e-10 stops there with its info 41, "current point cannot be improved", and holds the
    torque; at 1e-8 it relaxes as the others do.)"""
    limb = ArmParameters.upper_limb_50th()
    q0 = np.array([limb.q_lower[0] + 0.05, -1.0, 0.0])
    v0 = np.array([-6.0, 0.0, 0.0])
    ours = closed_loop("thesis", 2, "sqp", 0.3, None, q0=q0, v0=v0)
    status = ours.solver_status
    assert status[0, SolverStatus.ATTEMPT] == Attempt.RELAXED
    # The warm start's verdict and the gravity restart's (systems.control.mpc_policy).
    assert status[0, SolverStatus.FAILURES] == 2
    assert_same_closed_loop(ours, closed_loop("thesis", 2, "ipopt", 0.3, None, q0=q0, v0=v0))
    assert_same_closed_loop(ours, closed_loop("thesis", 2, "snopt", 0.3, None, q0=q0, v0=v0,
                                              reference_tolerance=1e-8))


@pytest.mark.slow
def test_a_guess_too_far_from_the_dynamics_is_a_failed_attempt_not_infeasible_limits():
    """spatial7_push's first update, with the body's joint stops in the model: the rollout of
    1 N m at every joint carries the wrist a rad past its stop, where the stop's moment is so
    stiff that no point satisfying the dynamics is reached from that guess. IPOPT fails there
    too (its iteration limit) and solves from the gravity-holding restart; so must the SQP,
    rather than call the limits infeasible and relax them."""
    arm = ArmParameters.spatial_arm_7dof()
    stops = JointStopsConfig().resolve(arm)
    outcomes = {}
    for solver in ("sqp", "ipopt"):
        problem = MpcProblem(arm, MpcSettings(window_steps=5, solver=solver,
                                              tolerance=1e-6 if solver == "sqp" else 1e-10),
                             joint_stops=stops)
        update = problem.describe(SPATIAL_Q0, np.zeros(7), SPATIAL_QD, np.zeros(7),
                                  problem.modelled_forces(0))
        initial = np.clip(np.ones(7), arm.tau_lower, arm.tau_upper)
        first = make_solver(problem).solve(update, update.rollout_guess(initial))
        assert not first.success and not first.infeasible
        outcomes[solver] = solve_with_retries(make_solver(problem), update,
                                              update.rollout_guess(initial), initial, relax=True)
    assert outcomes["sqp"].attempt == outcomes["ipopt"].attempt == Attempt.GRAVITY_RESTART
    np.testing.assert_allclose(outcomes["sqp"].torque, outcomes["ipopt"].torque, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("name, variant, duration", [
    # The body's joint stops in the model, the forearm push, to half way through it. Where the
    # shifted warm start's nearest consistent point finds the limits infeasible (from 1.3 s),
    # the SQP tries the rollout of the guess's own torques and keeps them, as SNOPT does;
    # without that second move it relaxes them and the loop leaves SNOPT's by 0.08 rad.
    ("spatial7_push", "unknown", 1.5),
    # At 2.6 s the warm start's linearisation finds the limits infeasible where the gravity
    # restart and SNOPT keep them: relaxed on that one verdict, the loop ends 0.87 rad away.
    ("reach_sequence", "unknown", 2.8),
])
def test_bundled_closed_loops_where_the_warm_start_misjudges_the_limits(name, variant, duration):
    arrays = {}
    for solver, tolerance in (("sqp", 1e-6), ("snopt", REFERENCE_TOLERANCE)):
        prepared = prepare_run(name, variants=[variant], sets=[
            ("duration", duration), ("controller.solver", solver),
            ("controller.tolerance", tolerance)])
        (_, scenario), = prepared.variants
        arrays[solver] = simulate_scenario(scenario, variant).arrays
    assert np.max(np.abs(arrays["sqp"]["q"] - arrays["snopt"]["q"])) < AGREEMENT_RAD
    status = {solver: a["solver_status"] for solver, a in arrays.items()}
    assert np.all(status["sqp"][:, SolverStatus.SUCCESS] == 1)
    np.testing.assert_array_equal(status["sqp"][:, SolverStatus.ATTEMPT] == Attempt.RELAXED,
                                  status["snopt"][:, SolverStatus.ATTEMPT] == Attempt.RELAXED)


def test_at_a_long_window_the_same_updates_are_relaxed():
    """The same start at k = 10: every update of the first 0.3 s is infeasible for all three
    solvers. The relaxed problem (the limits gone, the joint still spinning) has more than one
    local solution, and from the rollout guess the SQP reaches another one than SNOPT and IPOPT
    (objective 67414 against 65815 at the first update; started from SNOPT's solution it stays
    there), so only the relaxation is compared here."""
    limb = ArmParameters.upper_limb_50th()
    q0 = np.array([limb.q_lower[0] + 0.05, -1.0, 0.0])
    v0 = np.array([-6.0, 0.0, 0.0])
    attempts = {solver: closed_loop("thesis", 10, solver, 0.3, None, q0=q0, v0=v0,
                                    reference_tolerance=1e-8).solver_status[:, SolverStatus.ATTEMPT]
                for solver in ("sqp", "snopt")}
    assert np.all(attempts["sqp"] == Attempt.RELAXED)
    np.testing.assert_array_equal(attempts["sqp"], attempts["snopt"])


def test_per_step_torques_agree_with_snopt(limb, q0):
    torques = []
    for solver in ("sqp", "snopt"):
        controller = ModelPredictiveController(
            limb, MpcSettings(solver=solver, torque_mode="per_step", window_steps=4,
                              tolerance=REFERENCE_TOLERANCE if solver == "snopt" else 1e-8))
        context = controller.CreateDefaultContext()
        controller.estimated_state_port.FixValue(context, np.concatenate([q0, np.zeros(3)]))
        controller.desired_state_port.FixValue(context, np.zeros(6))
        context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
        assert controller.solver_status_port.Eval(context)[SolverStatus.SUCCESS] == 1
        torques.append(controller.actuation_port.Eval(context).copy())
    np.testing.assert_allclose(torques[0], torques[1], atol=1e-6)


def test_the_consistent_point_is_the_models_rollout_of_the_torques():
    """The description's consistent point (the SQP's restoration) against the model's forward
    dynamics stepped by the Taylor steps under the same held torque, on the 7-joint arm past a
    stop."""
    arm = ArmParameters.spatial_arm_7dof()
    stops = JointStopsConfig().resolve(arm)
    # Two steps: the stiff stop on the light hand makes longer Taylor rollouts grow without
    # bound, where the two sides' round-off parts them.
    problem = MpcProblem(arm, MpcSettings(window_steps=2, solver="sqp"), joint_stops=stops)
    q, v = SPATIAL_Q0.copy(), np.linspace(-0.3, 0.3, 7)
    q[5] = arm.q_upper[5] + 0.03  # the wrist past its stop, the moment of the stop acting
    update = problem.describe(q, v, SPATIAL_QD, np.zeros(7), problem.modelled_forces(0))
    torque = np.clip(dynamics.gravity(arm, q) + np.linspace(-0.05, 0.05, 7), arm.tau_lower,
                     arm.tau_upper)
    guess = np.zeros(problem.size)
    guess[problem.layout.tau[0]] = torque
    x = update.consistent(guess)
    np.testing.assert_array_equal(x[problem.layout.tau[0]], torque)
    dt = problem.dt
    for y in range(problem.k):
        a = dynamics.forward_dynamics(arm, q, v, torque,
                                      generalized_force=passive_moment(stops, q, v))
        np.testing.assert_allclose(x[problem.layout.a[y]], a, rtol=1e-9, atol=1e-9)
        q, v = q + dt * v + 0.5 * dt * dt * a, v + dt * a
    assert np.max(np.abs(update.residual(x)[0])) < 1e-9


@pytest.mark.parametrize("stops", [False, True])
@pytest.mark.parametrize("route", ["curvature kernel", "differences of the jacobian"])
@pytest.mark.parametrize("arm", ["thesis", "7joint"])
def test_curvature_is_the_derivative_of_the_jacobians_transpose_times_the_multipliers(
        arm, route, stops):
    """The Hessian of lambda^T r the SQP adds, by either of its routes (the compiled curvature
    kernel, the residual kernel's Jacobian differenced), against central differences of
    J(x)^T lambda (J the kernel's exact Jacobian, the joint stops' moment in it): an
    independent route to the same second derivatives. With stops, the predicted angles are
    spread across the stops' bands, where their moment curves."""
    params = (ArmParameters.upper_limb_50th() if arm == "thesis"
              else ArmParameters.spatial_arm_7dof())
    n, k = params.num_joints, 3
    # The bundled scenarios' known pushes (case1, spatial7_push), whose kernels are cached.
    push = (Disturbance(**{**THESIS_PUSH, "kind": "known"}, start=0.0) if arm == "thesis" else
            Disturbance(profile="constant", magnitude=10.0, direction=[0.0, 0.8, 0.6], link=5,
                        point=[0.0, -0.123687, 0.0], start=0.0, end=1.0, kind="known"))
    problem = MpcProblem(params, MpcSettings(window_steps=k, solver="sqp"), known=[push],
                         joint_stops=JointStopsConfig().resolve(params) if stops else None)
    if route == "curvature kernel":
        if problem.curvature_evaluator is None:
            pytest.skip("the curvature kernel needs a C compiler")
    else:
        problem.curvature_evaluator = None
    rng = np.random.default_rng(7)
    q0 = np.clip(rng.normal(size=n), params.q_lower, params.q_upper)
    if stops:  # every joint a few hundredths of a rad past its upper stop, inside the band
        q0 = params.q_upper + rng.uniform(0.005, 0.03, size=n)
    update = problem.describe(q0, rng.normal(size=n), np.zeros(n), np.zeros(n),
                              problem.modelled_forces(0.0))
    x = rng.normal(size=problem.size)
    if stops:  # small accelerations keep the predicted angles in the bands
        x[:k * n] *= 1e-2
        assert not problem.joint_stops.inside(update.kernel_rows(x)[:, :n])
    multipliers = rng.normal(size=k * n)
    curvature = update.curvature(x, multipliers)
    step = 1e-6
    expected = np.column_stack([
        (update.residual(x + step * e)[1].T @ multipliers
         - update.residual(x - step * e)[1].T @ multipliers) / (2 * step)
        for e in np.eye(len(x))])
    assert np.max(np.abs(expected)) > 1e-6  # not trivially zero
    np.testing.assert_allclose(curvature, expected, atol=1e-5 * np.max(np.abs(expected)))
    np.testing.assert_allclose(curvature, curvature.T, atol=1e-12)


# ------------------------------------------------------------------ reachable from every door
def _run_arrays(folder):
    with np.load(folder / "timeseries.npz") as saved:
        return {key: saved[key] for key in saved.files}


def _solved_by_sqp(status) -> bool:
    """Only the SQP reports its iterations and its converged status code 1."""
    solved = status[:, SolverStatus.SUCCESS] == 1
    return bool(np.all(np.isfinite(status[solved, SolverStatus.ITERATIONS]))
                and np.all(status[solved, SolverStatus.SOLVER_CODE] == sqp.SqpStatus.CONVERGED))


def test_sqp_from_a_set_on_the_command_line_without_figures(tmp_path):
    from limb_mpc.cli import main
    out = tmp_path / "run"
    assert main(["run", "case1", "--variant", "unknown", "--set", "duration=0.3",
                 "--set", "controller.solver=sqp", "--jobs", "1", "--no-figures",
                 "--out", str(out)]) == 0
    assert _solved_by_sqp(_run_arrays(out)["unknown/solver_status"])
    assert not list(out.glob("*.png"))
    assert "solver: sqp" in (out / "scenario.yaml").read_text()


def test_sqp_from_a_scenario_file(tmp_path):
    from limb_mpc.cli import main
    scenario = tmp_path / "mine.yaml"
    scenario.write_text("duration: 0.3\ncontroller:\n  solver: sqp\n")
    out = tmp_path / "run"
    assert main(["run", str(scenario), "--jobs", "1", "--out", str(out)]) == 0
    arrays = _run_arrays(out)
    (status_key,) = [key for key in arrays if key.endswith("/solver_status")]
    assert _solved_by_sqp(arrays[status_key])
    assert (out / "angle_error.png").exists()  # figures by default


def test_sqp_from_python_reports_iterations(limb, q0):
    result = simulate(limb, q0, np.zeros(3), np.zeros(3), 0.2,
                      settings=MpcSettings(solver="sqp"))
    assert _solved_by_sqp(result.solver_status)
    # SNOPT leaves the column NaN.
    snopt = simulate(limb, q0, np.zeros(3), np.zeros(3), 0.2)
    assert np.all(np.isnan(snopt.solver_status[:, SolverStatus.ITERATIONS]))


@pytest.mark.parametrize("solver", ["sqp", "snopt"])
def test_a_torque_box_set_between_updates_binds_every_solver(limb, q0, solver):
    """Tiring muscles narrow the torque box between updates (the description's torque box):
    every solver must read the box at every solve, the SQP from the description's bounds,
    SNOPT through the program it writes them into."""
    problem = MpcProblem(limb, MpcSettings(solver=solver))
    solve = make_solver(problem).solve
    arguments = (np.asarray(q0), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((0, 2, 3)))
    update = problem.describe(*arguments)
    free = solve(update, update.rollout_guess(update.gravity_torque()))
    assert free.success
    lower, upper = np.array(limb.tau_lower) * 0.2, np.array(limb.tau_upper) * 0.2
    assert np.any((free.torque < lower) | (free.torque > upper))  # the narrow box binds
    update = problem.describe(*arguments, torque_lower=lower, torque_upper=upper)
    narrow = solve(update, update.rollout_guess(update.gravity_torque()))
    assert narrow.success
    assert np.all(narrow.solution[problem.layout.tau[0]] >= lower - 1e-6)
    assert np.all(narrow.solution[problem.layout.tau[0]] <= upper + 1e-6)


def test_sqp_with_strength_surfaces_is_refused_before_the_run(tmp_path, capsys):
    from limb_mpc.cli import main

    code = main(["run", "strength_push", "--set", "controller.solver=sqp",
                 "--out", str(tmp_path / "out")])
    assert code == 2
    assert "controller.solver: must be snopt or ipopt with arm.strength" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
