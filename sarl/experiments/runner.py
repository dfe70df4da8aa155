"""`sarl experiment NAME`: run an experiment's jobs in worker processes and write its results directory.

An experiment (`Experiment`) is a list of independent jobs (frozen dataclasses with a `log` field), the
function that runs one (in a worker), and the analysis of all their results. The directory it writes:

- ``experiment.json``: name, seeds, profile (so `--resume` knows what it resumes);
- ``episodes/NNNN.csv`` while running, one per job, flushed per episode; ``episodes.csv``: all of them;
- ``jobs/NNNN.json``: a finished job's result with the job's identity (`job_id`: its fields that differ
  from their defaults; the unit `--resume` skips). A
  resume finds each job's result by that identity, wherever the job now stands in the list (an
  experiment whose jobs were reordered or added to keeps every finished one); a file no job claims is
  stale and its job runs again;
- ``sessions.json``: one entry per run or resume (its start, wall seconds, jobs finished, workers): a
  study run over several sessions reports its real time as their sum (`real_time` in results.json);
- ``results.json``: every reported figure and its interval; ``report.md``; ``*.png``.

Interrupted (Ctrl-C), it keeps every finished episode and job, writes ``episodes.csv`` and says how to
resume. Drained (a file ``drain`` made in the directory while it runs, local workers only), it starts no
new job, lets the running ones finish, ends the session and raises `Drained`: nothing is lost. A ``drain``
left from before is removed when a run starts. docs/experiments.md has the layout and every experiment's
protocol.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import MISSING, dataclass, fields, is_dataclass, replace
from datetime import UTC, datetime
from functools import partial
from pathlib import Path
from typing import Any

from sarl.experiments.episode_log import merge
from sarl.workers import run_each
from schemas.errors import SarlError


class ExperimentError(SarlError):
    """A bad request (name, seeds, directory): the CLI prints it as one line and exits 2."""


class Drained(SarlError):  # (not a failure: the run stopped where it was asked to)
    """A run ended by its ``drain`` file: every job that started finished and is saved; `left` did not start."""

    def __init__(self, out: Path, finished: int, left: int):
        super().__init__(f"{out}: drained after {finished} job(s) this session, {left} left")
        self.out, self.finished, self.left = out, finished, left


#: The file that drains a run: made in its directory, no new job starts there (`Drained`).
DRAIN_FILE = "drain"


@dataclass(frozen=True)
class Profile:
    """seeds: independent repetitions; quick: the small CI profile (under 2 minutes); over_services: run
    through the real services where the experiment can (the lifelong studies); tasks: only the first N
    tasks of each task sequence (the lifelong studies; family: N sampled tasks), None for all; criterion,
    check_every, cap: train each task to criterion (lifelong-family; docs/lifelong.md), None for a fixed
    budget."""

    seeds: int
    quick: bool = False
    over_services: bool = False
    tasks: int | None = None
    criterion: float | None = None
    check_every: int = 10
    cap: int = 300


@dataclass(frozen=True)
class Experiment:
    name: str
    summary: str
    default_seeds: int
    jobs: Callable[[Profile], list]
    run_job: Callable[[Any], dict]
    analyze: Callable[[list[dict], Profile], dict]
    report: Callable[[dict], str]
    plots: Callable[[dict, list[dict], Path], list[str]]


def _prepare(experiment: Experiment, profile: Profile, out: Path, resume: bool) -> None:
    meta = {"experiment": experiment.name, "seeds": profile.seeds, "quick": profile.quick}
    if profile.over_services:
        meta["over_services"] = True
    if profile.tasks is not None:
        meta["tasks"] = profile.tasks
    if profile.criterion is not None:
        meta.update(criterion=profile.criterion, check_every=profile.check_every, cap=profile.cap)
    marker = out / "experiment.json"
    if resume:
        if not marker.exists():
            raise ExperimentError(f"{out} holds no experiment to resume (no experiment.json)")
        found = json.loads(marker.read_text())
        if found != meta:
            raise ExperimentError(f"{out} holds {found}, not {meta}: resume with the same name and options")
        return
    if out.exists():
        raise ExperimentError(f"results directory {out} already exists: choose another --out, or add --resume")
    (out / "jobs").mkdir(parents=True)
    (out / "episodes").mkdir()
    marker.write_text(json.dumps(meta))


def run(
    experiment: Experiment,
    profile: Profile,
    out: Path,
    workers: int = 2,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
    ray: str | None = None,
) -> dict:
    """Run (or resume) `experiment` into `out`; returns the analysis (also in results.json). `ray`: run the
    jobs as Ray tasks ("local": a Ray instance of `workers` CPUs started here; "auto" or HOST:PORT: a running
    cluster; sarl/cluster.py) instead of the local pool of `workers` processes; the results are the same.
    KeyboardInterrupt propagates once the finished jobs and episodes are saved (the CLI says how to resume)."""
    if profile.seeds < 1:
        raise ExperimentError(f"--seeds must be >= 1, got {profile.seeds}")
    if workers < 1:
        raise ExperimentError(f"--workers must be >= 1, got {workers}")
    if ray is None:
        return _run(experiment, profile, out, workers, resume, progress, None)
    from sarl import cluster  # Ray is an optional extra

    cluster.connect(ray, workers)  # before the directory exists: a cluster that cannot run leaves nothing
    try:
        return _run(experiment, profile, out, workers, resume, progress, ray)
    finally:
        cluster.shutdown()


def _run(experiment: Experiment, profile: Profile, out: Path, workers: int, resume: bool,
         progress: Callable[[int, int], None] | None, ray: str | None) -> dict:  # fmt: skip
    _prepare(experiment, profile, out, resume)
    jobs = [replace(job, log=str(out / "episodes" / f"{i:04d}.csv")) for i, job in enumerate(experiment.jobs(profile))]
    done = {i: out / "jobs" / f"{i:04d}.json" for i in range(len(jobs))}
    if resume:
        _relocate(out, jobs)
    todo = [i for i in range(len(jobs)) if not _finished(done[i], jobs[i])]
    t0, started = time.perf_counter(), datetime.now(UTC).isoformat(timespec="seconds")
    if progress:
        progress(len(jobs) - len(todo), len(jobs))
    finished = [0]

    def left(n: int) -> None:
        finished[0] = len(todo) - n
        if progress:
            progress(len(jobs) - n, len(jobs))

    (out / DRAIN_FILE).unlink(missing_ok=True)  # (one left from a drained session must not stop this one)
    stop = None if ray else (out / DRAIN_FILE).exists
    try:
        _execute(experiment, jobs, todo, done, workers, left, ray, stop)
    finally:
        merge([out / "episodes" / f"{i:04d}.csv" for i in range(len(jobs))], out / "episodes.csv")
        entry = {"started": started, "seconds": time.perf_counter() - t0, "jobs_finished": finished[0],
                 "workers": workers, **({"ray": ray} if ray else {})}  # fmt: skip
        sessions = _log_session(out, entry)
        (out / DRAIN_FILE).unlink(missing_ok=True)  # (asked for too late to stop anything, it goes as well)
    if finished[0] < len(todo):
        raise Drained(out, finished[0], len(todo) - finished[0])
    results = [json.loads(done[i].read_text()) for i in range(len(jobs))]
    figures = experiment.analyze(results, profile)
    figures["experiment"] = experiment.name
    figures["profile"] = {
        "seeds": profile.seeds,
        "quick": profile.quick,
        "over_services": profile.over_services,
        "tasks": profile.tasks,
        "workers": workers,
        **({"criterion": profile.criterion, "check_every": profile.check_every, "cap": profile.cap}
           if profile.criterion is not None else {}),
    }  # fmt: skip
    figures["seconds_this_run"] = time.perf_counter() - t0
    figures["real_time"] = {"seconds": sum(x["seconds"] for x in sessions), "sessions": sessions,
                            "job_seconds": sum(r.get("seconds", 0.0) for r in results)}  # fmt: skip
    figures["plots"] = experiment.plots(figures, results, out)
    (out / "results.json").write_text(json.dumps(figures, indent=1, default=float))
    (out / "report.md").write_text(experiment.report(figures))
    return figures


def job_id(job: Any) -> str:
    """A job's identity: a digest of every field that defines it (not where it logs) and differs from its
    default, nested dataclasses alike. A field added later with a default that keeps the old behaviour
    leaves every finished job standing; a changed value or default makes the job another."""
    canonical = json.dumps(_defining(replace(job, log=None)), sort_keys=True, default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def _defining(value: Any) -> Any:
    """`value` as JSON-able data, a dataclass as its fields that differ from their defaults."""
    if is_dataclass(value) and not isinstance(value, type):
        out = {}
        for f in fields(value):
            v = getattr(value, f.name)
            default = f.default_factory() if f.default_factory is not MISSING else f.default
            if default is MISSING or v != default:
                out[f.name] = _defining(v)
        return out
    if isinstance(value, dict):
        return {str(k): _defining(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_defining(v) for v in value]
    if hasattr(value, "model_dump"):  # a pydantic message (a TaskSpec)
        return value.model_dump(mode="json")
    return value


#: What a job leaves beside its result, named after its log (`episodes/NNNN.csv`): its episodes, and a lifelong
#: chain's final learner checkpoint (`chains.checkpoint_path`).
JOB_FILES = (".csv", ".learner.npz")


def _relocate(out: Path, jobs: list) -> None:
    """Move each finished result (and its episodes and checkpoint) to the index its job has now, through
    temporary names, so that a reordered list swaps files without overwriting one; results no job claims stay
    put."""
    wanted = {job_id(job): i for i, job in enumerate(jobs)}
    moves = []
    for path in sorted((out / "jobs").glob("[0-9][0-9][0-9][0-9].json")):
        i = wanted.get(json.loads(path.read_text()).get("job_id"))
        if i is not None and path.stem != f"{i:04d}":
            moves.append((path, path.stem, i))
    staged = []
    for path, stem, i in moves:
        staged.append((path.rename(path.with_name(f"moving-{i:04d}.json")), i))
        for suffix in JOB_FILES:
            kept = out / "episodes" / f"{stem}{suffix}"
            if kept.exists():
                kept.rename(kept.with_name(f"moving-{i:04d}{suffix}"))
    for path, i in staged:
        os.replace(path, out / "jobs" / f"{i:04d}.json")
        for suffix in JOB_FILES:
            kept = out / "episodes" / f"moving-{i:04d}{suffix}"
            if kept.exists():
                os.replace(kept, out / "episodes" / f"{i:04d}{suffix}")


def _finished(path: Path, job: Any) -> bool:
    """True if `path` holds this job's result. A result of another job (the experiment's jobs changed
    since the run began) is stale: it is run again, and its episodes with it."""
    if not path.exists():
        return False
    if json.loads(path.read_text()).get("job_id") == job_id(job):
        return True
    path.unlink()
    for suffix in JOB_FILES:
        Path(job.log).with_suffix(suffix).unlink(missing_ok=True)
    return False


def _save(path: Path, job: Any, result: dict) -> None:
    tmp = path.with_suffix(".part")
    tmp.write_text(json.dumps({**result, "job_id": job_id(job)}, default=float))
    os.replace(tmp, path)


def _log_session(out: Path, entry: dict) -> list[dict]:
    """Append this run's entry to sessions.json; every entry so far."""
    path = out / "sessions.json"
    sessions = json.loads(path.read_text()) if path.exists() else []
    sessions.append(entry)
    tmp = path.with_suffix(".part")
    tmp.write_text(json.dumps(sessions, indent=1))
    os.replace(tmp, path)
    return sessions


def _timed(run_job: Callable[[Any], dict], job: Any) -> dict:
    """The job's result with its wall time in its worker (`seconds`)."""
    t0 = time.perf_counter()
    result = run_job(job)
    return {**result, "seconds": time.perf_counter() - t0}


def _execute(experiment: Experiment, jobs: list, todo: list[int], done: dict, workers: int, left,
             ray: str | None = None, stop: Callable[[], bool] | None = None) -> None:  # fmt: skip
    """Run jobs `todo`, saving each result as it finishes; `left(n)` reports the number still to run. `stop`
    (local workers): asked before each job starts; once True the run drains (`run_each`)."""
    timed, chosen = partial(_timed, experiment.run_job), [jobs[i] for i in todo]
    if ray is None:
        finishing = run_each(chosen, timed, workers, stop)
    else:
        from sarl import cluster

        finishing = cluster.run_each(chosen, timed)
    try:
        for n, (k, result) in enumerate(finishing, start=1):
            _save(done[todo[k]], jobs[todo[k]], result)
            left(len(todo) - n)
    finally:
        finishing.close()  # a generator: cancels what still runs
