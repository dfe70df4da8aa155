"""`sarl bench learning`: the learners in process, every figure the deterministic policy on 50 held-out
evaluation starts per task, beside π_u, a random policy and (where a claim needs one) the tuned controller
(docs/learning.md). Sections (`--sections`, all by default):

- ``pg``: REINFORCE and eNAC from θ_u on task 3 (10, 0.1) and task 1 (100, 50), `--seeds` seeds, 300
  trajectories, evaluated every 100 (`PG_RUNS`: also task 3 under the `exit` reward and task 1 with the
  start-state baseline). Targets: task 3 >= 90% (median over seeds); task 1 a shorter mean path and a
  higher mean return than π_u on the same starts.
- ``stretch``: REINFORCE from θ = 0 on task 1 under the `progress` reward (the paper's reward stays the
  default and the evaluation reward). Target: 80%.
- ``headroom``: 30 sampled tasks of the `skid` family: θ_u, the tuned controller per task, and the mean of
  the tuned controllers' θ (naive transfer's best case). Target: θ_u < 70% on >= 40% of tasks while the
  tuned controller reaches >= 90%.
- ``q``: Q-learning's greedy policy after 100, 300 and 600 episodes, with and without π_u in the
  exploration mix, beside π_u (the demonstration policy) alone and a random policy.
- ``pg-ella``: `observe` time at T = 10, 100, 1,000 and the memory it holds at T = 1,000.

Every run is the agent's rollout of the learner's published policy and the learner's `consume`
(`sarl/in_process.py`), spread over `--workers` processes.
"""

from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np

from sarl.bench.options import LearningOptions
from sarl.bench.timing import median
from sarl.in_process import HeadroomJob, LearnJob, headroom, learn, make_env, q_training
from sarl.workers import run_jobs
from services.agent.evaluation import baselines, evaluate, evaluation_seeds
from services.learner.pg_ella_basis import PGELLA
from services.policies import GaussianLinearPolicy, RandomPolicy, from_params
from services.world_control.tasks import TaskCatalog, paper_task

SECTIONS = tuple(LearningOptions.sections.split(","))
PG_BUDGET, PG_EVAL_EVERY = 300, 100


# ------------------------------------------------------------------------------------------- pg


def _baseline_job(job: tuple[int, bool]) -> dict:
    task, tuned = job
    env = make_env(paper_task(task))
    try:
        return {name: asdict(e) for name, e in baselines(env, task, evaluation_seeds(50), tuned=tuned).items()}
    finally:
        env.core.close()


def summarize_runs(results: list) -> dict:
    """Median (and range) over seeds of the final evaluation, and trajectories until >= 90%."""
    finals = [r.final for r in results]

    def reached(r) -> int | None:
        return next((n for n, e in zip(r.trajectories, r.evaluations, strict=True) if e.success_rate >= 0.9), None)

    return {
        "seeds": len(results),
        "final_success_median": median([e.success_rate for e in finals]),
        "final_success_runs": [e.success_rate for e in finals],
        "final_return_median": median([e.mean_return for e in finals]),
        "final_distance_median": median([e.mean_distance for e in finals]),
        "start_success": results[0].evaluations[0].success_rate,
        "trajectories_to_90": [reached(r) for r in results],
        "curve_median": [
            median([r.evaluations[i].success_rate for r in results]) for i in range(len(results[0].trajectories))
        ],
        "curve_at": results[0].trajectories,
        "runs": [r.as_dict() for r in results],
    }


#: (task, base-learner settings beyond the defaults, training reward, label suffix) of the pg section's runs.
#: Task 1 also runs with the start-state baseline: there every start succeeds and the start explains most of
#: the returns' spread (docs/learning.md, "Baselines"); on task 3 it is off, as it costs success there.
#: Task 3 also trains under the `exit` reward option, which charges an arena exit the steps it cut short
#: (docs/learning.md, "Reward options"); evaluation is always under the paper's reward.
PG_RUNS = (
    (3, {}, "paper", ""),
    (3, {}, "exit", "+exit-reward"),
    (1, {}, "paper", ""),
    (1, {"start_baseline": True}, "paper", "+start-baseline"),
)


def pg_section(seeds: int, workers: int | None) -> dict:
    jobs = [
        LearnJob(
            algo,
            paper_task(task),
            seed,
            PG_BUDGET,
            PG_EVAL_EVERY,
            pg={"initial": "user", **extra},
            reward=reward,
            label=f"{algo}{suffix}/{task}",
        )
        for task, extra, reward, suffix in PG_RUNS
        for algo in ("reinforce", "enac")
        for seed in range(seeds)
    ]
    results = run_jobs(jobs, learn, workers)
    grouped: dict[str, list] = {}
    for r in results:
        grouped.setdefault(r.job.label, []).append(r)
    return {
        "runs": {label: summarize_runs(rs) for label, rs in grouped.items()},
        "baselines": dict(zip(("3", "1"), run_jobs([(3, True), (1, False)], _baseline_job, workers), strict=True)),
    }


