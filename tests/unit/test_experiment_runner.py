"""The experiment machinery in process: the statistics, the registry, and a resume that runs again a job whose
definition changed."""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pytest

from sarl.experiments import NAMES, runner, stats
from sarl.experiments.registry import registry

pytestmark = pytest.mark.timeout(300)
ROOT = Path(__file__).resolve().parents[2]


def test_interval_is_the_student_t_interval_and_paired_flags_a_one_sided_interval():
    i = stats.interval([1.0, 2.0, 3.0, 4.0, 5.0])
    assert i["mean"] == 3.0 and i["n"] == 5
    assert i["half"] == pytest.approx(2.776 * math.sqrt(2.5) / math.sqrt(5))
    assert math.isnan(stats.interval([4.0])["half"])
    assert stats.paired([2.0, 3.0, 2.5], [1.0, 1.1, 0.9])["excludes_zero"]
    assert not stats.paired([2.0, -1.0, 0.5], [1.0, 1.1, 0.9])["excludes_zero"]
    with pytest.raises(ValueError, match="as many"):
        stats.paired([1.0], [1.0, 2.0])
    assert stats.moving_average([1, 2, 3, 4], 2).tolist() == [1.0, 1.5, 2.5, 3.5]


def test_the_registry_matches_the_names_the_cli_offers():
    assert tuple(registry()) == NAMES


@dataclass(frozen=True)
class _Job:
    value: int
    log: str | None = None


def _square(job: _Job) -> dict:
    Path(job.log).write_text(f"{job.value}\n")
    return {"square": job.value**2, "pid": os.getpid()}


def _toy(values: tuple[int, ...]) -> runner.Experiment:
    return runner.Experiment(
        name="toy",
        summary="squares",
        default_seeds=1,
        jobs=lambda profile: [_Job(v) for v in values],
        run_job=_square,
        analyze=lambda results, profile: {"squares": [r["square"] for r in results]},
        report=lambda f: "toy\n",
        plots=lambda f, results, out: [],
    )


def test_resume_reruns_a_job_whose_definition_changed_and_keeps_the_others(tmp_path):
    """A job file written for another job (the experiment changed since the run began) is stale: resume
    runs that job again instead of reporting the old job's result under the new job's name."""
    out = tmp_path / "toy"
    assert runner.run(_toy((1, 2, 3)), runner.Profile(seeds=1), out, workers=1)["squares"] == [1, 4, 9]
    kept = (out / "jobs" / "0000.json").read_text()
    figures = runner.run(_toy((1, 5, 3)), runner.Profile(seeds=1), out, workers=1, resume=True)
    assert figures["squares"] == [1, 25, 9]
    assert (out / "jobs" / "0000.json").read_text() == kept  # unchanged jobs are not run again
    assert (out / "episodes" / "0001.csv").read_text() == "5\n"


def test_resume_finds_finished_jobs_by_identity_after_the_list_is_reordered_and_grown(tmp_path):
    """A study whose job list is reordered (and grows) between sessions keeps every finished job: resume
    moves each result and its episodes to the job's new index and runs only the new job."""
    out = tmp_path / "toy"
    runner.run(_toy((1, 2, 3)), runner.Profile(seeds=1), out, workers=1)
    (out / "episodes" / "0000.learner.npz").write_text("checkpoint of 1")  # what a lifelong chain leaves too
    first = {r["square"]: r["seconds"] for r in (json.loads(p.read_text()) for p in (out / "jobs").iterdir())}
    for path in (out / "jobs").iterdir():  # mark each finished result: a job run again would lose its mark
        result = json.loads(path.read_text())
        path.write_text(json.dumps({**result, "mark": result["square"]}))
    figures = runner.run(_toy((3, 7, 1, 2)), runner.Profile(seeds=1), out, workers=1, resume=True)
    assert figures["squares"] == [9, 49, 1, 4]
    results = [json.loads((out / "jobs" / f"{i:04d}.json").read_text()) for i in range(4)]
    assert [r.get("mark") for r in results] == [9, None, 1, 4]  # moved, not run again; the new one ran
    # each job's own wall time: a moved job keeps the one it was measured with, the new one has its own
    assert [r["seconds"] for r in results if r.get("mark")] == [first[9], first[1], first[4]]
    assert results[1]["seconds"] > 0 and results[1]["seconds"] not in first.values()
    assert [(out / "episodes" / f"{i:04d}.csv").read_text() for i in range(4)] == ["3\n", "7\n", "1\n", "2\n"]
    assert sorted(p.name for p in (out / "jobs").iterdir()) == [f"{i:04d}.json" for i in range(4)]
    assert (out / "episodes" / "0002.learner.npz").read_text() == "checkpoint of 1"  # moved with its job


