"""Who drives the robot: velocity sources arbitrated as ROS's `twist_mux` does, without a clock or a
network of its own (the environment service gives it the time).

Each source has a priority and a timeout. The source in control is the one of highest priority whose
last command is younger than its timeout; with none, the lowest-priority source (the agent, which
drives in lockstep and never times out). A teleop command therefore takes the robot from the agent at
once, and hands it back once teleop has been silent for its timeout: the dead-man that also stops the
robot. The environment abandons the agent's episode in progress when teleop takes over
(`truncation_reason = "preempted"`) and refuses the agent's resets until control comes back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Source:
    name: str
    priority: int
    timeout: float  # s; math.inf for a source that holds until a higher one speaks


#: The words of the environment's error reply to a reset while teleop holds the robot (the agent waits on it).
TELEOP_HOLDS = "teleop holds the robot"

#: The sources of one robot, by priority (`sarl environment`): teleop over the agent, teleop's dead-man 0.5 s.
DEFAULT_SOURCES = (Source("teleop", 100, 0.5), Source("agent", 10, math.inf))


@dataclass
class VelocityMux:
    sources: tuple[Source, ...] = DEFAULT_SOURCES
    _last: dict[str, float] = field(default_factory=dict)  # source -> time of its newest command

    def __post_init__(self) -> None:
        names = [s.name for s in self.sources]
        if len(set(names)) != len(names) or not names:
            raise ValueError(f"velocity sources need distinct names, got {names}")

    def heard(self, source: str, now: float) -> None:
        """`source` sent a command at `now` (s, any monotonic clock)."""
        if source not in {s.name for s in self.sources}:
            raise ValueError(f"unknown velocity source {source!r}")
        self._last[source] = now

    def holder(self, now: float) -> str:
        """The source in control at `now`."""
        live = [s for s in self.sources if now - self._last.get(s.name, -math.inf) <= s.timeout]
        if not live:
            return min(self.sources, key=lambda s: s.priority).name
        return max(live, key=lambda s: s.priority).name
