"""A sweep's worker builds the kernels and the controller's problem once for all its points of
the same arm and settings (limb_mpc.diagrams.reuse), and every point's arrays are those of a
fresh build, to the bit, whatever ran before it."""

import dataclasses

import numpy as np
import pytest

from limb_mpc.diagrams import sweep_engines
from limb_mpc.diagrams.reuse import BuiltParts, part_key
from limb_mpc.diagrams.runner import simulate_scenario
from limb_mpc.diagrams.sweep import TIMING_COLUMNS, read_results, run_sweep
from limb_mpc.scenarios.loading import load_and_validate
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.control.mpc import ModelPredictiveController
from limb_mpc.systems.control.mpc_status import SolverStatus


def _scenario(name: str, variant: str, **values):
    sets = [(key.replace("__", "."), value) for key, value in values.items()]
    return load_and_validate(name, [variant], sets)[2][0][1]


def _assert_same_arrays(run, fresh, label: str) -> None:
    assert run.arrays.keys() == fresh.arrays.keys()
    for name, values in fresh.arrays.items():
        got = run.arrays[name]
        if name == "solver_status":  # the solve times are wall-clock
            got, values = (np.delete(x, SolverStatus.SOLVE_TIME, axis=1) for x in (got, values))
        np.testing.assert_array_equal(got, values, err_msg=f"{label}: {name}")
    assert (run.diverged_at, run.divergence_reason) == (fresh.diverged_at,
                                                       fresh.divergence_reason)


@pytest.mark.slow
@pytest.mark.parametrize("solver, variant", [("snopt", "unknown"), ("sqp", "unknown"),
                                             ("snopt", "known"), ("snopt", "estimated")])
def test_points_run_on_reused_parts_match_fresh_builds_to_the_bit(solver, variant):
    """Point A, then B, then A again on one BuiltParts: each run's arrays equal those of a
    diagram built from nothing, so neither the problem nor the kernels nor A's diagram carry
    anything from the point before (a warm start, loaded data, relaxed limits, the observer's
    and the sensing's state); with the push unknown to the controller, one problem serves
    both points."""
    pushes = {"A": 4.0, "B": 14.0}
    scenarios = {label: _scenario("case1", variant, duration=0.8,
                                  controller__solver=solver,
                                  **{"disturbances[0]__magnitude": magnitude})
                 for label, magnitude in pushes.items()}
    fresh = {label: simulate_scenario(s) for label, s in scenarios.items()}
    parts = BuiltParts()
    for label in ("A", "B", "A"):
        _assert_same_arrays(simulate_scenario(scenarios[label], parts=parts), fresh[label],
                            f"{solver}, {variant}, point {label}")
    # A's diagram runs again for its second run; B's push needs a diagram of its own.
    assert (parts.built["diagram"], parts.reused["diagram"]) == (2, 1)
    if variant != "known":  # a known push is the problem's: one a point
        assert parts.built == {"kernels": 1, "problem": 1, "solver": 1, "diagram": 2}
        assert parts.reused == {"kernels": 1, "problem": 1, "solver": 1, "diagram": 1}
    # The two points really differ, so the comparisons above could fail.
    assert np.max(np.abs(fresh["A"].arrays["q"] - fresh["B"].arrays["q"])) > 1e-3


@pytest.mark.slow
def test_points_of_other_starts_run_again_on_one_diagram_and_match_fresh_builds():
    """Points that differ in the initial posture alone run on one diagram, each from a fresh
    Context holding its own start: A, B, A give the arrays of diagrams built for each, to the
    bit, and nothing is built after the first."""
    starts = {"A": [1.39623, -0.6108, 0.26179], "B": [1.1, -1.0, 0.1]}
    scenarios = {label: _scenario("case1", "unknown", duration=0.8, initial_q=start)
                 for label, start in starts.items()}
    fresh = {label: simulate_scenario(s) for label, s in scenarios.items()}
    parts = BuiltParts()
    for label in ("A", "B", "A"):
        _assert_same_arrays(simulate_scenario(scenarios[label], parts=parts), fresh[label],
                            f"point {label}")
    assert parts.built == {"kernels": 1, "problem": 1, "solver": 1, "diagram": 1}
    assert parts.reused["diagram"] == 2
    assert np.max(np.abs(fresh["A"].arrays["q"] - fresh["B"].arrays["q"])) > 0.1


