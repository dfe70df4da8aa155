"""The one process pool of sarl's in-process runs (`sarl bench learning`) and experiments (`sarl experiment`).

pybullet and numpy do not scale over threads in one process (docs/transport.md), so independent jobs run
in worker processes, one per core by default. A worker ignores Ctrl-C: the parent takes it, terminates the
jobs still running and re-raises, so an interrupted run stops at once and keeps what finished. A drain
(`stop`) is the gentle stop: no new job starts, and the running ones finish.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from itertools import islice
from typing import Any


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def default_workers(jobs: int) -> int:
    return max(1, min(jobs, os.cpu_count() or 1))


def run_each(
    jobs: Sequence[Any], fn: Callable[[Any], Any], workers: int | None = None, stop: Callable[[], bool] | None = None
) -> Iterator[tuple[int, Any]]:
    """`fn(job)` for every job; yields (index into `jobs`, result) as each finishes. With one worker (or one
    job) the jobs run here, in order. An exception in a job propagates, and stops the others. `stop`, asked
    before each job starts: once it says True no further job starts, the running ones finish and are
    yielded, and the generator ends (a drain; the caller sees fewer results than jobs)."""
    stop = stop or (lambda: False)
    workers = default_workers(len(jobs)) if workers is None else workers
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            if stop():
                return
            yield i, fn(job)
        return
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), initializer=_ignore_sigint)
    waiting = iter(enumerate(jobs))
    try:  # at most `workers` jobs submitted at a time, so that a drain leaves none queued in the pool
        pending = {pool.submit(fn, job): i for i, job in islice(waiting, workers)}
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                yield pending.pop(future), future.result()
                for i, job in islice(waiting, 0 if stop() else 1):
                    pending[pool.submit(fn, job)] = i
    except BaseException:
        for process in list(getattr(pool, "_processes", {}).values()):  # stop running jobs now
            process.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def run_jobs(jobs: Sequence[Any], fn: Callable[[Any], Any], workers: int | None = None) -> list:
    """`fn(job)` for every job (see `run_each`); the results in job order."""
    results: dict[int, Any] = dict(run_each(jobs, fn, workers))
    return [results[i] for i in range(len(jobs))]
