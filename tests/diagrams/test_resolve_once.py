"""A run reads and resolves its scenario once, in the main process: each variant is resolved,
validated and its hand targets' postures predicted there, and a worker simulates the typed
variant it is handed without reading, checking or predicting anything again.

Resolutions are counted as the calls of Drake's ``yaml_load_typed`` by the loader, posture solves
as the calls of ``predict_posture`` by the target resolver: in this process by patching them, in
the pool's spawned workers by a ``sitecustomize`` module that patches them the same way at
start-up (a worker's counts go to files named by its process id).
"""

import os
import sys
from pathlib import Path

import pytest

import limb_mpc.scenarios.loading as loading
import limb_mpc.scenarios.targets as targets
from limb_mpc.cli import main

pytestmark = pytest.mark.slow

SHORT = ["--set", "duration=0.2"]

_COUNTING = '''
import os

from pathlib import Path

folder = os.environ.get("LIMB_MPC_TEST_COUNTS")
if folder:
    import limb_mpc.scenarios.loading as loading
    import limb_mpc.scenarios.targets as targets

    def counted(module, name, tally):
        original = getattr(module, name)

        def wrapper(*args, **kwargs):
            with open(Path(folder) / f"{tally}.{os.getpid()}", "a") as stream:
                stream.write("1\\n")
            return original(*args, **kwargs)

        setattr(module, name, wrapper)

    counted(loading, "yaml_load_typed", "resolutions")
    counted(targets, "predict_posture", "posture_solves")
'''


def _tally(folder: Path, name: str, pids) -> int:
    return sum(len(path.read_text().splitlines()) for path in folder.glob(f"{name}.*")
               if int(path.suffix[1:]) in pids)


@pytest.fixture
def counts(tmp_path, monkeypatch):
    """Run a command and return ``{(tally, "main" | "workers"): count}``."""
    folder = tmp_path / "counts"
    folder.mkdir()
    (tmp_path / "site").mkdir()
    (tmp_path / "site" / "sitecustomize.py").write_text(_COUNTING)
    monkeypatch.setenv("LIMB_MPC_TEST_COUNTS", str(folder))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [str(tmp_path / "site"), *filter(None, [os.environ.get("PYTHONPATH")])]))
    monkeypatch.setattr(targets, "_CACHE", {})  # every posture of this run is solved anew
    tallies = {"resolutions": 0, "posture_solves": 0}
    for module, name, tally in ((loading, "yaml_load_typed", "resolutions"),
                                (targets, "predict_posture", "posture_solves")):
        original = getattr(module, name)

        def wrapper(*args, _original=original, _tally=tally, **kwargs):
            tallies[_tally] += 1
            return _original(*args, **kwargs)

        monkeypatch.setattr(module, name, wrapper)

    def run(*argv) -> dict:
        assert main([str(a) for a in argv]) == 0
        workers = {int(p.suffix[1:]) for p in folder.iterdir()} - {os.getpid()}
        return {**{(name, "main"): count for name, count in tallies.items()},
                **{(name, "workers"): _tally(folder, name, workers) for name in tallies}}

    return run


def test_the_counting_sees_a_worker_that_resolves(counts, tmp_path):
    # The counter itself: a spawned process that loads a scenario is counted.
    import subprocess

    folder = Path(os.environ["LIMB_MPC_TEST_COUNTS"])
    subprocess.run([sys.executable, "-c", "from limb_mpc.scenarios.loading import "
                    "load_and_validate; load_and_validate('case1', ['known'])"], check=True)
    assert sum(len(p.read_text().splitlines()) for p in folder.glob("resolutions.*")) == 2


@pytest.mark.parametrize("jobs", [1, 2])
def test_case1_resolves_its_base_and_each_variant_once_in_the_main_process(counts, tmp_path,
                                                                             jobs):
    tallies = counts("run", "case1", *SHORT, "--jobs", jobs, "--out", tmp_path / "out")
    # The base (the resolved scenario.yaml's) and the four variants, each once.
    assert tallies[("resolutions", "main")] == 1 + 4
    assert tallies[("resolutions", "workers")] == 0


