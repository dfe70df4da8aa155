"""The yardstick: evaluation starts apart from training's, baselines on the same starts, the tuned
controller's grid, the progress reward's shaping and the exit reward's charge (real pybullet, DIRECT)."""

from __future__ import annotations

import numpy as np
import pytest

from services.agent.evaluation import (
    EVALUATION_SEED,
    TUNING_SEED,
    controller_theta,
    evaluate,
    evaluation_seeds,
    tuned_controller,
)
from services.agent.rollout import EpisodeTag, rollout
from services.environment import geometry
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.policies import GaussianLinearPolicy, RandomPolicy
from services.world_control.tasks import paper_task


def test_evaluation_tuning_and_training_starts_are_disjoint_streams():
    evaluation, tuning = set(evaluation_seeds(50)), set(evaluation_seeds(50, TUNING_SEED))
    training = {int(s) for s in np.random.default_rng(0).integers(2**62, size=50)}
    assert len(evaluation) == 50 and not evaluation & tuning and not evaluation & training
    assert evaluation_seeds(50) == evaluation_seeds(50, EVALUATION_SEED)  # fixed: the same for every policy


def test_random_policy_is_the_floor_and_repeats(env):
    seeds = evaluation_seeds(3)
    a, b = evaluate(env, RandomPolicy(), 1, seeds), evaluate(env, RandomPolicy(), 1, seeds)
    assert a == b  # its generator is seeded: the same figures every call
    assert a.success_rate == 0.0 and a.mean_distance > 0.1


def test_tuned_controller_takes_the_grid_point_that_succeeds(env):
    """On the skidding task 3, v = 0.8 d cos ω skids past the target and v = 0.1 d cos ω, v_ω = 4 ω
    arrives; the tuner must pick the latter from a two-point grid, on its own tuning starts."""
    env.set_task(paper_task(3))
    theta, figures = tuned_controller(env, 3, n_starts=4, grid={"k_d": (0.8, 0.1), "k_omega": (4.0,)})
    np.testing.assert_array_equal(theta, controller_theta(0.1, 4.0))
    assert figures.episodes == 4 and figures.success_rate >= 0.75


def test_progress_reward_adds_exactly_the_potential_difference():
    """Same seed, same actions: the progress reward's return minus the paper's is Φ(s_T) - Φ(s_0)."""
    returns, ends = {}, {}
    for reward in ("paper", "progress"):
        core = RescueEnvCore(EnvConfig(reward=reward), paper_task(1))
        try:
            env = LockstepEnv(core, "tb0")
            policy = GaussianLinearPolicy(controller_theta(0.3, 2.0))
            t = rollout(env, policy, np.random.default_rng(0), EpisodeTag(), 42)
            returns[reward], ends[reward] = t.rewards.sum(), (t.states[0], t.states[-1])
        finally:
            core.close()
    (d0, w0), (d1, w1) = ends["progress"]
    np.testing.assert_allclose(ends["paper"], ends["progress"])
    shaping = geometry.progress_potential(d1, w1) - geometry.progress_potential(d0, w0)
    assert shaping > 10.0  # it drove toward the target
    assert returns["progress"] - returns["paper"] == pytest.approx(shaping, abs=1e-6)


def test_exit_reward_charges_an_exit_the_steps_it_cut_short():
    """Same start, same actions out of the arena: under `exit` the last reward also carries -0.5 |v_l| for
    each step left before the limit, so leaving sooner costs more; every other reward is the paper's."""
    rewards = {}
    for reward in ("paper", "exit"):
        core = RescueEnvCore(EnvConfig(reward=reward), paper_task(1))
        try:
            o = core.reset(np.random.default_rng(0), start=(4.3, 0.0, 0.0), target=(2.5, 0.0), max_steps=50)
            rewards[reward] = []
            while not (o.terminated or o.truncated):
                o = core.step(1.5, 0.0)
                rewards[reward].append(o.reward)
            assert o.truncation_reason == "left_arena"
        finally:
            core.close()
    paper, exit_ = rewards["paper"], rewards["exit"]
    assert len(paper) == len(exit_) < 20 and paper[:-1] == exit_[:-1]
    assert exit_[-1] - paper[-1] == pytest.approx(geometry.exit_charge(1.5, 50 - len(exit_)))
    assert geometry.exit_charge(1.5, 50 - len(exit_)) < -0.5 * 1.5 * 30  # sooner costs more


