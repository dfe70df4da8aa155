"""`sarl experiment`: every experiment's quick profile as a real process (the CI runs them all), the
one-line errors, and an interrupted run that keeps its episodes and resumes to the same figures."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from sarl.experiments import NAMES, runner, stats
from sarl.experiments.registry import registry

pytestmark = pytest.mark.timeout(300)
ROOT = Path(__file__).resolve().parents[1]


def _sarl(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sarl.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=280, **kwargs
    )


# ------------------------------------------------------------------------------------ statistics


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


# ------------------------------------------------------------------------- quick profiles, each


EXPECTED_PLOTS = {
    "q-user-policy": ["curves.png"],
    "q-state-size": ["curves.png"],
    "pg-learning-rates": ["learning_rates.png"],
    "pg-vs-user": ["reward.png"],
    "transfer-headroom": ["headroom.png"],
    "lifelong": ["jumpstart_by_position.png", "pg_ella_differences.png"],
}


@pytest.mark.parametrize("name", NAMES)
def test_quick_profile_writes_episodes_results_report_and_plots(name, tmp_path):
    out = tmp_path / name
    done = _sarl("experiment", name, "--quick", "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    figures = json.loads((out / "results.json").read_text())
    assert figures["experiment"] == name and figures["profile"]["quick"] and figures["profile"]["seeds"] == 2
    assert figures["plots"] == EXPECTED_PLOTS[name]
    for png in figures["plots"]:
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (out / "report.md").read_text()
    assert report.startswith("# ") and "Took" in report
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert rows and {"run", "kind", "return", "steps", "success"} <= set(rows[0])
    jobs = len(list((out / "jobs").glob("*.json")))
    assert jobs == len(registry()[name].jobs(_profile()))
    _check_figures(name, figures, rows)


def _profile():
    from sarl.experiments.runner import Profile

    return Profile(seeds=2, quick=True)


def _check_figures(name: str, f: dict, rows: list[dict]) -> None:
    """What each experiment's results.json must say, beyond its existence."""
    if name.startswith("q-"):
        for config in f["configs"].values():
            assert 0.0 <= config["final_greedy_success"]["mean"] <= 1.0
            assert len(config["reward_moving_average"]) == f["settings"]["episodes"]
            assert config["greedy_at"] == list(range(0, f["settings"]["episodes"] + 1, f["settings"]["eval_every"]))
            assert set(config["convergence_by_seed"]) <= set(config["greedy_at"]) | {None}
        train = [r for r in rows if r["kind"] == "train"]
        assert len(train) == 2 * 2 * f["settings"]["episodes"]  # two configs, two seeds
    elif name == "pg-learning-rates":
        for task in f["tasks"].values():
            assert task["best_pair"] in task["grid"] and "pi_u" in task and task["paper"] > 0
    elif name == "pg-vs-user":
        assert set(f["pi_u"]) == {"reward", "steps"} and f["paper"]["pi_u"] == [92.394, 16.198]
        assert {r["run"] for r in rows} == {"user", "learned"}
    elif name == "transfer-headroom":
        assert len(f["tasks"]) == 2 and len(f["mean_tuned_theta"]) == 2
    elif name == "lifelong":
        assert set(f["summary"]) == {
            f"{m}/{b}" for m in ("scratch", "previous", "mean", "pg-ella") for b in ("reinforce", "enac")
        }
        assert len(f["comparisons"]) == 6
        for c in f["comparisons"].values():
            for figure in ("start", "jumpstart", "auc", "final"):
                assert "excludes_zero" in c["success_rate"][figure]
        assert set(f["ablations"]) == {"k=1", "k=2"}
        assert f["reverse_transfer"]["reinforce"]["success_rate"]["n"] == 2


# ------------------------------------------------------------------------------------ bad input


