"""`sarl experiment lifelong|lifelong-family --over-services`: each chain through the real system
(docs/experiments.md, "Over the services").

One chain is one `sarl up` (the supervisor: a zenoh router, environment, world_control, learner, and one
agent for robot tb0) on a free loopback port, in synchronous mode. The learner runs the chain's settings,
the very `LearnerSettings` an in-process chain makes its learner from (`chains.settings`), handed to it as
its `--config` file; the environment trains under the chain's reward, and the agent's curriculum gives
each task stages of `eval_every` trajectories, each evaluated at its start (and the task's last at its end)
on the same held-out starts as in process. The record of a task is built from the agent's published
EpisodeMetrics, so it has the in-process record's shape (`chains.run_chain`) and the analyses read either.

Differences from the in-process chain, by construction: the agent draws each training episode from
(curriculum seed, robot, episode index) rather than one generator per chain, so the runs are statistically,
not bitwise, the same; evaluation returns are under the environment's (training) reward, success is the
same test. Update, which falls between two tasks, is not measured (its figure is Tune's).

- A chain of the friction study evaluates every stage at its start and end and θ_u beside (its
  curriculum as the study was first run over the services); its Final is each task's Tune.
- A chain of the family study runs with world_control serving the rescue family, so every task and
  trajectory carries its descriptor over the wire and the agent's policy query for a new task asks with
  it (the zero-shot start). Only what its record reads is evaluated: each stage's start and the task's end,
  and a last stage evaluates every task again (its Final) before one more trajectory of it.

A chain trained to criterion has a curriculum and record of its own (`over_services_criterion.py`).

Only the methods a learner runs as its own settings run over the services: not those whose start is set
from outside the learner (`chains.OUTSIDE_STARTS`), nor the oracle, which is not trained.
"""

from __future__ import annotations

import io
import json
import tempfile
from pathlib import Path

import numpy as np

from sarl.experiments.chains import LIFELONG, OUTSIDE_STARTS, STUDIES, ChainJob, job_dict, run_chain, settings
from sarl.experiments.over_services_criterion import criterion_curriculum, criterion_records, judged_alike
from services.agent.curriculum import Curriculum, Stage
from services.session import free_port

ROBOT = "tb0"


def run_lifelong_chain(job: ChainJob) -> dict:
    """The lifelong studies' job: one chain in process (`chains.run_chain`), or through `sarl up` when the
    job says `over_services`."""
    return run_chain_over_services(job) if job.over_services else run_chain(job)


def learner_config(job: ChainJob, directory: Path) -> list[str]:
    """The learner's arguments for the chain: its algorithm and `--config` file, written in `directory`."""
    if job.method in OUTSIDE_STARTS or job.method == "oracle":
        raise ValueError(f"{job.method} sets its starts from outside the learner: it runs in process only")
    chain = settings(job)
    path = directory / "learner.toml"
    path.write_text(chain.to_toml())
    return ["--algorithm", chain.algorithm, "--config", str(path)]


def curriculum(job: ChainJob) -> Curriculum:
    """The agent's curriculum: each task's stages of `eval_every` trajectories (module docstring)."""
    n = job.budget // job.eval_every
    algorithm = job.method if job.method in LIFELONG else job.base
    if job.study == "friction":
        stages = [Stage(tasks=(t,), episodes_per_task=job.eval_every, policy="learned", evaluate=job.n_eval)
                  for t in job.tasks for _ in range(n)]  # fmt: skip
    else:
        # Only what the record reads is evaluated: each stage's start, the task's end, and not θ_u (121 episodes
        # a task where there were 221 with eval_every 20 of a budget of 40 and 20 starts)
        stage = dict(policy="learned", evaluate=job.n_eval, evaluate_user=False)
        stages = [Stage(tasks=(t,), episodes_per_task=job.eval_every, evaluate_end=k == n - 1, **stage)
                  for t in job.tasks for k in range(n)]  # fmt: skip
        stages.append(Stage(tasks=job.tasks, episodes_per_task=1, evaluate_end=False, **stage))
    return Curriculum(stages=tuple(stages), default_algorithm=algorithm, seed=job.seed)  # type: ignore[arg-type]


def run_chain_over_services(job: ChainJob) -> dict:
    """The chain through `sarl up`; returns the record `chains.run_chain` returns, with Update and (for the
    friction study) Final equal to Tune (module docstring)."""
    family = job.study == "family"
    study = STUDIES[job.study]
    world = ["--family", study.family, "--seed", str(study.catalog_seed)] if family else []
    if job.criterion is not None:  # trained to criterion (over_services_criterion.py)
        hub: dict = {}
        metrics = _run_supervised(job, criterion_curriculum(job), world, hub)
        records = criterion_records(job, metrics, ROBOT, _evaluation)
        judged_alike(job, records, hub)
    else:
        metrics = _run_supervised(job, curriculum(job), world)
        records = records_from_metrics(job, metrics, final_stage=family)
    finals = [{"task": r["task"], **(r.pop("final") if family else r["curve"][-1])} for r in records]
    if job.log:
        _log_episodes(job, metrics, records)
    return {"job": job_dict(job), "tasks": records, "final": finals}