def test_a_bad_reward_option_names_the_field():
    with pytest.raises(ValueError, match="reward"):
        EnvConfig(reward="dense")


def test_the_agent_evaluates_each_task_at_start_and_end_and_never_trains_on_it(env):
    """A stage with `evaluate` runs the deterministic policy on the evaluation starts before and after the
    task's episodes (and θ_u when the task does not start from it); only training episodes reach the
    learner, and the end evaluation runs the learner's policy, not π_u."""
    from services.agent.curriculum import Curriculum, Stage
    from services.agent.runner import AgentRunner, InProcessLearner, RunHooks
    from services.learner.enac import ENAC
    from services.learner.gaussian_pg import PGConfig

    learner = ENAC(PGConfig(batch_size=2))
    learner.tasks.policy(3).theta = controller_theta(0.1, 4.0)  # task 3 starts from a learned policy
    curriculum = Curriculum(
        stages=(
            Stage(tasks=(1,), episodes_per_task=3, policy="mix", user_episodes=3, evaluate=2),
            Stage(tasks=(3,), episodes_per_task=2, policy="learned", evaluate=2),
        ),
        default_algorithm="enac",
    )
    evaluated, link = [], InProcessLearner(learner, keep=True)
    runner = AgentRunner(
        env,
        curriculum,
        link,
        lambda i: env.set_task(paper_task(i)),
        hooks=RunHooks(
            on_evaluation=lambda t, phase: evaluated.append((t.task_index, phase, t.policy_source, t.states[0]))
        ),
    )
    consumed = link.sent
    assert runner.run() == 5 + 2 * 2 + 3 * 2
    assert [t.task_index for t in consumed] == [1, 1, 1, 3, 3] and [t.seq for t in consumed] == list(range(5))
    phases = [(task, phase, source) for task, phase, source, _ in evaluated]
    assert phases == [
        (1, "start", "user"), (1, "start", "user"),  # task 1 starts from π_u: its start is θ_u's figure
        (1, "end", "learned"), (1, "end", "learned"),
        (3, "user", "user"), (3, "user", "user"),  # task 3 does not: θ_u evaluated beside it
        (3, "start", "learned"), (3, "start", "learned"),
        (3, "end", "learned"), (3, "end", "learned"),
    ]  # fmt: skip
    first_states = [tuple(np.round(s0, 9)) for *_, s0 in evaluated]
    assert first_states[4:6] == first_states[6:8] == first_states[8:10]  # every phase, the same two starts
    assert not set(first_states) & {tuple(np.round(t.states[0], 9)) for t in consumed}  # training never has them


def test_a_stage_evaluates_user_and_end_only_when_asked_and_its_bound_says_so(env):
    """`evaluate_user=False` (the family chains over the services): the task that does not start from θ_u
    is evaluated at its start and end only; with `evaluate_end=False` too, at its start only. The
    curriculum's bound on evaluation episodes counts what runs."""
    from services.agent.curriculum import Curriculum, Stage
    from services.agent.runner import AgentRunner, InProcessLearner, RunHooks
    from services.learner.enac import ENAC
    from services.learner.gaussian_pg import PGConfig

    learner = ENAC(PGConfig(batch_size=2))
    learner.tasks.policy(3).theta = controller_theta(0.1, 4.0)
    stage = Stage(tasks=(3,), episodes_per_task=2, policy="learned", evaluate=2, evaluate_user=False)
    curriculum = Curriculum(stages=(stage,), default_algorithm="enac")
    assert curriculum.most_evaluation_episodes == 4
    assert Curriculum(stages=(stage.model_copy(update={"evaluate_user": True}),)).most_evaluation_episodes == 6

    def run(curriculum: Curriculum) -> tuple[int, list]:
        """The curriculum's episodes, and its evaluations' (phase, policy source)."""
        phases = []
        runner = AgentRunner(
            env,
            curriculum,
            InProcessLearner(learner, keep=True),
            lambda i: env.set_task(paper_task(i)),
            hooks=RunHooks(on_evaluation=lambda t, phase: phases.append((phase, t.policy_source))),
        )
        return runner.run(), phases

    assert run(curriculum) == (2 + 2 * 2, [("start", "learned")] * 2 + [("end", "learned")] * 2)
    start_only = Curriculum(stages=(stage.model_copy(update={"evaluate_end": False}),), default_algorithm="enac")
    assert start_only.most_evaluation_episodes == 2
    assert run(start_only) == (2 + 2, [("start", "learned")] * 2)


