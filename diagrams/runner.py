"""Run a scenario's variants and write a run folder (what ``limb-mpc run`` does, for scripts).

The folder's files and arrays are those of :mod:`limb_mpc.diagrams.run_folder`: ``metrics.json``
(each variant's :func:`limb_mpc.diagrams.metrics.variant_metrics` plus ``diverged_at`` (s or
null), ``divergence_reason`` and its ``warnings``), ``timeseries.npz`` (:func:`variant_arrays`),
``scenario.yaml`` (which ``limb-mpc run DIR/scenario.yaml`` reruns to the same arrays) and the
figures of :func:`limb_mpc.diagrams.plots.plot_run`.

The folder is written under a temporary name beside it and renamed into place only once every
variant has finished and every file is written, so a failed or interrupted run leaves the
previous folder as it was, and no temporary folder, no parent folder it made and no worker
process (:mod:`limb_mpc.diagrams.stopping`). A rerun replaces the folder whole; files made from
a run afterwards (the animations of ``limb-mpc animate``) live beside it, in
:func:`limb_mpc.diagrams.run_folder.animations_folder`, and are left alone.
"""

import contextlib
import errno
import json
import os
import shlex
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from limb_mpc.diagrams.run_folder import (ARRAY_KEYS, METRICS_FILE, SCENARIO_FILE,
                                         TIMESERIES_FILE, fitting_name, json_safe, write_run)
from limb_mpc.diagrams.simulation import UnreachableTargetWarning, simulate
from limb_mpc.scenarios.closed_loop import ClosedLoop, closed_loop
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.loading import load_and_validate, locate_scenario, scenario_label
from limb_mpc.scenarios.schema import Scenario
from limb_mpc.diagrams import pool
from limb_mpc.diagrams.pool import check_jobs, default_jobs, run_on_pool
from limb_mpc.diagrams.stopping import raise_if_stopped, signals_held
from limb_mpc.scenarios.work import CAPS
from limb_mpc.scenarios.writing import resolved_document

__all__ = [
    "ARRAY_KEYS",
    "METRICS_FILE",
    "TIMESERIES_FILE",
    "SCENARIO_FILE",
    "VariantRun",
    "RunSummary",
    "RunError",
    "simulate_loop",
    "simulate_scenario",
    "variant_arrays",
    "default_jobs",
    "run_warnings",
    "checked_output",
    "prepare_run",
    "run_scenario",
]



class RunError(RuntimeError):
    """A variant's simulation failed (not bad input: a bug or a crash); the message names it."""


@dataclass
class VariantRun:
    """One simulated variant: its arrays (keys :data:`ARRAY_KEYS`) and how the run ended."""

    name: str
    arrays: dict
    wall_time_s: float
    diverged_at: float | None = None
    divergence_reason: str = ""


@dataclass
class RunSummary:
    """What :func:`run_scenario` wrote: the folder, its metrics and its figures."""

    out: Path
    metrics: dict
    figures: list = field(default_factory=list)


def variant_arrays(loop: ClosedLoop, result) -> dict:
    """The ``timeseries.npz`` arrays of one variant (every key of
    :data:`limb_mpc.diagrams.run_folder.ARRAY_KEYS`, described there), from its closed loop and
    its :class:`limb_mpc.diagrams.simulation.SimulationResult`: nothing is resolved again."""
    from limb_mpc.systems.control.mpc_status import SolverStatus

    plant, d = loop.arm, loop.disturbances
    return {
        "t": np.asarray(result.t, float),
        "q": np.asarray(result.q, float),
        "v": np.asarray(result.v, float),
        "tau": np.asarray(result.tau, float),
        "force": np.asarray(result.force, float).reshape(len(result.t), 3 * len(d)),
        "solver_t": np.asarray(result.solver_t, float),
        "solver_status": np.asarray(result.solver_status, float),
        "solver_status_columns": np.array(SolverStatus.NAMES),
        "qd": np.array(loop.postures[0], float),
        "tau_lower": np.array(plant.tau_lower),
        "tau_upper": np.array(plant.tau_upper),
        "q_lower": np.array(plant.q_lower),
        "q_upper": np.array(plant.q_upper),
        "disturbance_windows": np.array([[x.start, x.end] for x in d], float).reshape(-1, 2),
        "disturbance_kinds": np.array([x.kind for x in d], dtype="<U8"),
        "disturbance_links": np.array([x.link for x in d], dtype=np.int64),
        "disturbance_points": np.array([x.local_point(plant) for x in d],
                                       float).reshape(-1, 3),
        "link_lengths": np.array(plant.a),
        **_desired_arrays(loop, result.q),
        **_observer_arrays(loop, result),
        **_fatigue_arrays(loop, result),
    }


