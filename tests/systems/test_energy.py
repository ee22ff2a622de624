"""Energy as the oracle for the whole plant: the arm's LeafSystem (systems/plant/arm_system.py)
integrated by Drake's Simulator with error control.

* Passive (zero torque) under gravity, kinetic + potential energy is conserved: the drift is at
  the integrator's accuracy, and tightening the accuracy 100x shrinks it, so it is integration
  error and not a non-conservative term in the dynamics.
* A constant world-frame point force does work F . (p(t) - p(0)) on its point, and the energy
  changes by exactly that; pointwise, dE/dt = v . J^T F.

The relative drift is measured against the largest kinetic energy of the run (the energy that is
actually exchanged; the potential's datum is arbitrary).
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource, LogVectorOutput

from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.dynamics import PointForce
from limb_mpc.systems.plant.arm_system import RecursiveLagrangianArm
from tests.arms import ARMS, random_states

DURATION = 2.0  # s
ACCURACY = 1e-9
# RK5 rather than RK3: the same error control, a few times fewer steps at these accuracies.
INTEGRATOR = "runge_kutta5"
PUSH_ACCURACY = 1e-8
CONSTANT_PUSH = PointForce.at_distance(ArmParameters.upper_limb_50th(), link=2, s=0.2,
                                       force=(3.0, -4.0, 0.0))


def simulate(params: ArmParameters, q0, v0, accuracy: float, forces=()) -> np.ndarray:
    """The logged states [q; v] (2n, steps) of the arm at zero torque under ``forces``."""
    n = params.num_joints
    builder = DiagramBuilder()
    arm = builder.AddSystem(RecursiveLagrangianArm(params, np.concatenate([q0, v0])))
    zero_torque = builder.AddSystem(ConstantVectorSource(np.zeros(n)))
    builder.Connect(zero_torque.get_output_port(), arm.actuation_port)
    if forces:
        push = builder.AddSystem(ConstantValueSource(AbstractValue.Make(list(forces))))
        builder.Connect(push.get_output_port(), arm.applied_force_port)
    logger = LogVectorOutput(arm.state_port, builder)
    simulator = Simulator(builder.Build())
    ApplySimulatorConfig(SimulatorConfig(integration_scheme=INTEGRATOR, accuracy=accuracy,
                                         max_step_size=0.1, use_error_control=True), simulator)
    simulator.AdvanceTo(DURATION)
    log = logger.FindLog(simulator.get_context())
    assert log.sample_times()[-1] == pytest.approx(DURATION)
    return log.data()


def energies(params: ArmParameters, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kinetic and potential energy along logged states."""
    n = params.num_joints
    kinetic = np.array([dynamics.kinetic_energy(params, x[:n], x[n:]) for x in states.T])
    potential = np.array([dynamics.potential_energy(params, x[:n]) for x in states.T])
    return kinetic, potential


def relative_energy_drift(params: ArmParameters, states: np.ndarray) -> float:
    kinetic, potential = energies(params, states)
    total = kinetic + potential
    return float(np.abs(total - total[0]).max() / kinetic.max())


@pytest.fixture(scope="module")
def passive_limb_runs(limb, q0):
    """The limb falling from rest at the thesis's initial posture, at the default accuracy and
    at 100x tighter."""
    return {accuracy: simulate(limb, q0, np.zeros(3), accuracy)
            for accuracy in (ACCURACY, ACCURACY / 100)}


@pytest.fixture(scope="module")
def pushed_limb_run(limb, q0):
    return simulate(limb, q0, np.zeros(3), PUSH_ACCURACY, [CONSTANT_PUSH])


@pytest.mark.slow
def test_passive_limb_swings_through_a_large_motion(limb, passive_limb_runs):
    """Guards the energy tests against a trivial run: the arm really falls and swings."""
    states = passive_limb_runs[ACCURACY]
    kinetic, _ = energies(limb, states)
    assert kinetic.max() > 5.0  # J
    assert np.ptp(states[0]) > 1.0  # rad at the shoulder


def test_passive_limb_conserves_energy_to_integrator_accuracy(limb, passive_limb_runs):
    assert 0 < relative_energy_drift(limb, passive_limb_runs[ACCURACY]) < ACCURACY


def test_tightening_accuracy_100x_reduces_energy_drift(limb, passive_limb_runs):
    drift = {accuracy: relative_energy_drift(limb, states)
             for accuracy, states in passive_limb_runs.items()}
    assert drift[ACCURACY / 100] < drift[ACCURACY] / 10


@pytest.mark.slow
def test_passive_spatial_arm_conserves_energy_to_integrator_accuracy():
    params = ArmParameters.spatial_arm_7dof()
    accuracy = 1e-7
    states = simulate(params, np.full(7, 0.3), np.zeros(7), accuracy)
    kinetic, _ = energies(params, states)
    assert kinetic.max() > 1.0  # J
    assert 0 < relative_energy_drift(params, states) < accuracy


@pytest.mark.slow
def test_constant_point_force_does_work_equal_to_energy_change(limb, pushed_limb_run):
    """E(t) - E(0) = integral of v . J^T F dt = F . (p(t) - p(0)) for a constant force F."""
    states = pushed_limb_run
    kinetic, potential = energies(limb, states)
    positions = np.array([dynamics.point_position(limb, x[:3], CONSTANT_PUSH.link,
                                                   CONSTANT_PUSH.point)
                          for x in states.T])
    work = (positions - positions[0]) @ np.asarray(CONSTANT_PUSH.force)
    energy_change = kinetic + potential - (kinetic[0] + potential[0])
    assert np.abs(work).max() > 0.5  # J: the push matters
    assert np.abs(energy_change - work).max() < PUSH_ACCURACY * kinetic.max()


def test_constant_point_force_changes_the_motion(passive_limb_runs, pushed_limb_run):
    """The applied_force port is really wired: the pushed arm ends elsewhere."""
    free = passive_limb_runs[ACCURACY]
    assert np.abs(free[:3, -1] - pushed_limb_run[:3, -1]).max() > 0.01


@pytest.mark.parametrize("arm_name", list(ARMS))
def test_power_of_point_forces_is_rate_of_energy_change(arm_name):
    """dE/dt along the dynamics, grad_q E . v + grad_v E . vdot by AutoDiffXd, equals v . J^T F
    (plus v . tau): the external power, pointwise."""
    params = ARMS[arm_name]()
    n = params.num_joints
    for x in random_states(params, count=10, seed=99):
        external = dynamics.generalized_force(params, x.q, x.forces)
        vdot = dynamics.forward_dynamics(params, x.q, x.v, x.tau, external)
        state = InitializeAutoDiff(np.concatenate([x.q, x.v])).flatten()
        energy = (dynamics.kinetic_energy(params, state[:n], state[n:])
                  + dynamics.potential_energy(params, state[:n]))
        gradient = ExtractGradient(np.array([energy]))[0]
        rate = gradient @ np.concatenate([x.v, vdot])
        assert rate == pytest.approx(x.v @ (external + x.tau), rel=1e-10, abs=1e-10)
