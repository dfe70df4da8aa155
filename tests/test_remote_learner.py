"""The learner on another host: its own network namespace joined to the robot host by a veth pair.

The robot host (this namespace) runs `sarl up --no-learner` with the router also listening on the veth
address; the learner runs under `ip netns exec`, connects to that address with deploy/remote-learner.json5,
and a short training run completes through it. Where namespaces are unavailable the test falls back to a
second loopback address (127.0.0.2) and says so.
"""

from __future__ import annotations

import io
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from deploy.supervisor import Supervisor
from schemas import keys
from schemas.messages import LearnerCommand, LearnerStatus, Trajectory
from services.queries import query
from tests.system import Collector, Host, client, endpoint, free_port, learner_status, service_env, sh, stop

pytestmark = pytest.mark.timeout(240)
REMOTE_CONFIG = Path(__file__).resolve().parents[1] / "deploy" / "remote-learner.json5"


def test_training_run_through_a_learner_on_another_host():
    port = free_port()
    log = io.StringIO()
    with Host() as host:
        sup = Supervisor(
            listen=(endpoint(port), endpoint(port, host.robot_ip)),
            skip=("learner",),
            out=log,
            extra_args={"agent": ["--episodes", "3", "--user-episodes", "1"]},
            remote_timeout=60,
        )
        starter = threading.Thread(target=sup.start, daemon=True)
        starter.start()  # blocks in "waiting for remote learner" until the remote learner's token appears
        learner_env = {**service_env(port), "SARL_ZENOH_CONFIG": str(REMOTE_CONFIG)}
        learner_env.pop("SARL_ZENOH_CONNECT")
        learner = host.sarl(
            ["learner", "--algorithm", "reinforce", "--connect", endpoint(port, host.robot_ip)], learner_env
        )
        try:
            starter.join(timeout=90)
            assert not starter.is_alive() and "all services ready" in log.getvalue(), log.getvalue()
            with client(port) as session:
                trajectories = Collector(session, keys.agent_trajectory("tb0"), Trajectory)
                runner = threading.Thread(target=sup.run, kwargs={"until": lambda: sup.finished("agent")}, daemon=True)
                runner.start()
                runner.join(timeout=120)
                assert sup.finished("agent"), log.getvalue()[-2000:]
                status = learner_status(session, 15)
        finally:
            sup.stop()
            rc, out = stop(learner)
    assert status is not None and status.trajectories_consumed == 15, status
    assert status.active == "reinforce" and "lost 0" in status.message
    # the policies the agent ran came back from the remote learner
    assert any(t.policy_algorithm == "reinforce" and t.policy_version >= 0 for t in trajectories.items)
    assert rc == 0, out
    if host.netns:
        assert host.robot_ip.startswith("10.213.")


def test_a_5_s_outage_of_the_link_to_the_remote_learner_changes_nothing(tmp_path):
    """The learner in its own namespace, the agent in its synchronous mode: the veth link goes down for
    5 s mid-run (the learner's token vanishes, trajectories sent meanwhile reach nobody), then comes back.
    The run completes, every planned trajectory is applied once, and the learner's final state equals, bit
    for bit, that of an undisturbed run with a co-located learner."""
    from tests.system import Tokens
    from tests.test_reproducible import EPISODES_PER_TASK, PLANNED, _mid_episode, _run

    _, reference, _ = _run(tmp_path / "reference", disturb=False)
    port, log = free_port(), io.StringIO()
    agent = ["--episodes", str(EPISODES_PER_TASK), "--user-episodes", "1", "--sync", "--step-timeout", "1"]
    with Host() as host:
        if not host.netns:
            pytest.skip("needs network namespaces (root and iproute2) to cut a link")
        sup = Supervisor(
            listen=(endpoint(port), endpoint(port, host.robot_ip)),
            skip=("learner",),
            out=log,
            extra_args={"agent": [*agent, "--state-dir", str(tmp_path / "agent")]},
            remote_timeout=60,
        )
        starter = threading.Thread(target=sup.start, daemon=True)
        starter.start()
        learner_env = {**service_env(port), "SARL_ZENOH_CONFIG": str(REMOTE_CONFIG)}
        learner_env.pop("SARL_ZENOH_CONNECT")
        argv = ["learner", "--algorithm", "reinforce", "--set", "reinforce.batch_size=2"]
        argv += ["--checkpoint-dir", str(tmp_path / "learner")]  # named checkpoints go inside it
        learner = host.sarl([*argv, "--connect", endpoint(port, host.robot_ip)], learner_env)
        outage = threading.Event()
        try:
            starter.join(timeout=90)
            assert not starter.is_alive() and "all services ready" in log.getvalue(), log.getvalue()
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
            sup.stop()
            rc, out = stop(learner)
    assert rc == 0, out
    assert status.consumed_per_robot == {"tb0": PLANNED}, status
    assert "lost 0, awaiting resend 0, stale 0" in status.message, status
    assert "resending" in log.getvalue(), log.getvalue()  # what went out during the outage came again
    with np.load(Path(final) / "reinforce.npz") as state:
        assert set(state.files) == set(reference)
        for name in reference:
            np.testing.assert_array_equal(state[name], reference[name], err_msg=name)
