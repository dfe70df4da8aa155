"""A run in the agent's synchronous mode is reproducible whatever dies: with `kill -9` of each service in
turn during the run (the supervisor restarting each), every planned trajectory is applied once and the
learner's final state equals, bit for bit, that of an undisturbed run with the same seed."""

from __future__ import annotations

import io
import os
import signal
import threading
from pathlib import Path

import numpy as np
import pytest

from deploy.supervisor import Supervisor
from schemas import keys
from schemas.codec import decode
from schemas.messages import LearnerCommand, LearnerStatus, StepResult, Trajectory
from services.queries import query
from tests.system import Collector, client, endpoint, free_port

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
