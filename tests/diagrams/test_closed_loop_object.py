"""One resolved object down the run path: a scenario becomes a ClosedLoop once, and the loop is
what the diagram is built from, what a worker is handed, what reuse keys on and what the run's
arrays are written from."""

import dataclasses
import pickle

import numpy as np
import pytest
from pydrake.systems.analysis import SimulatorConfig

import limb_mpc.diagrams.simulation as simulation
import limb_mpc.scenarios.schema as schema
from limb_mpc.diagrams.reuse import BuiltParts, diagram_key, part_key
from limb_mpc.diagrams.runner import prepare_run, run_scenario, simulate_loop
from limb_mpc.scenarios.closed_loop import ClosedLoop, closed_loop
from limb_mpc.scenarios.loading import load_and_validate

SHORT = [("duration", 0.2)]


def _loop(name="case1", variant="unknown", sets=SHORT) -> ClosedLoop:
    _, _, [(_, scenario, _)] = load_and_validate(name, [variant], sets)
    return closed_loop(scenario)


def test_a_new_input_is_one_field_and_reaches_build_diagram_unchanged(monkeypatch):
    """A loop with a field no code knows of (a subclass adding it, as a contributor adds a
    field) travels through simulate and the reuse of built parts to build_diagram as the same
    object: nothing between them unpacks it or relays its fields."""
    Extended = dataclasses.make_dataclass(
        "Extended", [("new_input", float, dataclasses.field(default=0.0))],
        bases=(ClosedLoop,), frozen=True, eq=False)
    base = _loop()
    loop = Extended(**{f.name: getattr(base, f.name) for f in dataclasses.fields(ClosedLoop)},
                    new_input=42.5)
    seen = []
    real = simulation.build_diagram

    def recording(given, solver=None, parts=None):
        seen.append(given)
        return real(given, solver=solver, parts=parts)

    monkeypatch.setattr(simulation, "build_diagram", recording)
    import limb_mpc.diagrams.reuse as reuse
    monkeypatch.setattr(reuse, "build_diagram", recording)
    simulate_loop(loop)
    simulate_loop(loop, parts=BuiltParts())
    assert [type(given) for given in seen] == [Extended, Extended]
    assert all(given is loop and given.new_input == 42.5 for given in seen)
    # The new field is part of what a built diagram is reused for.
    other = dataclasses.replace(loop, new_input=1.0)
    assert part_key(diagram_key(loop)) != part_key(diagram_key(other))


def test_reuse_keys_on_the_loop_less_its_start_duration_and_integrator():
    loop = _loop()
    later = loop.replace(initial_q=loop.initial_q + 0.1, duration=3.0, max_speed=50.0,
                         simulator=SimulatorConfig(integration_scheme="runge_kutta2",
                                                   accuracy=1e-8))
    assert part_key(diagram_key(loop)) == part_key(diagram_key(later))
    for changed in (loop.replace(log_period=0.005),
                    loop.replace(desired_q=loop.desired_q + 0.1),
                    loop.replace(disturbances=()),
                    loop.replace(controller=dataclasses.replace(loop.controller, w3=[0.5]))):
        assert part_key(diagram_key(loop)) != part_key(diagram_key(changed))
    observed = _loop(variant="estimated")  # an observer starts from the initial state
    moved = observed.replace(initial_q=observed.initial_q + 0.1)
    assert part_key(diagram_key(observed)) != part_key(diagram_key(moved))


@pytest.mark.parametrize("name, variant", [("hold_fatigue", "aware"),
                                           ("strength_push", "unknown")])
def test_a_loop_pickles_to_a_worker_whole(name, variant):
    loop = _loop(name, variant)
    again = pickle.loads(pickle.dumps(loop))
    assert type(again) is ClosedLoop
    assert part_key(again) == part_key(loop)
    assert again.simulator.accuracy == loop.simulator.accuracy
    assert (again.fatigue, again.strength) != (None, None)