def stretch_section(seeds: int, workers: int | None, budget: int = 600) -> dict:
    jobs = [
        LearnJob(
            "reinforce",
            paper_task(1),
            seed,
            budget,
            200,
            pg={"initial": "zero"},
            reward="progress",
            label="reinforce/zero",
        )
        for seed in range(seeds)
    ]
    return {"reward": "progress", "initial": "zero", **summarize_runs(run_jobs(jobs, learn, workers))}


# ------------------------------------------------------------------------------------- headroom


def _mean_theta_job(job: tuple) -> dict:
    task, theta = job
    env = make_env(task)
    try:
        return asdict(evaluate(env, GaussianLinearPolicy(np.array(theta)), task.index, evaluation_seeds(50)))
    finally:
        env.core.close()


def headroom_section(workers: int | None, count: int = 30, seed: int = 0) -> dict:
    catalog = TaskCatalog(seed=seed, family="skid")
    tasks = [catalog.get(i) for i in range(6, 6 + count)]
    rows = run_jobs([HeadroomJob(t) for t in tasks], headroom, workers)
    mean_theta = np.mean([r["tuned_theta"] for r in rows], axis=0)
    mean_theta_figures = run_jobs([(t, mean_theta.tolist()) for t in tasks], _mean_theta_job, workers)
    for row, figures in zip(rows, mean_theta_figures, strict=True):
        row["mean_tuned_theta"] = figures
    hard = [r["pi_u"]["success_rate"] < 0.7 for r in rows]
    solved = [r["tuned"]["success_rate"] >= 0.9 for r in rows]
    return {
        "family": "skid",
        "tasks": rows,
        "mean_tuned_theta": mean_theta.tolist(),
        "fraction_pi_u_below_70": float(np.mean(hard)),
        "fraction_tuned_at_least_90": float(np.mean(solved)),
        "fraction_headroom": float(np.mean([h and s for h, s in zip(hard, solved, strict=True)])),
        "mean_success": {
            k: float(np.mean([r[k]["success_rate"] for r in rows])) for k in ("pi_u", "tuned", "mean_tuned_theta")
        },
    }


# ------------------------------------------------------------------------------------------ q


def _q_job(job: tuple[float, int, tuple[int, ...]]) -> dict:
    """Q-learning on task 1 (2-D state) with exploration p = 0.2 and q = `q_user`; the greedy policy
    evaluated after each count of `checkpoints` training episodes."""
    q_user, seed, checkpoints = job
    env = make_env(paper_task(1))
    try:
        learner, runner, stage, demo = q_training(env, 1, "2d", q_user, seed, max(checkpoints))
        seeds, out, done = evaluation_seeds(50), {}, 0
        for n in checkpoints:
            while done < n:
                runner.run_episode(1, stage, done)
                done += 1
            out[str(n)] = asdict(evaluate(env, from_params(learner.policy_params(1, 0)).deterministic(), 1, seeds))
        out["pi_u"] = asdict(evaluate(env, demo, 1, seeds))
        out["random"] = asdict(evaluate(env, RandomPolicy(mode="discrete"), 1, seeds))
        return out
    finally:
        env.core.close()


def q_section(workers: int | None, checkpoints=(100, 300, 600)) -> dict:
    with_user, without = run_jobs([(0.65, 0, checkpoints), (0.0, 0, checkpoints)], _q_job, workers)
    return {"with_user": with_user, "without_user": without, "checkpoints": list(checkpoints)}


# ------------------------------------------------------------------------------------- pg-ella


def pg_ella_timing(d: int = 6, k: int = 3, checkpoints=(10, 100, 1000), repeats: int = 30) -> dict:
    rng = np.random.default_rng(0)
    model = PGELLA(d, k, mu=1e-3, lam=1e-5)

    def sample():
        M = rng.normal(size=(d, d))
        return rng.normal(size=d), M @ M.T + np.eye(d)

    times, task = {}, 0
    for T in checkpoints:
        while model.T < T - 1:
            model.observe(task, *sample())
            task += 1
        samples = []
        for _ in range(repeats):  # observe the T-th task, then take it out again: T stays at T
            alpha, gamma = sample()
            t0 = time.perf_counter()
            model.observe(task, alpha, gamma)
            samples.append(time.perf_counter() - t0)
            model.remove(task)
        times[T] = median(samples)
    model.observe(task, *sample())
    per_task = sum(m.alpha.nbytes + m.hessian.nbytes + m.s.nbytes for m in model.tasks.values())
    return {
        "observe_s": {str(k): v for k, v in times.items()},
        "observe_ratio_T1000_T10": times[1000] / times[10],
        "memory_bytes_T1000": model.L.nbytes + model.A.nbytes + model.b.nbytes + per_task,
    }


