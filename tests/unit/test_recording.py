"""ROS 2 recordings (services/recording/): real episodes in process, written as MCAP and read back by two
independent readers, mcap's own with mcap-ros2-support's decoder and rosbags as a ROS 2 bag; an unfinished
file reads to its last commit; a cut or foreign file is refused naming why."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from schemas.messages import Action, ResetRequest
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.recording.mcap_file import McapRecording, RecordingError, read_messages, write_bag
from services.recording.ros2_frames import NS, RobotFrames
from services.recording.ros2_msgs import DATATYPES, definition
from services.world_control.tasks import TaskCatalog
from tests.helpers import ros_bag

HUMBLE = get_typestore(Stores.ROS2_HUMBLE)


def _episodes(path: Path, episodes: int = 2, steps: int = 1000, commit_last: bool = True):
    """(task, [[StepResult, ...] per episode], the open recording) of a family task with patches, each
    episode driven to its end (the step limit, the arena's edge or the target), recorded into `path`."""
    task = next(t for t in (TaskCatalog(seed=0, family="rescue").get(i) for i in range(6, 40)) if t.patches)
    env = LockstepEnv(RescueEnvCore(EnvConfig(), task), "tb0")
    frames, rec, results = RobotFrames("tb0"), McapRecording(path), []
    for episode in range(episodes):
        r = env.reset(ResetRequest(robot="tb0", episode=episode, seed=episode))
        run = [r]
        for m in frames.frames(r, task):
            rec.write(m)
        for k in range(steps):
            r = env.step(Action(robot="tb0", episode=episode, step=k, linear=0.4, angular=0.3 * (-1) ** episode))
            run.append(r)
            for m in frames.frames(r, task):
                rec.write(m)
            if r.terminated or r.truncated:
                break
        results.append(run)
        if commit_last or episode < episodes - 1:
            rec.commit()
    return task, results, rec


def test_every_message_reads_back_through_mcap_ros2_and_through_rosbags_as_a_bag(tmp_path):
    path = tmp_path / "run.mcap"
    task, runs, rec = _episodes(path)
    rec.close()
    states = [r for run in runs for r in run]
    # reader 1: mcap + mcap-ros2-support, as Foxglove's Python tooling reads a file
    with path.open("rb") as f:
        odom = [
            (message.log_time, ros)
            for _, channel, message, ros in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/tb0/odom"]
            )
        ]
    assert len(odom) == len(states)
    for (_, ros), r in zip(odom, states, strict=True):
        pose = ros.pose.pose
        assert (pose.position.x, pose.position.y) == (r.observation.pose.x, r.observation.pose.y)
        assert math.isclose(2 * math.atan2(pose.orientation.z, pose.orientation.w), r.observation.pose.yaw,
                            abs_tol=1e-12)  # fmt: skip
        assert ros.header.frame_id == "tb0/odom" and ros.child_frame_id == "tb0/base_link"
    stamps = [t for t, _ in odom]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)  # one clock across episodes
    assert stamps[len(runs[0])] - stamps[len(runs[0]) - 1] == NS // 10  # the next episode one period later
    # reader 2: rosbags, the recording turned into a ROS 2 bag, decoded with ROS 2 Humble's own types
    bag = tmp_path / "bag"
    write_bag(path, bag)
    with AnyReader([bag], default_typestore=HUMBLE) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        steps = len(states) - len(runs)
        assert counts == {"/tb0/cmd_vel": steps, "/tb0/reward": steps, "/tb0/odom": len(states), "/tf": len(states),
                          "/tb0/markers": len(runs), "/tb0/events": 2 * len(runs) + 1}  # fmt: skip
        by_topic: dict[str, list] = {}
        for conn, _, raw in reader.messages():
            by_topic.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    moves = [r for r in states if r.step > 0]
    assert [m.linear.x for m in by_topic["/tb0/cmd_vel"]] == [r.applied_linear for r in moves]
    assert [m.data for m in by_topic["/tb0/reward"]] == [r.reward for r in moves]
    assert [t.transforms[0].transform.translation.x for t in by_topic["/tf"]] == [r.observation.pose.x for r in states]
    markers = by_topic["/tb0/markers"][0].markers
    assert [m.ns for m in markers].count("patches") == len(task.patches)
    target = next(m for m in markers if m.ns == "target")
    assert (target.pose.position.x, target.pose.position.y) == (runs[0][0].observation.target.x,
                                                                runs[0][0].observation.target.y)  # fmt: skip
    events = [json.loads(m.data) for m in by_topic["/tb0/events"]]
    assert [e["event"] for e in events][:2] == ["episode_start", "controller"]
    ends = [e for e in events if e["event"] == "episode_end"]
    assert [e["steps"] for e in ends] == [run[-1].step for run in runs]
    assert ends[0]["episode_return"] == pytest.approx(sum(r.reward for r in runs[0][1:]))


