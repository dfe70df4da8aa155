"""Pure cores of the services: the real-time rules, the lockstep rules, the learner core (exactly-once,
swap, checkpoint), the restart policy, the curriculum's policy choice, and the topology."""

from __future__ import annotations

import json

import numpy as np
import pytest

from deploy.supervisor import RestartPolicy
from schemas.keys import KEYS
from schemas.messages import MAX_EPISODE_STEPS, Action, Demonstration, ResetRequest, TaskSpec, Twist, Vector3
from schemas.topology import load_topology
from services.agent.curriculum import Curriculum, Stage, UserPolicies, choose_policy, lifelong_paper_curriculum
from services.demonstrations import user_policies
from services.environment.lockstep import ActionRefused, WrongTask, lockstep_refusal
from services.environment.realtime import CommandLatch, next_tick
from services.learner import core as core_module
from services.learner import exactly_once
from services.learner.core import LearnerCore
from services.policies import phi
from tests.helpers import observation, trajectory


def test_latch_latest_wins_and_goes_stale():
    latch = CommandLatch(timeout=0.5)
    assert latch.command(0.0) == (0.0, 0.0)
    latch.update(Twist(linear=Vector3(x=0.3), angular=Vector3(z=0.1)), now=1.0)
    latch.update(Twist(linear=Vector3(x=0.7)), now=1.1)
    assert latch.command(1.3) == (0.7, 0.0)
    assert latch.command(1.65) == (0.0, 0.0) and latch.stale(1.65) and not latch.stale(1.5)


def test_realtime_grid_skips_missed_ticks():
    assert next_tick(1.05, 1.0, 0.1) == pytest.approx(1.1)
    assert next_tick(1.35, 1.0, 0.1) == pytest.approx(1.45)  # after a stall: no burst of catch-up ticks


def test_lockstep_takes_only_the_next_action_of_the_current_episode():
    assert lockstep_refusal(3, 5, 3, 5, False) is None
    assert lockstep_refusal(3, 4, 3, 5, False) == "stale action"  # a replay
    assert lockstep_refusal(2, 5, 3, 5, False) == "stale action"  # an older episode's
    assert lockstep_refusal(3, 0, 3, None, False) == "stale action"  # before any reset
    assert lockstep_refusal(3, 5, 3, 5, True) == "action after episode end"


def test_lockstep_env_answers_messages_and_refuses_stale_actions(env):
    first = env.reset(ResetRequest(robot="tb0", episode=4, seed=1))
    assert (first.episode, first.step, first.reward) == (4, 0, 0.0)
    step = env.step(Action(episode=4, step=0, linear=0.5, angular=0.2))
    assert step.step == 1 and step.applied_linear == 0.5
    for stale in (Action(episode=4, step=0), Action(episode=3, step=1)):
        with pytest.raises(ActionRefused, match="stale action") as refused:
            env.step(stale)
        assert refused.value.reason == "stale action"
    env.reset(ResetRequest(episode=5, seed=1, mode="discrete"))
    with pytest.raises(ActionRefused, match=r"needs Action\.discrete") as refused:
        env.step(Action(episode=5, step=0, linear=1.0))
    assert refused.value.reason == "bad action"
    assert env.step(Action(episode=5, step=0, discrete=0)).step == 1


def test_a_reset_for_another_tasks_episode_is_refused_naming_both(env):
    from schemas.codec import decode, encode
    from services.world_control.tasks import paper_task

    applied, other = paper_task(3), paper_task(4)
    env.set_task(applied)
    assert decode(TaskSpec, encode(applied)).digest() == applied.digest()  # one digest on both sides of the wire
    assert applied.model_copy(update={"mu2": applied.mu2 + 1e-12}).digest() != applied.digest()
    for digest in (applied.digest(), ""):  # its own task, or no claim at all: the episode starts
        assert env.reset(ResetRequest(episode=1, seed=1, task_digest=digest)).task_index == 3
    named = rf"runs task 'paper-3 \(10,0.1\)' \({applied.digest()}\), not .*{other.digest()}"
    with pytest.raises(WrongTask, match=named):
        env.reset(ResetRequest(episode=2, seed=1, task_digest=other.digest()))
    assert env.episode == 1, "a refused reset started an episode"
    with pytest.raises(ValueError, match="task_digest"):
        ResetRequest(episode=2, seed=1, task_digest="not hex")


