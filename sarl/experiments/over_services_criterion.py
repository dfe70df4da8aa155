"""A family chain trained to criterion through `sarl up` (docs/experiments.md, "Over the services"): its
curriculum and its record, the one `chains._train_task` makes in process.

Each task is one stage with the chain's criterion, check interval and check starts, its cap the chain's
budget, evaluated on the report's starts at its start, every `eval_every` trajectories (`during`) and where
it stopped (`end`); a last stage evaluates every task again (its Final). The agent sends its checks (and
θ_u's on the check starts, for a learner that may fall back) and its fold rollouts to the learner as
tagged trajectories, so the learner judges and folds each task as the in-process chain tells it to
(services/learner/verdicts.py).

What differs from the in-process record: no θ per task (the agent's metrics do not carry it, so
`lifelong_criterion.agreement` has nothing of these chains), and no Update.
"""

from __future__ import annotations

import numpy as np

from sarl.experiments.chains import LIFELONG, STUDIES, ChainJob, settings
from services.agent.curriculum import Curriculum, Stage
from services.criterion import solves


def criterion_curriculum(job: ChainJob) -> Curriculum:
    """The agent's curriculum for a chain with a criterion (module docstring)."""
    config = settings(job).config
    stage = dict(policy="learned", evaluate=job.n_eval, evaluate_user=False)
    trained = dict(criterion=job.criterion, check_every=job.check_every, check_starts=job.n_check,
                   evaluate_every=job.eval_every, check_user=bool(getattr(config, "fallback", False)),
                   fold_rollouts=int(getattr(config, "fold_rollouts", 0)))  # fmt: skip
    stages = [Stage(tasks=(t,), episodes_per_task=job.budget, **stage, **trained) for t in job.tasks]
    stages.append(Stage(tasks=job.tasks, episodes_per_task=1, evaluate_end=False, **stage))
    algorithm = job.method if job.method in LIFELONG else job.base
    return Curriculum(stages=tuple(stages), default_algorithm=algorithm, seed=job.seed)  # type: ignore[arg-type]


def criterion_records(job: ChainJob, metrics: list, robot: str, evaluation) -> list[dict]:
    """Per task, the in-process criterion record from the agent's EpisodeMetrics (in the order it sent
    them): the curve at 0, every `eval_every` and where the task stopped, held to the cap; the checks
    [[n, success rate], ...]; solved, trajectories, check_episodes; and `final` (the last stage's
    evaluation). `evaluation(episodes)` makes one curve point. RuntimeError naming the task when its
    metrics are not a whole chain's."""
    records, fold = [], int(getattr(settings(job).config, "fold_rollouts", 0))
    for position, index in enumerate(job.tasks):
        mine = [m for m in metrics if m.task_index == index and m.robot == robot]
        groups = _groups(mine)
        starts = [g for g in groups if g[0] == "start"]
        checks = [g for g in groups if g[0] == "check"]
        if len(starts) != 2 or not checks or any(len(g[2]) != job.n_eval for g in groups if "check" not in g[0]):
            raise RuntimeError(f"{job.name}: task {index}'s metrics are not a whole chain's: {len(starts)} start "
                               f"evaluations (2 expected) and {len(checks)} checks")  # fmt: skip
        final = starts.pop()
        curve = [g for g in groups if g[0] in ("start", "during", "end") and g is not final]
        rates = [[n, float(np.mean([m.success for m in episodes]))] for _, n, episodes in checks]
        solved = solves(sum(m.success for m in checks[-1][2]), len(checks[-1][2]), job.criterion)  # type: ignore[arg-type]
        stopped = rates[-1][0] if solved else job.budget
        at, points = [n for _, n, _ in curve], [evaluation(episodes) for _, _, episodes in curve]
        if stopped < job.budget:
            at, points = [*at, job.budget], [*points, points[-1]]
        checked = sum(len(e) for phase, _, e in groups if phase in ("check", "user-check"))
        record = {"position": position, "task": index, "name": STUDIES[job.study].task(index).name, "at": at,
                  "curve": points, "checks": rates, "solved": solved, "trajectories": stopped,
                  "check_episodes": checked, "final": evaluation(final[2])}  # fmt: skip
        if fold:
            record["fold_episodes"] = fold
        records.append(record)
    return records


def judged_alike(job: ChainJob, records: list[dict], hub: dict) -> None:
    """The learner judged every task as the agent did (its checkpoint's verdicts against the records);
    RuntimeError naming the tasks where not, since its basis would then hold other tasks than the record
    says. Each record gets the learner's verdict (`learner_solved`)."""
    ended = {int(t): bool(s) for t, s in hub.get("verdicts", {}).get("ended", {}).items()}
    for r in records:
        r["learner_solved"] = ended.get(r["task"])
    wrong = [r["task"] for r in records if r["learner_solved"] != r["solved"]]
    if wrong:
        said = {t: ended.get(t) for t in wrong}
        raise RuntimeError(f"{job.name}: the learner judged tasks {wrong} otherwise than the agent ({said})")


def _groups(metrics: list) -> list[tuple[str, int, list]]:
    """A task's evaluation episodes in runs of one phase, each with the training episodes before it."""
    groups: list[tuple[str, int, list]] = []
    trained = 0
    for m in metrics:
        if not m.evaluation:
            trained += 1
            continue
        last = groups[-1] if groups else None
        if last is not None and last[0] == m.evaluation and last[1] == trained:
            last[2].append(m)
        else:
            groups.append((m.evaluation, trained, [m]))
    return groups
