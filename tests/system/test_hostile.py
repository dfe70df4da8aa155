"""No message stops a service: the valid-but-hostile messages of issue 9 and more of their kind, sent to
each service as a real process over a real router. Each case must be answered with an error (queries) or
counted as a drop (publications), and afterwards the service must still serve a valid request."""

from __future__ import annotations

import signal

import msgpack
import numpy as np
import pytest

from schemas import keys
from schemas.codec import encode
from schemas.messages import (
    MAX_COUNT,
    LearnerCommand,
    LearnerStatus,
    PolicyParams,
    ResetRequest,
    StepResult,
    TaskSpec,
    Trajectory,
    TrajectoryAck,
)
from services.queries import QueryError, query
from tests.helpers import Collector, error_text, service_drops, spawn, stop, stop_all

pytestmark = pytest.mark.timeout(180)


def _ask(session, key: str, payload: bytes | None) -> tuple[str, object]:
    """("ok", reply key) or ("err", text) of the first reply; ("none", None) if nobody answered."""
    for reply in session.get(key, payload=payload, timeout=5):
        if reply.ok is not None:
            return "ok", str(reply.ok.key_expr)
        return "err", error_text(reply)
    return "none", None


def _raw(fields: dict) -> bytes:
    """A msgpack map the schema must refuse (built by hand: our encoder would not make it)."""
    return msgpack.packb(fields, use_bin_type=True)


ROBOT = "tb5"
TASK_TINY = TaskSpec(index=9, name="tiny", mu1=1.0, mu2=1.0, arena_half_extent=1.01)

#: (what, key template, payload) for the environment: each must get an error reply.
ENV_QUERIES = [
    ("a discrete reset in real time", "reset", encode(ResetRequest(robot=ROBOT, episode=1, seed=1, mode="discrete"))),
    ("an arena too small for a start", "task", encode(TASK_TINY)),
    ("an episode past int64", "reset", _raw({"robot": ROBOT, "episode": 2**64 - 1, "seed": 1})),
    ("a negative seed", "reset", _raw({"robot": ROBOT, "episode": 1, "seed": -1})),
    ("a step limit of 0", "reset", _raw({"robot": ROBOT, "episode": 1, "seed": 1, "max_steps": 0})),
    ("a friction of NaN", "task", _raw({"index": 9, "name": "x", "mu1": float("nan"), "mu2": 1.0})),
    ("an empty payload", "reset", b""),
]


def _env_cases(session, robot: str, mode: str) -> list[tuple[str, str, object]]:
    out = []
    for what, kind, payload in ENV_QUERIES:
        if "real time" in what and mode != "realtime":
            continue  # lockstep runs discrete episodes: there it is a valid request
        key = keys.env_reset(robot) if kind == "reset" else keys.env_task(robot)
        out.append((what, *_ask(session, key, payload)))
    return out


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_environment_refuses_each_hostile_message_and_keeps_serving(services_net, mode):
    port, session, tokens = services_net
    robot = ROBOT
    env = spawn(["environment", "--robot", robot, "--mode", mode], port)
    try:
        assert tokens.wait(keys.alive("environment", robot)), "environment never became ready"
        results = _env_cases(session, robot, mode)
        for what, kind, detail in results:
            assert kind == "err", f"{what}: expected an error reply, got {kind} {detail}"
        # the largest episode number the wire carries is served, and the next one wraps instead of overflowing
        last = query(session, keys.env_reset(robot), ResetRequest(robot=robot, episode=MAX_COUNT, seed=3), StepResult)
        assert last.episode == MAX_COUNT
        states = Collector(session, keys.env_state(robot), StepResult)
        applied = query(session, keys.env_task(robot), TaskSpec(index=2, name="ok", mu1=5.0, mu2=5.0), TaskSpec)
        assert applied.mu1 == 5.0
        if mode == "realtime":  # applying a task starts the next episode: MAX_COUNT + 1 wraps to 0
            assert states.wait(1, timeout=10) and any(s.episode == 0 for s in states.items)
        # still serving
        again = query(session, keys.env_reset(robot), ResetRequest(robot=robot, episode=7, seed=1), StepResult)
        assert again.episode == 7 and again.step == 0
        assert env.poll() is None
    finally:
        rc, out = stop(env, signal.SIGTERM)
    assert rc == 0, out
    assert "unexpected error" not in out, out  # every case was foreseen, none reached the guard