def test_the_loop_holds_what_the_scenario_resolves_to():
    prepared = prepare_run("percentiles_reach", sets=SHORT)
    for name, scenario in prepared.variants:
        loop = prepared.loops[name]
        assert np.array_equal(loop.arm.a, scenario.plant().a)
        assert np.array_equal(loop.desired_q, scenario.desired_q)
        assert loop.duration == scenario.duration
        assert len(loop.disturbances) == len(scenario.disturbances)
    _, _, resolved = load_and_validate("reach_sequence", sets=SHORT)
    reach = closed_loop(resolved[0][1])
    assert reach.desired_times is not None and reach.desired_q.ndim == 2
    assert reach.desired_q.shape == (len(reach.desired_times), reach.arm.num_joints)
    assert reach.desired_targets.shape == (len(reach.desired_times), 3)


@pytest.fixture
def arm_resolutions(monkeypatch):
    """Counts the arm resolutions (``ArmConfig.to_parameters`` calls) from a fresh cache."""
    calls = []
    real = schema.ArmConfig.to_parameters
    monkeypatch.setattr(schema.ArmConfig, "to_parameters",
                        lambda self, base=None: calls.append(self) or real(self, base))
    monkeypatch.setattr(schema, "_RESOLVED_ARMS", type(schema._RESOLVED_ARMS)())
    return calls


def test_a_run_resolves_each_distinct_arm_once(arm_resolutions, tmp_path):
    run_scenario("case1", out=tmp_path / "case1", sets=SHORT, jobs=1, plots=False)
    assert len(arm_resolutions) == 1  # four variants, one arm


def test_a_controller_arm_is_resolved_once_beside_the_plant(arm_resolutions, tmp_path):
    scenario = tmp_path / "mismatch.yaml"
    scenario.write_text("duration: 0.2\ncontroller_arm: {mass: [2.8, 0.6, 0.3]}\n"
                        "variants:\n  - {name: a}\n  - {name: b, overrides: {duration: 0.1}}\n")
    run_scenario(scenario, out=tmp_path / "run", jobs=1, plots=False)
    assert len(arm_resolutions) == 2  # the plant and the controller's arm


def test_variants_of_one_body_share_its_arm(arm_resolutions, tmp_path):
    """hold_fatigue's unaware and aware variants hold one body (they differ in the fatigue
    settings, not the arm), its female_5th another."""
    run_scenario("hold_fatigue", out=tmp_path / "run", sets=SHORT, jobs=1, plots=False)
    assert len(arm_resolutions) == 2


def _arrays(run):
    return {key: value for key, value in run.arrays.items() if key != "solver_status"}


@pytest.mark.parametrize("plant_stops", [None, {"band": [0.1], "stiffness": [300.0]}])
def test_a_controller_arm_restating_the_plant_keeps_the_plants_stops(plant_stops):
    """A controller_arm that only restates a value of the plant's is the plant: its model has
    the plant's joint stops (none, or the plant's own), not the schema's default ones, and the
    closed loop is the one without a controller_arm, to the bit."""
    sets = [*SHORT, ("arm.joint_stops", plant_stops)]
    alone = _loop(sets=sets)
    restated = _loop(sets=[*sets, ("controller_arm.mass", [2.8, 0.6, 0.1])])
    assert restated.model is not None
    assert part_key(restated.model_joint_stops) == part_key(alone.model_joint_stops)
    assert part_key(restated.model_joint_stops) == part_key(restated.joint_stops)
    a, b = simulate_loop(alone), simulate_loop(restated)
    for key, value in _arrays(a).items():
        assert np.array_equal(value, _arrays(b)[key]), key


@pytest.mark.parametrize("key, value", [("strength", {"preset": "frey_law_2012_men"}),
                                        ("fatigue", {})])
def test_a_controller_arm_cannot_have_muscles_of_its_own(key, value):
    from limb_mpc.scenarios.errors import ScenarioError

    with pytest.raises(ScenarioError, match=rf"controller_arm\.{key}: must be null"):
        _loop(sets=[*SHORT, (f"controller_arm.{key}", value)])
