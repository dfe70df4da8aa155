"""Faults a run must survive, with real processes: an environment that hangs mid-episode (SIGSTOP) costs
the agent that episode, never the run; an environment that is gone for good makes the agent exit non-zero
(so that a supervisor restarts it) instead of idling with its token up."""

from __future__ import annotations

import signal

import pytest

from schemas import keys
from schemas.messages import Trajectory
from tests.helpers import Collector, Lines, spawn, stop_all

pytestmark = pytest.mark.timeout(180)


def _agent(port, robot: str, episodes: int, *extra: str):
    """An agent on `robot`'s default curriculum, no π_u episodes, a 0.5 s step timeout."""
    argv = ["--episodes", str(episodes), "--user-episodes", "0", "--step-timeout", "0.5", *extra]
    return spawn(["agent", "--robot", robot, *argv], port)


def _kill_all(*procs) -> None:
    """Stop whatever still runs, so a failing test leaves no process behind."""
    stop_all([p for p in procs if p is not None and p.poll() is None], signal.SIGKILL)


def _env_and_world(port, tokens, robot: str, started: list):
    """Start an environment and world_control, appended to `started` at once (for the test's cleanup)."""
    started += [spawn(["environment", "--robot", robot], port), spawn(["world_control"], port)]
    assert tokens.wait(keys.alive("environment", robot)) and tokens.wait(keys.alive("world_control", "0"))


def test_a_hung_environment_costs_the_agent_an_episode_not_the_run(services_net):
    port, session, tokens = services_net
    trajectories = Collector(session, keys.agent_trajectory("tb9"), Trajectory)
    started: list = []
    try:
        _env_and_world(port, tokens, "tb9", started)
        env = started[0]
        agent = _agent(port, "tb9", 4)
        started.append(agent)
        out = Lines(agent)
        assert trajectories.wait(3, timeout=60), out.text
        env.send_signal(signal.SIGSTOP)  # hung mid-run: no StepResult, no reset reply
        try:
            assert out.wait("abandoned", timeout=20), out.text
        finally:
            env.send_signal(signal.SIGCONT)
        assert agent.wait(timeout=120) == 0, out.text
    finally:
        _kill_all(*started)
    items = trajectories.items
    assert len(items) == 20, f"{len(items)} of 20 planned episodes sent:\n{out.text}"
    assert [t.seq for t in items] == list(range(20)), "a gap or a repeat in the sequence numbers"
    episodes = [t.episode for t in items]
    assert len(set(episodes)) == 20
    abandoned = [int(ln.split("episode ")[1].split()[0]) for ln in out.lines if "abandoned, not sent" in ln]
    assert abandoned and not set(abandoned) & set(episodes), "an abandoned episode was sent"


def test_an_environment_gone_for_good_makes_the_agent_exit_non_zero(services_net):
    port, session, tokens = services_net
    trajectories = Collector(session, keys.agent_trajectory("tb9"), Trajectory)
    started: list = []
    try:
        _env_and_world(port, tokens, "tb9", started)
        env = started[0]
        agent = _agent(port, "tb9", 50)
        started.append(agent)
        out = Lines(agent)
        assert trajectories.wait(2, timeout=60), out.text
        env.kill()
        env.wait(timeout=10)
        assert agent.wait(timeout=60) == 3, out.text
        assert tokens.wait(keys.alive("agent", "tb9"), present=False, timeout=5)
    finally:
        _kill_all(*started)
    assert "episodes in a row lost" in out.text


