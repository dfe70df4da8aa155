"""`sarl experiment`: every experiment's quick profile as a real process (the CI runs them all), the
one-line errors, and an interrupted run that keeps its episodes and resumes to the same figures."""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sarl.experiments import NAMES
from sarl.experiments.registry import registry

# Hang guards, not speed limits: under `make test`'s three workers on two cores the family study's quick
# profile has taken 276 s (56 s alone).
pytestmark = pytest.mark.timeout(900)
ROOT = Path(__file__).resolve().parents[2]


def _sarl(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sarl.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=600, **kwargs
    )


# ------------------------------------------------------------------------------------ statistics


# ------------------------------------------------------------------------- quick profiles, each


EXPECTED_PLOTS = {
    "q-user-policy": ["curves.png"],
    "q-state-size": ["curves.png"],
    "pg-learning-rates": ["learning_rates.png"],
    "pg-vs-user": ["reward.png"],
    "transfer-headroom": ["headroom.png"],
    "family": ["cross_matrix.png", "baselines_and_rank.png"],
    "zero-shot": ["zero_shot.png"],
    "lifelong": ["jumpstart_by_position.png", "pg_ella_differences.png"],
}


# every experiment but the study on the family, whose quick profile its own test below runs and checks further
@pytest.mark.parametrize("name", [n for n in NAMES if n != "lifelong-family"])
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


def _mean(values) -> float:
    values = [float(v) for v in values]
    assert values, "no rows to take a mean of"
    return sum(values) / len(values)


def _check_figures(name: str, f: dict, rows: list[dict]) -> None:
    """What each experiment's results.json must say beyond its existence: its figures recomputed from the
    raw episodes it wrote (episodes.csv keeps 4 significant digits), and the rules between them."""
    evals = [r for r in rows if r["kind"] == "eval"]
    if name.startswith("q-"):
        for label, config in f["configs"].items():
            assert len(config["reward_moving_average"]) == f["settings"]["episodes"]
            assert config["greedy_at"] == list(range(0, f["settings"]["episodes"] + 1, f["settings"]["eval_every"]))
            assert set(config["convergence_by_seed"]) <= set(config["greedy_at"]) | {None}
            end = config["greedy_at"][-1]
            last = [r["success"] for r in evals if r["run"] == label and int(r["trajectories"]) == end]
            assert len(last) == 2 and abs(config["final_greedy_success"]["mean"] - _mean(last)) < 1e-3, (label, last)
            window = f["settings"]["window"]
            train = [r for r in rows if r["run"] == label and r["kind"] == "train"]
            tail = [r["return"] for r in train if int(r["trajectories"]) >= f["settings"]["episodes"] - window]
            assert abs(config["last_window_reward"]["mean"] - _mean(tail)) < 1e-2 * max(1.0, abs(_mean(tail)))
        train = [r for r in rows if r["kind"] == "train"]
        assert len(train) == 2 * 2 * f["settings"]["episodes"]  # two configs, two seeds
    elif name == "pg-learning-rates":
        for task in f["tasks"].values():
            assert task["grid"][task["best_pair"]] == max(task["grid"].values()) and task["paper"] > 0
            assert task["best"]["mean"] == pytest.approx(task["grid"][task["best_pair"]])
    elif name == "pg-vs-user":
        assert set(f["pi_u"]) == {"reward", "steps"} and f["paper"]["pi_u"] == [92.394, 16.198]
        assert {r["run"] for r in rows} == {"user", "learned"}
        for phase in ("user", "learned"):
            by_seed = {}
            for r in rows:
                if r["run"] == phase and r["kind"] == "train":
                    by_seed.setdefault(r["seed"], []).append(float(r["return"]))
            mean = _mean(_mean(v) for v in by_seed.values())
            figure = f["pi_u" if phase == "user" else "pi"]["reward"]["mean"]
            assert abs(figure - mean) < 1e-2 * max(1.0, abs(mean)), (phase, figure, mean)
    elif name == "transfer-headroom":
        assert len(f["tasks"]) == 2 and len(f["mean_tuned_theta"]) == 2
        mean = np.mean([t["tuned_theta"] for t in f["tasks"]], axis=0)
        np.testing.assert_allclose(f["mean_tuned_theta"], mean)
        hard = sum(t["pi_u"]["success_rate"] < 0.7 for t in f["tasks"])
        assert f["tasks_pi_u_below_70"] == hard
    elif name == "family":
        n, tasks = len(f["tasks"]), f["tasks"]
        assert np.array(f["matrix"]).shape == (n, n) and f["weights"] == 20
        for t in tasks:  # θ*_t's own figure is the matrix's diagonal task, on more starts, and in episodes.csv
            row = [r for r in evals if r["run"] == "theta_star" and int(r["task"]) == t["task"]]
            assert len(row) == 1 and float(row[0]["success"]) == pytest.approx(t["theta_star"]["success_rate"])
            assert len(t["descriptor"]) == 15 and np.array(t["theta"]).shape == (2, 10)
        mean = np.mean([t["theta"] for t in tasks], axis=0)
        np.testing.assert_allclose(f["mean_theta_star"], mean)
        shares = f["variance_explained"]
        assert all(a <= b + 1e-12 for a, b in itertools.pairwise(shares)) and shares[-1] <= 1 + 1e-9
        assert set(f["targets"]) >= {"every_theta_star_at_least_90", "variance_in_4_directions", "weights"}
        for t in f["targets"].values():
            assert t["holds"] == (t["value"] >= t["threshold"] if t["op"] == ">=" else t["value"] <= t["threshold"])
        worst = min(t["theta_star"]["success_rate"] for t in tasks)
        assert f["targets"]["every_theta_star_at_least_90"]["value"] == worst
    elif name == "zero-shot":
        names = {"oracle", "regression k=2", "dictionary k=2", "theta regression"}
        assert set(f["success"]) == names and len(f["tasks"]) == f["settings"]["tasks"]
        for start in names:  # each start's mean over tasks, from its evaluations in episodes.csv
            got = [float(r["success"]) for r in evals if r["run"] == start]
            assert len(got) == len(f["tasks"]) and f["success"][start]["mean"] == pytest.approx(_mean(got), abs=1e-3)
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
        for what, figures in f["summary"].items():  # start: each seed's mean over tasks of its first evaluation
            firsts = {}
            for r in evals:
                if r["run"].startswith(f"{what}/seed") and int(r["trajectories"]) == 0:
                    firsts.setdefault(r["seed"], []).append(float(r["success"]))
            assert len(firsts) == 2, (what, firsts)
            assert abs(figures["success_rate"]["start"]["mean"] - _mean(_mean(v) for v in firsts.values())) < 1e-3


