"""The learner on another host: its own network namespace joined to the robot host by a veth pair.

The robot host (this namespace) runs `sarl up --no-learner` with the router also listening on the veth
address; the learner runs under `ip netns exec`, connects to that address with deploy/remote-learner.json5,
and a short training run completes through it. Without network namespaces (root and iproute2) it is skipped,
saying why. A 5 s outage of that link is in test_reproducible.py.
"""

from __future__ import annotations

import io
import threading

import pytest

from deploy.supervisor import Supervisor
from schemas import keys
from schemas.messages import Trajectory
from tests.helpers import (
    REMOTE_LEARNER_CONFIG,
    Collector,
    Host,
    client,
    endpoint,
    free_port,
    learner_status,
    service_env,
    stop,
)

pytestmark = pytest.mark.timeout(240)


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
        learner_env = {**service_env(port), "SARL_ZENOH_CONFIG": str(REMOTE_LEARNER_CONFIG)}
        learner_env.pop("SARL_ZENOH_CONNECT")
        learner = host.sarl(
            ["learner", "--algorithm", "reinforce", "--connect", endpoint(port, host.robot_ip)], learner_env
        )
        try:
            starter.join(timeout=90)
            assert not starter.is_alive() and "all services ready" in log.getvalue(), log.getvalue()
            host.assert_apart(port)  # the learner that made the start possible is on another network stack
            with client(port) as session:
                trajectories = Collector(session, keys.agent_trajectory("tb0"), Trajectory)
                runner = threading.Thread(target=sup.run, kwargs={"until": lambda: sup.finished("agent")}, daemon=True)
                runner.start()
                runner.join(timeout=120)
                assert sup.finished("agent"), log.getvalue()[-2000:]
                status = learner_status(session, 15)
        finally:
            try:
                sup.stop()
            finally:  # the namespaced learner is stopped even when the supervisor's stop raises
                rc, out = stop(learner)
    assert status is not None and status.trajectories_consumed == 15, status
    assert status.active == "reinforce" and "lost 0" in status.message
    # the policies the agent ran came back from the remote learner
    assert any(t.policy_algorithm == "reinforce" and t.policy_version >= 0 for t in trajectories.items)
    assert rc == 0, out
