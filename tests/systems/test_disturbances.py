"""Specification of the disturbances: force law, step means, the source system, validation, YAML."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.dynamics import (PointForce, generalized_force, point_at_distance,
                                            point_jacobian)
from limb_mpc.systems.control.mpc import MpcSettings
from limb_mpc.systems.control.mpc_problem import MpcProblem
from limb_mpc.systems.plant.disturbances import (
    Disturbance,
    DisturbanceSource,
    force_magnitude,
    force_vector,
    mean_force_vector,
)

# Module-level helpers and tables below need the thesis limb before any fixture exists.
LIMB = ArmParameters.upper_limb_50th()

ELBOW = 0.29827  # thesis Table 6: the end of link 1


def sampled_forces(d: Disturbance, times: np.ndarray) -> np.ndarray:
    """The force law of systems/plant/disturbances.py written out again, vectorised over times:
    (len(times), 3).

    An oracle for the means that is fast enough for 1e5-point quadratures; it is itself checked
    against force_vector in test_sampled_force_oracle_agrees_with_force_vector.
    """
    active = (d.start <= times) & (times < d.end)
    if d.profile == "constant":
        value = np.full_like(times, d.magnitude)
    else:
        value = d.magnitude * np.sin(2 * np.pi * d.frequency_hz * times + d.phase)
    if d.direction is not None:
        unit = np.array(d.direction) / np.sqrt(np.sum(np.square(d.direction)))
    else:
        phi = np.deg2rad(90.0 if d.direction_deg is None else d.direction_deg)
        unit = np.array([np.cos(phi), np.sin(phi), 0.0])
    return np.where(active, value, 0.0)[:, None] * unit


def quadrature_mean(d: Disturbance, t0: float, t1: float, points: int = 100_001) -> np.ndarray:
    """The independent oracle: trapezoidal mean of the point values on a fine uniform grid."""
    times = np.linspace(t0, t1, points)
    return np.trapezoid(sampled_forces(d, times), times, axis=0) / (t1 - t0)


def case_2(phase: float) -> Disturbance:
    """Thesis Table 6, Case 2, with the given phase."""
    return Disturbance(profile="sinusoidal", magnitude=4.0, frequency_hz=10.0, phase=phase,
                       direction_deg=90.0, link=1, distance=ELBOW, start=0.4, end=4.5,
                       kind="known")


# --- the force law ------------------------------------------------------------------------------

def test_constant_force_switches_on_at_start_and_off_at_end():
    d = Disturbance(magnitude=4.0, start=0.4, end=4.5, distance=ELBOW)
    assert force_magnitude(d, 0.0) == 0.0
    assert force_magnitude(d, math.nextafter(0.4, 0.0)) == 0.0
    assert force_magnitude(d, 0.4) == 4.0
    assert force_magnitude(d, 2.0) == 4.0
    assert force_magnitude(d, math.nextafter(4.5, 0.0)) == 4.0
    assert force_magnitude(d, 4.5) == 0.0
    assert force_magnitude(d, 10.0) == 0.0


def test_empty_window_never_acts():
    d = Disturbance(magnitude=4.0, start=1.0, end=1.0)
    assert force_magnitude(d, 1.0) == 0.0
    np.testing.assert_array_equal(mean_force_vector(d, 0.0, 2.0), np.zeros(3))


def test_sinusoid_takes_its_values_at_known_times():
    d = Disturbance(profile="sinusoidal", magnitude=2.0, frequency_hz=1.0, start=0.0, end=10.0)
    assert force_magnitude(d, 0.25) == pytest.approx(2.0)
    assert force_magnitude(d, 0.5) == pytest.approx(0.0, abs=1e-12)
    assert force_magnitude(d, 0.75) == pytest.approx(-2.0)
    assert force_magnitude(d, 1.0 / 12) == pytest.approx(1.0)  # sin(pi/6) = 1/2
    d.phase = math.pi / 2
    assert force_magnitude(d, 0.0) == pytest.approx(2.0)
    assert force_magnitude(d, 0.5) == pytest.approx(-2.0)
    # The phase refers to simulation time, not to the onset.
    late = Disturbance(profile="sinusoidal", magnitude=2.0, frequency_hz=1.0, start=0.3, end=1.0)
    assert force_magnitude(late, 0.3) == pytest.approx(2.0 * math.sin(2 * math.pi * 0.3))


def test_zero_frequency_sinusoid_is_constant_at_magnitude_sin_phase():
    d = Disturbance(profile="sinusoidal", magnitude=3.0, phase=0.5, start=0.0, end=2.0)
    assert force_magnitude(d, 1.234) == pytest.approx(3.0 * math.sin(0.5))
    np.testing.assert_allclose(mean_force_vector(d, 0.5, 1.5), force_vector(d, 1.0), atol=1e-15)


@pytest.mark.parametrize("direction_deg, unit", [
    (90.0, (0.0, 1.0, 0.0)),
    (0.0, (1.0, 0.0, 0.0)),
    (180.0, (-1.0, 0.0, 0.0)),
    (-90.0, (0.0, -1.0, 0.0)),
    (45.0, (math.sqrt(0.5), math.sqrt(0.5), 0.0)),
])
def test_direction_is_degrees_from_world_x_in_the_plane(direction_deg, unit):
    d = Disturbance(magnitude=4.0, direction_deg=direction_deg, end=1.0)
    force = force_vector(d, 0.5)
    assert force.shape == (3,)
    np.testing.assert_allclose(force, 4.0 * np.array(unit), atol=1e-12)
    assert force[2] == 0.0


def test_negative_sinusoid_half_wave_points_against_the_direction():
    d = Disturbance(profile="sinusoidal", magnitude=4.0, frequency_hz=1.0, end=1.0)
    np.testing.assert_allclose(force_vector(d, 0.75), (0.0, -4.0, 0.0), atol=1e-12)


# --- the step mean ------------------------------------------------------------------------------

@st.composite
def random_disturbances(draw):
    """Constant or sinusoidal pushes with random magnitude, frequency, phase, window and
    direction, an angle in the plane or a 3-D vector of any length."""
    start = draw(st.floats(0.0, 2.0))
    if draw(st.booleans()):
        direction = dict(direction_deg=draw(st.floats(-180.0, 180.0)))
    else:
        vector = draw(st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3).filter(
            lambda v: math.hypot(*v) > 1e-3))
        direction = dict(direction=vector)
    return Disturbance(
        profile=draw(st.sampled_from(["constant", "sinusoidal"])),
        magnitude=draw(st.floats(0.0, 20.0)), frequency_hz=draw(st.floats(0.0, 12.0)),
        phase=draw(st.floats(-math.pi, math.pi)), start=start,
        end=start + draw(st.floats(0.0, 1.5)), **direction)


@settings(max_examples=20, deadline=None)
@given(d=random_disturbances())
def test_sampled_force_oracle_agrees_with_force_vector(d):
    times = np.concatenate([np.linspace(0.0, 4.0, 801), [d.start, d.end]])
    expected = np.array([force_vector(d, t) for t in times])
    np.testing.assert_allclose(sampled_forces(d, times), expected, rtol=0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(d=random_disturbances(), t0=st.floats(0.0, 3.0), width=st.floats(1e-3, 1.5))
def test_mean_force_matches_fine_quadrature(d, t0, width):
    t1 = t0 + width
    # The trapezoid misses at most one grid spacing of force at each window edge.
    tolerance = 3 * d.magnitude / 1e5 + 1e-12
    np.testing.assert_allclose(mean_force_vector(d, t0, t1), quadrature_mean(d, t0, t1),
                               rtol=0, atol=tolerance)


@pytest.mark.parametrize("profile", ["constant", "sinusoidal"])
@pytest.mark.parametrize("t0, t1", [
    (0.2, 0.6),   # straddles the onset
    (0.9, 1.3),   # straddles the end
    (0.1, 1.7),   # covers the whole window
    (0.55, 0.6),  # inside
    (1.2, 1.5),   # after the end
    (0.0, 0.5),   # ends exactly at the onset
])
def test_mean_force_over_steps_straddling_the_window(profile, t0, t1):
    d = Disturbance(profile=profile, magnitude=5.0, frequency_hz=3.0, phase=0.7,
                    direction_deg=30.0, start=0.5, end=1.1)
    np.testing.assert_allclose(mean_force_vector(d, t0, t1), quadrature_mean(d, t0, t1),
                               rtol=0, atol=2e-4)


def test_mean_of_constant_force_is_scaled_by_the_covered_fraction():
    d = Disturbance(magnitude=4.0, start=0.5, end=1.0)
    np.testing.assert_allclose(mean_force_vector(d, 0.45, 0.55), (0.0, 2.0, 0.0), atol=1e-12)


def test_mean_over_an_instant_is_the_point_value():
    d = Disturbance(profile="sinusoidal", magnitude=4.0, frequency_hz=10.0, phase=1.0, end=1.0)
    np.testing.assert_array_equal(mean_force_vector(d, 0.33, 0.33), force_vector(d, 0.33))


def test_mean_over_a_very_short_step_has_no_cancellation_error():
    d = Disturbance(profile="sinusoidal", magnitude=4.0, frequency_hz=10.0, phase=1.0, end=1.0)
    t, h = 0.3, 1e-9
    np.testing.assert_allclose(mean_force_vector(d, t - h, t + h), force_vector(d, t), rtol=1e-12)


def test_mean_rejects_a_reversed_interval():
    with pytest.raises(ValueError, match=r"t1 must be >= t0"):
        mean_force_vector(Disturbance(), 1.0, 0.5)


# --- thesis Case 2: point values vs step means --------------------------------------------------

CASE_2_STEP_STARTS = 0.05 * np.arange(8, 90)  # every step from the onset at 0.4 s to 4.45 s


@pytest.mark.slow
def test_case_2_phase_0_point_values_vanish_while_step_means_alternate():
    d = case_2(phase=0.0)
    point = np.array([force_vector(d, t)[1] for t in CASE_2_STEP_STARTS])
    quadrature = np.array([quadrature_mean(d, t, t + 0.05)[1] for t in CASE_2_STEP_STARTS])
    closed_form = np.array([mean_force_vector(d, t, t + 0.05)[1] for t in CASE_2_STEP_STARTS])
    assert np.max(np.abs(point)) < 1e-9
    # Each 0.05 s step is one whole hump of the 10 Hz sine: +-2M/pi, alternating.
    np.testing.assert_allclose(np.abs(quadrature), 2 * 4.0 / math.pi, rtol=1e-6)
    assert np.all(np.sign(quadrature[:-1]) == -np.sign(quadrature[1:]))
    np.testing.assert_allclose(closed_form, quadrature, atol=1e-6)


def test_case_2_phase_half_pi_point_values_peak_while_step_means_vanish():
    d = case_2(phase=math.pi / 2)
    point = np.array([force_vector(d, t)[1] for t in CASE_2_STEP_STARTS])
    quadrature = np.array([quadrature_mean(d, t, t + 0.05)[1] for t in CASE_2_STEP_STARTS])
    closed_form = np.array([mean_force_vector(d, t, t + 0.05)[1] for t in CASE_2_STEP_STARTS])
    np.testing.assert_allclose(np.abs(point), 4.0, rtol=1e-9)
    assert np.all(np.sign(point[:-1]) == -np.sign(point[1:]))
    # The last step ends on the window's edge at 4.5 s, where the trapezoid errs by up to
    # M h / (2 * 0.05) = 2e-5 N with h = 0.05 / 1e5.
    assert np.max(np.abs(quadrature)) < 5e-5
    assert np.max(np.abs(closed_form)) < 1e-9


@pytest.mark.parametrize("phase", [0.0, 0.4, math.pi / 2, 2.0, -1.0])
def test_case_2_mean_over_a_whole_period_is_zero_for_every_phase(phase):
    d = case_2(phase)
    for t in (0.4, 1.25, 3.0):  # a two-step (0.1 s) controller window
        assert np.max(np.abs(quadrature_mean(d, t, t + 0.1))) < 1e-6
        assert np.max(np.abs(mean_force_vector(d, t, t + 0.1))) < 1e-9


@pytest.mark.parametrize("phase", [0.0, 0.4, math.pi / 2, 2.0])
def test_case_2_point_value_and_step_mean_are_in_quadrature(phase):
    """Point value M sin(pi k + phase), step mean (2M/pi) cos(pi k + phase), as documented."""
    d = case_2(phase)
    for k in range(8, 20):
        t = 0.05 * k
        assert force_vector(d, t)[1] == pytest.approx(4.0 * math.sin(math.pi * k + phase),
                                                      abs=1e-9)
        assert quadrature_mean(d, t, t + 0.05)[1] == pytest.approx(
            8.0 / math.pi * math.cos(math.pi * k + phase), abs=1e-6)


# --- the source system --------------------------------------------------------------------------

def mixed_disturbances() -> list[Disturbance]:
    """Overlapping disturbances of every kind on different links."""
    return [
        Disturbance(magnitude=4.0, direction_deg=90.0, link=1, distance=ELBOW,
                    start=0.4, end=4.5, kind="unknown"),
        Disturbance(profile="sinusoidal", magnitude=2.0, frequency_hz=5.0, phase=0.3,
                    direction_deg=0.0, link=2, distance=0.1, start=0.2, end=1.0, kind="measured"),
        Disturbance(magnitude=3.0, direction_deg=180.0, link=3, distance=0.05,
                    start=0.5, end=0.8, kind="known"),
        Disturbance(magnitude=1.0, direction_deg=45.0, link=3, distance=0.1717,
                    start=0.0, end=0.3, kind="measured"),
        Disturbance(profile="sinusoidal", magnitude=1.5, frequency_hz=2.0, direction_deg=-90.0,
                    link=2, distance=0.2, start=0.6, end=2.0, kind="known"),
    ]


def expected_force(index: int, t: float) -> np.ndarray:
    """The forces of mixed_disturbances() written out by hand."""
    r = math.sqrt(0.5)
    if index == 0:
        return np.array([0.0, 4.0, 0.0]) if 0.4 <= t < 4.5 else np.zeros(3)
    if index == 1:
        f = 2.0 * math.sin(2 * math.pi * 5.0 * t + 0.3) if 0.2 <= t < 1.0 else 0.0
        return np.array([f, 0.0, 0.0])
    if index == 2:
        return np.array([-3.0, 0.0, 0.0]) if 0.5 <= t < 0.8 else np.zeros(3)
    if index == 3:
        return np.array([r, r, 0.0]) if 0.0 <= t < 0.3 else np.zeros(3)
    f = 1.5 * math.sin(2 * math.pi * 2.0 * t) if 0.6 <= t < 2.0 else 0.0
    return np.array([0.0, -f, 0.0])


EXPECTED_POINTS = [(1, ELBOW), (2, 0.1), (3, 0.05), (3, 0.1717), (2, 0.2)]  # (link, distance)


def expected_point(index: int) -> tuple[int, tuple[float, float, float]]:
    """Disturbance ``index``'s link and point in that link's DH frame, (s - a_link, 0, 0)."""
    link, s = EXPECTED_POINTS[index]
    return link, (s - LIMB.a[link - 1], 0.0, 0.0)

SAMPLE_TIMES = [0.0, 0.25, 0.45, 0.55, 0.7, 0.9, 1.5, 3.0, 4.5, 6.0]


@pytest.fixture
def source(limb) -> DisturbanceSource:
    return DisturbanceSource(mixed_disturbances(), limb)


def test_source_ports_are_named_and_sized(source):
    assert source.num_input_ports() == 0
    assert source.GetOutputPort("measured_disturbance").size() == 6
    assert source.GetOutputPort("forces").size() == 15
    assert source.GetOutputPort("applied_force") is not None
    assert source.num_continuous_states() == 0
    assert source.num_discrete_state_groups() == 0
    assert source.num_abstract_states() == 0


@pytest.mark.parametrize("t", SAMPLE_TIMES)
def test_forces_port_stacks_every_disturbance_in_order(source, t):
    context = source.CreateDefaultContext()
    context.SetTime(t)
    expected = np.concatenate([expected_force(i, t) for i in range(5)])
    np.testing.assert_allclose(source.GetOutputPort("forces").Eval(context), expected,
                               atol=1e-12)


@pytest.mark.parametrize("t", SAMPLE_TIMES)
def test_measured_disturbance_port_stacks_the_measured_ones_in_order(source, t):
    context = source.CreateDefaultContext()
    context.SetTime(t)
    expected = np.concatenate([expected_force(1, t), expected_force(3, t)])
    np.testing.assert_allclose(source.GetOutputPort("measured_disturbance").Eval(context),
                               expected, atol=1e-12)


@pytest.mark.parametrize("t", SAMPLE_TIMES)
def test_applied_force_lists_the_active_disturbances_of_every_kind(source, t):
    context = source.CreateDefaultContext()
    context.SetTime(t)
    applied = source.GetOutputPort("applied_force").Eval(context)
    windows = [(0.4, 4.5), (0.2, 1.0), (0.5, 0.8), (0.0, 0.3), (0.6, 2.0)]
    active = [i for i, (start, end) in enumerate(windows) if start <= t < end]
    assert isinstance(applied, list)
    assert all(isinstance(p, PointForce) for p in applied)
    assert [(p.link, p.point) for p in applied] == [expected_point(i) for i in active]
    for p, i in zip(applied, active):
        assert isinstance(p.force, tuple) and len(p.force) == 3
        np.testing.assert_allclose(p.force, expected_force(i, t), atol=1e-12)


def test_applied_force_follows_time_back_and_forth_on_one_context(source):
    # The source reuses its last list while only constant pushes are active: stepping one
    # context through the windows in both directions must still give each time's forces.
    context = source.CreateDefaultContext()
    windows = [(0.4, 4.5), (0.2, 1.0), (0.5, 0.8), (0.0, 0.3), (0.6, 2.0)]
    for t in SAMPLE_TIMES + SAMPLE_TIMES[::-1] + [0.45, 0.46, 2.5, 2.6, 0.45, 6.0, 0.0]:
        context.SetTime(t)
        applied = source.GetOutputPort("applied_force").Eval(context)
        active = [i for i, (start, end) in enumerate(windows) if start <= t < end]
        assert [(p.link, p.point) for p in applied] == [expected_point(i) for i in active]
        for p, i in zip(applied, active):
            np.testing.assert_allclose(p.force, expected_force(i, t), atol=1e-12)


def test_applied_forces_is_what_the_applied_force_port_gives_back_and_forth(source):
    """The arm of build_diagram calls applied_forces(t) at every stage instead of the port:
    the same list at each time, whatever the order the times come in (the source keeps a list
    of constant pushes for the interval it holds for)."""
    times = SAMPLE_TIMES + SAMPLE_TIMES[::-1] + [0.1, 0.2, 0.1999999, 2.0, 1.9999999, 2.5,
                                                 4.4999999, 4.5, 0.0, 3.0, 6.0, 0.3, 0.2999]
    for t in times:
        context = source.CreateDefaultContext()
        context.SetTime(t)
        port = source.GetOutputPort("applied_force").Eval(context)
        direct = source.applied_forces(t)
        active = [i for i, (start, end) in enumerate(
            [(0.4, 4.5), (0.2, 1.0), (0.5, 0.8), (0.0, 0.3), (0.6, 2.0)]) if start <= t < end]
        assert [(p.link, p.point) for p in direct] == [expected_point(i) for i in active]
        assert [(p.link, p.point, p.force) for p in direct] == [
            (p.link, p.point, p.force) for p in port]
        for p, i in zip(direct, active):
            np.testing.assert_allclose(p.force, expected_force(i, t), atol=1e-12)


def test_constant_pushes_change_exactly_at_their_window_edges(limb):
    """Two constant pushes, [0.4, 1.0) and [0.7, 4.5): just before, at and after each edge, in
    both directions, the list holds exactly the pushes whose window contains t."""
    windows = [(0.4, 1.0), (0.7, 4.5)]
    source = DisturbanceSource([Disturbance(magnitude=1.0 + i, link=1, distance=0.1,
                                            start=start, end=end)
                                for i, (start, end) in enumerate(windows)], limb)
    edges = [0.4, 0.7, 1.0, 4.5]
    times = [t + d for t in edges for d in (-1e-12, 0.0, 1e-12)] + [-1.0, 0.55, 2.0, 9.0]
    for t in times + times[::-1]:
        magnitudes = [p.force[1] for p in source.applied_forces(t)]
        assert magnitudes == pytest.approx([1.0 + i for i, (start, end) in enumerate(windows)
                                            if start <= t < end], abs=1e-12), t
        context = source.CreateDefaultContext()
        context.SetTime(t)
        stacked = source.GetOutputPort("forces").Eval(context)
        assert stacked[[1, 4]] == pytest.approx(
            [1.0 + i if start <= t < end else 0.0 for i, (start, end) in enumerate(windows)],
            abs=1e-12), t


def test_forces_port_follows_time_back_and_forth_on_one_context(source):
    context = source.CreateDefaultContext()
    for t in SAMPLE_TIMES + SAMPLE_TIMES[::-1] + [2.5, 2.6, 0.1, 0.45, 4.4, 0.05, 6.0, 0.0]:
        context.SetTime(t)
        expected = np.concatenate([expected_force(i, t) for i in range(5)])
        np.testing.assert_allclose(source.GetOutputPort("forces").Eval(context), expected,
                                   atol=1e-12)


def test_applied_force_drives_the_arm_as_the_sum_of_jacobian_transposed_forces(source, limb, q0):
    context = source.CreateDefaultContext()
    context.SetTime(0.7)  # disturbances 0, 1, 2 and 4 act
    q = q0
    applied = source.GetOutputPort("applied_force").Eval(context)
    expected = sum(point_jacobian(LIMB, q, link, point_at_distance(LIMB, link, s)).T
                   @ expected_force(i, 0.7)
                   for i, (link, s) in enumerate(EXPECTED_POINTS) if i != 3)
    np.testing.assert_allclose(generalized_force(limb, q, applied), expected, atol=1e-12)


def test_applied_force_connects_to_an_abstract_list_input(limb):
    class ForceSink(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareAbstractInputPort("applied_force", AbstractValue.Make([]))

    builder = DiagramBuilder()
    disturbance_source = builder.AddSystem(DisturbanceSource(mixed_disturbances(), limb))
    sink = builder.AddSystem(ForceSink())
    builder.Connect(disturbance_source.GetOutputPort("applied_force"), sink.get_input_port(0))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    context.SetTime(0.45)
    received = sink.get_input_port(0).Eval(sink.GetMyContextFromRoot(context))
    assert [(p.link, p.point) for p in received] == [expected_point(0), expected_point(1)]


def test_source_without_measured_disturbances_has_an_empty_measured_port(limb):
    source = DisturbanceSource([Disturbance(magnitude=1.0, end=1.0, kind="known")], limb)
    context = source.CreateDefaultContext()
    assert source.GetOutputPort("measured_disturbance").size() == 0
    assert source.GetOutputPort("measured_disturbance").Eval(context).shape == (0,)
    assert source.GetOutputPort("forces").size() == 3


def test_source_without_disturbances_outputs_nothing(limb):
    source = DisturbanceSource([], limb)
    context = source.CreateDefaultContext()
    assert source.GetOutputPort("forces").Eval(context).shape == (0,)
    assert source.GetOutputPort("measured_disturbance").Eval(context).shape == (0,)
    assert source.GetOutputPort("applied_force").Eval(context) == []
    assert source.known_disturbances == []


def test_source_lists_its_measured_and_known_disturbances_in_order(source):
    assert [(d.link, d.distance) for d in source.measured_disturbances] == [
        EXPECTED_POINTS[1], EXPECTED_POINTS[3]]
    assert [(d.link, d.distance) for d in source.known_disturbances] == [
        EXPECTED_POINTS[2], EXPECTED_POINTS[4]]
    assert all(d.kind == "measured" for d in source.measured_disturbances)
    assert all(d.kind == "known" for d in source.known_disturbances)


def test_source_is_not_changed_by_editing_the_scenario_afterwards(limb):
    disturbances = mixed_disturbances()
    source = DisturbanceSource(disturbances, limb)
    disturbances[0].magnitude = 100.0
    disturbances[0].link = 7
    context = source.CreateDefaultContext()
    context.SetTime(1.0)
    np.testing.assert_allclose(source.GetOutputPort("forces").Eval(context)[:3], (0, 4.0, 0),
                               atol=1e-12)


def test_controller_previews_known_forces_as_point_values_or_step_means(source):
    # The known disturbances reach the controller as themselves, and its modelled_forces is the
    # one preview (here of disturbances 2 and 4), step y covering [t + y dt, t + (y + 1) dt].
    known = source.known_disturbances
    controllers = {sampling: MpcProblem(
        LIMB, MpcSettings(window_steps=1, known_force_sampling=sampling), known=known)
        for sampling in ("mean", "point")}
    for controller in controllers.values():
        assert [(d.link, d.distance) for d in controller.known] == [
            EXPECTED_POINTS[2], EXPECTED_POINTS[4]]
        assert [(d.link, tuple(d.local_point(LIMB))) for d in controller.known] == [
            expected_point(2), expected_point(4)]

    def preview(sampling, t):
        forces = controllers[sampling].modelled_forces(t, np.zeros(0))
        assert forces.shape == (2, 1, 3)
        return forces[:, 0]

    # Step [0.45, 0.5): before disturbance 2's onset at 0.5 and disturbance 4's at 0.6.
    for sampling in ("mean", "point"):
        np.testing.assert_array_equal(preview(sampling, 0.45), np.zeros((2, 3)))
    # Step [0.475, 0.525): the point value at its start is zero, the mean sees half a step of -3 N.
    np.testing.assert_allclose(preview("point", 0.475)[0], (0.0, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(preview("mean", 0.475)[0], (-1.5, 0.0, 0.0), atol=1e-12)
    # Inside the sinusoid's window both follow the true schedule.
    sinusoid = known[1]
    np.testing.assert_allclose(preview("point", 1.0)[1], force_vector(sinusoid, 1.0), atol=1e-12)
    np.testing.assert_allclose(preview("mean", 1.0)[1], quadrature_mean(sinusoid, 1.0, 1.05),
                               atol=1e-6)


# --- validation ---------------------------------------------------------------------------------

def valid(**changes) -> Disturbance:
    fields = dict(profile="sinusoidal", magnitude=4.0, frequency_hz=10.0, phase=0.0,
                  direction_deg=90.0, link=1, distance=ELBOW, start=0.4, end=4.5, kind="known")
    fields.update(changes)
    return Disturbance(**fields)


def test_thesis_case_2_disturbance_is_valid_with_the_point_at_the_elbow(limb):
    valid().validate(limb)
    valid(link=3, distance=0.1717, start=0.0, end=0.0, magnitude=0.0).validate(limb)


NON_FINITE = [float("nan"), float("inf"), float("-inf")]


@pytest.mark.parametrize("field", ["magnitude", "frequency_hz", "phase", "direction_deg",
                                   "distance", "start", "end"])
@pytest.mark.parametrize("value", NON_FINITE, ids=["nan", "inf", "-inf"])
def test_validation_rejects_non_finite_numbers(field, value, limb):
    with pytest.raises(ValueError, match=re.escape(
            f"disturbances[2].{field}: must be a finite number, got {value!r}")):
        valid(**{field: value}).validate(limb, where="disturbances[2]")


@pytest.mark.parametrize("changes, message", [
    (dict(magnitude=-1.0), "disturbance.magnitude: must be >= 0 N, got -1.0"),
    (dict(frequency_hz=-0.5), "disturbance.frequency_hz: must be >= 0 Hz, got -0.5"),
    (dict(link=0), "disturbance.link: must be 1..3, got 0"),
    (dict(link=4), "disturbance.link: must be 1..3, got 4"),
    (dict(link=1.0), "disturbance.link: must be 1..3, got 1.0"),
    (dict(link=True), "disturbance.link: must be 1..3, got True"),
    (dict(distance=-0.01), "disturbance.distance: must be 0..0.29827 m (|a_1|, the DH length "
                           "of link 1), got -0.01"),
    (dict(distance=0.3), "disturbance.distance: must be 0..0.29827 m (|a_1|, the DH length "
                         "of link 1), got 0.3"),
    (dict(link=3, distance=0.2), "disturbance.distance: must be 0..0.1717 m (|a_3|, the DH "
                                 "length of link 3), got 0.2"),
    (dict(start=-0.1), "disturbance.start: must be >= 0 s, got -0.1"),
    (dict(start=1.0, end=0.5), "disturbance.end: must be >= start = 1.0 s, got 0.5"),
    (dict(magnitude="4"), "disturbance.magnitude: must be a finite number, got '4'"),
])
def test_validation_names_the_field_its_range_and_the_value(changes, message, limb):
    with pytest.raises(ValueError, match=re.escape(message)):
        valid(**changes).validate(limb)


def test_distance_is_checked_against_the_given_arm():
    spatial = ArmParameters.spatial_arm_7dof()
    valid(link=7, distance=0.1717).validate(spatial)
    with pytest.raises(ValueError, match=re.escape("disturbance.link: must be 1..7, got 8")):
        valid(link=8, distance=0.0).validate(spatial)
    with pytest.raises(ValueError, match=re.escape("disturbance.distance: must be 0..0.0 m")):
        valid(link=3, distance=0.1).validate(spatial)


@pytest.mark.parametrize("field, value, allowed", [
    ("profile", "square", "'constant', 'sinusoidal'"),
    ("profile", "Constant", "'constant', 'sinusoidal'"),
    ("kind", "guessed", "'unknown', 'measured', 'known'"),
])
def test_unknown_profile_or_kind_is_rejected_at_once(field, value, allowed):
    message = re.escape(f"{field}: must be one of {allowed}, got {value!r}")
    with pytest.raises(ValueError, match=message):
        Disturbance(**{field: value})
    d = Disturbance()
    with pytest.raises(ValueError, match=message):
        setattr(d, field, value)


@pytest.mark.parametrize("field", ["profile", "kind"])
def test_validation_also_rejects_a_profile_or_kind_forced_past_assignment(field, limb):
    d = valid()
    object.__setattr__(d, field, "bogus")
    with pytest.raises(ValueError, match=re.escape(f"disturbance.{field}: must be one of")):
        d.validate(limb)


def test_source_names_the_bad_disturbance_by_its_index(limb):
    with pytest.raises(ValueError, match=re.escape("disturbances[1].link: must be 1..3, got 4")):
        DisturbanceSource([valid(), valid(link=4)], limb)
    with pytest.raises(ValueError, match=re.escape("disturbances[0].end: must be >= start")):
        DisturbanceSource([valid(end=0.1)], limb)


# --- YAML ---------------------------------------------------------------------------------------

def test_disturbance_loads_from_yaml(limb):
    d = yaml_load_typed(schema=Disturbance, data="""
        profile: sinusoidal
        magnitude: 4
        frequency_hz: 10
        phase: 1.5707963267948966
        direction_deg: 90
        link: 1
        distance: 0.29827
        start: 0.4
        end: 4.5
        kind: measured
    """)
    assert d == Disturbance(profile="sinusoidal", magnitude=4.0, frequency_hz=10.0,
                            phase=math.pi / 2, direction_deg=90.0, link=1, distance=ELBOW,
                            start=0.4, end=4.5, kind="measured")
    assert isinstance(d.magnitude, float) and isinstance(d.link, int)
    d.validate(limb)


def test_yaml_overrides_only_what_it_names():
    d = yaml_load_typed(schema=Disturbance, data="magnitude: 17\nend: 0.2")
    assert d == Disturbance(magnitude=17.0, end=0.2)


def test_yaml_rejects_an_unknown_key():
    with pytest.raises(RuntimeError, match=r"magnitud"):
        yaml_load_typed(schema=Disturbance, data="magnitud: 4")


def test_yaml_rejects_an_unknown_profile_at_load_time():
    with pytest.raises(ValueError, match=re.escape("profile: must be one of 'constant', "
                                                   "'sinusoidal', got 'sinusiodal'")):
        yaml_load_typed(schema=Disturbance, data="profile: sinusiodal")
    with pytest.raises(ValueError, match=re.escape("kind: must be one of")):
        yaml_load_typed(schema=Disturbance, data="kind: preview")


# --- anywhere on a spatial arm: point and a 3-D direction ---------------------------------------

SPATIAL = ArmParameters.spatial_arm_7dof()
FOREARM = 5  # the 7-joint arm's forearm: from the elbow (frame 4) to the wrist (frame 5)
MID_FOREARM = [0.0, -0.5 * 0.247374, 0.0]  # in DH frame 5; the forearm length is d_5


@pytest.mark.parametrize("direction_deg", [90.0, 0.0, -135.0, 33.3])
def test_direction_vector_in_the_plane_gives_the_forces_of_direction_deg(direction_deg):
    phi = math.radians(direction_deg)
    for profile in ("constant", "sinusoidal"):
        by_angle = Disturbance(profile=profile, magnitude=4.0, frequency_hz=3.0,
                               direction_deg=direction_deg, start=0.1, end=1.0)
        # Any length: the direction is normalised.
        by_vector = dataclasses.replace(by_angle, direction_deg=None,
                                        direction=[2.5 * math.cos(phi), 2.5 * math.sin(phi), 0])
        for t in (0.0, 0.3, 0.77):
            np.testing.assert_allclose(force_vector(by_vector, t), force_vector(by_angle, t),
                                       rtol=0, atol=1e-14)
        np.testing.assert_allclose(mean_force_vector(by_vector, 0.25, 0.3),
                                   mean_force_vector(by_angle, 0.25, 0.3), rtol=0, atol=1e-14)


def test_a_3d_direction_is_normalised():
    d = Disturbance(magnitude=6.0, direction=[1.0, -2.0, 2.0], end=1.0)
    np.testing.assert_allclose(d.unit_direction(), [1 / 3, -2 / 3, 2 / 3], rtol=0, atol=1e-15)
    np.testing.assert_allclose(force_vector(d, 0.5), [2.0, -4.0, 4.0], rtol=0, atol=1e-14)
    assert np.linalg.norm(force_vector(d, 0.5)) == pytest.approx(6.0, rel=1e-15)


def test_neither_direction_nor_point_given_means_straight_up_at_the_proximal_joint():
    d = Disturbance(magnitude=1.0, link=2, end=1.0)
    np.testing.assert_allclose(d.unit_direction(), [0.0, 1.0, 0.0], rtol=0, atol=1e-16)
    np.testing.assert_array_equal(d.local_point(LIMB), [-LIMB.a[1], 0.0, 0.0])


def test_distance_and_point_on_the_dh_x_axis_are_the_same_push():
    by_distance = valid(link=2, distance=0.2)
    by_point = valid(link=2, distance=None, point=[0.2 - LIMB.a[1], 0.0, 0.0])
    by_point.validate(LIMB)
    np.testing.assert_array_equal(by_point.local_point(LIMB), by_distance.local_point(LIMB))
    source = DisturbanceSource([by_distance, by_point], LIMB)
    context = source.CreateDefaultContext()
    context.SetTime(1.0)
    first, second = source.GetOutputPort("applied_force").Eval(context)
    assert first == second


def test_a_point_on_the_spatial_arms_forearm_is_valid_and_applied_there():
    d = valid(link=FOREARM, distance=None, point=MID_FOREARM, direction_deg=None,
              direction=[0.0, 0.0, 1.0])
    d.validate(SPATIAL)
    source = DisturbanceSource([d], SPATIAL)
    context = source.CreateDefaultContext()
    context.SetTime(0.425)  # the sinusoid's peak: 4 N sin(2 pi 10 0.425) = 4 N
    (applied,) = source.GetOutputPort("applied_force").Eval(context)
    assert applied.link == FOREARM and applied.point == tuple(MID_FOREARM)
    np.testing.assert_allclose(applied.force, (0.0, 0.0, 4.0), atol=1e-12)


def test_link_segment_runs_from_the_proximal_frames_origin_to_the_links_own():
    from limb_mpc.systems.body.dynamics import link_poses
    from limb_mpc.systems.plant.disturbances import link_segment

    np.testing.assert_allclose(link_segment(LIMB, 2)[0], [-LIMB.a[1], 0.0, 0.0], atol=1e-15)
    start, end = link_segment(SPATIAL, FOREARM)
    np.testing.assert_allclose(start, [0.0, -0.247374, 0.0], atol=1e-15)  # the elbow
    np.testing.assert_array_equal(end, np.zeros(3))
    # Whatever the posture, the start is where frame link-1's origin is.
    q = np.random.default_rng(5).uniform(SPATIAL.q_lower, SPATIAL.q_upper)
    poses = link_poses(SPATIAL, q)
    for link in range(2, SPATIAL.num_joints + 1):
        start, _ = link_segment(SPATIAL, link)
        np.testing.assert_allclose(poses[link - 1] @ np.append(start, 1.0),
                                   poses[link - 2][:, 3], atol=1e-14)


@pytest.mark.parametrize("changes, message", [
    (dict(direction=[0.0, 1.0, 0.0]),
     "disturbance.direction: give direction or direction_deg, not both (set the other to "
     "null), got direction = [0.0, 1.0, 0.0] and direction_deg = 90.0"),
    (dict(point=[0.0, 0.0, 0.0]),
     "disturbance.point: give point or distance, not both (set the other to null), got "
     "point = [0.0, 0.0, 0.0] and distance = 0.29827"),
    (dict(direction_deg=None, direction=[0.0, 0.0, 0.0]),
     "disturbance.direction: must be 3 finite numbers [x, y, z], not all zero (a world-frame "
     "direction), got [0.0, 0.0, 0.0]"),
    (dict(direction_deg=None, direction=[1.0, 0.0]),
     "disturbance.direction: must be 3 finite numbers [x, y, z], not all zero"),
    (dict(direction_deg=None, direction=[1.0, float("nan"), 0.0]),
     "disturbance.direction: must be 3 finite numbers [x, y, z], not all zero"),
    (dict(direction_deg=None, direction=[1.0, "up", 0.0]),
     "disturbance.direction: must be 3 finite numbers [x, y, z], not all zero"),
    (dict(distance=None, point=[0.0, 0.0]),
     "disturbance.point: must be 3 finite numbers [x, y, z] (m, in DH frame 1), got [0.0, 0.0]"),
    (dict(distance=None, point=[0.0, float("inf"), 0.0]),
     "disturbance.point: must be 3 finite numbers [x, y, z] (m, in DH frame 1)"),
])
def test_direction_and_point_are_checked_and_exclusive(changes, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        valid(**changes).validate(LIMB)


def test_a_point_beyond_the_link_is_refused_with_the_links_extent():
    # 0.06 m past the elbow along the humerus's line: just outside LINK_RADIUS = 0.06 m.
    beyond = valid(link=1, distance=None, point=[0.0605, 0.0, 0.0])
    with pytest.raises(ValueError, match=re.escape(
            "disturbance.point: must lie within 0.06 m of link 1's segment, from frame 0's "
            "origin [-0.29827, 0, 0] to frame 1's origin [0, 0, 0] (m, in DH frame 1), got "
            "[0.0605, 0.0, 0.0], 0.0605 m from it")):
        beyond.validate(LIMB)
    valid(link=1, distance=None, point=[0.0595, 0.0, 0.0]).validate(LIMB)
    valid(link=1, distance=None, point=[-0.15, 0.04, -0.04]).validate(LIMB)  # on the skin
    # On the forearm of the spatial arm: a point a whole forearm out along y_5 is refused.
    with pytest.raises(ValueError, match=re.escape(
            "disturbances[0].point: must lie within 0.06 m of link 5's segment, from frame 4's "
            "origin [0, -0.247374, 0] to frame 5's origin [0, 0, 0]")):
        valid(link=FOREARM, distance=None, point=[0.0, 0.247374, 0.0]).validate(
            SPATIAL, where="disturbances[0]")


def test_distance_on_a_link_whose_length_is_in_d_points_to_point():
    with pytest.raises(ValueError, match=re.escape(
            "disturbance.distance: must be 0..0.0 m (|a_5|, the DH length of link 5), got 0.1 "
            "(a link whose length is in d takes its push as point)")):
        valid(link=FOREARM, distance=0.1).validate(SPATIAL)


def test_point_and_direction_load_from_yaml():
    d = yaml_load_typed(schema=Disturbance, data="""
        magnitude: 10
        direction: [0, 0.6, 0.8]
        link: 5
        point: [0.0, -0.12, 0.0]
        end: 2
    """)
    assert d.direction == [0.0, 0.6, 0.8] and d.point == [0.0, -0.12, 0.0]
    assert d.direction_deg is None and d.distance is None
    d.validate(SPATIAL)
    np.testing.assert_allclose(force_vector(d, 1.0), (0.0, 6.0, 8.0), atol=1e-14)


def test_the_arm_given_pushes_as_a_function_of_time_moves_as_multibody_plant_does():
    """Pushes handed to the plant as a function of time (build_diagram's route) act at the
    times that function gives them, on top of the applied_force port's, on a link with a
    compiled Jacobian and on one without: MultibodyPlant's forward dynamics under the same
    torque and the pushes acting at each time."""
    from limb_mpc.systems.body.multibody_reference import PlantOracle
    from limb_mpc.systems.codegen import kernels
    from limb_mpc.systems.plant.arm_system import RecursiveLagrangianArm

    params = ArmParameters.spatial_arm_7dof()
    on_port = PointForce(5, (0.0, -0.12, 0.01), (1.0, 8.0, 6.0))
    timed = [PointForce(5, (0.0, -0.05, 0.0), (-3.0, 0.0, 2.0)),
             PointForce(3, (0.0, 0.0, 0.02), (0.0, 0.0, -5.0))]  # no kernel there: numpy

    def pushes(t):
        return timed if 0.2 <= t < 0.5 else []

    reference = PlantOracle(params)
    rng = np.random.default_rng(16)
    q, v = rng.uniform(params.q_lower, params.q_upper), rng.normal(0.0, 2.0, 7)
    tau = np.linspace(-2.0, 2.0, 7)
    compiled = kernels.compile_for(params, [(5, on_port.point), (5, timed[0].point)],
                                   backend="compiled")
    assert 3 not in compiled.point_jacobians
    arm = RecursiveLagrangianArm(params, np.concatenate([q, v]), compiled, pushes=pushes)
    derivatives = arm.AllocateTimeDerivatives()
    for with_port in (False, True):
        context = arm.CreateDefaultContext()
        arm.actuation_port.FixValue(context, tau)
        if with_port:
            arm.applied_force_port.FixValue(context, AbstractValue.Make([on_port]))
        for t in (0.1, 0.3, 0.5):
            context.SetTime(t)
            arm.CalcTimeDerivatives(context, derivatives)
            vdot = derivatives.CopyToVector()[7:]
            acting = ([on_port] if with_port else []) + list(pushes(t))
            expected = reference.forward_dynamics(q, v,
                                                  tau + reference.generalized_force(q, acting))
            assert np.max(np.abs(vdot - expected)) < 1e-9 * (1.0 + np.max(np.abs(expected)))