def _desired_arrays(loop: ClosedLoop, q) -> dict:
    """``desired_times`` (K,) s, when each desired posture becomes active; ``desired_postures``
    (K, n) rad; ``desired_targets`` (K, 3) m, each one's hand target (a 2-D target with the
    plane's z; for a posture, its hand position); ``hand`` (N, 3) m, the hand point's world
    position at each logged posture ``q`` (N, n)."""
    from limb_mpc.systems.body import dynamics
    from limb_mpc.systems.body.posture import hand_position

    arm, point, postures = loop.arm, loop.hand_point, loop.postures
    times = [0.0] if loop.desired_times is None else loop.desired_times
    targets = (loop.desired_targets if loop.desired_targets is not None
               else [hand_position(arm, posture, point) for posture in postures])
    q = np.atleast_2d(np.asarray(q, float))
    hands = np.array([dynamics.point_position(arm, row, arm.num_joints, point) for row in q])
    return {"desired_times": np.asarray(times, float),
            "desired_postures": np.asarray(postures, float).reshape(len(times), arm.num_joints),
            "desired_targets": np.asarray(targets, float).reshape(len(times), 3),
            "hand": hands.reshape(len(q), 3)}


def _fatigue_arrays(loop: ClosedLoop, result) -> dict:
    """With fatigue or strength surfaces: the residual capacity (N, 2n; ones when the muscles
    never tire) and compartments (N, 4n, with fatigue) as logged, and the fresh strength (N, n
    each) at each logged state."""
    strength = loop.strength
    if result.capacity is None and strength is None:
        return {}
    from limb_mpc.systems.plant.fatigue_system import fresh_strength

    plant = loop.arm
    n = plant.num_joints
    fresh = [fresh_strength(plant, q, v, strength) for q, v in zip(result.q, result.v)]
    shape = (len(result.t), n)
    arrays = {"capacity": (np.ones((len(result.t), 2 * n)) if result.capacity is None
                           else np.asarray(result.capacity, float)),
              "strength_lower": np.array([lower for lower, _ in fresh], float).reshape(shape),
              "strength_upper": np.array([upper for _, upper in fresh], float).reshape(shape)}
    if result.compartments is not None:
        arrays["compartments"] = np.asarray(result.compartments, float)
    return arrays


def _observer_arrays(loop: ClosedLoop, result) -> dict:
    """With an observer: its estimate and the external joint torque it estimates, the pushes'
    sum_p J_p(q)^T F_p at each logged sample (their forces as logged)."""
    if result.disturbance_estimate is None:
        return {}
    from limb_mpc.systems.body import dynamics

    plant = loop.arm
    points = [(d.link, d.local_point(plant)) for d in loop.disturbances]
    forces = np.asarray(result.force, float).reshape(len(result.t), len(points), 3)
    external = np.array([
        dynamics.generalized_force(plant, q, [dynamics.PointForce(link, point, force)
                                              for (link, point), force in zip(points, sample)])
        if points else np.zeros(plant.num_joints)
        for q, sample in zip(result.q, forces)])
    return {"disturbance_estimate": np.asarray(result.disturbance_estimate, float),
            "external_torque": external.reshape(len(result.t), plant.num_joints)}


