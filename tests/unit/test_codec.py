"""The wire contract: every message round-trips; every kind of bad payload raises CodecError."""

from __future__ import annotations

import contextlib
import json
import math

import msgpack
import numpy as np
import pytest

from schemas import messages as m
from schemas.arrays import DEFAULT_MAX_ELEMENTS
from schemas.codec import CodecError, decode, encode


def _obs() -> m.Observation:
    return m.Observation(
        d=1.2,
        omega_deg=-33.0,
        beta_deg=10.0,
        zeta_deg=43.0,
        d_bin=1,
        omega_bin=27,
        beta_bin=1,
        zeta_bin=4,
        pose=m.Pose2D(x=0.1, y=-0.2, yaw=0.75),
        target=m.Point2D(x=1.0, y=0.5),
    )


def _trajectory(h: int = 3) -> m.Trajectory:
    rng = np.random.default_rng(0)
    return m.Trajectory(
        robot="tb1",
        episode=4,
        seq=2,
        task_index=3,
        policy_source="mix",
        policy_algorithm="reinforce",
        policy_version=7,
        states=rng.normal(size=(h + 1, 2)),
        discrete_states=rng.integers(0, 30, size=(h + 1, 4)),
        actions=rng.normal(size=(h, 2)),
        action_indices=np.full(h, -1),
        rewards=rng.normal(size=h),
        terminated=True,
        truncated=False,
        success=True,
    )


SAMPLES: list[m.Message] = [
    m.Vector3(x=1.0, y=-2.0, z=0.5),
    m.Twist(linear=m.Vector3(x=0.5), angular=m.Vector3(z=-1.0)),
    m.Pose2D(x=1.0, y=2.0, yaw=0.1),
    m.Point2D(x=-1.0, y=3.0),
    m.Action(robot="tb0", episode=1, step=5, linear=0.3, angular=-0.2),
    m.Action(episode=1, step=6, discrete=2),
    _obs(),
    m.ResetRequest(episode=3, seed=99, mode="discrete", start=m.Pose2D(x=0, y=0, yaw=1), target=m.Point2D(x=2, y=2)),
    m.StepResult(
        episode=3,
        step=10,
        observation=_obs(),
        reward=-0.25,
        terminated=False,
        truncated=True,
        success=False,
        truncation_reason="step_limit",
        applied_linear=0.5,
        applied_angular=1.5,
        sim_time=1.0,
        distance_driven=0.4,
        task_index=2,
    ),
    m.TerrainPatch(kind="sand", x_min=-1, y_min=-1, x_max=1, y_max=1, mu1=0.3, mu2=0.25),
    m.Obstacle(x=1.0, y=1.0, yaw=0.3, length=2.0, width=0.1),
    m.TaskSpec(
        index=3,
        name="paper-3",
        mu1=10,
        mu2=0.1,
        patches=(m.TerrainPatch(x_min=0, y_min=0, x_max=1, y_max=1, mu1=2, mu2=2),),
        obstacles=(m.Obstacle(x=-2, y=0, length=1, width=0.1),),
    ),
    m.TaskRequest(index=4, robot="tb1"),
    m.CheckTag(kind="check", trained=20, round=10, index=3, criterion=0.9, cap=300),
    _trajectory(),
    m.Demonstration(
        task_index=1,
        states=np.ones((2, 2)),
        discrete_states=np.zeros((2, 4), dtype=np.int64),
        twists=np.ones((2, 2)),
        action_indices=[0, 1],
        success=True,
    ),
    m.PolicyQuery(descriptor=tuple(float(i) for i in range(len(m.DESCRIPTOR_FIELDS)))),
    m.PolicyParams(
        algorithm="pg-ella",
        task_index=2,
        version=5,
        features="bias-d-omega",
        theta=np.arange(4.0).reshape(2, 2),
        sigma=[0.2, 0.3],
    ),
    m.PolicyParams(
        algorithm="q-learning",
        task_index=1,
        version=1,
        q_table=np.zeros((240, 3)),
        state_kind="2d",
        p_random=0.2,
        q_user=0.65,
    ),
    m.LearnerCommand(command="swap", algorithm="pg-ella"),
    m.LearnerStatus(
        active="reinforce",
        trajectories_consumed=10,
        consumed_per_robot={"tb0": 6, "tb1": 4},
        tasks_seen=(1, 2),
        policy_version=3,
        carried_over=("trajectory counts",),
    ),
    m.ServiceStatus(
        service="learner",
        instance="0",
        pid=42,
        uptime_s=12.5,
        dropped={"agent/trajectory": 3},
        last_error="2 s ago: agent/trajectory: malformed",
        figures={"consumed": 10},
    ),
    m.TrajectoryAck(robot="tb1", run="a1b2", applied_through=7, seqs=(9, 12)),
    m.ErrorReply(code="busy", text="the service's inbox is full (1024 jobs)"),
    m.EpisodeMetrics(
        episode=1,
        task_index=1,
        algorithm="q-learning",
        steps=20,
        total_reward=81.0,
        success=True,
        final_d=0.4,
        final_omega_deg=3.0,
        distance_driven=2.5,
    ),
]


