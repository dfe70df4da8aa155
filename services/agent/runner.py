"""The agent's work without a network: a curriculum of episodes, each one `rollout`, each trajectory
handed on. The agent service gives it a learner link over zenoh (policy cache, outbox); in-process runs
(tests, benchmarks, experiments) give it a `LockstepEnv` and a learner directly, so both paths run the
same code:

    env = LockstepEnv(RescueEnvCore(), "tb0")
    learner = InProcessLearner(Reinforce())
    agent = AgentRunner(env, curriculum, learner, select_task=lambda i: env.set_task(catalog.get(i)))
    agent.run()
"""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from schemas.errors import SarlError
from schemas.keys import DEFAULT_ROBOT
from schemas.messages import CheckTag, PolicyParams, TaskSpec, Trajectory
from services.agent.curriculum import Curriculum, Stage, UserPolicies, choose_policy
from services.agent.evaluation import check_seeds, evaluation_seeds
from services.agent.progress import Progress
from services.agent.rollout import Env, EpisodeLost, EpisodeTag, Preempted, StopRequested, rollout
from services.criterion import solves
from services.learner.verdicts import Verdicts


def new_run_id() -> str:
    """Names one agent run: sequence numbers restart at 0 when a restarted agent starts a new one."""
    return f"{os.getpid()}-{time.time_ns()}"


#: Added to a fold rollout's number for its generator's key: a stream apart from the training episodes'.
FOLD_STREAM = 2**40


def episode_rng(curriculum_seed: int, robot: str, index: int) -> np.random.Generator:
    """The generator of a run's training episode number `index` (0, 1, 2, ...: its trajectory's seq where
    the run sends nothing else, `AgentRunner.trained`), for its start and its policy noise, from
    (curriculum seed, robot, index) alone: an agent that resumes at training episode k, or runs it again
    after the environment lost it, draws what an undisturbed run drew there (evaluations, checks and
    abandoned attempts do not shift it), and two robots of one curriculum draw differently. Fold rollouts
    draw from `FOLD_STREAM` + their own number."""
    robot_key = int.from_bytes(hashlib.sha256(robot.encode()).digest()[:8], "little")
    return np.random.default_rng(np.random.SeedSequence([curriculum_seed, robot_key, index]))


def episode_start(curriculum_seed: int, robot: str, index: int) -> tuple[np.random.Generator, int]:
    """(the episode's generator, the seed its start is drawn from): the seed is the generator's first draw,
    the rest goes to the policy's noise. A recording keeps the seed to run the episode again."""
    rng = episode_rng(curriculum_seed, robot, index)
    return rng, int(rng.integers(2**62))


class NoProgress(SarlError, RuntimeError):
    """Episode after episode was lost: the agent cannot make progress (its process should exit non-zero,
    so that a supervisor restarts it)."""


class LearnerLink(Protocol):
    """Where the runner's policies come from and where its trajectories go: the learner service over zenoh
    (`service.AgentService`) or a learner in this process (`InProcessLearner`)."""

    def policy(self, task: int) -> PolicyParams | None:
        """The learner's policy for a training episode on `task` (None: none yet)."""

    def evaluation_policy(self, task: int) -> PolicyParams | None:
        """The policy to evaluate: the learner's after every trajectory sent so far."""

    def send(self, traj: Trajectory) -> object:
        """Hand a finished training episode on."""


@dataclass
class InProcessLearner:
    """A learner of this process as the runner's `LearnerLink` (`learner` None: no policy, as before the
    learner's first publication). `sent` keeps every trajectory handed on when `keep` is set. Check
    episodes go to `verdicts`, as in the learner service (services/learner/core.py)."""

    learner: Any = None  # consume(trajectory), policy_params(task, version)
    keep: bool = False
    sent: list[Trajectory] = field(default_factory=list)
    verdicts: Verdicts = field(default_factory=Verdicts)

    def policy(self, task: int) -> PolicyParams | None:
        return None if self.learner is None else self.learner.policy_params(task, 0)

    def evaluation_policy(self, task: int) -> PolicyParams | None:
        return self.policy(task)

    def send(self, traj: Trajectory) -> None:
        if self.keep:
            self.sent.append(traj)
        if self.learner is None:
            return
        if traj.check is not None:  # judged by, never learned from, as the learner service does
            self.verdicts.take(traj, self.learner)
            return
        if self.verdicts.judged:
            self.verdicts.before(traj, self.learner)
        self.learner.consume(traj)


