"""`sarl record FILE`: any running system, recorded as MCAP with ROS 2 messages (docs/recordings.md).

It listens to every robot's `sarl/<robot>/env/state` and `env/world` (the TaskSpec in effect, to draw its
patches), and asks world_control for a task's TaskSpec (`sarl/<robot>/world/task`, `apply: false`: described, not
applied) only when env/world has not told it yet; it publishes nothing. A StepResult that does not decode,
is over its size limit or finds the queue full (a flood the recorder cannot keep up with) is counted and
dropped. Each robot's episode end
commits the file, so a recorder killed at any moment leaves every episode it finished readable.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from schemas import keys
from schemas.codec import CodecError, decode
from schemas.messages import StepResult, TaskRequest, TaskSpec
from schemas.topology import default_topology
from services.environment.config import EnvConfig
from services.queries import QueryError, query
from services.recording.mcap_file import McapRecording
from services.recording.ros2_frames import RobotFrames
from services.session import SessionConfig, open_session

log = logging.getLogger("sarl.record")
TASK_TIMEOUT_S = 2.0
QUEUE_LIMIT = 100_000  # StepResults waiting to be recorded (~50 MB at most): minutes of a fleet's steps


@dataclass
class RecordSummary:
    """What a recording holds: per robot, episodes finished and StepResults taken; drops by cause."""

    path: Path
    episodes: Counter = field(default_factory=Counter)
    steps: Counter = field(default_factory=Counter)
    dropped: Counter = field(default_factory=Counter)
    messages: int = 0

    def text(self) -> str:
        robots = ", ".join(f"{r}: {self.episodes[r]} episodes, {self.steps[r]} steps" for r in sorted(self.steps))
        drops = ", ".join(f"{n} {cause}" for cause, n in sorted(self.dropped.items())) or "none"
        return f"recorded {self.messages} messages to {self.path} ({robots or 'no robot heard'}); dropped: {drops}"


class Recorder:
    """Records StepResults taken from `samples` (raw payloads) until `stop` is set (then what is queued
    is recorded too) or `episodes` episodes have ended (all robots together)."""

    def __init__(self, session, file: Path | McapRecording, robots: tuple[str, ...] | None = None,
                 control_hz: int = EnvConfig().control_hz):  # fmt: skip
        self.session, self.robots, self.control_hz = session, robots, control_hz
        self.file = file if isinstance(file, McapRecording) else McapRecording(file)
        self.summary = RecordSummary(self.file.path)
        self.frames: dict[str, RobotFrames] = {}
        self.tasks: dict[int, TaskSpec | None] = {}
        self.samples: queue.Queue = queue.Queue(maxsize=QUEUE_LIMIT)
        self.stop = threading.Event()
        self.heard_tasks: dict[tuple[str, int | None], TaskSpec] = {}  # (robot, index) -> from env/world
        self._sub = session.declare_subscriber(keys.KEYS["env_state"].selector(), self._heard)
        self._world = session.declare_subscriber(keys.KEYS["env_world"].selector(), self._heard_task)

    def _heard(self, sample) -> None:  # zenoh's thread: only hand the bytes over
        if len(sample.payload) > StepResult.max_bytes:
            self.summary.dropped["oversized"] += 1  # not even copied
            return
        try:
            self.samples.put_nowait(sample.payload.to_bytes())
        except queue.Full:  # a flood the recorder cannot keep up with: counted, never unbounded memory
            self.summary.dropped["recorder behind"] += 1

    def _heard_task(self, sample) -> None:  # zenoh's thread: a TaskSpec an episode, decoded here
        try:
            spec = decode(TaskSpec, sample.payload.to_bytes())
        except CodecError:
            self.summary.dropped["bad TaskSpec"] += 1
            return
        self.heard_tasks[(str(sample.key_expr).split("/")[1], spec.index)] = spec

    def task(self, index: int | None, robot: str) -> TaskSpec | None:
        """The TaskSpec of task `index`: as the robot's environment published it on env/world, else as
        world_control describes it (asked once per index); None when unknown or unanswered. A recorder
        that may not query (the secure profile's) draws patches from the first alone."""
        if (robot, index) in self.heard_tasks:
            return self.heard_tasks[(robot, index)]
        if index is None:
            return None
        if index not in self.tasks:
            self.tasks[index] = None
            try:
                self.tasks[index] = query(self.session, keys.world_task(robot), TaskRequest(index=index, robot=robot,
                                          apply=False), TaskSpec, TASK_TIMEOUT_S)  # fmt: skip
            except QueryError as exc:
                if exc.code == "invalid":  # world_control's reply did not decode
                    self.summary.dropped["bad TaskSpec"] += 1
                log.warning("task %d: no TaskSpec from world_control (%s); its patches are not drawn", index, exc)
        return self.tasks[index]

    def take(self, payload: bytes) -> bool:
        """Record one StepResult; True when it ended an episode."""
        try:
            result = decode(StepResult, payload)
        except CodecError as exc:
            self.summary.dropped["bad StepResult"] += 1
            log.warning("dropped a StepResult: %s", exc)
            return False
        if self.robots is not None and result.robot not in self.robots:
            return False
        frames = self.frames.setdefault(result.robot, RobotFrames(result.robot, self.control_hz))
        task = self.task(result.task_index, result.robot) if result.step == 0 else None
        for message in frames.frames(result, task):
            self.file.write(message)
            self.summary.messages += 1
        self.summary.steps[result.robot] += 1
        if result.terminated or result.truncated:
            self.summary.episodes[result.robot] += 1
            self.file.commit()
            return True
        return False

    def run(self, seconds: float | None = None, episodes: int | None = None) -> RecordSummary:
        deadline = None if seconds is None else time.monotonic() + seconds
        try:
            while not self.stop.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    break
                try:
                    payload = self.samples.get(timeout=0.1)
                except queue.Empty:
                    continue
                if self.take(payload) and episodes is not None and sum(self.summary.episodes.values()) >= episodes:
                    break
            for _ in range(self.samples.qsize() if self.stop.is_set() else 0):  # what came before the stop
                self.take(self.samples.get_nowait())
        finally:
            self._sub.undeclare()
            self._world.undeclare()
            self.file.close()
        return self.summary


def record(path: Path, connect: tuple[str, ...] | None = None, robots: tuple[str, ...] | None = None,
           seconds: float | None = None, episodes: int | None = None, on_ready=None) -> RecordSummary:  # fmt: skip
    """Record the system at `connect` (default: $SARL_ZENOH_CONNECT or the local router) into `path` until
    `seconds` have passed, `episodes` episodes have ended, or Ctrl-C. `on_ready()` runs once it listens."""
    limit = default_topology().spec("recorder").max_receive_bytes()
    cfg = SessionConfig.from_env(max_message_bytes=limit, **({"connect": connect} if connect else {}))
    session = open_session(cfg)
    try:
        recorder = Recorder(session, path, robots)
        if on_ready is not None:
            on_ready()
        try:
            return recorder.run(seconds, episodes)
        except KeyboardInterrupt:
            return recorder.summary  # run's finally has closed the file
    finally:
        session.close()


class BackgroundRecording:
    """A Recorder on its own thread, for a process that runs a system (`sarl up --record`, `sarl demo`).
    The file is opened at once, so a path that cannot be written fails before anything starts; `attach`
    starts recording on a session (the supervisor's router, before any service), `finish` stops it."""

    def __init__(self, path: Path):
        self.file, self.recorder, self.thread = McapRecording(path), None, None

    def attach(self, session) -> None:
        self.recorder = Recorder(session, self.file)
        self.thread = threading.Thread(target=self.recorder.run, name="recorder", daemon=True)
        self.thread.start()

    def finish(self, timeout: float = 30.0) -> RecordSummary | None:
        """Stop, take what is queued, close the file; the summary (None if it never attached)."""
        if self.recorder is None:
            self.file.close()
            return None
        self.recorder.stop.set()
        self.thread.join(timeout)
        return self.recorder.summary
