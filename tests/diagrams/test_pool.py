"""The one local process pool (:mod:`limb_mpc.diagrams.pool`): it runs more jobs than its workers
take before they are replaced, and reads its jobs as it takes them."""

import subprocess
import sys
import textwrap

import pytest

from limb_mpc.diagrams.pool import run_on_pool

# Python 3.11's max_tasks_per_child stopped for good after the 4th of these jobs (2 workers of
# 2 jobs each); the script prints which process ran each job.
_MANY_JOBS = textwrap.dedent("""\
    import os

    from limb_mpc.diagrams.pool import run_on_pool


    def worker(job):
        return os.getpid()


    if __name__ == "__main__":
        for job, pid in run_on_pool(worker, range(20), 2, worker_tasks=2):
            print(job, pid)
    """)


@pytest.mark.slow
def test_a_pool_runs_more_jobs_than_its_workers_take_before_they_are_replaced(tmp_path):
    script = tmp_path / "many_jobs.py"
    script.write_text(_MANY_JOBS)
    # The timeout only turns a hang into a failure (a healthy run takes a few seconds).
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=120, check=True)
    ran = [tuple(map(int, line.split())) for line in done.stdout.splitlines()]
    assert sorted(job for job, _ in ran) == list(range(20))
    # A worker runs its pool's share (2 workers x 2 jobs) at most, then a fresh pool takes over.
    per_worker = {pid: sum(1 for _, p in ran if p == pid) for _, pid in ran}
    assert max(per_worker.values()) <= 4 and len(per_worker) >= 5


def test_a_pool_takes_its_jobs_as_it_has_room_for_them():
    taken = []

    def jobs():
        for job in range(12):
            taken.append(job)
            yield -job

    results = run_on_pool(abs, jobs(), 2, worker_tasks=3)
    first = next(results)
    # Two jobs a worker are handed out ahead of the results, none more.
    assert len(taken) <= 2 * 2
    assert sorted([first, *results]) == sorted((-job, job) for job in range(12))
    assert len(taken) == 12