@dataclass
class RunHooks:
    """What a run tells its owner, each optional: a task applied (its index, its TaskSpec), an evaluation
    episode (and its phase), an abandoned episode (its number, why), a curriculum step done (to persist)."""

    on_task: Callable[[int, TaskSpec], object] | None = None
    on_evaluation: Callable[[Trajectory, str], object] | None = None
    on_lost: Callable[[int, Exception], object] | None = None
    on_progress: Callable[[Progress], object] | None = None


@dataclass
class AgentRunner:
    env: Env
    curriculum: Curriculum
    learner: LearnerLink
    select_task: Callable[[int], TaskSpec]  # apply task i to the environment; returns what was applied
    robot: str = DEFAULT_ROBOT
    user: UserPolicies = field(default_factory=UserPolicies)
    stop: Callable[[], bool] | None = None
    run_id: str = field(default_factory=new_run_id)
    hooks: RunHooks = field(default_factory=RunHooks)
    max_lost_in_a_row: int = 5

    def __post_init__(self) -> None:
        self.episode = 0
        self.seq = 0
        self.trained = 0  # training episodes sent (their draws' index, `episode_rng`)
        self.folded = 0  # fold rollouts sent (theirs, after FOLD_STREAM)
        self.lost = 0  # episodes abandoned because the environment stopped answering
        self.units_done = 0  # curriculum steps completed (`_units`)
        self.task_solved = False  # the task in progress met its stage's criterion (`_check`)
        self.last_check = 0  # the task's training episodes at its last check

    def run_episode(self, task: int, stage: Stage, episode_on_task: int, check: CheckTag | None = None) -> Trajectory:
        """One episode of the curriculum on `task` (already selected); emits and returns its trajectory. With
        `check` (a fold rollout), it is sent tagged, and draws from its own stream."""
        params = self.learner.policy(task)
        index = self.trained if check is None else FOLD_STREAM + self.folded
        policy, source = choose_policy(params, stage, episode_on_task, self.curriculum.default_algorithm, self.user)

        def one() -> Trajectory:  # the tag is read per attempt: a lost one moves the episode number on
            tag = EpisodeTag(
                robot=self.robot,
                episode=self.episode,
                seq=self.seq,
                run=self.run_id,
                task=task,
                source=source,
                algorithm=None if params is None else params.algorithm,
                version=-1 if params is None else params.version,
            )
            rng, seed = episode_start(self.curriculum.seed, self.robot, index)
            return rollout(self.env, policy, rng, tag, seed, self.curriculum.max_steps, stop=self.stop)

        traj = self._attempt(one, task)
        if check is not None:
            traj = traj.model_copy(update={"check": check})
        self.learner.send(traj)
        self.seq += 1
        self.episode += 1
        self.trained += check is None
        self.folded += check is not None
        return traj

    def _attempt(self, run_one: Callable[[], Trajectory], task: int) -> Trajectory:
        """`run_one()` until an episode completes. A lost episode (`EpisodeLost`) is abandoned: counted,
        never emitted, and its number is not reused (a late StepResult of it is then stale). Before the
        next attempt `task` is applied again: a restarted environment comes up on its default task. After
        `max_lost_in_a_row` in a row the environment is taken for gone: NoProgress. A preempted episode
        (teleop took the robot) is abandoned the same way but does not count toward that."""
        failures = 0
        while failures < self.max_lost_in_a_row:
            try:
                return run_one()
            except EpisodeLost as exc:
                self.lost += 1
                if self.hooks.on_lost is not None:
                    self.hooks.on_lost(self.episode, exc)
                self.episode += 1
                if self.stop is not None and self.stop():  # lost to a stop (a SIGTERM): a stop, not a failure
                    raise StopRequested(f"stopped after episode {self.episode - 1} was lost") from exc
                if isinstance(exc, Preempted):  # the environment answers: not a sign that it is gone
                    continue
                failures += 1
                self._reapply(task)
        raise NoProgress(f"{self.max_lost_in_a_row} episodes in a row lost; the environment is not answering")

    def _reapply(self, task: int) -> None:
        try:
            self.select_task(task)
        except StopRequested:
            raise
        except Exception as exc:  # any failure here is the next attempt's to report
            if self.hooks.on_lost is not None:
                self.hooks.on_lost(self.episode, EpisodeLost(f"task {task} not applied again: {exc}"))

    def evaluate(self, task: int, stage: Stage, phase: str) -> list[Trajectory]:
        """Evaluation episodes (services/agent/evaluation.py): the deterministic version of the policy the
        task starts from (`start`), has now (`during`), ends with (`end`) or of π_u (`user`), once from each of
        the first `stage.evaluate` evaluation starts; a `check` (train to criterion) runs the policy `end`
        would on the stage's check starts, a `user-check` π_u on them. Handed to `hooks.on_evaluation`; only
        checks go to the learner too, tagged (`_tell`)."""
        params = self.learner.evaluation_policy(task)
        if phase in ("user", "user-check"):
            policy, source = self.user.gaussian(), "user"
        else:
            k = 0 if phase == "start" else stage.episodes_per_task + stage.user_episodes
            policy, source = choose_policy(params, stage, k, self.curriculum.default_algorithm, self.user)
        deterministic, rng = policy.deterministic(), np.random.default_rng(0)
        out = []
        learned = params is not None and source != "user"
        checking = phase in ("check", "user-check")
        seeds = check_seeds(stage.check_starts) if checking else evaluation_seeds(stage.evaluate)
        for seed in seeds:

            def one(seed: int = seed) -> Trajectory:
                tag = EpisodeTag(
                    robot=self.robot,
                    episode=self.episode,
                    run=self.run_id,
                    task=task,
                    source=source,
                    algorithm=params.algorithm if learned else None,
                    version=params.version if learned else -1,
                )
                return rollout(self.env, deterministic, rng, tag, seed, self.curriculum.max_steps, stop=self.stop)

            traj = self._attempt(one, task)
            self.episode += 1
            if self.hooks.on_evaluation is not None:
                self.hooks.on_evaluation(traj, phase)
            out.append(traj)
        return out

    def _evaluate_user(self, task: int, stage: Stage) -> None:
        """θ_u's evaluation beside the task's, when the task does not start from θ_u anyway (PG only)."""
        if self.curriculum.default_algorithm == "q-learning" or not stage.evaluate_user:
            return
        _, source = choose_policy(self.learner.policy(task), stage, 0, self.curriculum.default_algorithm, self.user)
        if source != "user":
            self.evaluate(task, stage, "user")

    def _check(self, task: int, stage: Stage, k: int) -> None:
        """A train-to-criterion check after `k` training episodes of the task (skipped once it is solved): the
        task is solved when its policy succeeds on at least `stage.criterion` of the check starts. The
        learner hears every check episode (and, with `check_user`, θ_u's on the same starts at the first),
        so that it judges the task as the agent does (services/learner/verdicts.py)."""
        if self.task_solved:
            return
        if k == 0 and stage.check_user:
            self._tell(self.evaluate(task, stage, "user-check"), "user", k, stage)
        episodes = self.evaluate(task, stage, "check")
        self.task_solved = solves(sum(t.success for t in episodes), len(episodes), stage.criterion)  # type: ignore[arg-type]
        self.last_check = k
        self._tell(episodes, "check", k, stage)

    def _tell(self, episodes: list[Trajectory], kind: str, k: int, stage: Stage) -> None:
        """Check episodes to the learner, tagged and numbered as trajectories of this run."""
        for i, traj in enumerate(episodes):
            tag = CheckTag(kind=kind, trained=k, round=len(episodes), index=i, criterion=stage.criterion,
                           cap=stage.episodes_per_task)  # type: ignore[arg-type]  # fmt: skip
            self.learner.send(traj.model_copy(update={"seq": self.seq, "check": tag}))
            self.seq += 1

    def _fold(self, task: int, stage: Stage) -> None:
        """The task's fold rollouts (`stage.fold_rollouts`): fresh episodes of its trained policy, which the
        learner folds the task from instead of its last session (LPG-FTW's `fold_rollouts`)."""
        for i in range(stage.fold_rollouts):
            tag = CheckTag(kind="fold", trained=self.last_check, round=stage.fold_rollouts, index=i,
                           criterion=stage.criterion, cap=stage.episodes_per_task, solved=self.task_solved)  # type: ignore[arg-type]  # fmt: skip
            self.run_episode(task, stage, stage.episodes_per_task + stage.user_episodes, check=tag)

    def _train(self, task: int, stage: Stage, k: int) -> None:
        if not self.task_solved:
            self.run_episode(task, stage, k)

    def _during(self, task: int, stage: Stage) -> None:
        if not self.task_solved:
            self.evaluate(task, stage, "during")

    def _end(self, task: int, stage: Stage) -> None:
        """The task's end evaluation, unless under `evaluate_every` a solved task's policy was evaluated at the
        count it stopped at (its start, or a `during` evaluation there)."""
        every = stage.evaluate_every
        if not (every and self.task_solved and self.last_check % every == 0):
            self.evaluate(task, stage, "end")

    def _units(self, task: int, stage: Stage) -> list[Callable[[], object]]:
        """The steps of one task's part of the curriculum, in order: evaluations, checks and training
        episodes. The count depends on the stage alone, so a resumed run can skip the ones already done;
        under a criterion, the checks and episodes after the task is solved do nothing."""
        units: list[Callable[[], object]] = []
        if stage.evaluate:
            units.append(lambda: self._evaluate_user(task, stage))
            units.append(lambda: self.evaluate(task, stage, "start"))
        every = stage.evaluate_every if stage.evaluate else None
        for k in range(stage.episodes_per_task + 1):
            if every and 0 < k < stage.episodes_per_task and k % every == 0:
                units.append(lambda: self._during(task, stage))
            if stage.criterion is not None and k % stage.check_every == 0:
                units.append(lambda k=k: self._check(task, stage, k))
            if k < stage.episodes_per_task:
                units.append(lambda k=k: self._train(task, stage, k))
        if stage.criterion is not None and stage.fold_rollouts:
            units.append(lambda: self._fold(task, stage))
        if stage.evaluate and stage.evaluate_end:
            units.append(lambda: self._end(task, stage))
        return units

    def progress(self) -> Progress:
        return Progress(run=self.run_id, episode=self.episode, seq=self.seq, units_done=self.units_done,
                        task_solved=self.task_solved, trained=self.trained, folded=self.folded,
                        last_check=self.last_check)  # fmt: skip

    def resume(self, progress: Progress) -> None:
        """Continue a run where `progress` left it: the same run id and sequence numbers (so the learner's
        exactly-once count goes on), the same episode numbers and draws, the curriculum's next step."""
        self.run_id, self.episode, self.seq = progress.run, progress.episode, progress.seq
        self.units_done, self.task_solved = progress.units_done, progress.task_solved
        # a file from before checks were sent has none: every seq was a training episode's
        self.trained = progress.seq if progress.trained < 0 else progress.trained
        self.folded, self.last_check = progress.folded, progress.last_check

    def run(self) -> int:
        """The whole curriculum (from `units_done` on, after a `resume`); returns the number of episodes done
        (evaluation ones included). Raises rollout.StopRequested on stop. A stage with `evaluate` > 0
        evaluates each task before and after its episodes, and θ_u too when the task does not start from it
        (PG only). `hooks.on_progress` is told after every step."""
        first = 0
        for stage in self.curriculum.stages:
            for task in stage.tasks:
                units = self._units(task, stage)
                todo = [(first + i, unit) for i, unit in enumerate(units) if first + i >= self.units_done]
                first += len(units)
                if not todo:
                    continue
                if todo[0][0] == first - len(units):  # the task's first step: nothing of it is solved yet
                    self.task_solved = False
                spec = self.select_task(task)
                if self.hooks.on_task is not None:
                    self.hooks.on_task(task, spec)
                for index, unit in todo:
                    unit()
                    self.units_done = index + 1
                    if self.hooks.on_progress is not None:
                        self.hooks.on_progress(self.progress())
        return self.episode
