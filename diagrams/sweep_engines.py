"""Where a sweep's jobs run: this process, a local process pool, or a Dask cluster.

Every engine runs the same function, :func:`run_job`, on the same jobs (each holds its variant
resolved and validated in the main process, pickled as it is), so a sweep gives the same records
on every engine and worker count. An engine takes the jobs as an iterable and reads it as it
has room for more, so the main process resolves each point as it is dispatched, while the
points before it simulate. :func:`open_engine` starts the engine
(or reaches the cluster) first, so a scheduler that cannot be reached is a
:class:`ScenarioError` before the sweep writes anything; the engine's ``run(jobs)`` yields
``(job, record)`` as jobs finish, or ``(job, exception)`` for a job the engine lost (a worker
that died): such a job is not recorded, and a rerun runs it again.

* ``jobs == 1`` with no scheduler: one job after the other in this process;
* ``jobs > 1``: the local process pool of :mod:`limb_mpc.diagrams.pool`, whose workers are
  replaced every :data:`~limb_mpc.diagrams.pool.WORKER_TASKS` jobs;
* ``local:N``: a Dask ``LocalCluster`` of N single-threaded worker processes listening on
  127.0.0.1 only, N at most one per usable core unless forced, its scratch space (lock files,
  spilled data) in a temporary folder removed when the sweep ends; ``tcp://HOST:PORT`` or
  ``tls://HOST:PORT``: a running Dask scheduler, through ``dask.distributed.Client`` (its TLS
  settings come from Dask's configuration, ``distributed.comm.tls.*``, and a ``tls://`` address
  without them is refused). Dask is the optional extra ``limb-mpc[cluster]``. On Dask, each
  task is a batch of :data:`~limb_mpc.diagrams.pool.WORKER_TASKS` jobs (fewer if that would
  leave a worker thread idle) run in a fresh Python process that the worker starts and waits
  for (:func:`run_batch`, which hands it the pickled jobs in a file), so the memory Drake never
  frees is returned to the system after every batch and a Dask worker stays the size of an
  idle one, however long the sweep; a lost batch costs at most that many points, which a rerun
  runs again. Each batch pays a process's start-up (its imports, docs/performance.md): short
  sweeps run faster on the local pool. At most two batches a worker thread wait on the cluster
  at once.
"""

import contextlib
import itertools
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.parse
from typing import Iterable, Iterator

from limb_mpc.diagrams.pool import WORKER_TASKS, run_on_pool, usable_cores
from limb_mpc.diagrams.reuse import BuiltParts
from limb_mpc.diagrams.stopping import die_with_parent, raise_if_stopped
from limb_mpc.scenarios.errors import ScenarioError

__all__ = ["CONNECT_TIMEOUT", "PARTS", "run_job", "run_batch", "run_jobs", "open_engine",
           "parse_scheduler", "check_scheduler"]

# How long a Client tries to reach a scheduler before the sweep is refused.
CONNECT_TIMEOUT = "20s"
# Batches waiting on a Dask cluster at once, per worker thread: enough that none waits.
_BATCHES_PER_THREAD = 2
# What this process's jobs have built, lent to its next ones (limb_mpc.diagrams.reuse).
PARTS = BuiltParts()


def run_job(job: dict) -> dict:
    """Simulate one point's variant and return its record: ``point``, ``variant``, ``status``
    (``ok``, ``diverged`` or ``failed``), ``error`` (the reason, or ""), ``metrics`` (the
    variant's :func:`~limb_mpc.diagrams.metrics.variant_metrics`, ``settling_time`` None for a
    diverged run, plus ``diverged_at``) and, if the job asks to keep it, ``arrays``. A job whose
    point could not be resolved (its ``error``, from the main process) is recorded as failed
    with that error, and nothing runs. The kernels and the controller's problem are those
    :data:`PARTS` built for an earlier job of the same arguments, if any."""
    from limb_mpc.diagrams.metrics import variant_metrics
    from limb_mpc.diagrams.runner import simulate_loop

    record = {"point": job["point"], "variant": job["variant"], "status": "ok", "error": "",
              "metrics": {}}
    if job.get("error"):
        return dict(record, status="failed", error=job["error"])
    try:
        run = simulate_loop(job["loop"], job["variant"], parts=PARTS)
        metrics = dict(variant_metrics(run.arrays, run.wall_time_s))
        metrics["diverged_at"] = run.diverged_at
        if run.diverged_at is not None:
            metrics["settling_time"] = None  # as in a run folder: it never came to rest
            record["status"] = "diverged"
            record["error"] = f"diverged at {run.diverged_at:.3f} s: {run.divergence_reason}"
        record["metrics"] = metrics
        if job.get("keep"):
            record["arrays"] = run.arrays
            record["divergence_reason"] = run.divergence_reason
    except Exception as error:  # recorded; the sweep goes on
        record["status"] = "failed"
        record["error"] = " ".join(f"{type(error).__name__}: {error}".split())
    return record