def test_learner_core_consumes_exactly_once_per_robot():
    core = LearnerCore("reinforce")
    for seq in (0, 1, 1, 0, 2, 5):  # replays of 0 and 1, a gap 3-4
        core.consume(trajectory("tb0", seq))
    core.consume(trajectory("tb1", 0))
    s = core.status()
    assert s.trajectories_consumed == 5 and s.consumed_per_robot == {"tb0": 4, "tb1": 1}
    assert core.duplicates == 2 and core.lost == 0 and core.missing() == 2  # 3 and 4 may still be resent
    assert "duplicates dropped 2, lost 0, awaiting resend 2" in s.message
    assert (s.duplicates, s.lost, s.awaiting_resend) == (2, 0, 2)  # the same counts as fields
    ack = core.receipt(trajectory("tb0", 5))
    assert (ack.robot, ack.run, ack.applied_through, ack.seqs) == ("tb0", "", 3, (5,))
    for seq in (4, 3, 5, 4):  # the resends fill the gap, in any order, each once
        core.consume(trajectory("tb0", seq))
    assert core.consumed == 7 and core.duplicates == 4 and core.missing() == 0
    ack = core.receipt(trajectory("tb0", 3))
    assert ack.applied_through == 6 and ack.seqs == ()
    restarted = trajectory("tb0", 0).model_copy(update={"run": "second-run"})  # a restarted agent counts anew
    core.consume(restarted)
    core.consume(restarted)
    assert core.consumed == 8 and core.duplicates == 5


def test_learner_core_gives_a_gap_up_as_lost_only_past_its_bound(monkeypatch, tmp_path):
    monkeypatch.setattr(exactly_once, "MAX_AHEAD", 3)
    core = LearnerCore("reinforce")
    for seq in (0, 2, 3, 4):  # 1 missing, 3 applied above it: still awaited
        core.consume(trajectory("tb0", seq))
    assert core.lost == 0 and core.missing() == 1
    core.checkpoint(tmp_path)  # the seqs above the watermark survive a restore
    restored = LearnerCore.restore(tmp_path)
    restored.consume(trajectory("tb0", 3))
    assert restored.duplicates == 1 and restored.missing() == 1
    restored.consume(trajectory("tb0", 5))  # a fourth above the gap: 1 is given up
    assert restored.lost == 1 and restored.missing() == 0 and restored.status().lost == 1
    assert restored.receipt(trajectory("tb0", 5)).applied_through == 6
    restored.consume(trajectory("tb0", 1))
    assert restored.duplicates == 2  # a gap given up is not learned from later


def test_refused_trajectories_are_receipted_so_they_are_not_resent_forever(monkeypatch):
    monkeypatch.setattr(core_module, "MAX_STREAMS", 1)
    core = LearnerCore("reinforce")
    core.consume(trajectory("tb0", 0))
    with pytest.raises(core_module.TrajectoryRefused, match="new agent run tb1/ beyond the bound of 1 runs"):
        core.consume(trajectory("tb1", 7))
    ack = core.receipt(trajectory("tb1", 7), refused=True)
    assert ack.robot == "tb1" and ack.applied_through == 0 and ack.seqs == (7,)


def test_on_policy_learners_skip_episodes_of_an_older_policy(tmp_path):
    """A PG batch boundary publishes version v; an episode the agent started before receiving v (its
    policy_version < v) is counted stale and not learned from, and the count survives a checkpoint."""
    core = LearnerCore("reinforce")
    batch = core.active.config.batch_size
    published = []
    for seq in range(batch):
        published += core.consume(trajectory("tb0", seq).model_copy(update={"policy_version": 0}))
    assert [p.version for p in published] == [1] and core.published == {1: 1}
    learner = core.active
    late = trajectory("tb0", batch).model_copy(update={"policy_version": 0})  # acted with the old θ
    fresh = trajectory("tb0", batch + 1).model_copy(update={"policy_version": 1})
    assert core.consume(late) == [] and core.stale == 1 and len(learner.tasks.batches.get(1, [])) == 0
    core.consume(fresh)
    assert len(learner.tasks.batches[1]) == 1 and core.consumed == batch + 2  # stale ones still count as received
    user = trajectory("tb0", batch + 2, source="user").model_copy(update={"policy_version": 0})
    core.consume(user)  # user episodes are cloned whatever the version
    assert core.stale == 1 and "stale 1" in core.status().message
    core.checkpoint(tmp_path)
    assert LearnerCore.restore(tmp_path).stale == 1 and LearnerCore.restore(tmp_path).published == {1: 2}
    q = LearnerCore("q-learning")  # off-policy: takes every episode
    q.published = {1: 5}
    assert not q.is_stale(late.model_copy(update={"mode": "discrete"})) and core.is_stale(late)