def test_each_definition_is_humbles_layout():
    """Every type as written decodes with rosbags' ROS 2 Humble types: the same fields in the same order."""
    from rosbags.typesys import get_types_from_msg

    for datatype in DATATYPES:
        parsed = get_types_from_msg(definition(datatype).split("=" * 80)[0], datatype)
        ours = [name for name, _ in parsed[datatype][1]]
        assert ours == [name for name, _ in HUMBLE.fielddefs[datatype][1]], datatype


def test_an_unfinished_recording_reads_to_its_last_commit_and_a_cut_one_is_refused(tmp_path):
    path = tmp_path / "killed.mcap"
    _, runs, rec = _episodes(path, episodes=3, commit_last=False)  # as if killed during episode 3
    unfinished = tmp_path / "copy.mcap"
    shutil.copyfile(path, unfinished)
    rec.close()
    odom = [m for topic, _, m, _ in read_messages(unfinished) if topic == "/tb0/odom"]
    assert len(odom) == len(runs[0]) + len(runs[1])  # the two committed episodes, whole
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(unfinished.read_bytes()[:-7])
    with pytest.raises(RecordingError, match=r"cut\.mcap: truncated: the record at byte \d+ of \d+ is cut short"):
        list(read_messages(cut))
    foreign = tmp_path / "notes.mcap"
    foreign.write_text("not a recording")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        list(read_messages(foreign))
    with pytest.raises(RecordingError, match="already exists"):
        write_bag(path, tmp_path)


# ------------------------------------------------------------------------------ training from a recording


def test_a_ros_2_bag_of_cmd_vel_and_odom_becomes_demonstrations_against_the_given_target(tmp_path):
    from services.demonstrations import user_policies
    from services.environment.geometry import relative_geometry
    from services.recording.demonstrations import demonstrations_from_mcap

    poses = [(0.1 * i, 0.05 * i, 0.02 * i) for i in range(20)]
    commands = [(0.0, 0.0) if i % 5 == 4 else (0.3, 0.1 * (i % 3 - 1)) for i in range(20)]  # every 5th: a stop
    path = ros_bag(tmp_path / "bag", poses, commands)
    demos = demonstrations_from_mcap(path, target=(3.0, 2.0))
    assert len(demos) == 1 and demos[0].robot == "tb0"
    moving = [(p, c) for p, c in zip(poses, commands, strict=True) if c != (0.0, 0.0)]
    assert demos[0].twists.tolist() == [list(c) for _, c in moving]
    g = [relative_geometry(*p, 3.0, 2.0) for p, _ in moving]
    np.testing.assert_allclose(demos[0].states, [(x.d, x.omega_deg) for x in g], atol=1e-9)
    assert demos[0].discrete_states.tolist() == [list(x.bins(EnvConfig().distance_bins)) for x in g]
    assert user_policies(demos)[1] is not None  # enough pairs: θ_u is cloned from them
    with pytest.raises(RecordingError, match="no target known"):
        demonstrations_from_mcap(path)
    wrong = ros_bag(tmp_path / "wrong", poses, commands, odom_type="std_msgs/msg/String")
    with pytest.raises(RecordingError, match="/odom carries std_msgs/msg/String, expected nav_msgs/msg/Odometry"):
        demonstrations_from_mcap(wrong, target=(3.0, 2.0))


def test_sarls_own_recording_gives_one_demonstration_per_episode_with_its_markers_target(tmp_path):
    from services.recording.demonstrations import demonstrations_from_mcap

    path = tmp_path / "own.mcap"
    _, runs, rec = _episodes(path, episodes=2)
    rec.close()
    demos = demonstrations_from_mcap(path)  # the target from each episode's target marker
    assert [len(d.twists) for d in demos] == [sum(1 for r in run[1:] if (r.applied_linear, r.applied_angular) != (0, 0))
                                              for run in runs]  # fmt: skip
    assert demos[0].twists[0].tolist() == [runs[0][1].applied_linear, runs[0][1].applied_angular]
    assert [d.success for d in demos] == [run[-1].success for run in runs]
    with pytest.raises(RecordingError, match=r"no cmd_vel topic for robot tb7 \(it has: /tb0/cmd_vel, "):
        demonstrations_from_mcap(path, robot="tb7")


def test_sarls_cdr_is_mcap_ros2_supports_byte_for_byte_for_every_type(tmp_path):
    """services/recording/cdr.py against the encoder mcap-ros2-support's own Writer uses, on every message
    a recording of a task with patches holds (the markers' sequences, strings and padding included)."""
    from mcap_ros2._dynamic import serialize_dynamic

    from services.recording.cdr import encoder

    task, runs, rec = _episodes(tmp_path / "x.mcap", episodes=1, steps=5)
    rec.close()
    frames, messages = RobotFrames("tb0"), []
    for r in runs[0]:
        messages += frames.frames(r, task)
    assert {m.datatype for m in messages} == set(DATATYPES)  # every type a recording uses
    for m in messages:
        theirs = serialize_dynamic(m.datatype, definition(m.datatype))[m.datatype]
        assert encoder(m.datatype)(m.message) == theirs(m.message), m.datatype
