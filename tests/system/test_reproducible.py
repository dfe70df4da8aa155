"""A run in the agent's synchronous mode is reproducible whatever dies: with `kill -9` of each service in
turn during the run (the supervisor restarting each), or the link to a learner on another host down for 5 s,
every planned trajectory is applied once and the learner's final state equals, bit for bit, that of an
undisturbed run with the same seed."""

from __future__ import annotations

import io
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from deploy.supervisor import Supervisor
from schemas import keys
from schemas.codec import decode
from schemas.messages import LearnerCommand, LearnerStatus, StepResult, Trajectory
from services.queries import query
from tests.helpers import (
    REMOTE_LEARNER_CONFIG,
    Collector,
    Host,
    Tokens,
    client,
    endpoint,
    free_port,
    service_env,
    sh,
    stop,
)

pytestmark = pytest.mark.timeout(420)

EPISODES_PER_TASK = 4  # the default curriculum's five tasks: 20 trajectories
PLANNED = 5 * EPISODES_PER_TASK
#: (unique trajectories seen, service to kill -9 then): each service once, the agent last; the environment
#: in the middle of an episode (its 10th step), so that the agent abandons that episode and runs it again
KILLS = ((3, "environment"), (7, "world_control"), (11, "learner"), (15, "agent"))


def _seqs(trajectories: Collector) -> int:
    with trajectories.cond:
        return len({t.seq for t in trajectories.items})


def _mid_episode(sample, event: threading.Event) -> None:
    if decode(StepResult, sample.payload.to_bytes()).step == 10:
        event.set()


def _run(tmp_path, disturb: bool) -> tuple[LearnerStatus, dict[str, np.ndarray], str]:
    """One supervised run; returns the learner's status, its REINFORCE state and the supervisor's log."""
    port, log = free_port(), io.StringIO()
    agent = ["--episodes", str(EPISODES_PER_TASK), "--user-episodes", "1", "--sync", "--step-timeout", "1"]
    learner = ["--algorithm", "reinforce", "--checkpoint-dir", str(tmp_path / "ckpt"), "--checkpoint-every", "3"]
    extra = {
        "agent": [*agent, "--state-dir", str(tmp_path / "agent")],
        "learner": [*learner, "--set", "reinforce.batch_size=2"],
    }
    sup = Supervisor(listen=(endpoint(port),), out=log, extra_args=extra)
    seen: list[Collector] = []
    killed: list[str] = []
    mid_episode = threading.Event()

    def watch(router) -> None:
        seen.append(Collector(router, keys.AGENT_TRAJECTORY_ALL, Trajectory))
        seen.append(router.declare_subscriber(keys.env_state("tb0"), lambda s: _mid_episode(s, mid_episode)))

    try:
        sup.start(on_router=watch)
        trajectories = seen[0]
        runner = threading.Thread(target=sup.run, kwargs={"until": lambda: sup.finished("agent")}, daemon=True)
        runner.start()
        for n, service in KILLS if disturb else ():
            with trajectories.cond:
                reached = trajectories.cond.wait_for(lambda n=n: len({t.seq for t in trajectories.items}) >= n, 120)
            assert reached, f"{_seqs(trajectories)} trajectories before killing {service}\n{log.getvalue()}"
            if service == "environment":
                mid_episode.clear()
                assert mid_episode.wait(30), log.getvalue()
            child = next(c for c in sup.children if c.service == service)
            os.kill(child.proc.pid, signal.SIGKILL)
            killed.append(service)
        runner.join(timeout=240)
        assert not runner.is_alive(), log.getvalue()
        assert sup.failure is None, f"{sup.failure}\n{log.getvalue()}"
        with client(port) as session:
            command = LearnerCommand(command="checkpoint", path="final")
            final = query(session, keys.LEARNER_CONTROL, command, LearnerStatus, 30).checkpoint_path
            status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
    finally:
        sup.stop()
    assert killed == ([s for _, s in KILLS] if disturb else [])
    with np.load(Path(final) / "reinforce.npz") as state:
        return status, {name: state[name] for name in state.files}, log.getvalue()


