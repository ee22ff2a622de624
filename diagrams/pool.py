"""The one local process pool of runs and sweeps, and the one check of a number of jobs.

Workers are spawned (no fork of a process that holds Drake's threads), hold the stop signals so
that a Ctrl-C reaches the main process alone (:mod:`limb_mpc.diagrams.stopping`), die with it,
and are replaced every :data:`WORKER_TASKS` jobs: in Drake 1.51 a LeafSystem written in Python
is never freed (drake issues #22515, #24162: ports and callbacks pin it through C++), the
same for a simulated variant whatever its length (the diagram's systems; the kernels and the
controller's problem are built once, limb_mpc.diagrams.reuse), so a fresh worker now and then
keeps a long sweep's memory bounded while its start-up (imports and the first job's parts) is
spread over many jobs (the memory and start-up measured: docs/performance.md, "Last
measured"). The workers
are replaced a pool at a time, a fresh pool for each ``workers * WORKER_TASKS`` jobs: Python
3.11's own ``max_tasks_per_child`` replaces them one by one, but its pool hangs for good once
the first workers retire (CPython gh-115634; 20 jobs on 2 workers of 2 jobs each stop after
the 4th).

The jobs may be any iterable, read as the pool takes them (at most two a worker waiting), so a
caller that builds each job as it is needed (a sweep resolves its points so) overlaps that work
with the simulations and never holds every job at once.

A job may report as it goes (a run's variants report their simulated time): in a worker,
:func:`report` puts its values on a queue that the main process reads between results and hands
to ``run_on_pool``'s ``on_report``; the queue reaches each worker as it starts, through the
pool's initializer, the one way a multiprocessing queue may travel.
"""

import itertools
import multiprocessing
import numbers
import os
import queue
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Callable, Iterable, Iterator

from limb_mpc.diagrams.stopping import die_with_parent, kill_pool, signals_held
from limb_mpc.scenarios.errors import ScenarioError

__all__ = ["WORKER_TASKS", "check_jobs", "usable_cores", "default_jobs", "run_on_pool", "report",
           "reporting"]

WORKER_TASKS = 256
# Jobs handed to a pool ahead of its free workers, per worker: enough that none waits.
_WAITING_PER_WORKER = 2
# How often (s) the main process reads the reports while it waits for results.
_REPORT_PERIOD_S = 0.2

# In a worker whose pool listens: the queue its reports go to.
_reports = None


def _start_worker(parent_pid: int, reports) -> None:
    """A worker's initializer: die with the main process; keep the queue of reports, if any."""
    global _reports
    die_with_parent(parent_pid)
    _reports = reports


def reporting() -> bool:
    """Whether this process is a pool worker whose main process reads :func:`report`."""
    return _reports is not None


def report(*values) -> None:
    """Send ``values`` to the main process's ``on_report`` (nothing if nobody listens)."""
    if _reports is not None:
        _reports.put(values)


def _drain(reports, on_report) -> None:
    while True:
        try:
            on_report(*reports.get_nowait())
        except queue.Empty:
            return


def check_jobs(jobs) -> int:
    """``jobs`` as an int (any integer type), or a :class:`ScenarioError` (``--jobs``) unless it
    is an integer >= 1."""
    if not isinstance(jobs, bool) and isinstance(jobs, numbers.Integral) and jobs >= 1:
        return int(jobs)
    raise ScenarioError(f"--jobs: must be >= 1, got {jobs!r}")


def usable_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def default_jobs(num_jobs: int) -> int:
    """One process per job, at most one per usable core."""
    return max(1, min(num_jobs, usable_cores()))


def run_on_pool(function: Callable, jobs: Iterable, workers: int,
                on_report: Callable | None = None,
                worker_tasks: int = WORKER_TASKS) -> Iterator:
    """``(job, function(job))`` as each job finishes on a pool of ``workers`` processes, or
    ``(job, exception)`` for one that raised or whose worker died (``BrokenProcessPool``). A
    fresh pool runs each ``workers * worker_tasks`` jobs (module docstring). When the caller
    stops iterating (an error, a stop signal) the pool is killed, the jobs still running too;
    ``function`` and the jobs must pickle. With ``on_report``, the values a job passes to
    :func:`report` are handed to it in the main process about every 0.2 s; a job's last reports
    may come after its result (they travel by another pipe)."""
    context = multiprocessing.get_context("spawn")
    reports = context.Queue() if on_report is not None else None
    jobs = iter(jobs)
    while True:
        share = itertools.islice(jobs, max(1, workers) * max(1, worker_tasks))
        first = list(itertools.islice(share, max(1, workers)))
        if not first:
            return
        yield from _one_pool(function, first, share, context, reports, on_report)


def _one_pool(function: Callable, first: list, rest: Iterator, context, reports,
              on_report) -> Iterator:
    """The jobs ``first`` (one a worker) and then ``rest`` on one pool of ``len(first)``
    workers, none replaced."""
    with signals_held(starting_processes=True):
        # Everything started here inherits the held signals: the workers, the resource
        # tracker and the pool's manager thread.
        executor = ProcessPoolExecutor(max_workers=len(first), mp_context=context,
                                       initializer=_start_worker,
                                       initargs=(os.getpid(), reports))
    futures: dict = {}

    def submit(taken: list) -> None:
        # Held: a submit may start a worker (one a submit until the pool is full). The jobs
        # are taken before, so a stop while one is built is not held back.
        with signals_held(starting_processes=True):
            for job in taken:
                futures[executor.submit(function, job)] = job

    try:
        submit(first)
        submit(list(itertools.islice(rest, len(first) * (_WAITING_PER_WORKER - 1))))
        while futures:
            done, _ = wait(set(futures), return_when=FIRST_COMPLETED,
                           timeout=_REPORT_PERIOD_S if reports is not None else None)
            if reports is not None:
                _drain(reports, on_report)
            for future in done:
                job = futures.pop(future)
                try:
                    result = future.result()
                except Exception as error:
                    result = error
                yield job, result
            submit(list(itertools.islice(rest, len(done))))  # one for each that finished
        executor.shutdown(wait=True)
        if reports is not None:
            # A job's last reports can reach the queue after its result: the workers have
            # exited now, so what they sent is all there.
            _drain(reports, on_report)
    except BaseException:
        kill_pool(executor)
        raise