def simulate_loop(loop: ClosedLoop, name: str = "", progress: Callable | None = None,
                  parts=None) -> VariantRun:
    """Simulate one closed loop (see :func:`limb_mpc.diagrams.simulation.simulate`, which calls
    ``progress(simulated_s, wall_s)`` as it goes) and make its arrays from the same loop;
    ``parts`` (a :class:`limb_mpc.diagrams.reuse.BuiltParts`) lends it what earlier runs
    built."""
    with warnings.catch_warnings():
        # The loader has already reported an unreachable desired_q, by its key path.
        warnings.simplefilter("ignore", UnreachableTargetWarning)
        result = simulate(loop, progress=progress, parts=parts)
    return VariantRun(name=name, arrays=variant_arrays(loop, result),
                      wall_time_s=float(result.wall_time_s), diverged_at=result.diverged_at,
                      divergence_reason=result.divergence_reason)


def simulate_scenario(s: Scenario, name: str = "", progress: Callable | None = None,
                      parts=None) -> VariantRun:
    """:func:`simulate_loop` of a resolved, validated scenario's closed loop."""
    return simulate_loop(closed_loop(s), name, progress, parts)


def _run_variant(job: tuple, report: Callable | None = None) -> VariantRun:
    """A job: ``(variant name, ClosedLoop)``, the variant resolved and validated in the main
    process (pickled to a worker as it is), simulated without being read or checked again. Its
    progress goes to ``report(simulated_s, wall_s)``, or in a pool worker whose main process
    listens, to it as ``(name, simulated_s, wall_s)`` (:func:`limb_mpc.diagrams.pool.report`)."""
    name, loop = job
    if report is None and pool.reporting():
        def report(simulated_s, wall_s):
            pool.report(name, simulated_s, wall_s)
    return simulate_loop(loop, name, progress=report)


@dataclass
class PreparedRun:
    """A scenario loaded and validated, ready to run: nothing has been simulated or written."""

    name: str
    source: Path
    base: Scenario
    variants: list  # [(name, Scenario)]
    loops: dict  # variant name -> its ClosedLoop, resolved once
    warnings: dict  # variant name -> [warning]
    out: Path
    sets: list
    label: str = ""  # how messages name the scenario (schema.scenario_label)
    link: Path | None = None  # the --out given, when it is a symbolic link to ``out``


def checked_output(given: Path, writes_inside: bool = False) -> Path:
    """The folder an output path ``given`` names, checked before anything runs: ``given``
    itself, or the folder it links to (a symbolic link is followed, dangling or not). Raises
    :class:`ScenarioError` for a path through a loop of links, a file where the folder should
    be or above it, or a place that cannot be written: the nearest existing parent's (the
    folder itself when ``writes_inside`` and it exists: a sweep writes into its folder, a run
    replaces it from beside it)."""
    for path in [given, *given.absolute().parents]:
        try:
            os.stat(path)
        except OSError as error:
            if error.errno == errno.ELOOP:
                raise ScenarioError(f"{given}: --out: {path} is a loop of symbolic links, "
                                    f"got {str(given)!r}") from None
    out = Path(os.path.realpath(given)) if given.is_symlink() else given
    shown = str(given) if out == given else f"{given} (a link to {out})"
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"{shown}: --out: exists and is not a folder, got a file")
    # The folder and its missing parents are created only after the run; a file in the way
    # would fail there, after every variant has been simulated.
    existing = next((parent for parent in out.absolute().parents if parent.exists()), None)
    if existing is not None and not existing.is_dir():
        raise ScenarioError(f"{shown}: --out: cannot make a folder inside {existing}, which is "
                            f"a file, got {str(given)!r}")
    if writes_inside and out.is_dir():
        existing = out
    if existing is not None:
        try:  # the one sure test of a folder being writable (root, read-only mounts, ACLs)
            os.rmdir(tempfile.mkdtemp(prefix=".limb-mpc-probe-", dir=existing))
        except OSError as error:
            raise ScenarioError(f"{shown}: --out: cannot write in {existing}: "
                                f"{error.strerror or error}, got {str(given)!r}") from None
    return out