def test_learner_core_swap_carries_policies_over_and_resumes_old_state(tmp_path):
    core = LearnerCore("reinforce")
    core.consume(trajectory("tb0", 0, task=3, source="user"))  # clones θ for task 3
    theta = core.policy(3).theta.copy()
    status, published = core.swap("pg-ella")
    assert status.active == "pg-ella" and any("tasks [3]" in c for c in status.carried_over)
    assert [p.algorithm for p in published] == ["pg-ella"] and published[0].task_index == 3
    assert np.allclose(published[0].theta, theta)  # PG-ELLA starts task 3 from REINFORCE's policy
    assert published[0].version > 0
    status, _ = core.swap("q-learning")
    assert status.active == "q-learning"
    status, _ = core.swap("reinforce")
    assert any("own state" in c for c in status.carried_over)
    assert np.allclose(core.policy(3).theta, theta)
    with pytest.raises(ValueError, match="unknown algorithm"):
        core.swap("dqn")
    core.checkpoint(tmp_path / "ck")
    restored = LearnerCore.restore(tmp_path / "ck")
    assert restored.status().trajectories_consumed == core.consumed and restored.active_name == "reinforce"
    assert np.array_equal(restored.policy(3).theta, core.policy(3).theta)


def test_restart_policy_backs_off_resets_and_gives_up():
    p = RestartPolicy(initial=0.5, factor=2.0, maximum=4.0, stable_after=10.0, window=60.0, max_restarts=5)
    assert [p.on_exit(t, 1.0) for t in (0, 1, 2)] == [0.5, 1.0, 2.0]
    assert p.on_exit(3, 1.0) == 4.0 and p.on_exit(4, 1.0) == 4.0  # capped
    assert p.on_exit(5, 1.0) is None  # 5 restarts within 60 s: give up
    q = RestartPolicy()
    q.on_exit(0, 1.0)
    q.on_exit(1, 1.0)
    assert q.on_exit(100, 30.0) == 0.5  # a stable run resets the backoff (and the window has moved on)


def test_the_agent_keeps_the_newest_policy_per_task():
    from services.agent.policy_cache import LatestPolicies

    core, latest = LearnerCore("reinforce"), LatestPolicies()
    v3, v5 = core.active.policy_params(1, 3), core.active.policy_params(1, 5)
    assert latest.get(1) is None and latest.offer(v3) and latest.offer(v5)
    assert not latest.offer(v3)  # a late, older publication does not replace a newer one
    assert latest.get(1).version == 5 and latest.offer(core.active.policy_params(1, 5))  # an equal one does
    assert latest.offer(core.active.policy_params(2, 0)) and latest.get(2).version == 0  # per task


def test_curriculum_chooses_the_policy_for_each_episode():
    c = lifelong_paper_curriculum(episodes_per_task=4, user_episodes=2)
    assert c.total_episodes == 20 and c.stages[0].tasks == (1, 2, 3, 4, 5)
    with pytest.raises(ValueError, match="episodes_per_task"):
        Stage(tasks=(1,), episodes_per_task=0)
    with pytest.raises(ValueError, match="stages"):
        Curriculum(stages=())
    stage, user = c.stages[0], UserPolicies()
    assert choose_policy(None, stage, 0, "pg-ella", user)[1] == "user"  # nothing learned yet: π_u
    params = LearnerCore("pg-ella").policy(1)
    assert choose_policy(params, stage, 1, "pg-ella", user)[1] == "user"  # the first 2 follow π_u
    policy, source = choose_policy(params, stage, 3, "pg-ella", user)
    assert source == "learned" and policy.mode == "continuous"
    q_policy, q_source = choose_policy(LearnerCore("q-learning").policy(1), stage, 3, "pg-ella", user)
    assert q_policy.mode == "discrete" and q_source == "mix"
    with pytest.raises(ValueError, match="demonstrations"):
        choose_policy(None, Stage(tasks=(1,), episodes_per_task=1, policy="user"), 0, "q-learning", user)