# ------------------------------------------------------------------------------------ bad input


def test_bad_requests_are_one_line_errors_without_a_traceback(tmp_path):
    taken = tmp_path / "taken"
    taken.mkdir()
    cases = [
        (("experiment", "nonsense", "--quick"), "unknown experiment 'nonsense'"),
        (("experiment", "lifelong", "--seeds", "0"), "--seeds must be >= 1"),
        (("experiment", "pg-vs-user", "--quick", "--out", str(taken)), "already exists"),
        (("experiment", "pg-vs-user", "--resume"), "--resume needs --out"),
        (("experiment", "lifelong", "--family", "rescue"), "its own experiment, `sarl experiment lifelong-family`"),
        (("experiment", "family", "--over-services"), "the lifelong and lifelong-family experiments only"),
        (("experiment", "lifelong", "--criterion", "0.9"), "--criterion applies to the lifelong-family experiment"),
        (("experiment", "lifelong-family", "--criterion", "1.5"), "need 0 < --criterion <= 1"),
        (
            ("experiment", "lifelong-family", "--criterion", "0.9", "--cap", "5"),
            "--cap (5) is below --check-every (10)",
        ),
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
        start_new_session=True,  # its own group, with its workers: killed whole if the test fails
    )
    try:
        deadline = time.monotonic() + 120
        while not (out / "jobs").exists() or not list((out / "jobs").glob("*.json")):
            assert time.monotonic() < deadline and proc.poll() is None, "no job finished"
            time.sleep(0.05)  # a file appearing has no event to wait on
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err  # 0 would mean Ctrl-C went unheard: 19 of 20 jobs were still to run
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
    sessions = json.loads((out / "sessions.json").read_text())  # the real time of a run over two sessions
    assert [x["jobs_finished"] for x in sessions] == [finished, 20 - finished]
    assert a["real_time"]["seconds"] == pytest.approx(sum(x["seconds"] for x in sessions))
    assert len(b["real_time"]["sessions"]) == 1 and b["real_time"]["job_seconds"] > 0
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
    agree = sum(r["overlap"] for r in table)  # one seed: intervals without a width, so few or none overlap
    assert compare(local, over).endswith(f"{agree} of {len(table)} interval pairs overlap.\n")
    with pytest.raises(CompareError, match="no readable results"):
        compare(local, tmp_path)
    bad = _sarl("experiment", "pg-vs-user", "--over-services", "--quick")
    assert bad.returncode == 2 and "lifelong and lifelong-family experiments only" in bad.stderr


