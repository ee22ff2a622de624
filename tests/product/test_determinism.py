"""Specification of reproducibility: a scenario gives the same numbers, bit for bit, however often
it is run and whether its variants run one after the other or in parallel processes. Only
wall-clock measurements may differ: in metrics.json ``wall_time_s``, ``solve_time_ms_median``
and ``solve_time_ms_p95`` (the only timing entries of diagrams.metrics.variant_metrics), in
timeseries.npz the ``solver_status`` column ``SolverStatus.SOLVE_TIME``.

tests/cli/test_cli.py already compares the arrays of a 0.3 s Case 1 run serially and with one
process per variant (``--jobs 3``), and of a rerun from the resolved scenario.yaml. Here:
metrics.json, a run repeated in the same process, and ``--jobs 2``, fewer processes than variants,
so one worker runs two variants in turn; for a 0.5 s Case 1 (the push starts at 0.4 s) and for Case
3 up to the end of its second push (two disturbances, 0.3-1.0 s and 1.3-2.0 s).
"""

import json
import re

import numpy as np
import pytest

from limb_mpc.cli import main
from limb_mpc.diagrams.metrics import variant_metrics
from limb_mpc.systems.control.mpc_status import SolverStatus

pytestmark = pytest.mark.slow

WALL_CLOCK_METRICS = ("wall_time_s", "solve_time_ms_median", "solve_time_ms_p95")
RUNS = {"case1": ["--set", "duration=0.5"], "case3": ["--set", "duration=2.0"]}
HOW = {"serial": 1, "again": 1, "parallel": 2}  # label -> --jobs


@pytest.fixture(scope="module", params=list(RUNS))
def runs(request, tmp_path_factory):
    """The scenario run three times: serially, serially again in the same process, and with
    two worker processes for its three variants. Returns (name, {label: run folder})."""
    name = request.param
    folder = tmp_path_factory.mktemp(name)
    outs = {}
    for label, jobs in HOW.items():
        outs[label] = folder / label
        assert main(["run", name, *RUNS[name], "--jobs", str(jobs),
                     "--out", str(outs[label])]) == 0
    return name, outs


def metrics_text(folder) -> str:
    """metrics.json as written, its wall-clock values replaced by null."""
    text = (folder / "metrics.json").read_text()
    fields = "|".join(WALL_CLOCK_METRICS)
    masked, count = re.subn(rf'("(?:{fields})": )[^,\n}}]+', r"\1null", text)
    variants = json.loads(text)["variants"]
    assert count == len(WALL_CLOCK_METRICS) * len(variants)  # each masked once per variant
    return masked


def load_arrays(folder) -> dict:
    with np.load(folder / "timeseries.npz") as saved:
        return {key: saved[key] for key in saved.files}


def assert_bitwise_identical(first: dict, second: dict) -> None:
    assert list(first) == list(second)
    for key in first:
        a, b = first[key], second[key]
        if key.endswith("/solver_status"):
            a = np.delete(a, SolverStatus.SOLVE_TIME, axis=1)
            b = np.delete(b, SolverStatus.SOLVE_TIME, axis=1)
        assert (a.dtype, a.shape) == (b.dtype, b.shape), key
        assert a.tobytes() == b.tobytes(), f"{key} differs"  # NaN too, bit for bit


def test_the_wall_clock_fields_are_all_the_timing_metrics():
    # Every metric but these is a function of the arrays alone; if one is added that reads the
    # clock, this list (and the masking below) must grow.
    rows = np.array([[1, 0.002, 1.0, np.nan, 0, 1, 0, 0.0], [1, 0.003, 1.0, np.nan, 0, 1, 0, 0.05]])
    arrays = {"t": np.linspace(0, 0.1, 11), "q": np.zeros((11, 3)), "qd": np.zeros(3),
              "tau": np.ones((11, 3)), "tau_lower": -np.ones(3) * 5, "tau_upper": np.ones(3) * 5,
              "solver_status": rows}
    slower = rows.copy()
    slower[:, SolverStatus.SOLVE_TIME] *= 10
    fast = variant_metrics(arrays, wall_time_s=1.0)
    slow = variant_metrics({**arrays, "solver_status": slower}, wall_time_s=9.0)
    assert {key for key in fast if fast[key] != slow[key]} == set(WALL_CLOCK_METRICS)


def test_metrics_json_is_identical_when_run_twice(runs):
    _, outs = runs
    assert metrics_text(outs["serial"]) == metrics_text(outs["again"])


def test_metrics_json_is_identical_run_serially_or_in_parallel(runs):
    _, outs = runs
    assert metrics_text(outs["serial"]) == metrics_text(outs["parallel"])


def test_timeseries_are_bitwise_identical_when_run_twice(runs):
    _, outs = runs
    assert_bitwise_identical(load_arrays(outs["serial"]), load_arrays(outs["again"]))


def test_timeseries_are_bitwise_identical_with_two_workers_for_three_variants(runs):
    _, outs = runs
    assert_bitwise_identical(load_arrays(outs["serial"]), load_arrays(outs["parallel"]))


def test_the_resolved_scenario_yaml_is_identical(runs):
    _, outs = runs
    texts = {label: (out / "scenario.yaml").read_bytes() for label, out in outs.items()}
    assert texts["serial"] == texts["again"] == texts["parallel"]


def test_the_runs_compared_are_not_trivial(runs):
    """The variants differ from one another and every push acts, so that equal files mean
    equal simulations rather than empty ones."""
    name, outs = runs
    metrics = json.loads((outs["serial"] / "metrics.json").read_text())["variants"]
    assert list(metrics) == ["unknown", "measured", "known", "estimated"]
    assert metrics["unknown"]["rms_angle_error"] != metrics["known"]["rms_angle_error"]
    arrays = load_arrays(outs["serial"])
    t, force = arrays["known/t"], arrays["known/force"]
    windows = arrays["known/disturbance_windows"]
    assert len(windows) == (2 if name == "case3" else 1)
    for i, (start, end) in enumerate(windows):
        acting = (t > start) & (t < min(end, t[-1]))
        assert acting.any() and np.all(force[acting, 3 * i + 1] == 4.0)
    for entry in metrics.values():
        assert entry["diverged_at"] is None and entry["solver_failures"] == 0