def test_every_message_has_a_sample():
    assert {type(s) for s in SAMPLES} == set(m.ALL_MESSAGES)


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda s: type(s).__name__)
def test_round_trip(msg):
    data = encode(msg)
    back = decode(type(msg), data)
    assert back == msg
    assert isinstance(msgpack.unpackb(data), dict)  # a plain map keyed by field names


def test_numpy_arrays_round_trip_exactly():
    t = _trajectory(50)
    back = decode(m.Trajectory, encode(t))
    for name in ("states", "discrete_states", "actions", "action_indices", "rewards"):
        got, want = getattr(back, name), getattr(t, name)
        assert got.dtype == want.dtype and got.shape == want.shape
        assert np.array_equal(got, want)
        assert not got.flags.writeable  # frozen model, frozen arrays


def test_wire_map_is_language_neutral():
    raw = msgpack.unpackb(encode(_trajectory(2)))
    assert set(raw) == set(m.Trajectory.model_fields)
    arr = raw["actions"]
    assert arr["__ndarray__"] is True and arr["dtype"] == "<f8" and arr["shape"] == [2, 2]
    assert len(arr["data"]) == 2 * 2 * 8


def test_models_are_frozen_and_forbid_extra_fields():
    p = m.Pose2D(x=1, y=2)
    with pytest.raises(ValueError, match="frozen"):
        p.x = 3.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="extra"):
        m.Pose2D(x=1, y=2, z=3)  # type: ignore[call-arg]