def _square_and_drain_at_1(job: _Job) -> dict:
    """`_square`, and job 1 asks its run to drain (the `drain` file beside `episodes/`) before it returns;
    job 2, which two workers start beside it, returns only once job 1 has asked (so neither finishes before
    the drain is asked for, and no third job may start)."""
    run_dir = Path(job.log).parents[1]
    if job.value == 1:
        (run_dir / runner.DRAIN_FILE).touch()
        (run_dir / "asked").touch()  # (the drain file goes with the drain; this stays)
    if job.value == 2:
        deadline = time.monotonic() + 30
        while not (run_dir / "asked").exists():
            assert time.monotonic() < deadline, "job 1 never asked for the drain"
            time.sleep(0.01)
    return _square(job)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_drained_run_finishes_the_jobs_it_started_starts_none_and_resumes_to_the_same_figures(tmp_path, workers):
    """Drained by its `drain` file, a run lets the jobs that started finish (one worker: job 1; two: jobs 1
    and 2, started together), starts no other, logs its session and raises Drained; the drain file is gone,
    so the resume runs the rest to the figures of an undrained run."""
    values, out = (1, 2, 3, 4, 5), tmp_path / "toy"
    toy = replace(_toy(values), run_job=_square_and_drain_at_1)
    with pytest.raises(runner.Drained) as drained:
        runner.run(toy, runner.Profile(seeds=1), out, workers=workers)
    started = workers  # the jobs running when job 1 asked
    assert (drained.value.finished, drained.value.left) == (started, len(values) - started)
    assert sorted(p.name for p in (out / "jobs").iterdir()) == [f"{i:04d}.json" for i in range(started)]
    assert not (out / "episodes" / f"{started:04d}.csv").exists()  # the next job never started
    assert not (out / runner.DRAIN_FILE).exists()
    assert json.loads((out / "sessions.json").read_text())[0]["jobs_finished"] == started
    figures = runner.run(toy, runner.Profile(seeds=1), out, workers=workers, resume=True)
    assert figures["squares"] == [v * v for v in values]
    assert [x["jobs_finished"] for x in json.loads((out / "sessions.json").read_text())] == [started, 5 - started]


def _lifelong(directory: Path, intervals: dict[str, tuple[float, float]]) -> Path:
    """A lifelong results directory whose methods have these (low, high) success intervals at start."""
    directory.mkdir()
    summary = {what: {"success_rate": {"start": {"mean": (lo + hi) / 2, "low": lo, "high": hi, "half": (hi - lo) / 2,
                                                 "n": 5}}} for what, (lo, hi) in intervals.items()}  # fmt: skip
    figures = {"experiment": "lifelong", "tasks": [1, 2], "profile": {"seeds": 5}, "summary": summary}
    figures["comparisons"] = {}
    (directory / "results.json").write_text(json.dumps(figures))
    return directory


def test_compare_counts_the_interval_pairs_that_overlap(tmp_path):
    from sarl.experiments.compare import CompareError, compare

    a = _lifelong(tmp_path / "a", {"scratch/reinforce": (0.5, 0.7), "mean/reinforce": (0.2, 0.3), "x": (0, 1)})
    b = _lifelong(tmp_path / "b", {"scratch/reinforce": (0.6, 0.9), "mean/reinforce": (0.4, 0.5)})
    text = compare(a, b)
    assert text.endswith("1 of 2 interval pairs overlap.\n"), text  # "x" is in one run only
    assert "| mean/reinforce | start | 25.0 ± 5.0 | 45.0 ± 5.0 | **no** |" in text, text
    assert compare(b, b).endswith("2 of 2 interval pairs overlap.\n")
    none = _lifelong(tmp_path / "c", {"scratch/reinforce": (0.0, 0.1), "mean/reinforce": (0.9, 1.0)})
    assert compare(a, none).endswith("0 of 2 interval pairs overlap.\n")
    with pytest.raises(CompareError, match="no readable results"):
        compare(a, tmp_path)


