"""`sarl view`: the live view of a running system (docs/view.md), a client that listens and nothing else.

It subscribes to every robot's states, tasks, trajectories (their commands), teleop's commands and
metrics, to the learner's
policies, and watches the services' liveliness tokens; `services.view.scene` turns what it hears into
records, `services.view.rerun_sink` hands them to rerun. zenoh's threads only queue the bytes (bounded:
a flood the view cannot keep up with is counted and dropped, never waited on) and the drawing thread wakes
every DRAW_S to take them (a wake-up per message costs the robots' cores more than the drawing: the
bench's view section, docs/view.md), so a slow or stopped view
costs the lockstep loop nothing but the extra copy of each message the router sends it. It takes the agent's
commands from each episode's Trajectory, not from its Actions: one message an episode, not one a step.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import zenoh

from schemas import keys
from schemas.codec import CodecError, decode
from schemas.messages import EpisodeMetrics, Message, PolicyParams, StepResult, TaskSpec, Trajectory, Twist
from services.view.scene import Scene

log = logging.getLogger("sarl.view")
QUEUE_LIMIT = 100_000  # messages waiting to be drawn
DRAW_S = 0.05  # s between the drawing thread's turns: one wake-up per turn, not one per message
SETTLE_QUIET_S, SETTLE_MAX_S = 0.5, 2.0  # after a stop: drawing on until nothing came for this long, at most

# what the view listens to: the key (every robot's, for a per-robot one) and the model its payloads carry
SUBSCRIPTIONS: tuple[tuple[keys.KeySpec, type[Message]], ...] = (
    (keys.KEYS["env_state"], StepResult),
    (keys.KEYS["env_world"], TaskSpec),
    (keys.KEYS["env_cmd_vel"], Twist),
    (keys.KEYS["agent_trajectory"], Trajectory),
    (keys.KEYS["agent_metrics"], EpisodeMetrics),
    (keys.KEYS["learner_policy"], PolicyParams),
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
        self.inbox: collections.deque = collections.deque()  # appended by zenoh's threads, drained by run()
        self.stop = threading.Event()
        self._heard_at = time.monotonic()
        self._subs = [session.declare_subscriber(spec.selector(), self._hearer(spec, model))
                      for spec, model in SUBSCRIPTIONS]  # fmt: skip
        self._subs.append(session.liveliness().declare_subscriber(keys.ALIVE_ALL, self._token, history=True))

    def _hearer(self, spec: keys.KeySpec, model: type[Message]):
        def heard(sample) -> None:  # zenoh's thread: only hand the bytes over
            if len(sample.payload) > model.max_bytes:
                self.summary.dropped[f"oversized {model.__name__}"] += 1
                return
            self._put((model, spec, str(sample.key_expr), sample.payload.to_bytes()))

        return heard

    def _token(self, sample) -> None:
        self._put((None, None, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def _put(self, item) -> None:
        if len(self.inbox) >= QUEUE_LIMIT:
            self.summary.dropped["view behind"] += 1
            return
        self.inbox.append(item)  # no wake-up: the drawing thread takes what came every DRAW_S
        self._heard_at = time.monotonic()

    def take(self, item) -> bool:
        """Draw one heard message; True when it ended an episode."""
        model, spec, key, payload = item
        if model is None:
            self._draw(self.scene.liveliness(key, payload))
            return False
        try:
            message = decode(model, payload)
        except CodecError as exc:
            self.summary.dropped[f"bad {model.__name__}"] += 1
            log.warning("dropped a %s on %s: %s", model.__name__, key, exc)
            return False
        robot = spec.parse(key).get("robot")  # (None on the learner's keys)
        if self.only is not None and robot is not None and robot not in self.only:
            return False
        match message:
            case StepResult():
                return self._step(message)
            case TaskSpec():
                self._draw(self.scene.robot(robot).world(message))
            case Twist():
                self._draw(self.scene.robot(robot).command(message.linear.x, message.angular.z))
            case Trajectory():
                self._draw(self.scene.trajectory(message))
            case EpisodeMetrics():
                self._draw(self.scene.metrics(message))
            case PolicyParams():
                self._draw(self.scene.policy(message))
        return False

    def _step(self, result: StepResult) -> bool:
        if result.robot not in self.summary.steps:
            self.sink.blueprint(tuple(sorted({*self.summary.steps, result.robot})))
        self._draw(self.scene.step(result, time.monotonic()))
        self.summary.steps[result.robot] += 1
        if result.terminated or result.truncated:
            self.summary.episodes[result.robot] += 1
            self.sink.commit()  # a killed view leaves every finished episode in its file
            return True
        return False

    def _draw(self, records) -> None:
        for record in records:
            self.sink.log(record)
            self.summary.records += 1

    def _drain(self, episodes: int | None) -> bool:
        """Draw what is queued; True once `episodes` episodes have ended."""
        for _ in range(len(self.inbox)):
            ended = self.take(self.inbox.popleft())
            if ended and episodes is not None and sum(self.summary.episodes.values()) >= episodes:
                return True
        return False

    def run(self, seconds: float | None = None, episodes: int | None = None) -> ViewSummary:
        deadline = None if seconds is None else time.monotonic() + seconds
        try:
            while not self.stop.wait(DRAW_S) and (deadline is None or time.monotonic() < deadline):
                if self._drain(episodes):
                    break
            if self.stop.is_set():  # what came before the stop, and what is still on its way to us
                settle = time.monotonic() + SETTLE_MAX_S
                while time.monotonic() - self._heard_at < SETTLE_QUIET_S and time.monotonic() < settle:
                    self._drain(None)
                    time.sleep(DRAW_S)
                self._drain(None)
        finally:
            for sub in self._subs:
                sub.undeclare()
            self.sink.commit()
        return self.summary