def _output_folder(out: Path) -> Path:
    """The folder a run into ``--out`` writes (:func:`checked_output`; a rerun replaces the
    folder a link points at and keeps the link). Raises :class:`ScenarioError` for an output
    that cannot be written or must not be replaced."""
    given = out
    out = checked_output(given)
    shown = str(given) if out == given else f"{given} (a link to {out})"
    here = Path.cwd().resolve()
    if out.resolve() == here or out.resolve() in here.parents:
        # The folder is replaced whole, by a rename that the current folder's own ancestors
        # cannot take part in: it would fail after every variant has been simulated.
        raise ScenarioError(f"{shown}: --out: holds the current folder {here}, so it cannot be "
                            f"replaced; run from outside it, got {str(given)!r}")
    if out.is_dir() and any(out.iterdir()) and not (out / METRICS_FILE).is_file():
        # The folder is replaced as a whole; never replace one that is not a previous run.
        raise ScenarioError(f"{shown}: --out: exists and is not a limb-mpc run folder (no "
                            f"{METRICS_FILE}); choose another folder, got {str(given)!r}")
    return out


def prepare_run(path_or_name, out=None, variants: Sequence[str] | None = None,
                sets: Sequence[tuple[str, Any]] = (), force: bool = False) -> PreparedRun:
    """Load, resolve and validate every chosen variant; raise :class:`ScenarioError` on any bad
    input, before anything runs, and a variant past the work caps of
    :mod:`limb_mpc.scenarios.work` unless ``force``. ``out`` defaults to
    ``runs/<scenario name>``."""
    source = locate_scenario(path_or_name)  # the file's path: read once, by load_and_validate
    name, base, checked = load_and_validate(path_or_name, variants, sets,
                                            caps=None if force else CAPS)
    resolved = [(variant_name, scenario) for variant_name, scenario, _ in checked]
    warnings = {variant_name: warnings for variant_name, _, warnings in checked}
    given = Path(out) if out is not None else Path("runs") / name
    out = _output_folder(given)
    loops = {variant_name: closed_loop(scenario) for variant_name, scenario in resolved}
    return PreparedRun(name, source, base, resolved, loops, warnings, out, list(sets),
                       scenario_label(path_or_name), link=given if given != out else None)


def _simulate_all(prepared: PreparedRun, jobs: int, progress, variant_progress=None) -> dict:
    jobs_list = [(name, prepared.loops[name]) for name, _ in prepared.variants]
    total, runs = len(jobs_list), {}
    if jobs <= 1:
        for job in jobs_list:
            name = job[0]
            try:
                report = (None if variant_progress is None else
                          lambda t, wall, name=name: variant_progress(name, t, wall))
                runs[name] = _run_variant(job, report)
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as error:
                raise_if_stopped()  # the error may be a stop that C++ caught and wrapped
                raise RunError(f"variant {name}: {type(error).__name__}: {error}") from error
            raise_if_stopped()  # likewise, a stop recorded as a failed integration
            progress(len(runs), total, runs[name])
        return runs
    for (name, _), run in run_on_pool(_run_variant, jobs_list, jobs,
                                      on_report=variant_progress):
        if isinstance(run, BaseException):
            raise RunError(f"variant {name}: {type(run).__name__}: {run}") from run
        runs[name] = run
        progress(len(runs), total, run)
    return runs


# A run whose solves failed at least this often was not steered by the MPC (every failed
# update holds or restarts the torque; see systems.control.mpc): its metrics describe the fallback.
FAILED_SOLVES_WARNING = 0.5


def run_warnings(where: str, name: str, entry: dict, updates: int) -> list[str]:
    """Warnings about what a finished variant's results mean (one-line, the error format): most
    of its solves failed, so the arm was held by fallback torques, not steered."""
    failures = entry.get("solver_failures") or 0
    if updates and failures >= FAILED_SOLVES_WARNING * updates:
        share = "every one" if failures == updates else f"{failures} of {updates}"
        return [f"{where}: variant {name}: controller: {share} of its solves failed, so the "
                f"torque was held or restarted rather than planned and the results say little "
                f"about the controller (check controller.w1, w2, w3 and the limits), got "
                f"{failures} failures in {updates} updates"]
    return []