def run_batch(jobs: list) -> list:
    """:func:`run_job` on each job, in a fresh Python process that is gone when this returns
    (with it, the memory a point leaves that Drake never frees). The records come back through a
    file, as the child's standard output carries the solvers' chatter; the child dies with this
    process. A child that dies returns no records: the batch is lost, raised as RuntimeError."""
    with tempfile.TemporaryDirectory(prefix="limb-mpc-batch-") as folder:
        given, taken = os.path.join(folder, "jobs.pickle"), os.path.join(folder, "records.pickle")
        with open(given, "wb") as stream:
            pickle.dump(jobs, stream)
        child = subprocess.run(
            [sys.executable, "-m", "limb_mpc.diagrams.sweep_engines", given, taken,
             str(os.getpid())], stdout=sys.stderr.fileno() if _has_fileno(sys.stderr) else None,
            stderr=subprocess.PIPE, check=False)
        if child.returncode != 0 or not os.path.exists(taken):
            tail = child.stderr.decode(errors="replace").strip().splitlines()[-1:] or [""]
            raise RuntimeError(f"the batch's process ended with code {child.returncode}: "
                               f"{tail[0]}")
        with open(taken, "rb") as stream:
            return pickle.load(stream)


def _has_fileno(stream) -> bool:
    try:
        stream.fileno()
    except (AttributeError, OSError, ValueError):
        return False
    return True


def _batch_main(given: str, taken: str, parent: str) -> None:
    die_with_parent(int(parent))
    with open(given, "rb") as stream:
        jobs = pickle.load(stream)
    records = [run_job(job) for job in jobs]
    partial = taken + ".partial"
    with open(partial, "wb") as stream:
        pickle.dump(records, stream)
    os.replace(partial, taken)


def parse_scheduler(text: str | None, force: bool = False) -> tuple[str, object]:
    """``None`` -> ("pool", None); ``local:N`` -> ("local", N), N at most
    :func:`usable_cores` unless ``force``; ``tcp://HOST:PORT``/``tls://HOST:PORT`` ->
    ("address", text). Raises :class:`ScenarioError` for anything else."""
    if text is None:
        return "pool", None
    if text.startswith("local:"):
        count = text.removeprefix("local:")
        if not count.isdigit() or int(count) < 1:
            raise ScenarioError(f"--scheduler: local:N needs a number of workers N >= 1, "
                                f"got {text!r}")
        cores = usable_cores()
        if int(count) > cores and not force:
            raise ScenarioError(f"--scheduler: local:N: at most {cores}, one worker per usable "
                                f"core (--force to start more), got {text!r}")
        return "local", int(count)
    if text.startswith(("tcp://", "tls://")) and len(text) > 6:
        try:
            parts = urllib.parse.urlsplit(text)
            port = parts.port
        except ValueError as error:
            raise ScenarioError(f"--scheduler: not an address HOST:PORT ({error}), "
                                f"got {text!r}") from None
        if not parts.hostname or port is None or parts.path not in ("", "/"):
            raise ScenarioError(f"--scheduler: must be {parts.scheme}://HOST:PORT, "
                                f"got {text!r}")
        return "address", text
    raise ScenarioError(f"--scheduler: must be local:N, tcp://HOST:PORT or tls://HOST:PORT, "
                        f"got {text!r}")


def _dask():
    try:
        import dask.distributed
    except ImportError:
        raise ScenarioError("--scheduler: needs Dask, which is not installed: pip install "
                            "'limb-mpc[cluster]' (or 'dask[distributed]'), got no dask") from None
    return dask.distributed


_TLS_KEYS = ("distributed.comm.tls.ca-file", "distributed.comm.tls.client.cert")


def check_scheduler(text: str | None, force: bool = False) -> None:
    """Raise :class:`ScenarioError` for a bad ``--scheduler``, one that needs Dask without it,
    or a ``tls://`` address without Dask's TLS settings."""
    if parse_scheduler(text, force)[0] == "pool":
        return
    _dask()
    if text is not None and text.startswith("tls://"):
        import dask.config

        missing = [key for key in _TLS_KEYS if not dask.config.get(key, None)]
        if missing:
            raise ScenarioError(
                f"--scheduler: a tls:// address needs Dask's TLS settings, {', '.join(missing)} "
                f"(in ~/.config/dask/distributed.yaml or DASK_DISTRIBUTED__COMM__TLS__... "
                f"variables; see the README), got {text!r}")