def test_a_synchronous_run_survives_kill_9_of_each_service_bit_for_bit(tmp_path):
    undisturbed, reference, _ = _run(tmp_path / "undisturbed", disturb=False)
    disturbed, state, log = _run(tmp_path / "disturbed", disturb=True)
    for status in (undisturbed, disturbed):
        assert status.consumed_per_robot == {"tb0": PLANNED}, status
        assert "lost 0, awaiting resend 0, stale 0" in status.message, status
    for service in ("environment", "world_control", "learner", "agent"):
        assert f"{service} exited with -9; restarting" in log, log
    assert "abandoned, not sent" in log and "resuming run" in log and "replayed" in log, log
    assert state.keys() == reference.keys()
    for name in reference:
        np.testing.assert_array_equal(state[name], reference[name], err_msg=name)


def test_a_5_s_outage_of_the_link_to_the_remote_learner_changes_nothing(tmp_path):
    """The learner in its own namespace, the agent in its synchronous mode: the veth link goes down for
    5 s mid-run (the learner's token vanishes, trajectories sent meanwhile reach nobody), then comes back.
    The run completes, every planned trajectory is applied once, and the learner's final state equals, bit
    for bit, that of an undisturbed run with a co-located learner."""
    _, reference, _ = _run(tmp_path / "reference", disturb=False)
    port, log = free_port(), io.StringIO()
    agent = ["--episodes", str(EPISODES_PER_TASK), "--user-episodes", "1", "--sync", "--step-timeout", "1"]
    with Host() as host:
        sup = Supervisor(
            listen=(endpoint(port), endpoint(port, host.robot_ip)),
            skip=("learner",),
            out=log,
            extra_args={"agent": [*agent, "--state-dir", str(tmp_path / "agent")]},
            remote_timeout=60,
        )
        starter = threading.Thread(target=sup.start, daemon=True)
        starter.start()
        learner_env = {**service_env(port), "SARL_ZENOH_CONFIG": str(REMOTE_LEARNER_CONFIG)}
        learner_env.pop("SARL_ZENOH_CONNECT")
        argv = ["learner", "--algorithm", "reinforce", "--set", "reinforce.batch_size=2"]
        argv += ["--checkpoint-dir", str(tmp_path / "learner")]  # named checkpoints go inside it
        learner = host.sarl([*argv, "--connect", endpoint(port, host.robot_ip)], learner_env)
        outage = threading.Event()
        try:
            starter.join(timeout=90)
            assert not starter.is_alive() and "all services ready" in log.getvalue(), log.getvalue()
            host.assert_apart(port)  # the learner that made the start possible is on another network stack
            with client(port) as session:
                tokens = Tokens(session)
                trajectories = Collector(session, keys.agent_trajectory("tb0"), Trajectory)
                mid_episode = threading.Event()
                states = session.declare_subscriber(keys.env_state("tb0"), lambda s: _mid_episode(s, mid_episode))
                runner = threading.Thread(target=sup.run, kwargs={"until": lambda: sup.finished("agent")}, daemon=True)
                runner.start()
                assert trajectories.wait(8, timeout=120), log.getvalue()
                mid_episode.clear()  # cut in the middle of an episode, so its trajectory goes out into the gap
                assert mid_episode.wait(30), log.getvalue()
                assert sh("ip", "link", "set", host.veth_a, "down").returncode == 0
                cut = time.monotonic()
                try:
                    assert tokens.wait(keys.alive("learner", "0"), present=False, timeout=10)
                    outage.wait(max(0.0, 5.0 - (time.monotonic() - cut)))  # the fault itself lasts 5 s
                finally:
                    assert sh("ip", "link", "set", host.veth_a, "up").returncode == 0
                runner.join(timeout=180)
                assert sup.finished("agent"), log.getvalue()[-3000:]
                final = query(
                    session, keys.LEARNER_CONTROL, LearnerCommand(command="checkpoint", path="final"), LearnerStatus
                ).checkpoint_path
                status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
                tokens.close()
                states.undeclare()
        finally:
            try:
                sup.stop()
            finally:  # the namespaced learner is stopped even when the supervisor's stop raises
                rc, out = stop(learner)
    assert rc == 0, out
    assert status.consumed_per_robot == {"tb0": PLANNED}, status
    assert "lost 0, awaiting resend 0, stale 0" in status.message, status
    assert "resending" in log.getvalue(), log.getvalue()  # what went out during the outage came again
    with np.load(Path(final) / "reinforce.npz") as state:
        assert set(state.files) == set(reference)
        for name in reference:
            np.testing.assert_array_equal(state[name], reference[name], err_msg=name)
