"""Pure cores of the services: the real-time command latch, the learner hub (exactly-once, swap,
checkpoint), the restart policy, the curriculum and actors, and the topology against each service."""

from __future__ import annotations

import numpy as np
import pytest

from deploy.supervisor import RestartPolicy
from deploy.topology import load_topology
from schemas.messages import Trajectory, Twist, Vector3
from services.agent.curriculum import Curriculum, Stage, lifelong_paper_curriculum, make_actor
from services.environment.realtime import CommandLatch
from services.learner.hub import LearnerHub


def test_latch_latest_wins_and_goes_stale():
    latch = CommandLatch(timeout=0.5)
    assert latch.command(0.0) == (0.0, 0.0)
    latch.update(Twist(linear=Vector3(x=0.3), angular=Vector3(z=0.1)), now=1.0)
    latch.update(Twist(linear=Vector3(x=0.7)), now=1.1)
    assert latch.command(1.3) == (0.7, 0.0)
    assert latch.command(1.65) == (0.0, 0.0) and latch.stale(1.65) and not latch.stale(1.5)


def test_lockstep_takes_only_the_next_action_of_the_current_episode():
    from services.environment.realtime import lockstep_refusal

    assert lockstep_refusal(3, 5, 3, 5, False) is None
    assert lockstep_refusal(3, 4, 3, 5, False) == "stale action"  # a replay
    assert lockstep_refusal(2, 5, 3, 5, False) == "stale action"  # an older episode's
    assert lockstep_refusal(3, 0, 3, None, False) == "stale action"  # before any reset
    assert lockstep_refusal(3, 5, 3, 5, True) == "action after episode end"


def _traj(robot, seq, task=1, h=5, source="learned"):
    rng = np.random.default_rng(seq)
    return Trajectory(
        robot=robot,
        episode=seq,
        seq=seq,
        task_index=task,
        policy_source=source,
        states=np.column_stack([rng.uniform(0.5, 3, h + 1), rng.uniform(-60, 60, h + 1)]),
        discrete_states=np.zeros((h + 1, 4), dtype=np.int64),
        actions=rng.normal(size=(h, 2)),
        action_indices=np.full(h, -1),
        rewards=rng.normal(size=h),
        terminated=False,
        truncated=True,
        success=False,
    )


def test_hub_consumes_exactly_once_per_robot():
    hub = LearnerHub("reinforce")
    for seq in (0, 1, 1, 0, 2, 5):  # replays of 0 and 1, a gap 3-4
        hub.consume(_traj("tb0", seq))
    hub.consume(_traj("tb1", 0))
    s = hub.status()
    assert s.trajectories_consumed == 5 and s.consumed_per_robot == {"tb0": 4, "tb1": 1}
    assert hub.duplicates == 2 and hub.lost == 2
    restarted = _traj("tb0", 0).model_copy(update={"run": "second-run"})  # a restarted agent counts anew
    hub.consume(restarted)
    hub.consume(restarted)
    assert hub.consumed == 6 and hub.duplicates == 3
    assert "duplicates dropped 2, lost 2" in s.message


def test_hub_swap_carries_policies_over_and_resumes_old_state(tmp_path):
    hub = LearnerHub("reinforce")
    hub.consume(_traj("tb0", 0, task=3, source="user"))  # clones θ for task 3
    theta = hub.policy(3).theta.copy()
    status, published = hub.swap("pg-ella")
    assert status.active == "pg-ella" and any("tasks [3]" in c for c in status.carried_over)
    assert [p.algorithm for p in published] == ["pg-ella"] and published[0].task_index == 3
    assert np.allclose(published[0].theta, theta)  # PG-ELLA starts task 3 from REINFORCE's policy
    assert published[0].version > 0
    status, _ = hub.swap("q-learning")
    assert status.active == "q-learning"
    status, _ = hub.swap("reinforce")
    assert any("own state" in c for c in status.carried_over)
    assert np.allclose(hub.policy(3).theta, theta)
    with pytest.raises(ValueError, match="unknown algorithm"):
        hub.swap("dqn")
    hub.checkpoint(tmp_path / "ck")
    restored = LearnerHub.restore(tmp_path / "ck")
    assert restored.status().trajectories_consumed == hub.consumed and restored.active_name == "reinforce"
    assert np.array_equal(restored.policy(3).theta, hub.policy(3).theta)


