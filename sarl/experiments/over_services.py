"""`sarl experiment lifelong --over-services`: each chain through the real system (docs/experiments.md,
"Over the services").

One chain is one `sarl up` (the supervisor: a zenoh router, environment, world_control, learner, and one
agent for robot tb0) on a free loopback port, in synchronous mode. The learner runs the chain's method as
its own options (`--set reinforce.transfer=previous`, PG-ELLA with `pg.initial=user`, ...), the
environment trains under the chain's reward, and the agent's curriculum gives each task two stages of
`eval_every` trajectories, each evaluated at its start and end on the same held-out starts as in process.
The record of a task is built from the agent's published EpisodeMetrics, so it has the in-process record's
shape (`chains.run_chain`) and `lifelong.analyze` reads either.

Differences from the in-process chain, by construction: the agent draws each training episode from
(curriculum seed, robot, episode index) rather than one generator per chain, so the runs are statistically,
not bitwise, the same; evaluation returns are under the environment's (training) reward, success is the
same test; the agent also evaluates θ_u at each stage of a friction chain (ignored here; a family chain's
curriculum leaves it out).

A chain of the family study (`family_chains.FamilyChainJob`, `lifelong --family rescue --over-services`)
runs the same way with world_control serving the rescue family, so every task and trajectory carries its
descriptor over the wire and the agent's policy query for a new task asks with it (the zero-shot start).
Its methods are the learner's own options (scratch, zero, previous, mean, pg-ella, lpg-ftw); a last stage
evaluates every task again (its Final) before one more trajectory of it. Update, which falls between two
tasks, is not measured over the services (its figure is Tune's).
"""

from __future__ import annotations

import io
import tempfile
from pathlib import Path

import numpy as np

from sarl.experiments import family_chains
from sarl.experiments.chains import ChainJob, job_dict
from schemas.messages import TaskSpec
from services.agent.curriculum import Curriculum, Stage
from services.learner.enac import ENAC
from services.session import free_port

ROBOT = "tb0"


def learner_args(job: ChainJob) -> list[str]:
    """The learner's command line for the chain's method and base learner."""
    if job.method == "pg-ella":
        sets = [f"pg-ella.base={job.base}", "pg-ella.pg.initial=user", f"pg-ella.k={job.k}"]
        if job.base == "enac":
            sets.append(f"pg-ella.pg.batch_size={ENAC.default_config.batch_size}")
        if job.observe_tasks is not None:
            sets.append(f"pg-ella.observe_tasks={job.observe_tasks}")
        sets += [f"pg-ella.{k}={_toml(v)}" for k, v in job.pg_ella.items()]
        algorithm = "pg-ella"
    else:
        transfer = job.method if job.method in ("previous", "mean") else "none"
        sets, algorithm = [f"{job.base}.initial=user", f"{job.base}.transfer={transfer}"], job.base
    return ["--algorithm", algorithm, *[arg for s in sets for arg in ("--set", s)]]


#: The family study's methods that are a learner's own options, and so run over the services.
FAMILY_METHODS = ("scratch", "zero", "previous", "mean", "pg-ella", "lpg-ftw")


def family_learner_args(job: family_chains.FamilyChainJob) -> list[str]:
    """The learner's command line for a family chain: its method's learner on the rich features."""
    if job.method not in FAMILY_METHODS:
        raise ValueError(f"{job.method} sets its starts from outside the learner: it runs in process only")
    pg = family_chains.pg_config(job)
    own = {"features": pg.features, "mirror": False, "initial": pg.initial, "transfer": pg.transfer,
           "batch_size": pg.batch_size, **job.pg}  # fmt: skip
    if job.method in family_chains.LIFELONG:
        sets = [f"{job.method}.base={job.base}", f"{job.method}.k={job.k}"]
        sets += [f"{job.method}.{k}={_toml(v)}" for k, v in job.learner.items()]
        sets += [f"{job.method}.pg.{k}={_toml(v)}" for k, v in own.items()]
        algorithm = job.method
    else:
        sets, algorithm = [f"{job.base}.{k}={_toml(v)}" for k, v in own.items()], job.base
    return ["--algorithm", algorithm, *[arg for s in sets for arg in ("--set", s)]]


