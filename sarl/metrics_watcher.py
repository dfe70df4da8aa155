"""Every robot's EpisodeMetrics as a running system publishes them, for `sarl demo`'s progress and results
and for the lifelong study's chains over the services (`sarl/experiments/over_services.py`)."""

from __future__ import annotations

import threading

from schemas import keys
from schemas.codec import CodecError, decode
from schemas.messages import EpisodeMetrics


class MetricsWatcher:
    """Collects EpisodeMetrics from every robot, subscribed on the supervisor's router session before any
    agent starts (so no episode is missed); `changed` is set on each arrival."""

    def __init__(self) -> None:
        self.items: list[EpisodeMetrics] = []
        self.malformed = 0
        self.changed = threading.Event()
        self.sub = None

    def attach(self, session) -> None:
        self.sub = session.declare_subscriber(keys.AGENT_METRICS_ALL, self._on)

    def _on(self, sample) -> None:
        try:
            metrics = decode(EpisodeMetrics, sample.payload.to_bytes())
        except CodecError:
            self.malformed += 1
            return
        self.items.append(metrics)
        self.changed.set()

    def info(self) -> str:
        last = self.items[-1] if self.items else None
        if last is None:
            return ""
        what = f"evaluating ({last.evaluation})" if last.evaluation else "training"
        return f"{last.robot} task {last.task_index}: {what}"