def test_restart_policy_backs_off_resets_and_gives_up():
    p = RestartPolicy(initial=0.5, factor=2.0, maximum=4.0, stable_after=10.0, window=60.0, max_restarts=5)
    assert [p.on_exit(t, 1.0) for t in (0, 1, 2)] == [0.5, 1.0, 2.0]
    assert p.on_exit(3, 1.0) == 4.0 and p.on_exit(4, 1.0) == 4.0  # capped
    assert p.on_exit(5, 1.0) is None  # 5 restarts within 60 s: give up
    q = RestartPolicy()
    q.on_exit(0, 1.0)
    q.on_exit(1, 1.0)
    assert q.on_exit(100, 30.0) == 0.5  # a stable run resets the backoff (and the window has moved on)


def test_curriculum_and_actors():
    c = lifelong_paper_curriculum(episodes_per_task=4, user_episodes=2)
    assert c.total_episodes == 20 and c.stages[0].tasks == (1, 2, 3, 4, 5)
    with pytest.raises(ValueError, match="episodes_per_task"):
        Stage(tasks=(1,), episodes_per_task=0)
    with pytest.raises(ValueError, match="stages"):
        Curriculum(stages=())
    stage, rng = c.stages[0], np.random.default_rng(0)
    assert make_actor(None, stage, 0, "pg-ella", rng)[1] == "user"
    hub = LearnerHub("pg-ella")
    params = hub.policy(1)
    actor, source = make_actor(params, stage, 3, "pg-ella", rng)
    assert source == "learned" and actor.mode == "continuous"
    q_actor, _ = make_actor(LearnerHub("q-learning").policy(1), stage, 3, "pg-ella", rng)
    assert q_actor.mode == "discrete"


@pytest.mark.parametrize("robot", ["tb0", "tb7"])
def test_every_service_declares_exactly_the_topology_keys(robot):
    from services.agent import service as agent
    from services.environment import service as environment
    from services.learner import service as learner
    from services.teleop import service as teleop
    from services.world_control import service as world_control

    topo = load_topology()
    declared = {
        "environment": environment.declared_keys(robot),
        "world_control": world_control.declared_keys(robot),
        "learner": learner.declared_keys(),
        "agent": agent.declared_keys(robot),
        "teleop": teleop.declared_keys(robot),
    }
    specs = {**topo.services, **topo.clients}
    assert set(declared) == set(specs)
    for name, keys_ in declared.items():
        want = specs[name].keys_for(robot)
        for kind, got in keys_.items():
            assert set(got) == want[kind], (name, kind)
    assert topo.start_order().index("environment") < topo.start_order().index("world_control")
    assert topo.start_order()[-1] == "agent"


def test_demonstrations_drive_both_user_policies():
    from schemas.messages import Demonstration, Observation, Point2D, Pose2D, StepResult
    from services.learner.demonstrations import pg_pairs
    from services.learner.q_learning import DemonstrationPolicy
    from services.learner.reinforce import fit_to_demonstrations

    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(0.5, 3.0, 40), rng.uniform(-90, 90, 40)])
    theta = np.array([[0.4, 0.0, 0.05], [0.0, 1.5, 0.0]])
    from services.learner.features import phi

    twists = phi(states) @ theta.T
    bins = np.column_stack([np.ones(40, int), np.full(40, 3), np.zeros((40, 2), int)])
    demo = Demonstration(states=states, discrete_states=bins, twists=twists, action_indices=np.full(40, 1))
    s, t = pg_pairs([demo])
    assert np.allclose(fit_to_demonstrations(s, t), theta, atol=1e-6)  # θ_u cloned from the recording
    user = DemonstrationPolicy()
    user.add(demo.discrete_states, demo.action_indices)
    stage = Stage(tasks=(1,), episodes_per_task=3, policy="user")
    actor, source = make_actor(LearnerHub("q-learning").policy(1), stage, 0, "q-learning", rng, user)
    obs = Observation(
        d=1.0,
        omega_deg=36.0,
        beta_deg=0.0,
        zeta_deg=0.0,
        d_bin=1,
        omega_bin=3,
        beta_bin=0,
        zeta_bin=0,
        pose=Pose2D(x=0, y=0),
        target=Point2D(x=1, y=0),
    )
    result = StepResult(
        episode=0, step=0, observation=obs, reward=0.0, terminated=False, truncated=False, success=False
    )
    assert source == "user" and actor.act(result) == (0.0, 0.0, 1)  # the demonstrated choice in that state
    pg_actor, _ = make_actor(None, stage, 0, "pg-ella", rng, user_theta=theta)
    assert np.array_equal(pg_actor.pg.theta, theta)
