"""The generated evaluators of the dynamics (systems.codegen.kernels) against independent
references: Drake's MultibodyPlant for the residual and the forward dynamics, central finite differences for
the Jacobians, on the thesis limb, the 7-joint spatial arm and a random 5-joint DH arm, for both
backends (compiled and numpy)."""

import numpy as np
import pytest

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.codegen import kernel_build, kernels
from limb_mpc.systems.control.mpc import ModelPredictiveController, MpcSettings
from limb_mpc.systems.plant.disturbances import link_segment
from tests.arms import random_dh_arm
from limb_mpc.systems.body.multibody_reference import PlantOracle

ARMS = {
    "thesis_limb": ArmParameters.upper_limb_50th,
    "spatial_arm_7dof": ArmParameters.spatial_arm_7dof,
    "random_dh_arm": random_dh_arm,
}
BACKENDS = ["compiled", "numpy"]
pytestmark = pytest.mark.skipif(kernel_build.compiler_available() is None,
                                reason="the compiled backend needs a C compiler")


def _modelled_points(params):
    """Two pushes: one at the origin of the last link's frame (its tip), one half way along
    link 1 and off its axis."""
    n = params.num_joints
    first = 0.5 * (link_segment(params, 1)[0] + link_segment(params, 1)[1]) + [0.0, 0.01, 0.02]
    return (n, 1), ((0.0, 0.0, 0.0), tuple(first))


def _states(params, count, seed):
    rng = np.random.default_rng(seed)
    n = params.num_joints
    return [dict(q=rng.uniform(params.q_lower, params.q_upper), v=rng.normal(0, 2, n),
                 a=rng.normal(0, 10, n), forces=rng.normal(0, 10, (2, 3))) for _ in range(count)]


@pytest.mark.slow
@pytest.mark.parametrize("arm", ARMS)
@pytest.mark.parametrize("backend", BACKENDS)
def test_residual_equals_multibody_plant_inverse_dynamics_minus_the_point_forces(arm, backend):
    params = ARMS[arm]()
    links, distances = _modelled_points(params)
    evaluator = kernels.residual_evaluator(params, links, distances, backend=backend)
    assert evaluator.backend == backend
    reference = PlantOracle(params)
    states = _states(params, 6, seed=11)
    rows = np.array([np.concatenate([s["q"], s["v"], s["a"], s["forces"].ravel()])
                     for s in states])
    residuals, _ = evaluator.evaluate(rows)
    for state, residual in zip(states, residuals):
        q = state["q"]
        point_forces = [dynamics.PointForce(link, point, force)
                        for link, point, force in zip(links, distances, state["forces"])]
        # J^T F as MultibodyPlant applies the forces to its bodies.
        external = reference.generalized_force(q, point_forces)
        expected = reference.inverse_dynamics(q, state["v"], state["a"]) - external
        scale = 1.0 + np.max(np.abs(expected))
        assert np.max(np.abs(residual - expected)) < 1e-10 * scale


@pytest.mark.parametrize("arm", ARMS)
@pytest.mark.parametrize("backend", BACKENDS)
def test_residual_jacobian_matches_central_differences(arm, backend):
    params = ARMS[arm]()
    links, distances = _modelled_points(params)
    evaluator = kernels.residual_evaluator(params, links, distances, backend=backend)
    state = _states(params, 1, seed=12)[0]
    row = np.concatenate([state["q"], state["v"], state["a"], state["forces"].ravel()])
    _, jacobians = evaluator.evaluate(row[None])
    step = 1e-6
    numeric = np.empty_like(jacobians[0])
    for column in range(len(row)):
        shift = np.zeros(len(row))
        shift[column] = step
        ahead, _ = evaluator.evaluate((row + shift)[None])
        behind, _ = evaluator.evaluate((row - shift)[None])
        numeric[:, column] = (ahead[0] - behind[0]) / (2 * step)
    np.testing.assert_allclose(jacobians[0], numeric, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("arm", ARMS)
def test_compiled_forward_dynamics_equals_multibody_plant(arm):
    params = ARMS[arm]()
    evaluator = kernels.ForwardDynamicsEvaluator(params, backend="compiled")
    assert evaluator.backend == "compiled"
    reference = PlantOracle(params)
    for state in _states(params, 6, seed=13):
        tau = np.random.default_rng(0).normal(0, 3, params.num_joints)
        expected = reference.forward_dynamics(state["q"], state["v"], tau)
        ours = evaluator(state["q"], state["v"], tau)
        assert np.max(np.abs(ours - expected)) < 1e-9 * (1.0 + np.max(np.abs(expected)))


@pytest.mark.slow
def test_a_kernel_is_built_once_and_then_loaded_from_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LIMB_MPC_CACHE", str(tmp_path))
    params = ArmParameters.upper_limb_50th()
    first = kernels.residual_evaluator(params, (1,), ((-0.1, 0.0, 0.0),), backend="compiled")
    libraries = sorted(tmp_path.glob("*.so"))
    assert len(libraries) == 1
    modified = libraries[0].stat().st_mtime_ns
    again = kernels.residual_evaluator(params, (1,), ((-0.1, 0.0, 0.0),), backend="compiled")
    assert sorted(tmp_path.glob("*.so")) == libraries
    assert libraries[0].stat().st_mtime_ns == modified
    # Another point of application is an input of the same kernel; another link is another
    # kernel; no build folder is left behind.
    elsewhere = kernels.residual_evaluator(params, (1,), ((-0.05, 0.0, 0.0),),
                                           backend="compiled")
    assert sorted(tmp_path.glob("*.so")) == libraries
    kernels.residual_evaluator(params, (2,), ((-0.05, 0.0, 0.0),), backend="compiled")
    assert len(list(tmp_path.glob("*.so"))) == 2
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".build-")]
    row = np.random.default_rng(1).normal(size=(1, first.width))
    np.testing.assert_array_equal(first.evaluate(row)[0], again.evaluate(row)[0])
    reference = kernels.residual_evaluator(params, (1,), ((-0.05, 0.0, 0.0),), backend="numpy")
    np.testing.assert_allclose(elsewhere.evaluate(row)[0], reference.evaluate(row)[0],
                               rtol=1e-12, atol=1e-12)


