"""`sarl view`: the live view of a running system (docs/view.md), a client that listens and nothing else.

It subscribes to every robot's states, tasks, commands, trajectories and metrics, to the learner's
policies, and watches the services' liveliness tokens; `services.view.scene` turns what it hears into
records, `services.view.rerun_sink` hands them to rerun. zenoh's threads only queue the bytes (bounded:
a flood the view cannot keep up with is counted and dropped, never waited on), so a slow or stopped view
costs the lockstep loop nothing but the extra copy of each message the router sends it.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import zenoh

from schemas import keys
from schemas.codec import CodecError, decode
from schemas.messages import Action, EpisodeMetrics, Message, PolicyParams, StepResult, TaskSpec, Trajectory, Twist
from services.view.scene import Scene

log = logging.getLogger("sarl.view")
QUEUE_LIMIT = 100_000  # messages waiting to be drawn

# what the view listens to: key expression, the model its payloads carry, and the scene's handler for it
SUBSCRIPTIONS: tuple[tuple[str, type[Message]], ...] = (
    (keys.KEYS["env_state"].selector(), StepResult),
    (keys.KEYS["env_world"].selector(), TaskSpec),
    (keys.KEYS["env_action"].selector(), Action),
    (keys.KEYS["env_cmd_vel"].selector(), Twist),
    (keys.AGENT_TRAJECTORY_ALL, Trajectory),
    (keys.AGENT_METRICS_ALL, EpisodeMetrics),
    (keys.LEARNER_POLICY_ALL, PolicyParams),
)


@dataclass
class ViewSummary:
    """What the view drew: StepResults and finished episodes per robot, records, events; drops by cause."""

    steps: Counter = field(default_factory=Counter)
    episodes: Counter = field(default_factory=Counter)
    records: int = 0
    dropped: Counter = field(default_factory=Counter)

    def text(self) -> str:
        robots = ", ".join(f"{r}: {self.episodes[r]} episodes, {self.steps[r]} poses" for r in sorted(self.steps))
        drops = ", ".join(f"{n} {cause}" for cause, n in sorted(self.dropped.items())) or "none"
        return f"view: {self.records} records ({robots or 'no robot heard'}); dropped: {drops}"


class Viewer:
    """Draws what `session` hears into `sink` (a RerunSink, or anything with log/commit/blueprint) until
    `stop` is set or `episodes` episodes have ended."""

    def __init__(self, session, sink, robots: tuple[str, ...] | None = None):
        self.session, self.sink, self.only = session, sink, robots
        self.scene, self.summary = Scene(), ViewSummary()
        self.inbox: queue.Queue = queue.Queue(maxsize=QUEUE_LIMIT)
        self.stop = threading.Event()
        self._subs = [session.declare_subscriber(key, self._hearer(model)) for key, model in SUBSCRIPTIONS]
        self._subs.append(session.liveliness().declare_subscriber(keys.ALIVE_ALL, self._token, history=True))

    def _hearer(self, model: type[Message]):
        def heard(sample) -> None:  # zenoh's thread: only hand the bytes over
            if len(sample.payload) > model.max_bytes:
                self.summary.dropped[f"oversized {model.__name__}"] += 1
                return
            self._put((model, str(sample.key_expr), sample.payload.to_bytes()))

        return heard

    def _token(self, sample) -> None:
        self._put((None, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def _put(self, item) -> None:
        try:
            self.inbox.put_nowait(item)
        except queue.Full:
            self.summary.dropped["view behind"] += 1

    def take(self, item) -> bool:
        """Draw one heard message; True when it ended an episode."""
        model, key, payload = item
        if model is None:
            return self._draw(self.scene.liveliness(key, payload))
        try:
            message = decode(model, payload)
        except CodecError as exc:
            self.summary.dropped[f"bad {model.__name__}"] += 1
            log.warning("dropped a %s on %s: %s", model.__name__, key, exc)
            return False
        robot = key.split("/")[1] if key.split("/")[1] not in ("learner",) else None
        if self.only is not None and robot is not None and robot not in self.only:
            return False
        match message:
            case StepResult():
                return self._step(message)
            case TaskSpec():
                self.scene.robot(robot).world(message)
            case Action():
                self._draw(self.scene.robot(robot).command(message.linear, message.angular))
            case Twist():
                self._draw(self.scene.robot(robot).command(message.linear.x, message.angular.z))
            case Trajectory():
                self._draw(self.scene.trajectory(message.robot, message.run, message.seq))
            case EpisodeMetrics():
                self._draw(self.scene.metrics(message))
            case PolicyParams():
                self._draw(self.scene.policy(message))
        return False

    def _step(self, result: StepResult) -> bool:
        if result.robot not in self.summary.steps:
            self.sink.blueprint(tuple(sorted({*self.summary.steps, result.robot})))
        self._draw(self.scene.step(result))
        self.summary.steps[result.robot] += 1
        if result.terminated or result.truncated:
            self.summary.episodes[result.robot] += 1
            self.sink.commit()  # a killed view leaves every finished episode in its file
            return True
        return False

    def _draw(self, records) -> bool:
        for record in records:
            self.sink.log(record)
            self.summary.records += 1
        return False

    def run(self, seconds: float | None = None, episodes: int | None = None) -> ViewSummary:
        deadline = None if seconds is None else time.monotonic() + seconds
        try:
            while not self.stop.is_set() and (deadline is None or time.monotonic() < deadline):
                try:
                    item = self.inbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                if self.take(item) and episodes is not None and sum(self.summary.episodes.values()) >= episodes:
                    break
            for _ in range(self.inbox.qsize() if self.stop.is_set() else 0):  # what came before the stop
                self.take(self.inbox.get_nowait())
        finally:
            for sub in self._subs:
                sub.undeclare()
            self.sink.commit()
        return self.summary


class BackgroundView:
    """A Viewer on its own thread, for a process that runs a system (`sarl up --view`, `sarl demo`): the
    sink is made at once (a missing extra or a taken port fails before anything starts); `attach` starts
    drawing on a session, `finish` stops and closes."""

    def __init__(self, sink):
        self.sink, self.viewer, self.thread = sink, None, None

    def attach(self, session) -> None:
        self.viewer = Viewer(session, self.sink)
        self.thread = threading.Thread(target=self.viewer.run, name="view", daemon=True)
        self.thread.start()

    def finish(self, timeout: float = 30.0) -> ViewSummary | None:
        if self.viewer is None:
            self.sink.close()
            return None
        self.viewer.stop.set()
        self.thread.join(timeout)
        self.sink.close()
        return self.viewer.summary