class LosesOneEpisode:
    """The lockstep environment, except that the `lose_at`-th reset is followed by a lost episode and a
    restart on task 1 (what a killed environment does)."""

    def __init__(self, env: LockstepEnv, lose_at: int):
        self.env, self.lose_at, self.resets, self.losing = env, lose_at, 0, False

    def reset(self, request):
        self.resets += 1
        self.losing = self.resets == self.lose_at
        return self.env.reset(request)

    def step(self, action):
        if self.losing:
            from services.agent.rollout import EpisodeLost

            self.env.set_task(paper_task(1))
            raise EpisodeLost("no StepResult")
        return self.env.step(action)


def test_an_episode_run_again_after_a_loss_draws_and_does_what_the_undisturbed_run_did(env):
    """Training draws come from the run's training-episode index, not the wire episode number, and the
    task is applied again after a loss: a run whose environment loses one episode and restarts on its
    default task sends trajectory for trajectory what an undisturbed run sends."""
    from services.agent.curriculum import Curriculum, Stage
    from services.agent.runner import AgentRunner, InProcessLearner

    def run(environment) -> list:
        curriculum = Curriculum(seed=3, stages=(Stage(tasks=(3,), episodes_per_task=4, policy="user"),))
        link = InProcessLearner(keep=True)
        runner = AgentRunner(environment, curriculum, link, lambda i: env.set_task(paper_task(i)))
        runner.run()
        return link.sent, runner

    undisturbed, _ = run(env)
    disturbed, runner = run(LosesOneEpisode(env, lose_at=3))
    assert runner.lost == 1 and [t.episode for t in disturbed] == [0, 1, 3, 4]
    for a, b in zip(undisturbed, disturbed, strict=True):
        assert a.seq == b.seq and a.task_index == b.task_index == 3
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.actions, b.actions)


class LostWhileStopping:
    """An environment whose every reset fails, as when its agent was resumed from SIGSTOP with a SIGTERM
    waiting: its session has no router yet. The stop comes during the `stop_at`-th reset (never if 0)."""

    def __init__(self, stopping: list, stop_at: int = 0):
        self.stopping, self.stop_at, self.resets = stopping, stop_at, 0

    def reset(self, request):
        from services.agent.rollout import EpisodeLost

        self.resets += 1
        if self.resets == self.stop_at:
            self.stopping.append(True)
        raise EpisodeLost("no service answered")


def test_an_episode_lost_while_the_agent_stops_is_a_stop_not_a_failure(env):
    """Found in CI: a stop that came while resets failed was not seen, the task was applied again (which
    raised "stopped while asking" and was taken for one more loss), and after five the agent exited
    "not answering" (status 3) instead of stopping cleanly."""
    from services.agent.curriculum import Curriculum, Stage
    from services.agent.rollout import StopRequested
    from services.agent.runner import AgentRunner, InProcessLearner, NoProgress

    curriculum = Curriculum(stages=(Stage(tasks=(3,), episodes_per_task=2, policy="user"),))
    stopping: list = []

    def select(i):
        if stopping:
            raise StopRequested(f"stopped while asking for task {i}")
        return env.set_task(paper_task(i))

    def runner(stop_at: int) -> AgentRunner:
        lost = LostWhileStopping(stopping, stop_at)
        return AgentRunner(lost, curriculum, InProcessLearner(), select, stop=lambda: bool(stopping))

    with pytest.raises(NoProgress):  # no stop: five lost in a row are a failure
        runner(0).run()
    stopped = runner(2)
    with pytest.raises(StopRequested):  # the stop came with the second loss: it ends the run there
        stopped.run()
    assert stopped.lost == 2
    stopped.stop = lambda: False  # a stop seen only by the task's query is a stop too
    with pytest.raises(StopRequested):
        stopped._reapply(3)