def test_without_a_working_compiler_the_numpy_evaluator_runs_with_one_notice(monkeypatch):
    monkeypatch.setenv("CC", "false")  # on the PATH, but it compiles nothing
    monkeypatch.setattr(kernel_build, "_NOTICES", set())
    params = ArmParameters.upper_limb_50th()
    with pytest.warns(kernels.KernelWarning) as notices:
        evaluator = kernels.residual_evaluator(params)
        kernels.ForwardDynamicsEvaluator(params)
    assert evaluator.backend == "numpy"
    assert len(notices) == 1
    assert "numpy" in str(notices[0].message) and "false" in str(notices[0].message)
    with pytest.raises(RuntimeError, match="LIMB_MPC_KERNEL=compiled"):
        kernels.residual_evaluator(params, backend="compiled")


def test_an_unknown_backend_is_refused_naming_the_variable(monkeypatch):
    monkeypatch.setenv("LIMB_MPC_KERNEL", "fortran")
    with pytest.raises(ValueError, match="LIMB_MPC_KERNEL: must be one of compiled, numpy"):
        kernels.residual_evaluator(ArmParameters.upper_limb_50th())


def test_numpy_and_compiled_controllers_give_the_same_closed_loop():
    from limb_mpc.diagrams.simulation import simulate
    from limb_mpc.systems.plant.disturbances import Disturbance

    params = ArmParameters.upper_limb_50th()
    push = Disturbance(kind="measured", magnitude=4.0, direction_deg=90.0, link=1,
                       distance=0.29827, start=0.1, end=0.4)
    runs = [simulate(params, [1.39623, -0.6108, 0.26179], np.zeros(3), np.zeros(3), 0.5,
                     disturbances=[push], settings=MpcSettings(residual_evaluator=backend))
            for backend in BACKENDS]
    np.testing.assert_allclose(runs[0].q, runs[1].q, atol=1e-8)


def test_snopt_and_ipopt_agree_on_the_7_joint_arm():
    params = ArmParameters.spatial_arm_7dof()
    q0 = np.array([0.2, 0.2, 0.0, -0.5, 0.0, 0.0, 0.0])
    qd = np.array([0.6, 0.3, 0.2, -1.2, 0.1, 0.2, 0.0])
    torques = []
    for solver in ("snopt", "ipopt"):
        controller = ModelPredictiveController(
            params, MpcSettings(window_steps=5, solver=solver, tolerance=1e-8))
        context = controller.CreateDefaultContext()
        controller.estimated_state_port.FixValue(context, np.concatenate([q0, np.zeros(7)]))
        controller.desired_state_port.FixValue(context, np.concatenate([qd, np.zeros(7)]))
        context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
        assert controller.solver_status_port.Eval(context)[0] == 1
        torques.append(controller.actuation_port.Eval(context).copy())
    np.testing.assert_allclose(torques[0], torques[1], atol=1e-4)


@pytest.mark.parametrize("arm", ARMS)
def test_compiled_point_jacobian_equals_multibody_plant(arm):
    params = ARMS[arm]()
    links, points = _modelled_points(params)
    reference = PlantOracle(params)
    for link, point in zip(links, points):
        evaluator = kernels.PointJacobianEvaluator(params, link, backend="compiled")
        assert evaluator.backend == "compiled"
        for state in _states(params, 4, seed=14):
            expected = reference.point_jacobian(state["q"], link, point)
            np.testing.assert_allclose(evaluator(state["q"], point), expected, rtol=1e-12,
                                       atol=1e-12)


def test_the_arm_derivative_with_an_expected_push_equals_multibody_plant():
    """The plant's time derivative through its compiled kernels (a push at a point it was told
    of) equals MultibodyPlant's forward dynamics under the same torque and push."""
    from pydrake.common.value import AbstractValue

    from limb_mpc.systems.plant.arm_system import RecursiveLagrangianArm

    params = ArmParameters.spatial_arm_7dof()
    push = dynamics.PointForce(5, (0.0, -0.12, 0.01), (1.0, 8.0, 6.0))
    reference = PlantOracle(params)
    state = _states(params, 1, seed=15)[0]
    tau = np.linspace(-2.0, 2.0, 7)
    compiled = kernels.compile_for(params, [(push.link, push.point)], backend="compiled")
    assert compiled.point_jacobians[push.link].backend == "compiled"
    arm = RecursiveLagrangianArm(params, np.concatenate([state["q"], state["v"]]), compiled)
    context = arm.CreateDefaultContext()
    arm.actuation_port.FixValue(context, tau)
    arm.applied_force_port.FixValue(context, AbstractValue.Make([push]))
    derivatives = arm.AllocateTimeDerivatives()
    arm.CalcTimeDerivatives(context, derivatives)
    vdot = derivatives.CopyToVector()[7:]
    expected = reference.forward_dynamics(
        state["q"], state["v"], tau + reference.generalized_force(state["q"], [push]))
    assert np.max(np.abs(vdot - expected)) < 1e-9 * (1.0 + np.max(np.abs(expected)))