def test_the_lifelong_study_on_the_family_runs_every_method_and_its_figures_follow_from_its_episodes(tmp_path):
    """`lifelong-family --quick`: every method and the oracle, each figure of its summary recomputed
    from episodes.csv (Start: evaluations at 0 trajectories; the oracle: the family report's θ*_t), the
    forward transfer from the per-task AUCs, the zero-shot start of LPG-FTW's third task (k = 1: two tasks
    folded) differs from the mean code's, and every target's verdict follows from its value."""
    from sarl.experiments.lifelong_family import MAIN, family_report, task_figures

    out = tmp_path / "fam"
    done = _sarl("experiment", "lifelong-family", "--quick", "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    f = json.loads((out / "results.json").read_text())
    assert (
        f["experiment"] == "lifelong-family"
        and f["family"] == "rescue"
        and f["plots"]
        == [
            "start_and_auc_by_position.png",
            "lpg_ftw_differences.png",
        ]
    )
    assert set(f["summary"]) == {f"{m}/pgpe" for m in MAIN} | {"oracle"}
    rows = [r for r in csv.DictReader((out / "episodes.csv").open()) if r["kind"] == "eval"]
    for label, figures in f["summary"].items():
        run = "oracle/reinforce/seed0" if label == "oracle" else None
        starts = {}
        for r in rows:
            if (r["run"] == run or (run is None and r["run"].startswith(f"{label}/seed"))) and r["trajectories"] == "0":
                starts.setdefault(r["seed"], []).append(float(r["success"]))
        want = _mean(_mean(v) for v in starts.values())
        assert abs(figures["start"]["mean"] - want) < 1e-3, (label, figures["start"], starts)
    stars, _ = family_report()
    jobs = {r["job"]["name"]: r for r in (json.loads(p.read_text()) for p in (out / "jobs").glob("*.json"))}
    oracle = jobs["oracle/reinforce/seed0"]
    assert [t["theta"] for t in oracle["tasks"]] == [stars[t["task"]] for t in oracle["tasks"]]
    per_seed, undefined = [], 0
    for seed in (0, 1):
        a = task_figures(jobs[f"lpg-ftw/pgpe/seed{seed}"])
        b = task_figures(jobs[f"scratch/pgpe/seed{seed}"])
        ft = [(a[t]["auc"] - b[t]["auc"]) / (1 - b[t]["auc"]) for t in a if b[t]["auc"] < 1]
        undefined += len(a) - len(ft)
        per_seed += [np.mean(ft)] if ft else []
    ft = f["summary"]["lpg-ftw/pgpe"]["forward_transfer"]
    assert ft["undefined"] == undefined and ft["n"] == len(per_seed)
    if per_seed:
        assert ft["mean"] == pytest.approx(np.mean(per_seed))
    lpg = jobs["lpg-ftw/pgpe/seed0"]
    third = lpg["tasks"][2]
    assert "update" in third and len(lpg["final"]) == 3 and set(f["ablations"]) == {"zero-shot off"}
    off = jobs["lpg-ftw/pgpe zero-shot off/seed0"]
    for a, b in zip(lpg["tasks"][:2], off["tasks"][:2], strict=True):  # one folded task: no dictionary yet
        assert a["start_theta"] == b["start_theta"] and a["theta"] == b["theta"]
    assert not np.allclose(third["start_theta"], off["tasks"][2]["start_theta"])  # the descriptor's start
    for t in f["targets"].values():
        ops = {">=": t["value"] >= t["threshold"], ">": t["value"] > t["threshold"], "<=": t["value"] <= t["threshold"]}
        assert t["holds"] == ops[t["op"]]
    report = (out / "report.md").read_text()
    assert "lpg-ftw start over the oracle's" in f["targets"] and "Targets" in report and "Real time" in report
    # --interim on the finished run: the same means as the report's, for every chain, from the job files alone
    interim = _sarl("experiment", "lifelong-family", "--quick", "--out", str(out), "--interim")
    assert interim.returncode == 0, interim.stderr[-2000:]
    for label, figures in f["summary"].items():
        row = next(line for line in interim.stdout.splitlines() if line.startswith(f"| {label} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1] == ("0" if label == "oracle" else "0,1") and cells[8:] == ["—", "—"]  # (no criterion)
        for figure, cell in zip(("start", "tune", "update", "final", "auc"), cells[3:8], strict=True):
            assert float(cell.rstrip("%")) == pytest.approx(100 * figures[figure]["mean"], abs=0.051), (label, figure)


def test_the_study_trained_to_criterion_reports_every_figure_by_kind_from_its_jobs_and_so_does_interim(tmp_path):
    """`lifelong-family --quick --criterion`: each chain's trajectories to criterion are its training rows
    in episodes.csv (checks are not training), each method's share solved by kind follows from its jobs, the
    report has a table per kind with a row per method, every target's verdict follows from its value, and
    `--interim` on the finished run gives the same targets under its interim note."""
    from sarl.experiments.lifelong_criterion import kinds

    out = tmp_path / "criterion"
    done = _sarl("experiment", "lifelong-family", "--quick", "--criterion", "0.9", "--check-every", "2", "--cap", "4",
                 "--out", str(out))  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    f = json.loads((out / "results.json").read_text())
    jobs = [json.loads(p.read_text()) for p in (out / "jobs").glob("*.json")]
    train = {}
    for r in csv.DictReader((out / "episodes.csv").open()):
        if r["kind"] == "train":
            train[(r["run"], int(r["task"]))] = train.get((r["run"], int(r["task"])), 0) + 1
    chains = [j for j in jobs if "checks" in j["tasks"][0] and not j["job"]["variant"]]
    assert chains
    for j in chains:
        for t in j["tasks"]:
            assert t["trajectories"] == train.get((j["job"]["name"], t["task"]), 0), (j["job"]["name"], t["task"])
    kind_of = kinds(f["tasks"])
    report = (out / "report.md").read_text()
    for label, c in f["criterion"].items():
        mine = [j for j in chains if f"{j['job']['method']}/{j['job']['base']}" == label]
        for kind, figures in c["by_kind"].items():
            per_seed = [np.mean([t["solved"] for t in j["tasks"] if kind_of[t["task"]] == kind]) for j in mine]
            assert figures["solved"]["mean"] == pytest.approx(np.mean(per_seed)), (label, kind)
            assert {"start", "tune", "final", "auc"} <= set(figures)
    for kind in {k for c in f["criterion"].values() for k in c["by_kind"]}:
        table = report.split(f"### {kind} (")[1].split("\n\n")[1]
        assert {line.split(" | ")[0].lstrip("| ") for line in table.splitlines()[2:]} == set(f["criterion"])
    # Start on the targets' tasks for every chain (a quick order is short: all of its tasks)
    assert set(f["late_start"]) == set(f["summary"])
    oracle = next(j for j in jobs if j["job"]["method"] == "oracle")
    assert f["late_start"]["oracle"]["mean"] == pytest.approx(np.mean([t["curve"][0]["success_rate"]
                                                                       for t in oracle["tasks"]]))  # fmt: skip
    ops = {">=": lambda v, t: v >= t, ">": lambda v, t: v > t, "<=": lambda v, t: v <= t, "<": lambda v, t: v < t}
    assert "scratch share solved" in f["targets"]
    for t in f["targets"].values():
        assert t["holds"] == ops[t["op"]](t["value"], t["threshold"])
    interim = _sarl("experiment", "lifelong-family", "--quick", "--criterion", "0.9", "--check-every", "2", "--cap",
                    "4", "--out", str(out), "--interim")  # fmt: skip
    assert interim.returncode == 0 and "**Interim**" in interim.stdout, interim.stderr[-2000:]
    for name, t in f["targets"].items():
        assert f"| {name} | {t['value']:.3f} | {t['op']} {t['threshold']} | {'yes' if t['holds'] else 'NO'} |" in (
            interim.stdout
        ), name


def test_a_family_chain_over_the_services_has_the_in_process_records_shape_and_first_start(tmp_path):
    """LPG-FTW on three family tasks through `sarl up --family rescue --sync`: every task's curve and its
    Final (the curriculum's last stage) come from the agent's metrics; the first task starts at θ_u on the
    same held-out starts as in process, so that evaluation is equal; the learner ran the chain's settings,
    handed to it as its --config file (the rich features, k = 1, PGPE). In process, the chain's first two
    tasks are those of a chain of only them (what `sarl compare` of a shorter run beside a longer one
    relies on)."""
    from sarl.experiments.chains import ChainJob, run_chain, settings
    from sarl.experiments.lifelong_family import task_figures
    from sarl.experiments.over_services import learner_config, run_chain_over_services
    from services.learner.settings import LearnerSettings

    job = ChainJob("lpg-ftw", "pgpe", 0, (7, 8, 9), budget=4, eval_every=2, n_eval=2, k=1, pg={"batch_size": 2},
                   over_services=True, study="family")  # fmt: skip
    args = learner_config(job, tmp_path)
    assert args[:2] == ["--algorithm", "lpg-ftw"] and args[2] == "--config"
    handed = LearnerSettings.from_file(Path(args[3]), "lpg-ftw")
    assert handed == settings(job) and handed.config.pg.features == "rich" and not handed.config.pg.mirror
    assert (handed.config.k, handed.config.base, handed.config.pg.batch_size) == (1, "pgpe", 2)
    over = run_chain_over_services(job)
    local = run_chain(job)
    shorter = run_chain(dataclasses.replace(job, tasks=(7, 8), over_services=False))
    assert shorter["tasks"] == local["tasks"][:2]  # a chain's first tasks do not depend on the later ones
    assert [t["task"] for t in over["tasks"]] == [7, 8, 9] and [t["task"] for t in over["final"]] == [7, 8, 9]
    assert all(len(t["curve"]) == 3 and t["curve"][0]["episodes"] == 2 for t in over["tasks"])
    first, twin = over["tasks"][0]["curve"][0], local["tasks"][0]["curve"][0]
    assert first["success_rate"] == twin["success_rate"] and first["mean_steps"] == twin["mean_steps"]
    assert not [t for t in over["tasks"] if "update" in t]  # not measured over the services: Tune stands for it
    assert set(task_figures(over)) == {7, 8, 9}
    with pytest.raises(ValueError, match="in process only"):
        learner_config(ChainJob("regression", "reinforce", 0, (7,), budget=2, eval_every=2), tmp_path)


def test_a_chain_trained_to_criterion_over_the_services_is_judged_by_its_learner_as_by_its_agent():
    """LPG-FTW as the criterion study runs it (CMA-ES base, fold = solved, fallback, fold rollouts) on two
    family tasks through `sarl up --sync`: task 9, which θ_u solves, stops at its first check; task 6 runs to
    the cap. The agent sent its checks, θ_u's check and the fold rollouts to the learner as tagged
    trajectories, and the learner's checkpoint judged each task as the agent did (`learner_solved`). The
    record has the in-process record's fields, and the same verdicts and trajectories as in process."""
    from sarl.experiments.chains import ChainJob, run_chain
    from sarl.experiments.over_services import run_chain_over_services

    learner = {"grow": True, "fold": "solved", "fallback": True, "fold_rollouts": 2}
    job = ChainJob("lpg-ftw", "cma-es", 0, (9, 6), budget=4, eval_every=2, n_eval=1, k=1, criterion=0.9,
                   check_every=2, n_check=2, reward="progress", pg={"cma_other_variance": 0.05}, learner=learner,
                   over_services=True, study="family")  # fmt: skip
    over = run_chain_over_services(job)
    nine, six = over["tasks"]
    assert (nine["solved"], nine["trajectories"], nine["checks"], nine["at"]) == (True, 0, [[0, 1.0]], [0, 4])
    assert nine["check_episodes"] == 2 + 2  # θ_u's check and one of its policy, on two starts each
    assert not six["solved"] and six["trajectories"] == 4 and [n for n, _ in six["checks"]] == [0, 2, 4]
    assert six["at"] == [0, 2, 4] and six["check_episodes"] == 2 + 3 * 2
    assert [t["learner_solved"] for t in over["tasks"]] == [True, False] and nine["fold_episodes"] == 2
    local = run_chain(dataclasses.replace(job, over_services=False))
    for mine, theirs in zip(over["tasks"], local["tasks"], strict=True):
        assert (mine["solved"], mine["trajectories"], mine["check_episodes"]) == (
            theirs["solved"], theirs["trajectories"], theirs["check_episodes"])  # fmt: skip
    assert nine["curve"][0]["success_rate"] == local["tasks"][0]["curve"][0]["success_rate"]