def _policy_query_cases(session) -> list[tuple[str, str, object]]:
    cases = [
        ("an algorithm that is not active", "sarl/learner/policy/reinforce/1"),
        ("a task past 2**64", "sarl/learner/policy/pg-ella/18446744073709551616"),
        ("a task past the index range", "sarl/learner/policy/pg-ella/4294967296"),
        ("a non-ASCII digit", "sarl/learner/policy/pg-ella/\u0661"),
        ("a superscript digit", "sarl/learner/policy/*/\u00b2"),
        ("a negative task", "sarl/learner/policy/*/-1"),
        ("an unknown algorithm", "sarl/learner/policy/sarsa/1"),
        ("a wildcard over tasks", "sarl/learner/policy/pg-ella/*"),
        ("a wildcard over everything", "sarl/learner/policy/**"),
    ]
    return [(what, *_ask(session, key, None)) for what, key in cases]


def test_learner_refuses_each_hostile_query_and_trajectory_and_keeps_serving(services_net):
    port, session, tokens = services_net
    learner = spawn(["learner", "--algorithm", "pg-ella"], port)
    try:
        assert tokens.wait(keys.alive("learner", "0"))
        for what, kind, detail in _policy_query_cases(session):
            assert kind == "err", f"{what}: expected an error reply, got {kind} {detail}"
        # a concrete key of the active algorithm is answered on that very key
        assert _ask(session, "sarl/learner/policy/pg-ella/3", None) == ("ok", "sarl/learner/policy/pg-ella/3")
        # trajectories the schema refuses, and one it accepts that no learner can use (a discrete episode
        # for a PG learner is skipped, not an error)
        good = dict(
            robot="tb0", run="r", episode=0, seq=0, task_index=1, mode="continuous", policy_source="learned",
            policy_algorithm="pg-ella", states=np.zeros((3, 2)), discrete_states=np.zeros((3, 4), dtype=np.int64),
            actions=np.zeros((2, 2)), action_indices=np.full(2, -1), rewards=np.zeros(2), terminated=False,
            truncated=True, success=False,
        )  # fmt: skip
        fields = msgpack.unpackb(encode(Trajectory(**good)), raw=False)
        for bad in ({"seq": 2**64 - 1}, {"task_index": 2**40}, {"episode": -1}, {"rewards": None}):
            session.put(keys.agent_trajectory("tb0"), _raw({**fields, **bad}))
        session.put(keys.agent_trajectory("tb0"), encode(Trajectory(**dict(good, mode="discrete"))))
        # the four the schema refuses are counted (before the stop: queries go first), the discrete one is not
        dropped = service_drops(session, "learner", "0", "agent/trajectory", 4)
        assert dropped.dropped.get("agent/trajectory", 0) == 4, dropped
        with pytest.raises(QueryError, match="malformed LearnerCommand"):
            query(session, keys.LEARNER_CONTROL, None, LearnerStatus)
        status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus)
        assert status.active == "pg-ella"
        assert learner.poll() is None
    finally:
        rc, out = stop(learner)
    assert rc == 0, out
    assert "learner/policy query" in out and "agent/trajectory" in out