def test_a_stage_with_a_criterion_checks_on_starts_of_its_own_and_stops_a_solved_task(env):
    """Train to criterion: checks before the first episode and every `check_every` after, on check starts (not
    the evaluation starts); a task solved at its first check trains not at all, one never solved runs to the
    cap; the end evaluation follows either way. A run resumed after the check that solved its task skips the
    task's remaining episodes (Progress.task_solved)."""
    from pydantic import ValidationError

    from services.agent.curriculum import Curriculum, Stage
    from services.agent.evaluation import check_seeds
    from services.agent.progress import Progress
    from services.agent.runner import AgentRunner, InProcessLearner, RunHooks
    from services.learner.enac import ENAC
    from services.learner.gaussian_pg import PGConfig

    for needs, why in (({"fold_rollouts": 2}, "need a criterion"), ({"check_user": True}, "need a criterion"),
                       ({"evaluate_every": 5}, "evaluate_every needs evaluate")):  # fmt: skip
        with pytest.raises(ValidationError, match=why):
            Stage(tasks=(1,), episodes_per_task=4, **needs)
    learner = ENAC(PGConfig(batch_size=2))
    learner.tasks.policy(1).theta = controller_theta(0.5, 2.0)  # θ_u: it reaches task 1's target from anywhere
    # task 2 starts at θ = 0, which never succeeds
    stage = Stage(tasks=(1, 2), episodes_per_task=4, policy="learned", evaluate=1, evaluate_user=False,
                  criterion=1.0, check_every=2, check_starts=2)  # fmt: skip
    curriculum = Curriculum(stages=(stage,), default_algorithm="enac")
    assert curriculum.total_episodes == 8 and curriculum.most_evaluation_episodes == 2 * (2 + 3 * 2)

    def run(progress: Progress | None = None) -> tuple[list, list]:
        evaluated, link = [], InProcessLearner(learner, keep=True)
        hooks = RunHooks(on_evaluation=lambda t, p: evaluated.append((t.task_index, p, t)))
        runner = AgentRunner(env, curriculum, link, lambda i: env.set_task(paper_task(i)), hooks=hooks)
        if progress is not None:
            runner.resume(progress)
        runner.run()
        return [(task, phase) for task, phase, _ in evaluated], evaluated, link.sent

    phases, evaluated, sent = run()
    checks_of_2 = [(2, "check")] * 2 * 3  # at 0, 2 and 4 trajectories, two starts each
    assert phases == [(1, "start"), (1, "check"), (1, "check"), (1, "end"), (2, "start"), *checks_of_2, (2, "end")]
    trained = [t.task_index for t in sent if t.check is None]
    assert trained == [2, 2, 2, 2]  # task 1 solved at 0 trajectories: none of it trained
    # every check episode went to the learner too, tagged, numbered in the run's one sequence
    told = [(t.task_index, t.check.trained, t.check.index) for t in sent if t.check is not None]
    assert told == [(1, 0, 0), (1, 0, 1), *[(2, n, i) for n in (0, 2, 4) for i in (0, 1)]]
    assert [t.seq for t in sent] == list(range(len(sent)))
    checks = {tuple(np.round(t.states[0], 9)) for _, p, t in evaluated if p == "check"}
    ends = {tuple(np.round(t.states[0], 9)) for _, p, t in evaluated if p in ("start", "end")}
    assert len(checks) == len(check_seeds(2)) == 2 and not checks & ends  # starts of their own, the same each time
    # resumed just after task 2's first check, as if it had solved task 2: the rest of task 2 does nothing
    # (a task's steps: θ_u's evaluation, its start, then check, 2 episodes, check, 2 episodes, check, its end)
    phases, _, sent = run(Progress(run="r", episode=0, seq=0, units_done=10 + 3, task_solved=True))
    assert phases == [(2, "end")] and sent == []