def test_an_environment_restarted_between_episodes_is_given_the_episodes_task_again(services_net, tmp_path):
    """Under --sync the agent waits for the learner's policy before each episode. An environment restarted
    in that wait comes up on its default task (1): the agent's next reset names task 3, is refused
    (`wrong_task`), and the agent applies task 3 again, so no episode runs on the default."""
    from schemas.messages import StepResult
    from services.agent.curriculum import Curriculum, Stage

    port, session, tokens = services_net
    curriculum = tmp_path / "task3.json"
    stage = Stage(tasks=(3,), episodes_per_task=3, policy="learned")
    curriculum.write_text(Curriculum(stages=(stage,), default_algorithm="reinforce").model_dump_json())
    states = Collector(session, keys.env_state("tb9"), StepResult)
    trajectories = Collector(session, keys.agent_trajectory("tb9"), Trajectory)
    started: list = []
    learner = spawn(["learner", "--algorithm", "reinforce"], port)
    started.append(learner)
    try:
        assert tokens.wait(keys.alive("learner", "0"))
        _env_and_world(port, tokens, "tb9", started)
        world = Lines(started[2])
        learner.send_signal(signal.SIGSTOP)  # the agent's first episode now waits for its policy
        agent = _agent(port, "tb9", 3, "--sync", "--curriculum", str(curriculum))
        started.append(agent)
        out = Lines(agent)
        assert world.wait("task 3 applied to tb9", timeout=60), out.text
        started[1].kill()
        started[1].wait(timeout=10)
        assert tokens.wait(keys.alive("environment", "tb9"), present=False, timeout=15)
        started[1] = spawn(["environment", "--robot", "tb9"], port)  # up on task 1
        assert tokens.wait(keys.alive("environment", "tb9"))
        learner.send_signal(signal.SIGCONT)
        assert agent.wait(timeout=120) == 0, out.text
    finally:
        learner.send_signal(signal.SIGCONT)
        _kill_all(*started)
    assert states.items and {s.task_index for s in states.items} == {3}, "an episode ran on another task"
    assert "wrong_task" in out.text and len(trajectories.items) == 3, out.text


def test_a_killed_agent_resumes_its_run_and_the_learner_counts_each_episode_once(services_net, tmp_path):
    from schemas.messages import LearnerCommand, LearnerStatus
    from services.queries import query

    port, session, tokens = services_net
    trajectories = Collector(session, keys.agent_trajectory("tb9"), Trajectory)
    state = ("--state-dir", str(tmp_path))
    started: list = []
    try:
        started.append(spawn(["learner", "--algorithm", "reinforce"], port))
        assert tokens.wait(keys.alive("learner", "0"))
        _env_and_world(port, tokens, "tb9", started)
        agent = _agent(port, "tb9", 4, *state)
        started.append(agent)
        assert trajectories.wait(6, timeout=60)
        agent.kill()
        agent.wait(timeout=10)
        assert tokens.wait(keys.alive("agent", "tb9"), present=False, timeout=5)
        second = _agent(port, "tb9", 4, *state)
        started.append(second)
        out = Lines(second)
        assert second.wait(timeout=120) == 0, out.text
        assert "resuming run" in out.text
        status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
    finally:
        _kill_all(*started)
    assert len({t.run for t in trajectories.items}) == 1, "the resumed agent must continue the same run"
    assert sorted({t.seq for t in trajectories.items}) == list(range(20)), "a planned episode missing"
    # the learner applied each planned episode once: an episode re-run after the kill is a duplicate
    assert status.consumed_per_robot["tb9"] == 20 and "lost 0" in status.message, status


def test_a_killed_learner_loses_no_trajectory_and_applies_none_twice(services_net, tmp_path):
    """kill -9 of the learner between two checkpoints, while the agent trains on: the restarted learner
    replays its journal, the agent resends what had no receipt, and in the end every planned episode was
    applied exactly once (30 consumed, none lost, none awaited)."""
    from schemas.messages import LearnerCommand, LearnerStatus
    from services.queries import query

    port, session, tokens = services_net
    trajectories = Collector(session, keys.agent_trajectory("tb9"), Trajectory)
    learner_argv = ["learner", "--algorithm", "reinforce", "--checkpoint-dir", str(tmp_path / "ckpt")]
    learner_argv += ["--checkpoint-every", "7"]
    started: list = []
    try:
        started.append(spawn(learner_argv, port))
        assert tokens.wait(keys.alive("learner", "0"))
        _env_and_world(port, tokens, "tb9", started)
        agent = _agent(port, "tb9", 6, "--state-dir", str(tmp_path / "agent"))
        started.append(agent)
        out = Lines(agent)
        assert trajectories.wait(10, timeout=60), out.text
        started[0].kill()
        started[0].wait(timeout=10)
        assert tokens.wait(keys.alive("learner", "0"), present=False, timeout=5)
        assert trajectories.wait(len(trajectories.items) + 3, timeout=60), out.text  # sent into the void
        second = spawn(learner_argv, port)
        started.append(second)
        learner_out = Lines(second)
        assert agent.wait(timeout=120) == 0, out.text
        status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
    finally:
        _kill_all(*started)
    assert "resending" in out.text, out.text
    assert "replayed" in learner_out.text or "resumed" in learner_out.text, learner_out.text
    assert sorted({t.seq for t in trajectories.items}) == list(range(30))
    assert status.consumed_per_robot["tb9"] == 30, status
    assert "lost 0, awaiting resend 0" in status.message, status