def test_topology_names_real_keys_and_binds_robots():
    topo = load_topology()
    order = topo.start_order()
    started = [n for n in order if not topo.services[n].optional]  # (the optional ones only when asked for)
    assert order.index("environment") < order.index("world_control") and started[-1] == "agent"
    assert [n for n in order if topo.services[n].optional] == ["ros2_bridge"]
    env, learner = topo.spec("environment").allowed("tb7"), topo.spec("learner").allowed("0")
    assert env["publishes"] == ("sarl/tb7/env/state", "sarl/tb7/env/world")
    assert set(env["queryables"]) == {"sarl/tb7/env/reset", "sarl/tb7/env/task", "sarl/status/environment/tb7"}
    assert learner["subscribes"] == ("sarl/*/agent/trajectory",)  # not per robot: every robot's
    used = {n for s in [*topo.services.values(), *topo.clients.values()] for names in s.keys.values() for n in names}
    assert used == set(KEYS) - {"alive"}  # every key has a user; liveliness tokens are every service's
    with pytest.raises(KeyError, match="not in the topology"):
        topo.spec("nobody")


def test_a_bad_topology_fails_naming_the_field(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text('[router]\nlisten = ["tcp/127.0.0.1:1"]\n[services.a]\ncommand = ["x"]\npublishes = ["env_stat"]\n')
    with pytest.raises(ValueError, match=r"services\.a\.publishes names unknown keys \['env_stat'\]"):
        load_topology(path)


def test_demonstrations_drive_both_user_policies():
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(0.5, 3.0, 40), rng.uniform(-90, 90, 40)])
    theta = np.array([[0.4, 0.05], [0.1, 1.5]])
    twists = phi(states) @ theta.T
    obs = observation(1.0, 36.0)
    bins = np.tile([obs.d_bin, obs.omega_bin, obs.beta_bin, obs.zeta_bin], (40, 1))
    demo = Demonstration(states=states, discrete_states=bins, twists=twists, action_indices=np.full(40, 1))
    demonstrations, theta_u = user_policies([demo])
    assert np.allclose(theta_u, theta, atol=1e-6)  # θ_u cloned from the recording
    user = UserPolicies(theta_u, demonstrations)
    stage = Stage(tasks=(1,), episodes_per_task=3, policy="user")
    q_policy, source = choose_policy(LearnerCore("q-learning").policy(1), stage, 0, "q-learning", user)
    assert source == "user" and q_policy.act(obs, rng).discrete == 1  # the demonstrated choice in that state
    pg_policy, _ = choose_policy(None, stage, 0, "pg-ella", user)
    assert np.array_equal(pg_policy.theta, theta_u)


def test_learner_core_bounds_what_a_client_can_make_it_hold(monkeypatch):
    monkeypatch.setattr(core_module, "MAX_TASKS", 3)
    monkeypatch.setattr(core_module, "MAX_STREAMS", 2)
    core = LearnerCore("reinforce", max_steps=50)
    for task in (1, 2, 3):
        core.consume(trajectory("tb0", task - 1, task=task))
    with pytest.raises(core_module.TrajectoryRefused, match="new task 4 beyond the bound of 3"):
        core.consume(trajectory("tb0", 3, task=4))
    core.consume(trajectory("tb0", 3, task=2))  # known tasks still learn
    core.consume(trajectory("tb1", 0))
    with pytest.raises(core_module.TrajectoryRefused, match="new agent run tb2/ beyond the bound of 2"):
        core.consume(trajectory("tb2", 0))
    core.consume(trajectory("tb0", 4, h=50, task=2))  # at the learner's step limit: learned from
    with pytest.raises(core_module.TrajectoryRefused, match=r"51 steps, over the learner's limit of 50 \(sarl"):
        core.consume(trajectory("tb0", 5, h=51))
    assert LearnerCore("reinforce").max_steps == MAX_EPISODE_STEPS  # by default the longest an environment runs
    core.consume(trajectory("tb0", 6))
    assert core.lost == 0 and core.consumed == 7  # the refused long episode is not counted as lost