def _in_process(jobs: Iterable) -> Iterator:
    for job in jobs:
        record = run_job(job)
        raise_if_stopped()  # a stop that C++ caught and turned into a failed run
        yield job, record


def _on_dask(client, distributed, jobs: Iterable, count: int) -> Iterator:
    # Batches of WORKER_TASKS jobs, smaller when there are too few to keep every worker thread
    # busy; each is built (its points resolved) when the cluster has room for it.
    threads = max(1, sum(client.nthreads().values()))
    size = max(1, min(WORKER_TASKS, -(-count // threads)))
    jobs = iter(jobs)
    stamp = time.time_ns()
    batches, futures = {}, {}
    completed = distributed.as_completed()

    def submit() -> None:
        batch = list(itertools.islice(jobs, size))
        if batch:
            future = client.submit(run_batch, batch, pure=False,
                                   key=f"limb-mpc-batch-{batch[0]['point']}-"
                                       f"{batch[0]['variant']}-{stamp}")
            batches[future.key], futures[future.key] = batch, future
            completed.add(future)

    try:
        for _ in range(_BATCHES_PER_THREAD * threads):
            submit()
        for future in completed:
            batch = batches.pop(future.key)
            futures.pop(future.key)
            try:
                records = future.result()
            except Exception as error:  # a lost worker (KilledWorker), a cancelled batch
                records = [error] * len(batch)
            submit()
            yield from zip(batch, records)
    finally:
        client.cancel(list(futures.values()))


class _Engine:
    """What :func:`open_engine` yields: ``run(jobs)`` on the engine it opened."""

    def __init__(self, kind: str, workers: int, client=None, distributed=None):
        self.kind, self.workers, self.client, self.distributed = kind, workers, client, distributed

    def run(self, jobs: Iterable, count: int | None = None) -> Iterator:
        """``(job, record)`` as the jobs finish; ``count``: how many ``jobs`` holds (its length
        by default), which sizes the pool and the Dask batches."""
        if count is None:
            jobs = list(jobs)
            count = len(jobs)
        if not count:
            return iter(())
        if self.client is not None:
            return _on_dask(self.client, self.distributed, jobs, count)
        if self.workers <= 1:
            return _in_process(jobs)
        return run_on_pool(run_job, jobs, min(self.workers, count))


@contextlib.contextmanager
def open_engine(scheduler: str | None = None, workers: int = 1, force: bool = False):
    """Start the engine named by ``scheduler`` (:func:`parse_scheduler`; None: this process for
    ``workers == 1``, else a local pool of ``workers`` processes) or reach its cluster, and
    yield it; raise :class:`ScenarioError` if it cannot be started or reached."""
    check_scheduler(scheduler, force)
    kind, where = parse_scheduler(scheduler, force)
    if kind == "pool":
        yield _Engine(kind, workers)
        return
    distributed = _dask()
    import dask.config

    with contextlib.ExitStack() as stack:
        if kind == "local":
            scratch = tempfile.mkdtemp(prefix="limb-mpc-dask-")
            stack.callback(shutil.rmtree, scratch, ignore_errors=True)
            stack.enter_context(dask.config.set({"temporary-directory": scratch}))
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=where, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, local_directory=scratch))
            client = stack.enter_context(distributed.Client(cluster))
        else:
            try:
                client = stack.enter_context(distributed.Client(where,
                                                                timeout=CONNECT_TIMEOUT))
            except Exception as error:  # OSError, TimeoutError, ValueError, a TLS error ...
                message = " ".join(str(error).split()) or type(error).__name__
                raise ScenarioError(f"--scheduler: cannot reach {where}: {message}, "
                                    f"got {where!r}") from None
        yield _Engine(kind, workers, client, distributed)


def run_jobs(jobs: Iterable, scheduler: str | None = None, workers: int = 1,
             force: bool = False, count: int | None = None) -> Iterator:
    """Run the jobs on the engine named by ``scheduler`` (:func:`open_engine`)."""
    check_scheduler(scheduler, force)  # before anything starts
    with open_engine(scheduler, workers, force) as engine:
        yield from engine.run(jobs, count)


if __name__ == "__main__":  # a batch's process (run_batch)
    _batch_main(*sys.argv[1:4])
