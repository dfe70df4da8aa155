"""Real-time (teleop) mode rules, without a clock of their own: the latest command wins, and a command
older than `timeout` seconds reads as zero velocity (a dead-man: the robot stops when its driver does)."""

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
        if now - self._stamp > self.timeout:
            return 0.0, 0.0
        return self._linear, self._angular

    def stale(self, now: float) -> bool:
        return now - self._stamp > self.timeout
