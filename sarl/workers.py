"""The one process pool of sarl's in-process runs (`sarl bench learning`) and experiments (`sarl experiment`).

pybullet and numpy do not scale over threads in one process (docs/transport.md), so independent jobs run
in worker processes, one per core by default. A worker ignores Ctrl-C: the parent takes it, terminates the
jobs still running and re-raises, so an interrupted run stops at once and keeps what finished.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def default_workers(jobs: int) -> int:
    return max(1, min(jobs, os.cpu_count() or 1))


def run_each(jobs: Sequence[Any], fn: Callable[[Any], Any], workers: int | None = None) -> Iterator[tuple[int, Any]]:
    """`fn(job)` for every job; yields (index into `jobs`, result) as each finishes. With one worker (or one
    job) the jobs run here, in order. An exception in a job propagates, and stops the others."""
    workers = default_workers(len(jobs)) if workers is None else workers
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            yield i, fn(job)
        return
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), initializer=_ignore_sigint)
    try:
        pending = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                yield pending.pop(future), future.result()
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