def run(sections: tuple[str, ...] = SECTIONS, seeds: int = LearningOptions.seeds, workers: int | None = None) -> dict:
    """Every figure of the chosen sections, as a JSON-ready dict."""
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        raise ValueError(f"unknown sections {unknown}; choose from {', '.join(SECTIONS)}")
    t0 = time.perf_counter()
    out: dict = {"sections": list(sections), "evaluation_starts": 50}
    if "pg" in sections:
        out["pg"] = pg_section(seeds, workers)
    if "stretch" in sections:
        out["stretch"] = stretch_section(seeds, workers)
    if "headroom" in sections:
        out["headroom"] = headroom_section(workers)
    if "q" in sections:
        out["q"] = q_section(workers)
    if "pg-ella" in sections:
        out["pg_ella"] = pg_ella_timing()
    out["seconds"] = time.perf_counter() - t0
    return out


def _pct(x: float) -> str:
    return f"{x:.0%}"


def report(f: dict) -> str:
    lines = ["sarl bench learning: deterministic policies on 50 held-out evaluation starts per task"]
    if "pg" in f:
        b3, b1 = f["pg"]["baselines"]["3"], f["pg"]["baselines"]["1"]
        lines.append(
            f"task 3 baselines: π_u {_pct(b3['pi_u']['success_rate'])}, random {_pct(b3['random']['success_rate'])}, "
            f"tuned controller {_pct(b3['tuned']['success_rate'])}"
        )
        for label, s in f["pg"]["runs"].items():
            algo, task = label.split("/")
            line = (
                f"  {algo:24s} task {task} from θ_u, {PG_BUDGET} trajectories: success {_pct(s['start_success'])} -> "
                f"median {_pct(s['final_success_median'])} "
                f"(seeds {', '.join(_pct(x) for x in s['final_success_runs'])}); "
                f"first >= 90% at {s['trajectories_to_90']}"
            )
            if task == "1":
                line += (
                    f"; return {s['final_return_median']:.1f} vs π_u {b1['pi_u']['mean_return']:.1f}, path "
                    f"{s['final_distance_median']:.2f} m vs π_u {b1['pi_u']['mean_distance']:.2f} m"
                )
            lines.append(line)
    if "stretch" in f:
        s = f["stretch"]
        lines.append(
            f"stretch: REINFORCE from θ = 0 on task 1, progress reward: evaluation success median "
            f"{_pct(s['final_success_median'])} (seeds {', '.join(_pct(x) for x in s['final_success_runs'])}), "
            f"curve {[_pct(x) for x in s['curve_median']]} at {s['curve_at']}"
        )
    if "headroom" in f:
        h = f["headroom"]
        lines.append(
            f"headroom over {len(h['tasks'])} sampled skid tasks: θ_u < 70% on {_pct(h['fraction_pi_u_below_70'])}, "
            f"tuned >= 90% on {_pct(h['fraction_tuned_at_least_90'])}, both on {_pct(h['fraction_headroom'])}; "
            f"mean success θ_u {_pct(h['mean_success']['pi_u'])}, mean-θ of tuned "
            f"{_pct(h['mean_success']['mean_tuned_theta'])}, tuned per task {_pct(h['mean_success']['tuned'])}"
        )
        for r in h["tasks"]:
            lines.append(
                f"  {r['name']:28s} θ_u {_pct(r['pi_u']['success_rate']):>4}  mean-θ "
                f"{_pct(r['mean_tuned_theta']['success_rate']):>4}  tuned {_pct(r['tuned']['success_rate']):>4}  "
                f"θ {np.round(r['tuned_theta'], 2).tolist()}"
            )
    if "q" in f:
        q = f["q"]
        for name in ("with_user", "without_user"):
            runs = q[name]
            lines.append(
                f"Q-learning task 1 {name.replace('_', ' ')} π_u: greedy success "
                + ", ".join(f"{n} episodes {_pct(runs[str(n)]['success_rate'])}" for n in q["checkpoints"])
                + f"; π_u alone {_pct(runs['pi_u']['success_rate'])}, random {_pct(runs['random']['success_rate'])}"
            )
    if "pg_ella" in f:
        p = f["pg_ella"]
        lines.append(
            "PG-ELLA observe (d=6, k=3): "
            + ", ".join(f"T = {T}: {s * 1e6:.0f} µs" for T, s in p["observe_s"].items())
            + f"; T=1000/T=10 {p['observe_ratio_T1000_T10']:.2f}x"
            + f"; memory at T=1000 {p['memory_bytes_T1000'] / 1024:.0f} KiB"
        )
    lines.append(f"(took {f['seconds']:.0f} s)")
    return "\n".join(lines)
