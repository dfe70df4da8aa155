"""Typed error replies on real zenoh: each code's path once, from the service that sends it to the client
that acts on it, and a full inbox that the agent asks again until it is answered."""

from __future__ import annotations

import threading
import time

import msgpack
import pytest

from schemas import keys
from schemas.codec import encode
from schemas.messages import (
    LearnerCommand,
    LearnerStatus,
    PolicyParams,
    ResetRequest,
    StepResult,
    TaskRequest,
    TaskSpec,
)
from services.agent.remote_env import RemoteEnv
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.inbox import Inbox
from services.queries import QueryError, query, reply_ok
from services.runtime import ServiceRuntime
from services.session import SessionConfig
from services.world_control.tasks import paper_task
from tests.helpers import Collector, endpoint, error_reply, spawn, stop_all

pytestmark = pytest.mark.timeout(120)


def _runtime(service: str, instance: str, port: int) -> ServiceRuntime:
    return ServiceRuntime(service, instance, SessionConfig(connect=(endpoint(port),)), handle_signals=False)


def _once_served(session, key: str, request, reply_type, timeout: float = 10.0):
    """The QueryError (or reply) of the first query that reaches the queryable just declared on `key`: a
    declaration takes a moment to reach the router, and until then nobody answers (`unavailable`)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return query(session, key, request, reply_type)
        except QueryError as exc:
            if exc.code != "unavailable" or time.monotonic() > deadline:
                return exc
        time.sleep(0.05)


def _code(session, key: str, payload: bytes | None) -> str:
    replies = list(session.get(key, payload=payload, timeout=10))
    assert len(replies) == 1 and replies[0].err is not None, replies
    return error_reply(replies[0])["code"]


def test_a_full_inbox_answers_busy_and_the_agents_reset_asks_again_until_answered(services_net):
    port, session, _ = services_net
    env = LockstepEnv(RescueEnvCore(EnvConfig(), paper_task(1)), "tb9")
    busy, queued = threading.Event(), threading.Event()
    try:
        with _runtime("environment", "tb9", port) as server, _runtime("agent", "tb9", port) as agent:
            count_drop = server.count_drop
            server.count_drop = lambda where, reason: (count_drop(where, reason), busy.set())  # type: ignore[method-assign]
            inbox = Inbox(server, "callback", capacity=1)  # jobs are made on arrival, so a probe is never queued

            def job(q):
                request = server.decode_query(q, ResetRequest, "env/reset")
                if request is not None and request.episode == 99:  # a probe: answered at once, not queued
                    return reply_ok(q, keys.env_reset("tb9"), env.reset(request))
                queued.set()
                return request, q

            inbox.serve(keys.env_reset("tb9"), job)
            probe = ResetRequest(robot="tb9", episode=99, seed=0)
            assert isinstance(_once_served(session, keys.env_reset("tb9"), probe, StepResult), StepResult)
            filler = session.get(keys.env_reset("tb9"), payload=encode(ResetRequest(robot="tb9", episode=0, seed=1)))
            assert queued.wait(10), "the filler never reached the inbox"  # the inbox is full from here on
            remote = RemoteEnv(agent, "tb9", Inbox(agent), reset_timeout=20.0)
            answer: list[StepResult] = []
            asking = threading.Thread(
                target=lambda: answer.append(remote.reset(ResetRequest(robot="tb9", episode=1, seed=2)))
            )
            asking.start()
            assert busy.wait(10), "the agent's reset never met the full inbox"
            assert server.dropped["queue full"] >= 1
            for _ in range(2):  # the filler, then the agent's reset asked again
                job = inbox.next(timeout=10)
                assert job is not None
                request, q = job
                reply_ok(q, keys.env_reset("tb9"), env.reset(request))
            asking.join(20)
            assert [r.episode for r in answer] == [1]
            assert [r.ok is not None for r in filler] == [True]
    finally:
        env.core.close()


def test_each_service_refuses_with_the_code_of_the_failure(services_net):
    port, session, tokens = services_net
    procs = [spawn(["environment", "--robot", "tb9"], port), spawn(["world_control"], port)]
    procs.append(spawn(["learner", "--algorithm", "q-learning"], port))
    try:
        for service, instance in (("environment", "tb9"), ("world_control", "0"), ("learner", "0")):
            assert tokens.wait(keys.alive(service, instance)), f"{service} never became ready"
        assert _code(session, keys.env_reset("tb9"), b"junk") == "invalid"
        other_task = encode(ResetRequest(robot="tb9", episode=1, seed=1, task_digest=paper_task(4).digest()))
        assert _code(session, keys.env_reset("tb9"), other_task) == "wrong_task"  # it runs its default task
        assert _code(session, keys.LEARNER_CONTROL, msgpack.packb({"command": "swap"})) == "invalid"
        assert _code(session, keys.world_task("tb9"), encode(TaskRequest(index=1001, robot="tb9"))) == "not_found"
        assert _code(session, keys.learner_policy("enac", 1), None) == "not_found"  # q-learning is active
        # world_control passes on the code of the environment it asked: nobody serves robot "nobody"
        forwarded = "sarl/nobody/world/task: unavailable: sarl/nobody/env/task: no service answered"
        with pytest.raises(QueryError, match=forwarded) as caught:
            query(session, keys.world_task("nobody"), TaskRequest(index=1, robot="nobody"), TaskSpec)
        assert caught.value.code == "unavailable" and caught.value.transient
        with pytest.raises(QueryError, match="checkpoint needs a --checkpoint-dir") as caught:
            query(session, keys.LEARNER_CONTROL, LearnerCommand(command="checkpoint"), LearnerStatus)
        assert caught.value.code == "refused"
        with pytest.raises(QueryError, match="malformed reply: invalid StepResult") as caught:
            query(session, keys.learner_policy_query(1), None, StepResult)  # a PolicyParams is no StepResult
        assert caught.value.code == "invalid"
        states = Collector(session, keys.env_state("tb9"), StepResult)
        session.put(keys.env_cmd_vel("tb9"), b"\x80")  # an empty Twist map: teleop takes the robot
        assert states.wait(1), "teleop's drive never started"
        assert states.items[0].controlled_by == "teleop"
        session.put(keys.env_cmd_vel("tb9"), b"\x80")  # teleop holds it 0.5 s past its newest Twist
        reset = encode(ResetRequest(robot="tb9", episode=3, seed=1))
        assert _code(session, keys.env_reset("tb9"), reset) == "teleop_holds"
        with pytest.raises(QueryError, match="no service answered") as caught:
            query(session, "sarl/nobody/env/reset", ResetRequest(episode=0, seed=0), StepResult)
        assert caught.value.code == "unavailable"
        assert query(session, keys.learner_policy_query(1), None, PolicyParams).task_index == 1  # still serving
    finally:
        outputs = stop_all(procs)
    assert all(rc == 0 for rc, _ in outputs), outputs


def test_an_unexpected_failure_is_answered_internal_and_the_service_keeps_serving(services_net):
    port, session, _ = services_net
    with _runtime("learner", "0", port) as rt:
        calls = []

        def handler(q):
            with rt.guard("learner/control", q):
                calls.append(q)
                if len(calls) == 1:
                    raise ZeroDivisionError("a bug")
                reply_ok(
                    q,
                    keys.LEARNER_CONTROL,
                    LearnerStatus(active="reinforce", trajectories_consumed=0, policy_version=0),
                )

        rt.queryable(keys.LEARNER_CONTROL, handler)
        status = LearnerCommand(command="status")
        failed = _once_served(session, keys.LEARNER_CONTROL, status, LearnerStatus)
        assert isinstance(failed, QueryError) and failed.code == "internal", failed
        assert "ZeroDivisionError: a bug" in failed.text
        assert rt.dropped["learner/control: unexpected error"] == 1
        assert (
            query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus).active == "reinforce"
        )


def test_a_reply_with_an_unknown_code_is_a_clear_query_error(services_net):
    port, session, _ = services_net
    with _runtime("learner", "0", port) as rt:

        def handler(q):
            q.reply_err(msgpack.packb({"code": "overheated", "text": "from a newer server"}))
            q.drop()

        rt.queryable(keys.LEARNER_CONTROL, handler)
        failed = _once_served(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
        assert isinstance(failed, QueryError) and failed.code == "overheated" and not failed.transient, failed
        assert "unknown error code 'overheated'" in str(failed)