def test_a_problem_whose_torque_box_tiring_muscles_narrowed_is_handed_on_fresh():
    """hold_fatigue's aware variant narrows the torque box of every update it describes
    (today's strength); its unaware variant shares the problem (the same arm, settings and
    load) and must see the fresh box, on a diagram of its own and on that diagram run again.
    The 70 N load keeps the torques on the box, so a box left narrowed would change the
    unaware run."""
    load = {"duration": 0.5, "disturbances[0]__magnitude": 70.0}
    aware = _scenario("hold_fatigue", "aware", **load)
    unaware = _scenario("hold_fatigue", "unaware", **load)
    fresh = simulate_scenario(unaware)
    parts = BuiltParts()
    tired = simulate_scenario(aware, parts=parts)
    assert np.min(tired.arrays["capacity"][-1]) < 0.999  # the box was narrowed
    _assert_same_arrays(simulate_scenario(unaware, parts=parts), fresh, "unaware after aware")
    assert parts.reused["problem"] == 1
    # The aware run again narrows the box; the unaware diagram, run again, starts fresh.
    simulate_scenario(aware, parts=parts)
    _assert_same_arrays(simulate_scenario(unaware, parts=parts), fresh,
                        "unaware's diagram again after aware")
    assert parts.reused["diagram"] == 2


def test_a_controller_given_a_problem_shares_it_as_built(limb):
    """Nothing an update does stays in a problem (tests/systems/test_mpc.py runs a tired controller
    and a fresh one on one problem): a controller given one shares it as built, with nothing to set
    back, and its own solver's program starts from the model's torque box."""
    problem = ModelPredictiveController(limb).problem
    controller = ModelPredictiveController(limb, problem=problem)
    assert controller.problem is problem
    for binding in controller.solver.prog.bounding_box_constraints():
        np.testing.assert_array_equal(binding.evaluator().lower_bound(), limb.tau_lower)
        np.testing.assert_array_equal(binding.evaluator().upper_bound(), limb.tau_upper)


def test_part_keys_compare_values_not_caches_nor_identity():
    """Two equal arms are one key even when one has filled its cache of derived terms; a
    changed value is another key."""
    arm, same = ArmParameters.upper_limb_50th(), ArmParameters.upper_limb_50th()
    arm.derived["filled"] = np.ones(3)
    assert part_key((arm, [1.0, "x"])) == part_key((same, [1.0, "x"]))
    heavier = dataclasses.replace(same, mass=np.asarray(same.mass) * 1.01)
    assert part_key(arm) != part_key(heavier)
    assert len({part_key([1.0]), part_key([1]), part_key([True])}) == 3


@pytest.mark.slow
def test_a_sweep_builds_the_problem_once_and_writes_the_results_of_fresh_builds(
        tmp_path, monkeypatch):
    """Four points of case1's unknown push in this process: one problem and one set of kernels
    for all of them, and the same results.csv as a sweep that builds every point afresh."""
    spec = tmp_path / "sweep.yaml"
    spec.write_text("base: case1\ngrid:\n  disturbances[0].magnitude: [2.0, 6.0, 10.0, 14.0]\n"
                    "  duration: [0.6]\nvariants: [unknown]\n")
    rows = {}
    for label, kept in (("reused", 8), ("fresh", 0)):
        parts = BuiltParts(kept)
        monkeypatch.setattr(sweep_engines, "PARTS", parts)
        run_sweep(spec, tmp_path / label)
        rows[label] = [{k: v for k, v in row.items() if k not in TIMING_COLUMNS}
                       for row in read_results(tmp_path / label)]
        counts = (parts.built["problem"], parts.reused["problem"])
        assert counts == ((1, 3) if kept else (4, 0)), label
    assert rows["reused"] == rows["fresh"] and len(rows["fresh"]) == 4