def test_compare_puts_a_criterion_runs_share_solved_and_trajectories_side_by_side(tmp_path):
    """Trained to criterion, the share solved (%) and the median trajectories to criterion (a count) are
    compared too; check episodes (which follow from them) and the figures by kind are not."""
    from sarl.experiments.compare import compare

    def interval(lo: float, hi: float) -> dict:
        return {"mean": (lo + hi) / 2, "low": lo, "high": hi, "half": (hi - lo) / 2, "n": 5}

    runs = []
    for name, solved, trajectories in (("a", (0.8, 0.9), (40, 50)), ("b", (0.85, 0.95), (60, 70))):
        run = _lifelong(tmp_path / name, {"scratch/cma-es": (0.5, 0.7)})
        figures = json.loads((run / "results.json").read_text())
        figures["criterion"] = {"scratch/cma-es": {"solved": interval(*solved), "trajectories": interval(*trajectories),
                                                   "check_episodes": interval(0, 1000), "by_kind": {}}}  # fmt: skip
        (run / "results.json").write_text(json.dumps(figures))
        runs.append(run)
    text = compare(*runs)
    assert "| scratch/cma-es | solved | 85.0 ± 5.0 | 90.0 ± 5.0 | yes |" in text, text
    assert "| scratch/cma-es | trajectories | 45.0 ± 5.0 | 65.0 ± 5.0 | **no** |" in text, text
    assert "check_episodes" not in text and text.endswith("2 of 3 interval pairs overlap.\n")


def test_compare_a_shorter_family_run_with_the_longer_ones_first_tasks(tmp_path):
    """The full family study (results/lifelong-family) beside a 5-task run of it: its figures are
    recomputed over each order's first 5 tasks, Final (after all 30 there) and, beside a run over the
    services, Update are left out, and a run of other orders is refused."""
    from sarl.experiments.compare import CompareError, compare, first_tasks

    full = Path(__file__).parents[2] / "results" / "lifelong-family"
    figures = json.loads((full / "results.json").read_text())
    cut = first_tasks(full, figures, 5)
    assert cut["orders"] == [o[:5] for o in figures["orders"]] and cut["tasks"] == figures["orders"][0][:5]
    by_seed = {}
    for path in (full / "jobs").glob("*.json"):
        chain = json.loads(path.read_text())
        if chain["job"]["method"] == "scratch" and not chain["job"]["variant"]:
            by_seed[chain["job"]["seed"]] = np.mean([r["curve"][0]["success_rate"] for r in chain["tasks"][:5]])
    expected = np.mean([by_seed[s] for s in sorted(by_seed)])
    assert cut["summary"]["scratch/pgpe"]["start"]["mean"] == pytest.approx(expected)
    assert cut["summary"]["scratch/pgpe"]["start"]["mean"] != figures["summary"]["scratch/pgpe"]["start"]["mean"]

    short = tmp_path / "short"
    short.mkdir()
    over = {**cut, "profile": {**cut["profile"], "over_services": True, "tasks": 5}}
    (short / "results.json").write_text(json.dumps(over))
    text = compare(full, short)
    assert "first 5 tasks of each order" in text and "Update left out" in text
    rows = [line for line in text.splitlines() if line.startswith("| ") and "figure" not in line]
    assert rows and not [r for r in rows if "| final |" in r or "| update |" in r]
    assert text.endswith(f"{len(rows)} of {len(rows)} interval pairs overlap.\n")  # the same chains
    other = tmp_path / "other"
    other.mkdir()
    (other / "results.json").write_text(json.dumps({**over, "orders": [o[::-1] for o in over["orders"]]}))
    with pytest.raises(CompareError, match="do not begin with"):
        compare(full, other)


@dataclass(frozen=True)
class _Grown:
    """_Job as it would be once it gained a field whose default keeps the old behaviour."""

    value: int
    log: str | None = None
    extra: dict = field(default_factory=dict)


def test_a_jobs_identity_is_its_fields_off_their_defaults_and_not_its_log():
    """A job whose class gained a defaulted field keeps its identity (a study resumed on newer code keeps
    its finished jobs); a changed value is another job; where it logs is not part of it."""
    assert runner.job_id(_Job(3, log="a.csv")) == runner.job_id(_Job(3, log="b.csv"))
    assert runner.job_id(_Grown(3)) == runner.job_id(_Job(3))
    assert runner.job_id(_Grown(3, extra={"k": 1})) != runner.job_id(_Job(3))
    assert runner.job_id(_Job(4)) != runner.job_id(_Job(3))
