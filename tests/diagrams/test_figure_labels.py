"""Figures that say what they show: the hand figures first for a scenario with hand targets,
sweep axes in words with units from the schema's notes, every metric described."""

import numpy as np
import pytest
import yaml
from matplotlib.figure import Figure

from limb_mpc.diagrams import metrics
from limb_mpc.diagrams.plots import key_label, plot_run, plot_sweep
from limb_mpc.diagrams.run_folder import write_run
from limb_mpc.scenarios.reference import field_doc
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.plant.disturbances import Disturbance
from tests.synthetic_runs import arm_data, synthetic_variant


def _targets_run(folder):
    arrays = synthetic_variant(0.05)
    n = arrays["t"].size
    arrays.update(desired_times=np.array([0.0]), desired_postures=np.zeros((1, 3)),
                  desired_targets=np.array([[0.5, 0.1, 0.0]]),
                  hand=np.tile([0.5, 0.2, 0.0], (n, 1)),
                  disturbance_estimate=np.full((n, 3), 0.5),
                  external_torque=np.full((n, 3), 0.6))
    document = {"name": "reach", "arm": arm_data(ArmParameters.upper_limb_50th()),
                "desired": {"target": [0.5, 0.1]}}
    entry = metrics.variant_metrics(arrays, 0.1)
    write_run(folder, {"scenario": "reach", "variants": {"known": entry}}, {"known": arrays},
              yaml.safe_dump(document))
    return entry


@pytest.mark.slow
def test_a_scenario_with_hand_targets_draws_the_hand_error_first(tmp_path):
    _targets_run(tmp_path)
    names = [path.name for path in plot_run(tmp_path)]
    assert names[:2] == ["hand_error.png", "hand_path.png"]
    assert names[2:4] == ["angle_error.png", "torque.png"]


def test_every_metric_a_run_records_is_described_with_its_unit(tmp_path):
    entry = _targets_run(tmp_path)
    recorded = set(entry) | {"diverged_at"}
    assert recorded - set(metrics.METRIC_NOTES) == set()
    assert metrics.metric_label("integral_sq_angle_error") == \
        "integral of the squared angle error (rad² s)"
    assert metrics.metric_label("rms_angle_error_j2") == "RMS joint-angle error, joint 2 (rad)"
    assert metrics.metric_label("no_such_metric") == "no_such_metric"


@pytest.mark.parametrize("path, label", [
    ("disturbances[0].magnitude", "disturbance 1: magnitude (N)"),
    ("disturbances[1].direction_deg", "disturbance 2: direction deg (deg)"),
    ("duration", "duration (s)"),
    ("arm.mass[2]", "arm: mass, link 3 (kg)"),
    ("controller.w3[0]", "controller: w3, joint 1"),
    ("controller.window_steps", "controller: window steps"),
    ("controller.observer.gain", "controller observer: gain (1/s)"),
    ("arm.com[0][1]", "arm.com[0][1]"),  # a list of lists: its path
])
def test_a_swept_key_reads_in_words_with_its_unit(path, label):
    assert key_label(path) == label


def test_the_units_come_from_the_fields_own_documentation():
    assert field_doc(Disturbance, "magnitude")[0] == "N"
    assert key_label("disturbances[0].start").endswith(f"({field_doc(Disturbance, 'start')[0]})")


def test_sweep_figures_label_their_axes_in_words_with_units(tmp_path, monkeypatch):
    drawn = []
    monkeypatch.setattr(Figure, "savefig", lambda figure, path, **_: drawn.append(
        (path.name, [(ax.get_xlabel(), ax.get_ylabel()) for ax in figure.axes],
         figure.get_suptitle())))
    rows = [{"point": f"p{k}", "index": str(k), "variant": "known",
             "disturbances[0].magnitude": str(m), "integral_sq_angle_error": str(0.1 * m),
             "status": "ok", "error": ""} for k, m in enumerate([2.0, 8.0])]
    plot_sweep(tmp_path, rows, ["disturbances[0].magnitude"], ["disturbances[0].magnitude"],
               scenario="case1 sweep")
    (name, labels, title), = drawn
    assert name == "sweep_integral_sq_angle_error.png"
    assert labels == [("disturbance 1: magnitude (N)",
                       "integral of the squared angle error (rad² s)")]
    assert title == "case1 sweep: integral of the squared angle error"
    assert tmp_path.name not in title