def _bad_payloads() -> dict[str, bytes]:
    good = encode(SAMPLES[11])  # a TaskSpec
    rng = np.random.default_rng(7)
    huge = {"__ndarray__": True, "dtype": "<f8", "shape": [DEFAULT_MAX_ELEMENTS + 1], "data": b""}
    return {
        "random bytes": rng.bytes(64),
        "empty": b"",
        "truncated": good[: len(good) // 2],
        "trailing garbage": good + b"\x01",
        "not a map": msgpack.packb([1, 2, 3]),
        "string for float": msgpack.packb({"mu1": "1.0", "mu2": 1.0}),
        "nan": msgpack.packb({"mu1": math.nan, "mu2": 1.0}),
        "inf": msgpack.packb({"mu1": math.inf, "mu2": 1.0}),
        "negative friction": msgpack.packb({"mu1": -1.0, "mu2": 1.0}),
        "missing field": msgpack.packb({"mu1": 1.0}),
        "extra field": msgpack.packb({"mu1": 1.0, "mu2": 1.0, "colour": "red"}),
        "wrong nested type": msgpack.packb({"mu1": 1.0, "mu2": 1.0, "patches": [17]}),
        "int keys": msgpack.packb({1: 2}),
        "bool for int": msgpack.packb({"mu1": 1.0, "mu2": 1.0, "index": True}),
        "oversized array": msgpack.packb({"mu1": 1.0, "mu2": 1.0, "patches": [huge]}),
    }


@pytest.mark.parametrize("name", list(_bad_payloads()))
def test_bad_payload_raises_codec_error(name):
    with pytest.raises(CodecError, match="TaskSpec"):
        decode(m.TaskSpec, _bad_payloads()[name])


def test_random_bytes_fuzz_only_ever_raise_codec_error():
    rng = np.random.default_rng(2024)
    good = encode(_trajectory(4))
    for i in range(400):
        if i % 2:
            data = rng.bytes(int(rng.integers(0, 200)))
        else:  # mutate a valid message: flip bytes, keeps the msgpack mostly well-formed
            buf = bytearray(good)
            for pos in rng.integers(0, len(buf), size=3):
                buf[pos] = int(rng.integers(0, 256))
            data = bytes(buf)
        with contextlib.suppress(CodecError):
            decode(m.Trajectory, data)


def test_array_errors_are_codec_errors():
    def traj_with(**override):
        raw = msgpack.unpackb(encode(_trajectory(2)))
        raw.update(override)
        return msgpack.packb(raw, use_bin_type=True)

    nan_rewards = {"__ndarray__": True, "dtype": "<f8", "shape": [2], "data": np.array([1.0, np.nan]).tobytes()}
    bad_len = {"__ndarray__": True, "dtype": "<f8", "shape": [3], "data": b"\x00" * 8}
    bad_dtype = {"__ndarray__": True, "dtype": "<c16", "shape": [2], "data": b"\x00" * 32}
    bad_shape = {"__ndarray__": True, "dtype": "<f8", "shape": [5, 2], "data": b"\x00" * 80}
    for override, needle in ((nan_rewards, "NaN"), (bad_len, "length"), (bad_dtype, "dtype"), (bad_shape, "shape")):
        with pytest.raises(CodecError, match=needle):
            decode(m.Trajectory, traj_with(**({"rewards": override} if needle != "shape" else {"actions": override})))


def test_encode_refuses_non_messages():
    with pytest.raises(CodecError, match="encode expects a schemas message, got dict"):
        encode({"x": 1})  # type: ignore[arg-type]


def test_json_schema_lists_every_message_with_units():
    schemas = m.json_schemas()
    assert set(schemas) == {c.__name__ for c in m.ALL_MESSAGES}
    json.dumps(schemas)
    props = schemas["Observation"]["properties"]
    assert "m" in props["d"]["description"] and "deg" in props["omega_deg"]["description"]
    assert schemas["Trajectory"]["properties"]["states"]["type"] == "array"


def test_a_payload_over_its_message_limit_is_refused_unparsed():
    """Per-message size limits: a Twist needs bytes, not megabytes; the longest episode still fits."""
    oversized = msgpack.packb({"linear": {"x": 0.1}, "pad": "x" * m.Twist.max_bytes})
    with pytest.raises(CodecError, match=r"Twist: payload of \d+ bytes is over its limit of 65536"):
        decode(m.Twist, oversized)
    longest = encode(_trajectory(100_000))  # the step limit's longest episode
    assert len(longest) < m.Trajectory.max_bytes
    assert decode(m.Trajectory, longest).rewards.shape == (100_000,)
    with pytest.raises(CodecError, match="over its limit"):
        decode(m.Trajectory, longest + b"\x00" * m.Trajectory.max_bytes)


#: The fields the rescue family added, by message: a sender from before them leaves them out.
FAMILY_FIELDS = {
    m.Observation: m.READING_FIELDS,
    m.Trajectory: ("readings",),
    m.TaskSpec: (
        *(f for f in m.DESCRIPTOR_FIELDS if f in m.TaskSpec.model_fields),
        "descriptor",
        "dropout_steps",
        "arrival_turn_rate",
    ),
}


@pytest.mark.parametrize("kind", list(FAMILY_FIELDS), ids=lambda k: k.__name__)
def test_a_message_without_the_family_fields_still_decodes_to_their_defaults(kind):
    sample = next(s for s in SAMPLES if type(s) is kind)
    wire = msgpack.unpackb(encode(sample))
    old = {k: v for k, v in wire.items() if k not in FAMILY_FIELDS[kind]}
    assert len(old) < len(wire)  # the sample carries some family field, which the old sender lacks
    decoded = decode(kind, msgpack.packb(old))
    for name in FAMILY_FIELDS[kind]:
        assert getattr(decoded, name) == kind.model_fields[name].default, name


def test_a_rich_learner_drops_a_trajectory_without_readings_by_name_and_keeps_learning():
    from services.learner.core import LearnerCore
    from services.learner.settings import learner_factories
    from tests.helpers import trajectory

    rich = ("reinforce.features=rich", "reinforce.mirror=false", "reinforce.batch_size=2")
    core = LearnerCore("reinforce", learner_factories(overrides=rich))
    old = core.take(trajectory("tb0", 0))
    assert old.drop == "unlearnable trajectory" and "need Trajectory.readings" in old.reason
    assert old.receipt.applied_through == 1  # taken, so never resent
    h = 5
    readings = {"readings": np.zeros((h + 1, len(m.READING_FIELDS)))}
    first, second = (core.take(trajectory("tb0", s, h=h).model_copy(update=readings)) for s in (1, 2))
    assert first.drop == second.drop == "" and not first.policies  # a batch of two: the second updates
    assert second.policies and np.asarray(second.policies[0].theta).shape == (2, 10)
