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
from schemas.messages import PolicyParams, TaskSpec, Trajectory
from services.agent.curriculum import Curriculum, Stage, UserPolicies, choose_policy
from services.agent.evaluation import check_seeds, evaluation_seeds
from services.agent.progress import Progress
from services.agent.rollout import Env, EpisodeLost, EpisodeTag, Preempted, StopRequested, rollout


def new_run_id() -> str:
    """Names one agent run: sequence numbers restart at 0 when a restarted agent starts a new one."""
    return f"{os.getpid()}-{time.time_ns()}"


def episode_rng(curriculum_seed: int, robot: str, index: int) -> np.random.Generator:
    """The generator of a run's training episode number `index` (0, 1, 2, ...: its trajectory's seq), for
    its start and its policy noise, from (curriculum seed, robot, index) alone: an agent that resumes at
    training episode k, or runs it again after the environment lost it, draws what an undisturbed run drew
    there (evaluations and abandoned attempts do not shift it), and two robots of one curriculum draw
    differently."""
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
    learner's first publication). `sent` keeps every trajectory handed on when `keep` is set."""

    learner: Any = None  # consume(trajectory), policy_params(task, version)
    keep: bool = False
    sent: list[Trajectory] = field(default_factory=list)

    def policy(self, task: int) -> PolicyParams | None:
        return None if self.learner is None else self.learner.policy_params(task, 0)

    def evaluation_policy(self, task: int) -> PolicyParams | None:
        return self.policy(task)

    def send(self, traj: Trajectory) -> None:
        if self.keep:
            self.sent.append(traj)
        if self.learner is not None:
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
        self.lost = 0  # episodes abandoned because the environment stopped answering
        self.units_done = 0  # curriculum steps completed (`_units`)
        self.task_solved = False  # the task in progress met its stage's criterion (`_check`)

    def run_episode(self, task: int, stage: Stage, episode_on_task: int) -> Trajectory:
        """One episode of the curriculum on `task` (already selected); emits and returns its trajectory."""
        params = self.learner.policy(task)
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
            rng, seed = episode_start(self.curriculum.seed, self.robot, self.seq)
            return rollout(self.env, policy, rng, tag, seed, self.curriculum.max_steps, stop=self.stop)

        traj = self._attempt(one, task)
        self.learner.send(traj)
        self.seq += 1
        self.episode += 1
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
        task starts from (`start`), ends with (`end`) or of π_u (`user`), once from each of the first
        `stage.evaluate` evaluation starts; a `check` (train to criterion) runs the policy `end` would on the
        stage's check starts. Handed to `hooks.on_evaluation`, never to the learner."""
        params = self.learner.evaluation_policy(task)
        if phase == "user":
            policy, source = self.user.gaussian(), "user"
        else:
            k = 0 if phase == "start" else stage.episodes_per_task + stage.user_episodes
            policy, source = choose_policy(params, stage, k, self.curriculum.default_algorithm, self.user)
        deterministic, rng = policy.deterministic(), np.random.default_rng(0)
        out = []
        learned = params is not None and source != "user"
        seeds = check_seeds(stage.check_starts) if phase == "check" else evaluation_seeds(stage.evaluate)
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

    def _check(self, task: int, stage: Stage) -> None:
        """A train-to-criterion check (skipped once the task is solved): the task is solved when its policy
        succeeds on at least `stage.criterion` of the check starts."""
        if not self.task_solved:
            episodes = self.evaluate(task, stage, "check")
            self.task_solved = sum(t.success for t in episodes) >= stage.criterion * len(episodes)

    def _train(self, task: int, stage: Stage, k: int) -> None:
        if not self.task_solved:
            self.run_episode(task, stage, k)

    def _units(self, task: int, stage: Stage) -> list[Callable[[], object]]:
        """The steps of one task's part of the curriculum, in order: evaluations, checks and training
        episodes. The count depends on the stage alone, so a resumed run can skip the ones already done;
        under a criterion, the checks and episodes after the task is solved do nothing."""
        units: list[Callable[[], object]] = []
        if stage.evaluate:
            units.append(lambda: self._evaluate_user(task, stage))
            units.append(lambda: self.evaluate(task, stage, "start"))
        if stage.criterion is None:
            units += [lambda k=k: self.run_episode(task, stage, k) for k in range(stage.episodes_per_task)]
        else:
            for k in range(stage.episodes_per_task + 1):
                if k % stage.check_every == 0:
                    units.append(lambda: self._check(task, stage))
                if k < stage.episodes_per_task:
                    units.append(lambda k=k: self._train(task, stage, k))
        if stage.evaluate and stage.evaluate_end:
            units.append(lambda: self.evaluate(task, stage, "end"))
        return units

    def progress(self) -> Progress:
        return Progress(run=self.run_id, episode=self.episode, seq=self.seq, units_done=self.units_done,
                        task_solved=self.task_solved)  # fmt: skip

    def resume(self, progress: Progress) -> None:
        """Continue a run where `progress` left it: the same run id and sequence numbers (so the learner's
        exactly-once count goes on), the same episode numbers and draws, the curriculum's next step."""
        self.run_id, self.episode, self.seq = progress.run, progress.episode, progress.seq
        self.units_done, self.task_solved = progress.units_done, progress.task_solved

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