def _metrics(prepared: PreparedRun, runs: dict) -> dict:
    from limb_mpc.diagrams.metrics import variant_metrics

    where = prepared.label or str(prepared.source)
    entries, found = {}, {}
    for name, _ in prepared.variants:
        run = runs[name]
        entry = dict(variant_metrics(run.arrays, run.wall_time_s))
        if run.diverged_at is not None:
            # A run stopped as diverged never came to rest; variant_metrics would take its
            # last samples (the blow-up) for the rest posture and could call it settled.
            entry["settling_time"] = None
        entry["diverged_at"] = run.diverged_at
        entry["divergence_reason"] = run.divergence_reason
        found[name] = run_warnings(where, name, entry, len(run.arrays["solver_t"]))
        entry["warnings"] = list(prepared.warnings[name]) + found[name]
        entries[name] = entry
    all_warnings = []
    for variant_warnings in [*prepared.warnings.values(), *found.values()]:
        all_warnings += [w for w in variant_warnings if w not in all_warnings]
    return json_safe({"scenario": prepared.name, "warnings": all_warnings,
                       "variants": entries})


def _write(prepared: PreparedRun, runs: dict, folder: Path, plots: bool) -> list:
    command = ["limb-mpc", "run", prepared.label or str(prepared.source)]
    for path, value in prepared.sets:
        command += ["--set", f"{path}={json.dumps(value)}"]
    header = (f"Resolved by limb-mpc: {shlex.join(command)}\n"
              f"Every value spelled out; rerun with: limb-mpc run <this folder>/{SCENARIO_FILE}")
    write_run(folder, _metrics(prepared, runs),
              {name: runs[name].arrays for name, _ in prepared.variants},
              resolved_document(prepared.name, prepared.base, prepared.variants, header))
    if not plots:
        return []
    from limb_mpc.diagrams.plots import plot_run

    return [Path(p) for p in plot_run(folder)]


def _commit(folder: Path, out: Path) -> None:
    """Swap the finished folder into place; the old one is removed only after the swap."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(folder, 0o777 & ~umask)  # mkdtemp makes it private
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        old.rmdir()
        os.rename(out, old)
        os.rename(folder, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(folder, out)


def _remove_empty(folders: Sequence[Path]) -> None:
    for folder in reversed(folders):
        with contextlib.suppress(OSError):
            folder.rmdir()


def run_scenario(path_or_name, out=None, variants: Sequence[str] | None = None,
                 sets: Sequence[tuple[str, Any]] = (), jobs: int | None = None,
                 progress: Callable | None = None, plots: bool = True,
                 prepared: PreparedRun | None = None, force: bool = False,
                 variant_progress: Callable | None = None) -> RunSummary:
    """Validate, simulate every chosen variant (``jobs`` processes; 1 runs them one after the
    other in this process) and write the run folder ``out`` (``runs/<name>`` by default).

    ``progress(done, total, VariantRun)`` is called as each variant finishes, and
    ``variant_progress(variant, simulated_s, wall_s)`` about every 0.2 s of wall time while a
    variant is simulated, from pool workers too (:class:`limb_mpc.diagrams.progress.RunProgress`
    draws both). Raises
    :class:`ScenarioError` for bad input (nothing run, nothing written) and :class:`RunError` if
    a simulation fails; on any failure or interruption ``out`` is left as it was.
    """
    prepared = prepared or prepare_run(path_or_name, out, variants, sets, force)
    workers = default_jobs(len(prepared.variants)) if jobs is None else check_jobs(jobs)
    progress = progress or (lambda done, total, run: None)
    out = prepared.out
    made = [parent for parent in reversed(out.absolute().parents) if not parent.exists()]
    try:
        for parent in made:
            parent.mkdir()
        folder = Path(tempfile.mkdtemp(prefix=fitting_name(f".{out.name}", ".partial-", room=8),
                                       dir=out.parent))  # mkdtemp adds 8 characters
    except OSError as error:
        _remove_empty(made)
        raise ScenarioError(f"{out}: --out: cannot write in {out.parent}: "
                            f"{error.strerror or error}, got {str(out)!r}") from None
    try:
        runs = _simulate_all(prepared, workers, progress, variant_progress)
        figures = _write(prepared, runs, folder, plots)
        metrics = json.loads((folder / METRICS_FILE).read_text())
        raise_if_stopped()
        with signals_held():  # a stop between the commit's two renames would lose both folders
            _commit(folder, out)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        _remove_empty(made)  # the parents this run made: a failed run leaves nothing
        raise
    return RunSummary(out=out, metrics=metrics, figures=[out / p.name for p in figures])