def family_curriculum(job: family_chains.FamilyChainJob) -> Curriculum:
    """Each task's stages of `eval_every` trajectories, then one stage over every task whose start
    evaluation is the task's Final."""
    # Only what the record reads is evaluated: each stage's start, the task's end, and not θ_u (121 episodes
    # a task where there were 221 with eval_every 20 of a budget of 40 and 20 starts)
    n, stage = job.budget // job.eval_every, dict(policy="learned", evaluate=job.n_eval, evaluate_user=False)
    stages = [Stage(tasks=(t,), episodes_per_task=job.eval_every, evaluate_end=k == n - 1, **stage)
              for t in job.tasks for k in range(n)]  # fmt: skip
    stages.append(Stage(tasks=job.tasks, episodes_per_task=1, evaluate_end=False, **stage))
    algorithm = job.method if job.method in family_chains.LIFELONG else job.base
    return Curriculum(stages=tuple(stages), default_algorithm=algorithm, seed=job.seed)  # type: ignore[arg-type]


def _toml(value) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)


def chain_curriculum(job: ChainJob) -> Curriculum:
    stages = tuple(
        Stage(tasks=(task.index,), episodes_per_task=job.eval_every, policy="learned", evaluate=job.n_eval)
        for task in job.tasks
        for _ in range(job.budget // job.eval_every)
    )
    algorithm = "pg-ella" if job.method == "pg-ella" else job.base
    return Curriculum(stages=stages, default_algorithm=algorithm, seed=job.seed)  # type: ignore[arg-type]


def run_chain_over_services(job: ChainJob) -> dict:
    """The chain through `sarl up`; returns the record `chains.run_chain` returns (without PG-ELLA's
    model re-evaluations, which need the learner's internals)."""
    metrics = _run_supervised(job, chain_curriculum(job), learner_args(job), [])
    records = records_from_metrics(job, metrics)
    if job.log:
        _log_episodes(job, metrics, records)
    return {"job": job_dict(job), "tasks": records, "reverse": []}


def run_family_chain_over_services(job: family_chains.FamilyChainJob) -> dict:
    """A family chain through `sarl up --family rescue`; the record `family_chains.run_family_chain`
    returns, with Update = Tune (see the module docstring)."""
    world = ["--family", family_chains.FAMILY, "--seed", str(family_chains.CATALOG_SEED)]
    metrics = _run_supervised(job, family_curriculum(job), family_learner_args(job), world)
    records = records_from_metrics(job, metrics, final_stage=True)
    finals = [{"task": r["task"], **r.pop("final")} for r in records]
    if job.log:
        _log_episodes(job, metrics, records)
    return {"job": family_chains.job_dict(job), "tasks": records, "final": finals}


def _run_supervised(job, curriculum: Curriculum, learner: list[str], world: list[str]) -> list:
    """Run `curriculum` through one supervised system; the agent's EpisodeMetrics."""
    from deploy.supervisor import Supervisor
    from sarl.metrics_watcher import MetricsWatcher

    watcher, log = MetricsWatcher(), io.StringIO()
    with tempfile.TemporaryDirectory(prefix="sarl-chain-") as tmp:
        path = Path(tmp) / "curriculum.json"
        path.write_text(curriculum.model_dump_json())
        extra = {
            "learner": [*learner, "--checkpoint-dir", str(Path(tmp) / "learner")],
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
    stage (`family_curriculum`) gives the task's `final` too."""
    evaluations: dict[int, list[list]] = {}
    for m in metrics:
        if m.evaluation in ("start", "end") and m.robot == ROBOT:
            stages = evaluations.setdefault(m.task_index, [])
            started = sum(e.evaluation == "start" for e in stages[-1]) if stages else job.n_eval
            if m.evaluation == "start" and started >= job.n_eval:
                stages.append([])  # a stage's start evaluations, then its end's if it has them
            stages[-1].append(m)
    records, trained = [], job.budget // job.eval_every
    for position, task in enumerate(job.tasks):
        index = task.index if isinstance(task, TaskSpec) else task
        name = task.name if isinstance(task, TaskSpec) else family_chains.family_task(task).name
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
