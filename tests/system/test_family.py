"""The rescue family through the services: world_control serves its tasks with their factors and descriptors,
the environment applies them (the readings say so), and a task out of bounds or an unknown family is refused
by name while the services keep serving."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import msgpack
import pytest

from schemas import keys
from schemas.codec import encode
from schemas.messages import DESCRIPTOR_FIELDS, Action, ResetRequest, StepResult, TaskRequest, TaskSpec
from services.environment.geometry import relative_geometry
from services.queries import query
from tests.helpers import error_reply, spawn, stop_all

pytestmark = pytest.mark.timeout(120)


def test_world_control_serves_the_family_and_the_environment_applies_its_factors(services_net, tmp_path):
    port, session, tokens = services_net
    own = tmp_path / "tasks.json"
    own.write_text(json.dumps([{"index": 6, "name": "worn", "mu1": 2.0, "mu2": 0.5, "wheel_gain_left": 0.6}]))
    world = ["world_control", "--family", "rescue", "--tasks-file", str(own)]
    procs = [spawn(["environment", "--robot", "tb7"], port), spawn(world, port)]
    try:
        assert tokens.wait(keys.alive("environment", "tb7")) and tokens.wait(keys.alive("world_control", "0"))
        spec = query(session, keys.world_task("tb7"), TaskRequest(index=7, robot="tb7"), TaskSpec, timeout=10)
        assert spec.name == "rescue-7" and len(spec.descriptor) == len(DESCRIPTOR_FIELDS)
        assert abs(spec.bearing_offset) >= 0.2 and spec.time_limit is not None  # a family task, factors and all
        r = query(session, keys.env_reset("tb7"), ResetRequest(robot="tb7", episode=1, seed=5), StepResult)
        for step in range(3):
            o = r.observation
            truth = relative_geometry(o.pose.x, o.pose.y, o.pose.yaw, o.target.x, o.target.y)
            offset = math.radians(o.omega_deg - truth.omega_deg)
            assert abs(offset - spec.bearing_offset) < 0.2, (offset, spec.bearing_offset)  # offset plus noise
            r = _step(session, r, step)
        assert r.observation.previous_linear == 0.3 and r.task_index == 7
        bad = msgpack.unpackb(encode(spec))
        bad["latency_steps"] = 9
        replies = list(session.get(keys.env_task("tb7"), payload=msgpack.packb(bad), timeout=10))
        err = error_reply(replies[0])
        assert err["code"] == "invalid" and "latency_steps" in err["text"] and "less than or equal to 3" in err["text"]
        again = query(session, keys.world_task("tb7"), TaskRequest(index=8, robot="tb7"), TaskSpec, timeout=10)
        assert again.name == "rescue-8"  # both still serve
        worn = query(session, keys.world_task("tb7"), TaskRequest(index=6, robot="tb7"), TaskSpec, timeout=10)
        assert worn.name == "worn" and worn.wheel_gain_left == 0.6 and worn.descriptor[4] == 0.6
    finally:
        outputs = stop_all(procs)
    assert all(rc == 0 for rc, _ in outputs), outputs


def _step(session, r: StepResult, step: int) -> StepResult:
    from tests.helpers import Collector

    states = Collector(session, keys.env_state("tb7"), StepResult)
    try:
        for _ in range(50):  # the subscription reaches the router within a few puts
            session.put(keys.env_action("tb7"), encode(Action(robot="tb7", episode=1, step=step, linear=0.3)))
            if states.wait(1, timeout=0.2):
                break
        return next(s for s in states.items if s.step == step + 1)
    finally:
        states.close()


def test_an_unknown_family_or_a_factor_out_of_bounds_is_one_line_naming_it(tmp_path):
    done = subprocess.run([sys.executable, "-m", "sarl.cli", "world_control", "--family", "mars"],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 2 and "invalid choice: 'mars'" in done.stderr and "rescue" in done.stderr
    bad = tmp_path / "tasks.json"
    bad.write_text(json.dumps([{"index": 6, "mu1": 2.0, "mu2": 0.5, "payload": 9.0}]))
    done = subprocess.run([sys.executable, "-m", "sarl.cli", "world_control", "--tasks-file", str(bad)],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    last = done.stderr.strip().splitlines()[-1]
    wrong = f"bad tasks file {bad}: task 0.payload: Input should be less than or equal to 5"
    assert done.returncode == 2 and last.endswith(wrong), done.stderr


@pytest.mark.timeout(200)
def test_sarl_up_trains_lpg_ftw_on_the_family_and_starts_a_new_task_from_its_descriptor(tmp_path):
    """`sarl up --family rescue --algorithm lpg-ftw`: world_control serves family tasks to a curriculum of
    task indices, the agent's trajectories carry the rich readings and their task's descriptor, LPG-FTW on the
    rich features learns from every one (the first task a column of L, the next two in the basis) and answers
    a policy query for a task it never met from the descriptor the query carries; a malformed one is refused
    by name."""
    import io
    import threading

    import numpy as np

    from deploy.supervisor import Supervisor
    from deploy.up import UpOptions, service_arguments
    from schemas.messages import PolicyParams, PolicyQuery, Trajectory
    from services.agent.curriculum import Curriculum, Stage
    from tests.helpers import Collector, client, endpoint, free_port, learner_status

    curriculum = tmp_path / "curriculum.json"
    stage = Stage(tasks=(7, 8, 9), episodes_per_task=3, policy="learned")
    curriculum.write_text(Curriculum(stages=(stage,), default_algorithm="lpg-ftw").model_dump_json())
    extra = service_arguments(UpOptions(family="rescue", algorithm="lpg-ftw", curriculum=curriculum), tmp_path)
    settings = ("k=1", "pg.features=rich", "pg.mirror=false", "pg.initial=user", "pg.batch_size=3")
    extra["learner"] += [arg for setting in settings for arg in ("--set", f"lpg-ftw.{setting}")]
    port, log, seen = free_port(), io.StringIO(), []
    sup, stop = Supervisor(listen=(endpoint(port),), out=log, extra_args=extra), threading.Event()
    try:
        sup.start(on_router=lambda router: seen.append(Collector(router, keys.AGENT_TRAJECTORY_ALL, Trajectory)))
        # `sarl up` keeps its agents alive after the curriculum (--wait): the run ends when the learner has all
        runner = threading.Thread(target=sup.run, kwargs={"until": stop.is_set}, daemon=True)
        runner.start()
        assert seen[0].wait(9, timeout=120), log.getvalue()[-3000:]
        with client(port) as session:
            status = learner_status(session, 9, timeout=60)
            descriptor = seen[0].items[-1].task_descriptor
            blind = query(session, keys.learner_policy_query(40), None, PolicyParams)
            told = query(session, keys.learner_policy_query(40), PolicyQuery(descriptor=descriptor), PolicyParams)
            replies = session.get(keys.learner_policy_query(40), payload=msgpack.packb({"descriptor": [1.0, 2.0]}))
            bad = error_reply(next(iter(replies)))
        assert sup.failure is None, log.getvalue()[-3000:]
    finally:
        stop.set()
        sup.stop()
    trajectories = seen[0].items
    assert status.trajectories_consumed == 9 and set(status.tasks_seen) == {7, 8, 9}, status
    assert "lost 0" in status.message, status
    assert all(len(t.task_descriptor) == len(DESCRIPTOR_FIELDS) for t in trajectories)
    assert {t.task_descriptor for t in trajectories if t.task_index == 7} != {t.task_descriptor for t in trajectories
                                                                             if t.task_index == 8}  # fmt: skip
    # tasks 7 and 8 are folded (8 at 9's first trajectory): task 40's start comes from the descriptor asked with
    assert blind.algorithm == told.algorithm == "lpg-ftw" and not np.allclose(blind.theta, told.theta)
    assert bad["code"] == "invalid" and "descriptor has 2 values" in bad["text"], bad
    text = log.getvalue()
    assert "unlearnable" not in text and text.count("dropped a message") == 1, text[-3000:]  # the bad query only
    assert all(t.readings is not None and t.readings.shape[1] == 5 for t in trajectories)
    assert {t.policy_version for t in trajectories if t.task_index == 7} != {-1}  # the learner's policies drove
    assert "task 7: rescue-7" in log.getvalue() and "--family" in " ".join(" ".join(c.argv) for c in sup.children)
