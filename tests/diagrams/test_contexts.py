"""Everything an update remembers lives in the Context: one diagram serves two closed loops."""

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from limb_mpc.diagrams.simulation import build_diagram, default_simulator_config
from limb_mpc.scenarios.closed_loop import ClosedLoop
from limb_mpc.systems.control.mpc_settings import MpcSettings
from limb_mpc.systems.control.mpc_status import SolverStatus
from limb_mpc.systems.plant.disturbances import Disturbance

# Case 1's unknown 4 N push up at the elbow, brought forward so a short run sees it.
PUSH = dict(profile="constant", magnitude=4.0, direction_deg=90.0, link=1, distance=0.29827,
            start=0.2, end=0.6, kind="unknown")
# Stops that fall between updates and on them, the same for every simulator (a stop changes
# the integrator's steps, so the reference runs stop there too).
STOPS = (0.07, 0.1, 0.23, 0.35, 0.5, 0.61, 0.75)


def _logs(handles, context) -> dict:
    logs = {name: logger.FindLog(context) for name, logger in handles.loggers.items()}
    state = logs["state"].data().T
    status = np.delete(logs["solver_status"].data().T, SolverStatus.SOLVE_TIME, axis=1)
    return {"t": logs["state"].sample_times().copy(), "q": state[:, :3], "v": state[:, 3:],
            "tau": logs["tau"].data().T, "solver_status": status}


def _simulator(handles, context=None) -> Simulator:
    simulator = Simulator(handles.diagram, context)
    ApplySimulatorConfig(default_simulator_config(), simulator)
    simulator.Initialize()
    return simulator


@pytest.mark.parametrize("solver", ["snopt", "sqp"])
def test_two_contexts_of_one_diagram_advanced_alternately_match_two_diagrams(limb, q0, solver):
    """Two closed loops from different starts share one diagram (one controller, one problem),
    each with its own Context and Simulator, advanced in turn: their logged q, v, tau and
    solver status equal, to the bit, those of two diagrams of their own. A warm start, a torque
    or a loaded update that leaked between Contexts would show."""
    starts = [np.array(q0, float), np.array(q0, float) + np.array([-0.3, 0.2, -0.1])]
    zeros = np.zeros(3)
    settings = MpcSettings(solver=solver)
    shared = build_diagram(ClosedLoop.of(limb, starts[0], zeros, zeros,
                                         disturbances=[Disturbance(**PUSH)], settings=settings))
    contexts = [shared.diagram.CreateDefaultContext() for _ in starts]
    arm_context = shared.arm.GetMyMutableContextFromRoot(contexts[1])
    arm_context.SetContinuousState(np.concatenate([starts[1], zeros]))
    together = [_simulator(shared, context) for context in contexts]
    alone_handles = [build_diagram(ClosedLoop.of(limb, start, zeros, zeros,
                                                 disturbances=[Disturbance(**PUSH)],
                                                 settings=settings)) for start in starts]
    alone = [_simulator(handles) for handles in alone_handles]
    for stop in STOPS:
        for simulator in together:
            simulator.AdvanceTo(stop)
    for simulator in alone:
        for stop in STOPS:
            simulator.AdvanceTo(stop)
    for i in range(2):
        shared_logs = _logs(shared, together[i].get_context())
        own_logs = _logs(alone_handles[i], alone[i].get_context())
        assert len(shared_logs["t"]) > 70 and shared_logs["solver_status"].shape[0] >= 15
        for name, values in own_logs.items():
            np.testing.assert_array_equal(shared_logs[name], values, err_msg=f"loop {i}: {name}")
    # The two loops really differ, so the comparison above could fail.
    assert np.max(np.abs(_logs(shared, contexts[0])["q"] - _logs(shared, contexts[1])["q"])) > 0.05
