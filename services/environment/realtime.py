"""The environment service's two modes as pure rules, without a clock or a network of their own.

- real-time (teleop): the latest command wins, and a command older than `timeout` seconds reads as zero
  velocity (a dead-man: the robot stops when its driver does);
- lockstep (training): an Action is taken only if it is the next one of the current episode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas.messages import Twist


@dataclass
class CommandLatch:
    timeout: float = 0.5  # s
    _linear: float = 0.0
    _angular: float = 0.0
    _stamp: float = -math.inf
    received: int = 0

    def update(self, twist: Twist, now: float) -> None:
        """Keep the newest command (m/s, rad/s from linear.x and angular.z)."""
        self._linear, self._angular, self._stamp = twist.linear.x, twist.angular.z, now
        self.received += 1

    def command(self, now: float) -> tuple[float, float]:
        """(v_l, v_ω) to apply at time `now`: the latest command, or zero once it is stale."""
        if self.stale(now):
            return 0.0, 0.0
        return self._linear, self._angular

    def stale(self, now: float) -> bool:
        return now - self._stamp > self.timeout


def lockstep_refusal(
    action_episode: int, action_step: int, episode: int, last_step: int | None, ended: bool
) -> str | None:
    """Why an Action must not be applied (a counter name), or None if it is the current episode's next one.

    last_step is the step count of the latest result (None before the first reset).
    """
    if last_step is None or action_episode != episode or action_step != last_step:
        return "stale action"  # not for this episode or step: a replay or a late one
    if ended:
        return "action after episode end"
    return None