def test_a_reaching_task_predicts_each_posture_once_in_the_main_process(counts, tmp_path):
    tallies = counts("run", "reach_sequence", *SHORT, "--jobs", 2, "--out", tmp_path / "out")
    assert tallies[("resolutions", "main")] == 1 + 2  # the base and its two variants
    # Three hand targets, shared by both variants: three solves, none in a worker.
    assert tallies[("posture_solves", "main")] == 3
    assert tallies[("resolutions", "workers")] == 0
    assert tallies[("posture_solves", "workers")] == 0


def test_a_sweep_resolves_each_point_once_in_the_main_process(counts, tmp_path):
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text("base: case1\ngrid:\n  duration: [0.2, 0.25]\nvariants: [known]\n")
    tallies = counts("sweep", sweep, "--jobs", 2, "--out", tmp_path / "out")
    assert tallies[("resolutions", "main")] == 2  # per point its variant; it needs no base
    assert tallies[("resolutions", "workers")] == 0


def test_a_sweep_of_one_varied_key_beside_fixed_ones_resolves_no_point_after_its_check(
        counts, tmp_path):
    # The check of each magnitude is the point itself (the duration is every point's): it is
    # kept for the point, not resolved again as the point is dispatched.
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text("base: case1\ngrid:\n  disturbances[0].magnitude: [2.0, 8.0]\n"
                     "  duration: [0.2]\nvariants: [known]\n")
    tallies = counts("sweep", sweep, "--jobs", 2, "--out", tmp_path / "out")
    # Three checks (each magnitude, the duration), each of the variant; no more.
    assert tallies[("resolutions", "main")] == 3
    assert tallies[("resolutions", "workers")] == 0


@pytest.mark.dask
def test_a_sweep_on_dask_resolves_nothing_in_its_workers_nor_their_batches(counts, tmp_path):
    pytest.importorskip("dask.distributed")
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text("base: case1\ngrid:\n  duration: [0.2, 0.25]\nvariants: [known]\n")
    # Dask's workers and the fresh process each batch runs in are counted as workers.
    tallies = counts("sweep", sweep, "--scheduler", "local:1", "--out", tmp_path / "out")
    assert tallies[("resolutions", "main")] == 2
    assert tallies[("resolutions", "workers")] == 0


def test_a_sweep_resolves_each_point_as_it_is_dispatched(tmp_path, monkeypatch):
    # Points of two keys: validation checks their values, not every point, so the points are
    # resolved as the engine takes them, each once, between the runs before and after them.
    from limb_mpc.diagrams.sweep import run_sweep
    from limb_mpc.scenarios.sweep_spec import SweepPoint

    events = []
    real = SweepPoint.resolved

    def resolved(self, variants=None):
        events.append(("resolve", self.index))
        return real(self, variants)

    monkeypatch.setattr(SweepPoint, "resolved", resolved)
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text("base: case1\ngrid:\n  duration: [0.2]\n"
                     "  disturbances[0].magnitude: [1.0, 2.0, 3.0]\nvariants: [known]\n")
    run_sweep(sweep, tmp_path / "out",
              progress=lambda done, total, failed, record: events.append(("record", done)))
    assert events == [("resolve", 0), ("record", 1), ("resolve", 1), ("record", 2),
                      ("resolve", 2), ("record", 3)]


def test_variants_resolved_without_their_base_are_those_resolved_with_it(tmp_path):
    """A sweep resolves its points' variants alone (load_and_validate(with_base=False)): the
    same scenarios, name included, for every bundled scenario, and for a variant that renames
    its scenario (the name stays the base's)."""
    from limb_mpc.scenarios import bundled_scenarios
    from limb_mpc.scenarios.loading import load_and_validate
    from limb_mpc.scenarios.writing import scenario_data

    renamed = tmp_path / "renamed.yaml"
    renamed.write_text("name: pushed\nduration: 0.2\n"
                       "variants:\n  - name: other\n    overrides: {name: elsewhere}\n")
    sets = [("duration", 0.3)]
    for source in [*bundled_scenarios(), renamed]:
        name, base, full = load_and_validate(source, sets=sets)
        alone_name, alone_base, alone = load_and_validate(source, sets=sets, with_base=False)
        assert alone_name == name
        assert [(v, scenario_data(s), w) for v, s, w in alone] == \
            [(v, scenario_data(s), w) for v, s, w in full], source
        if source == renamed:
            assert alone_name == "pushed" and alone_base is not None