BAD_POLICIES = [
    ("theta of shape (2, 1)", dict(algorithm="reinforce", theta=np.zeros((2, 1)))),
    ("theta of shape (3, 2)", dict(algorithm="enac", theta=np.zeros((3, 2)))),
    ("a negative sigma", dict(algorithm="reinforce", theta=np.zeros((2, 2)), sigma=np.array([-0.1, 0.3]))),
    ("three sigmas", dict(algorithm="pg-ella", theta=np.zeros((2, 2)), sigma=np.ones(3))),
    ("another feature map", dict(algorithm="reinforce", theta=np.zeros((2, 2)), features="rbf-9")),
    ("a Q table of the wrong width", dict(algorithm="q-learning", q_table=np.zeros((240, 2)))),
    ("a Q table of no state size", dict(algorithm="q-learning", q_table=np.zeros((7, 3)))),
    ("a Q learner's policy with theta", dict(algorithm="q-learning", theta=np.zeros((2, 2)))),
    ("a PG policy with a Q table", dict(algorithm="reinforce", q_table=np.zeros((240, 3)))),
    ("no parameters at all", dict(algorithm="pg-ella")),
]


def test_agent_drops_each_unusable_policy_and_finishes_its_run(services_net):
    """Every unusable PolicyParams, published as the newest policy of every task the run visits, is
    counted and dropped; the agent runs its whole curriculum on π_u and exits 0."""
    port, session, tokens = services_net
    env = spawn(["environment", "--robot", "tb6"], port)
    world = spawn(["world_control"], port)
    agent = None
    try:
        assert tokens.wait(keys.alive("environment", "tb6")) and tokens.wait(keys.alive("world_control", "0"))
        trajectories = Collector(session, keys.agent_trajectory("tb6"), Trajectory)
        agent = spawn(["agent", "--robot", "tb6", "--episodes", "2", "--user-episodes", "0"], port)
        assert tokens.wait(keys.alive("agent", "tb6"))
        for task in range(1, 6):
            for _what, fields in BAD_POLICIES:
                params = PolicyParams(task_index=task, version=MAX_COUNT, **fields)
                session.put(keys.learner_policy(fields["algorithm"], task), encode(params))
        session.put(keys.learner_ack("tb6"), b"\x93not a receipt")  # malformed: counted, dropped
        session.put(keys.learner_ack("tb6"), encode(TrajectoryAck(robot="tb0", run="x", applied_through=MAX_COUNT)))
        agent.wait(timeout=150)
    finally:
        outputs = stop_all((agent, world, env))
    agent_rc, agent_out = outputs[0]
    assert agent_rc == 0, agent_out
    assert trajectories.wait(10, timeout=5), f"{len(trajectories.items)} of 10 trajectories\n{agent_out}"
    assert all(t.policy_source == "user" for t in trajectories.items)
    assert "unusable" in agent_out and "learner/policy" in agent_out, agent_out
    assert "dropped a message on learner/ack" in agent_out, agent_out
    assert "Traceback" not in agent_out, agent_out


def test_an_agent_that_pulls_no_states_still_hears_its_receipts_and_answers(services_net):
    """States flooding an agent that takes none (its curriculum done, `--wait`; the same while teleop
    drives or the learner is awaited) are pushed out, not queued until zenoh's receive stalls: afterwards
    the agent still counts a malformed receipt and answers its status query."""
    from tests.helpers import Lines, service_drops

    port, session, tokens = services_net
    started = [spawn(["environment", "--robot", "tb6"], port), spawn(["world_control"], port)]
    try:
        assert tokens.wait(keys.alive("environment", "tb6")) and tokens.wait(keys.alive("world_control", "0"))
        started.append(spawn(["agent", "--robot", "tb6", "--episodes", "1", "--user-episodes", "0", "--wait"], port))
        out = Lines(started[-1])
        assert out.wait("curriculum done", timeout=90), out.text
        for i in range(2_000):  # far more than any channel holds
            session.put(keys.env_state("tb6"), b"\x93not a state %d" % i)
        session.put(keys.learner_ack("tb6"), b"\x93not a receipt")
        status = service_drops(session, "agent", "tb6", "learner/ack", 1)
        assert status.dropped.get("learner/ack", 0) >= 1, status
    finally:
        stop_all(started)