def _run_supervised(job: ChainJob, curriculum: Curriculum, world: list[str], hub: dict | None = None) -> list:
    """Run `curriculum` through one supervised system; the agent's EpisodeMetrics. `hub`, if given, gets the
    learner's last checkpoint's bookkeeping (its hub.json, written as it stopped)."""
    from deploy.supervisor import Supervisor
    from sarl.metrics_watcher import MetricsWatcher

    watcher, log = MetricsWatcher(), io.StringIO()
    with tempfile.TemporaryDirectory(prefix="sarl-chain-") as tmp:
        path = Path(tmp) / "curriculum.json"
        path.write_text(curriculum.model_dump_json())
        extra = {
            "learner": [*learner_config(job, Path(tmp)), "--checkpoint-dir", str(Path(tmp) / "learner")],
            "environment": ["--reward", job.reward],
            "world_control": world,
            # a restarted agent (taken for hung on a busy host) resumes its run instead of starting it over
            f"agent/{ROBOT}": ["--curriculum", str(path), "--sync", "--state-dir", str(Path(tmp) / "agent")],
        }
        sup = Supervisor(robots=(ROBOT,), listen=(f"tcp/127.0.0.1:{free_port()}",), out=log, extra_args=extra)
        try:
            sup.start(on_router=watcher.attach)
            sup.run(until=lambda: sup.finished("agent"))
            if sup.failure:
                raise RuntimeError(f"{job.name}: {sup.failure}\n{log.getvalue()[-2000:]}")
        finally:
            sup.stop()
        if hub is not None:
            hub.update(json.loads((Path(tmp) / "learner" / "hub.json").read_text()))
    restarts = {c.name: c.restarts for c in sup.children if c.restarts}
    if restarts:  # its metrics may hold an evaluation twice: the records would not be the chain's
        lines = [ln for ln in log.getvalue().splitlines() if "restarting" in ln or "exited" in ln]
        raise RuntimeError(f"{job.name}: restarted during the chain ({restarts}): " + " | ".join(lines[-5:]))
    return watcher.items


def _log_episodes(job: ChainJob, metrics: list, records: list[dict]) -> None:
    """The chain's episodes.csv rows, as the in-process chain writes them: each training episode the
    agent published, then each task's evaluations."""
    from sarl.experiments.episode_log import EpisodeLog

    log = EpisodeLog(job.log)  # type: ignore[arg-type]
    try:
        for record in records:
            trained = [m for m in metrics if m.task_index == record["task"] and not m.evaluation and m.robot == ROBOT]
            for n, m in enumerate(trained):
                log.training(job.name, job.method, job.seed, record["task"], n, m, record["position"])
            for n, e in zip(record["at"], record["curve"], strict=True):
                log.evaluation(job.name, job.method, job.seed, record["task"], n, e, record["position"])
    finally:
        log.close()


def records_from_metrics(job, metrics: list, final_stage: bool = False) -> list[dict]:
    """Per task, the evaluation curve at 0, eval_every, ..., budget trajectories from the agent's metrics:
    each stage's `start` evaluation, and the last stage's `end`; with `final_stage`, the curriculum's last
    stage (a family chain's, `curriculum`) gives the task's `final` too."""
    evaluations: dict[int, list[list]] = {}
    for m in metrics:
        if m.evaluation in ("start", "end") and m.robot == ROBOT:
            stages = evaluations.setdefault(m.task_index, [])
            started = sum(e.evaluation == "start" for e in stages[-1]) if stages else job.n_eval
            if m.evaluation == "start" and started >= job.n_eval:
                stages.append([])  # a stage's start evaluations, then its end's if it has them
            stages[-1].append(m)
    records, trained = [], job.budget // job.eval_every
    for position, index in enumerate(job.tasks):
        name = STUDIES[job.study].task(index).name
        stages = evaluations.get(index, [])
        if len(stages) != trained + final_stage or len(stages[trained - 1]) != 2 * job.n_eval:
            raise RuntimeError(f"{job.name}: task {index} has {len(stages)} evaluated stages, the last trained "
                               f"one with {len(stages[trained - 1]) if stages else 0} evaluations")  # fmt: skip
        points = [stage[: job.n_eval] for stage in stages[:trained]] + [stages[trained - 1][job.n_eval :]]
        at = list(range(0, job.budget + 1, job.eval_every))
        record = {"position": position, "task": index, "name": name, "at": at,
                  "curve": [_evaluation(p) for p in points]}  # fmt: skip
        if final_stage:
            record["final"] = _evaluation(stages[trained][: job.n_eval])
        records.append(record)
    return records


def _evaluation(episodes: list) -> dict:
    return {
        "success_rate": float(np.mean([m.success for m in episodes])),
        "mean_return": float(np.mean([m.total_reward for m in episodes])),
        "mean_steps": float(np.mean([m.steps for m in episodes])),
        "episodes": len(episodes),
        "mean_distance": float(np.mean([m.distance_driven for m in episodes])),
    }