def test_bad_requests_are_one_line_errors_without_a_traceback(tmp_path):
    taken = tmp_path / "taken"
    taken.mkdir()
    cases = [
        (("experiment", "nonsense", "--quick"), "unknown experiment 'nonsense'"),
        (("experiment", "lifelong", "--seeds", "0"), "--seeds must be >= 1"),
        (("experiment", "pg-vs-user", "--quick", "--out", str(taken)), "already exists"),
        (("experiment", "pg-vs-user", "--resume"), "--resume needs --out"),
        (
            ("experiment", "pg-vs-user", "--quick", "--out", str(tmp_path / "none"), "--resume"),
            "no experiment to resume",
        ),
    ]
    for args, message in cases:
        done = _sarl(*args)
        assert done.returncode == 2, (args, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (args, done.stderr)


def test_an_interrupted_run_keeps_its_episodes_and_resumes_to_the_figures_of_an_uninterrupted_run(tmp_path):
    """Ctrl-C after the first finished job: exit 130, episodes.csv holds rows, the message says how to
    resume; the resumed run's figures equal those of a run never interrupted (every draw is seeded)."""
    out = tmp_path / "cut"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sarl.cli",
            "experiment",
            "pg-learning-rates",
            "--quick",
            "--out",
            str(out),
            "--workers",
            "2",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not (out / "jobs").exists() or not list((out / "jobs").glob("*.json")):
        assert time.monotonic() < deadline and proc.poll() is None, "no job finished"
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:
        pytest.skip("the run finished before the interrupt landed")
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err and "episodes.csv" in err
    kept = list(csv.DictReader((out / "episodes.csv").open()))
    assert kept
    finished = len(list((out / "jobs").glob("*.json")))
    assert 1 <= finished < 20
    assert not (out / "results.json").exists()

    resumed = _sarl("experiment", "pg-learning-rates", "--quick", "--out", str(out), "--resume")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    whole = _sarl("experiment", "pg-learning-rates", "--quick", "--out", str(tmp_path / "whole"))
    assert whole.returncode == 0, whole.stderr[-2000:]
    a = json.loads((out / "results.json").read_text())
    b = json.loads((tmp_path / "whole" / "results.json").read_text())
    assert a["tasks"] == b["tasks"]
    assert len(list(csv.DictReader((out / "episodes.csv").open()))) == len(
        list(csv.DictReader((tmp_path / "whole" / "episodes.csv").open()))
    )


def test_the_progress_bar_and_the_results_path_are_printed(tmp_path):
    env = {**os.environ, "COLUMNS": "100"}
    done = _sarl("experiment", "transfer-headroom", "--quick", "--out", str(tmp_path / "h"), env=env)
    assert done.returncode == 0, done.stderr
    assert "2/2" in done.stdout and f"{tmp_path / 'h'}/report.md" in done.stdout


def test_lifelong_over_the_services_runs_every_chain_through_sarl_up_and_agrees_where_it_must(tmp_path):
    """`--over-services`: one supervised system per chain. Every method starts its first task at θ_u and
    is evaluated on the same held-out starts, so those evaluations equal the in-process run's exactly;
    every task of every chain has its whole curve."""
    over, local = tmp_path / "over", tmp_path / "local"
    done = _sarl("experiment", "lifelong", "--quick", "--over-services", "--seeds", "1", "--out", str(over))
    assert done.returncode == 0, done.stderr[-3000:]
    done = _sarl("experiment", "lifelong", "--quick", "--seeds", "1", "--out", str(local))
    assert done.returncode == 0, done.stderr[-3000:]
    a = [json.loads(p.read_text()) for p in sorted((over / "jobs").glob("*.json"))]
    b = {r["job"]["name"]: r for r in (json.loads(p.read_text()) for p in (local / "jobs").glob("*.json"))}
    assert len(a) == 8 and json.loads((over / "results.json").read_text())["profile"]["over_services"]
    for chain in a:
        twin = b[chain["job"]["name"]]
        assert [t["task"] for t in chain["tasks"]] == [t["task"] for t in twin["tasks"]]
        assert all(len(t["curve"]) == 3 for t in chain["tasks"])
        first, first_twin = chain["tasks"][0]["curve"][0], twin["tasks"][0]["curve"][0]
        assert first["success_rate"] == first_twin["success_rate"] and first["mean_steps"] == first_twin["mean_steps"]
    with (over / "episodes.csv").open() as f:  # the raw episodes, as the in-process run writes them
        rows = list(csv.DictReader(f))
    with (local / "episodes.csv").open() as f:
        local_rows = [r for r in csv.DictReader(f) if " " not in r["run"]]  # the main chains: no ablations
    kinds = lambda rs: sorted((r["run"], r["task"], r["kind"], r["trajectories"]) for r in rs)  # noqa: E731
    assert rows and kinds(rows) == kinds(local_rows)
    from sarl.experiments.compare import CompareError, agreement, compare

    table = agreement(json.loads((local / "results.json").read_text()), json.loads((over / "results.json").read_text()))
    starts = [r for r in table if r["what"] == "scratch/reinforce" and r["figure"] == "start"]
    assert len(starts) == 1 and starts[0]["a"]["mean"] == starts[0]["b"]["mean"]  # θ_u on the same starts
    assert {r["what"] for r in table} >= {"pg-ella/enac", "pg-ella/enac - mean/enac"}
    assert "interval pairs overlap" in compare(local, over)
    with pytest.raises(CompareError, match="no readable results"):
        compare(local, tmp_path)
    bad = _sarl("experiment", "pg-vs-user", "--over-services", "--quick")
    assert bad.returncode == 2 and "lifelong experiment only" in bad.stderr


# ------------------------------------------------------------------------------------ resume identity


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