@pytest.mark.parametrize("algorithm", ["reinforce", "pg-ella"])
def test_learner_core_bounds_the_steps_waiting_in_unfinished_batches(monkeypatch, algorithm):
    monkeypatch.setattr(core_module, "MAX_BUFFERED_STEPS", 12)
    core = LearnerCore(algorithm)
    core.consume(trajectory("tb0", 0, task=1))  # 5 steps wait in task 1's batch
    core.consume(trajectory("tb0", 1, task=2))  # 10, over two tasks
    assert core.active.buffered_steps() == 10
    with pytest.raises(core_module.TrajectoryRefused, match="10 steps already wait in unfinished batches"):
        core.consume(trajectory("tb0", 2, task=3))
    assert core.applied(trajectory("tb0", 2)) and core.active.buffered_steps() == 10  # taken, so never resent
    core.consume(trajectory("tb0", 3, task=1, source="user"))  # cloning holds statistics, not steps
    assert core.consumed == 3


def test_episode_draws_depend_on_curriculum_seed_robot_and_episode_only():
    from services.agent.runner import episode_rng

    draw = lambda *key: episode_rng(*key).integers(2**62, size=3).tolist()  # noqa: E731
    assert draw(0, "tb0", 5) == draw(0, "tb0", 5)  # a resumed agent draws what the first run drew
    assert len({str(draw(0, "tb0", 5)), str(draw(0, "tb0", 6)), str(draw(0, "tb1", 5)), str(draw(1, "tb0", 5))}) == 4


def test_policy_versions_never_go_back_across_a_restore(tmp_path):
    core = LearnerCore("reinforce")
    for seq in range(20):
        core.consume(trajectory("tb0", seq, source="user"))
    core.checkpoint(tmp_path)
    # then 60 more publications, and a crash before the next checkpoint
    published = [p.version for seq in range(20, 80) for p in core.consume(trajectory("tb0", seq, source="user"))]
    assert len(published) == 60  # every cloned user episode changes θ
    restored = LearnerCore.restore(tmp_path)
    after = [p.version for seq in range(80, 100) for p in restored.consume(trajectory("tb0", seq, source="user"))]
    assert after and min(after) > max(published)


def test_progress_file_round_trips_and_refuses_what_it_cannot_use(tmp_path):
    from services.agent.curriculum import lifelong_paper_curriculum
    from services.agent.progress import Progress, ProgressFile

    curriculum = lifelong_paper_curriculum(4, 0)
    saved = ProgressFile(tmp_path, "tb0", curriculum)
    assert saved.load() is None  # a first run starts fresh
    saved.save(Progress(run="r1", episode=7, seq=5, units_done=6))
    assert saved.load() == Progress(run="r1", episode=7, seq=5, units_done=6)
    with pytest.raises(SystemExit, match="saved for another curriculum"):
        ProgressFile(tmp_path, "tb0", lifelong_paper_curriculum(5, 0)).load()
    for text, problem in (("{not json", "unreadable"), ("[1, 2]", "unreadable"), ('{"run": "r"}', "unreadable")):
        saved.path.write_text(text)
        with pytest.raises(SystemExit, match=problem):
            saved.load()
    saved.path.write_text(
        json.dumps({"run": "r", "episode": "7", "seq": 5, "units_done": 6, "curriculum": saved.fingerprint})
    )
    with pytest.raises(SystemExit, match=r"field\(s\) \['episode'\] of the wrong type"):
        saved.load()


def test_a_byte_budget_admits_one_sample_alone_and_then_only_what_fits():
    from services.inbox import ByteBudget

    budget = ByteBudget(2500)
    assert budget.take(3000)  # nothing waits: one alone goes through, however large
    assert not budget.take(1)  # past the cap while it waits
    budget.give(3000)
    assert budget.take(1000) and budget.take(1500) and not budget.take(1)  # exactly at the cap, then full
    budget.give(1000)
    assert budget.take(1000) and budget.held == 2500
