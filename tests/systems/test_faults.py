"""Solver faults in a running closed loop are survived, counted, and never break torque limits."""

import numpy as np
from pydrake.solvers import MathematicalProgramResult, SnoptSolver
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from limb_mpc.diagrams.simulation import simulate
from limb_mpc.systems.control.mpc import ModelPredictiveController, MpcSettings
from limb_mpc.systems.control.mpc_status import Attempt, SolverStatus
from limb_mpc.systems.plant.arm_system import RecursiveLagrangianArm



def assert_torque_within_limits(tau, params):
    assert np.all(tau >= params.tau_lower - 1e-12) and np.all(tau <= params.tau_upper + 1e-12)


def updates(result):
    """Status rows of the updates that ran, one per update."""
    return result.solver_status


def test_injected_failing_solves_are_survived_and_counted(limb, q0):
    failing = {3, 4, 10}

    # A new update is recognised by the bounds of the joint-angle limits changing (the program's
    # one linear constraint, whose bounds follow the measured state; see NlpSolver); all three
    # attempts of the listed updates fail.
    class CountingSolver:
        def __init__(self):
            self.real, self.seen, self.updates = SnoptSolver(), None, -1

        def Solve(self, prog, initial_guess, options):
            bounds = prog.linear_constraints()[0].evaluator().lower_bound().copy()
            if self.seen is None or not np.array_equal(bounds, self.seen):
                self.seen, self.updates = bounds, self.updates + 1
            if self.updates in failing:
                return MathematicalProgramResult()
            return self.real.Solve(prog, initial_guess, options)

    result = simulate(limb, q0, np.zeros(3), np.zeros(3), 1.0, solver=CountingSolver(),
                      settings=MpcSettings(infeasible_limits="hold"))
    rows = updates(result)
    assert result.diverged_at is None and result.t[-1] == 1.0
    failed = np.flatnonzero(rows[:, SolverStatus.SUCCESS] == 0)
    assert set(failed) == failing
    assert np.all(rows[failed, SolverStatus.ATTEMPT] == Attempt.HELD)
    assert np.all(rows[failed, SolverStatus.FAILURES] == 3)
    assert_torque_within_limits(result.tau, limb)


def test_iteration_cap_is_a_recorded_failure_not_a_crash(limb, q0):
    settings = MpcSettings(max_iterations=1)
    result = simulate(limb, q0, np.zeros(3), np.zeros(3), 0.5, settings=settings)
    rows = updates(result)
    assert np.sum(rows[:, SolverStatus.SUCCESS] == 0) >= 1
    # SNOPT's info 32 is "major iteration limit reached".
    assert 32 in rows[:, SolverStatus.SOLVER_CODE]
    assert_torque_within_limits(result.tau, limb)
    assert result.t[-1] == 0.5


def test_infeasible_window_falls_back_to_the_held_torque(limb):
    """Joint 1 starts just above its lower limit spinning down at 6 rad/s: no torque within the
    limits stops it inside one window, so the joint-limit constraints cannot all hold."""
    q0 = np.array([limb.q_lower[0] + 0.05, -1.0, 0.0])
    v0 = np.array([-6.0, 0.0, 0.0])
    result = simulate(limb, q0, v0, np.zeros(3), 0.3,
                      settings=MpcSettings(infeasible_limits="hold"))
    rows = updates(result)
    assert rows[0, SolverStatus.SUCCESS] == 0
    assert rows[0, SolverStatus.ATTEMPT] == Attempt.HELD
    assert_torque_within_limits(result.tau, limb)
    assert result.t[-1] == 0.3
    # The plant has no joint stops: the overshoot past the limit is integrated and visible.
    assert np.min(result.q[:, 0]) < limb.q_lower[0]


def test_infeasible_window_is_solved_again_without_the_angle_limits(limb):
    """The same start under the default "relax": the infeasible warm start goes straight to the
    relaxed solve (no restarts: another first guess cannot make the limits feasible), whose
    torque brakes the joint within the torque limits."""
    q0 = np.array([limb.q_lower[0] + 0.05, -1.0, 0.0])
    v0 = np.array([-6.0, 0.0, 0.0])
    result = simulate(limb, q0, v0, np.zeros(3), 0.3)
    rows = updates(result)
    assert rows[0, SolverStatus.SUCCESS] == 1
    assert rows[0, SolverStatus.ATTEMPT] == Attempt.RELAXED
    assert rows[0, SolverStatus.FAILURES] == 1
    assert_torque_within_limits(result.tau, limb)
    held = simulate(limb, q0, v0, np.zeros(3), 0.3, settings=MpcSettings(infeasible_limits="hold"))
    # Braking at once stops the joint nearer its limit than holding the first guess does.
    assert np.min(result.q[:, 0]) > np.min(held.q[:, 0])


class _NanAfter(LeafSystem):
    """Passes the state through, but reports NaN for joint 1 from ``start`` to ``end``."""

    def __init__(self, size, start, end):
        super().__init__()
        self.DeclareVectorInputPort("state", size)
        self.DeclareVectorOutputPort("estimated_state", size, self._calc)
        self.start, self.end = start, end

    def _calc(self, context, output):
        x = self.get_input_port().Eval(context).copy()
        if self.start <= context.get_time() < self.end:
            x[0] = np.nan
        output.SetFromVector(x)


def test_nan_in_the_measured_state_is_held_through_and_counted(limb, q0):
    builder = DiagramBuilder()
    arm = builder.AddSystem(RecursiveLagrangianArm(limb, np.concatenate([q0, np.zeros(3)])))
    corrupt = builder.AddSystem(_NanAfter(6, 0.2, 0.35))
    controller = builder.AddSystem(ModelPredictiveController(limb))
    desired = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    builder.Connect(arm.state_port, corrupt.get_input_port())
    builder.Connect(corrupt.get_output_port(), controller.estimated_state_port)
    builder.Connect(desired.get_output_port(), controller.desired_state_port)
    builder.Connect(controller.actuation_port, arm.actuation_port)
    status_log = LogVectorOutput(controller.solver_status_port, builder, 0.05)
    torque_log = LogVectorOutput(controller.actuation_port, builder, 0.01)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.6)
    rows = status_log.FindLog(simulator.get_context()).data().T
    corrupted = (rows[:, SolverStatus.TIME] >= 0.2 - 1e-9) & (rows[:, SolverStatus.TIME] < 0.35)
    assert np.all(rows[corrupted, SolverStatus.SUCCESS] == 0)
    assert np.all(rows[corrupted, SolverStatus.ATTEMPT] == Attempt.HELD)
    assert np.count_nonzero(corrupted) == 3
    assert np.all(rows[rows[:, SolverStatus.TIME] > 0.4, SolverStatus.SUCCESS] == 1)
    assert_torque_within_limits(torque_log.FindLog(simulator.get_context()).data().T, limb)
