"""Faults a run must survive, with real processes: an environment that hangs mid-episode (SIGSTOP) costs
the agent that episode, never the run; an environment that is gone for good makes the agent exit non-zero
(so that a supervisor restarts it) instead of idling with its token up."""

from __future__ import annotations

import signal
import threading

import pytest

from schemas import keys
from schemas.messages import Trajectory
from tests.system import Collector, spawn, stop

pytestmark = pytest.mark.timeout(180)


class Lines:
    """Reads a process's output; `wait(text)` blocks until a line containing it has been seen."""

    def __init__(self, proc):
        self.lines: list[str] = []
        self.cond = threading.Condition()
        threading.Thread(target=self._read, args=(proc,), daemon=True).start()

    def _read(self, proc) -> None:
        for line in proc.stdout:
            with self.cond:
                self.lines.append(line)
                self.cond.notify_all()

    def wait(self, text: str, timeout: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: any(text in ln for ln in self.lines), timeout)

    @property
    def text(self) -> str:
        with self.cond:
            return "".join(self.lines)


def _start(port, tokens, robot: str, episodes: int, extra: tuple[str, ...] = ()):
    env = spawn(["environment", "--robot", robot], port)
    world = spawn(["world_control"], port)
    assert tokens.wait(keys.alive("environment", robot)) and tokens.wait(keys.alive("world_control", "0"))
    agent = spawn(
        [
            "agent",
            "--robot",
            robot,
            "--episodes",
            str(episodes),
            "--user-episodes",
            "0",
            "--step-timeout",
            "0.5",
            *extra,
        ],
        port,
    )
    return env, world, agent


def test_a_hung_environment_costs_the_agent_an_episode_not_the_run(services_net):
    port, session, tokens = services_net
    trajectories = Collector(session, keys.agent_trajectory("tb9"), Trajectory)
    env, world, agent = _start(port, tokens, "tb9", episodes=4)
    out = Lines(agent)
    try:
        assert trajectories.wait(3, timeout=60), out.text
        env.send_signal(signal.SIGSTOP)  # hung mid-run: no StepResult, no reset reply
        try:
            assert out.wait("abandoned", timeout=20), out.text
        finally:
            env.send_signal(signal.SIGCONT)
        assert agent.wait(timeout=120) == 0, out.text
    finally:
        for p in (agent, world, env):
            if p.poll() is None:
                stop(p, signal.SIGKILL)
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
    env, world, agent = _start(port, tokens, "tb9", episodes=50)
    out = Lines(agent)
    try:
        assert trajectories.wait(2, timeout=60), out.text
        env.kill()
        env.wait(timeout=10)
        assert agent.wait(timeout=60) == 3, out.text
        assert tokens.wait(keys.alive("agent", "tb9"), present=False, timeout=5)
    finally:
        for p in (agent, world, env):
            if p.poll() is None:
                stop(p, signal.SIGKILL)
    assert "episodes in a row lost" in out.text


def test_a_killed_agent_resumes_its_run_and_the_learner_counts_each_episode_once(services_net, tmp_path):
    from schemas.messages import LearnerCommand, LearnerStatus
    from services.runtime import query

    port, session, tokens = services_net
    trajectories = Collector(session, keys.agent_trajectory("tb9"), Trajectory)
    learner = spawn(["learner", "--algorithm", "reinforce"], port)
    assert tokens.wait(keys.alive("learner", "0"))
    env, world, agent = _start(port, tokens, "tb9", episodes=4, extra=("--state-dir", str(tmp_path)))
    argv = ["--episodes", "4", "--user-episodes", "0", "--step-timeout", "0.5", "--state-dir", str(tmp_path)]
    second = None
    try:
        assert trajectories.wait(6, timeout=60)
        agent.kill()
        agent.wait(timeout=10)
        assert tokens.wait(keys.alive("agent", "tb9"), present=False, timeout=5)
        second = spawn(["agent", "--robot", "tb9", *argv], port)
        out = Lines(second)
        assert second.wait(timeout=120) == 0, out.text
        assert "resuming run" in out.text
        status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
    finally:
        for p in (second, agent, learner, world, env):
            if p is not None and p.poll() is None:
                stop(p, signal.SIGKILL)
    assert len({t.run for t in trajectories.items}) == 1, "the resumed agent must continue the same run"
    assert sorted({t.seq for t in trajectories.items}) == list(range(20)), "a planned episode missing"
    # the learner applied each planned episode once: an episode re-run after the kill is a duplicate
    assert status.consumed_per_robot["tb9"] == 20 and "lost 0" in status.message, status
