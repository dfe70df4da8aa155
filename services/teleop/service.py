"""Keyboard teleop: keys become Twists on the robot's cmd_vel key at 10 Hz (express, high priority).

Zero velocity is sent when no key arrived within `--key-timeout` and on exit; with a recorder the (state,
twist) pairs become demonstrations. It says it is ready only once the robot's environment is up (its
liveliness token), and says so when the environment goes away and comes back. The keys come from a
terminal (`terminal.py`) or a script (`run_scripted`, one key per tick, for tests).
"""

from __future__ import annotations

import threading
import time

import zenoh

from schemas import keys
from schemas.codec import encode
from schemas.messages import StepResult, Twist
from services.runtime import ServiceRuntime
from services.teleop.demonstration_recorder import DemonstrationRecorder
from services.teleop.keys import TeleopState, apply_key

SERVICE = "teleop"


class Teleop:
    def __init__(
        self,
        rt: ServiceRuntime,
        robot: str,
        rate_hz: float = 10.0,
        key_timeout: float = 0.5,
        recorder: DemonstrationRecorder | None = None,
    ):
        self.rt, self.robot, self.period, self.key_timeout = rt, robot, 1.0 / rate_hz, key_timeout
        self.state = TeleopState()
        self.recorder = recorder
        self.latest: StepResult | None = None
        self._lock = threading.Lock()
        self._pub = rt.publisher(keys.env_cmd_vel(robot), express=True, priority=zenoh.Priority.INTERACTIVE_HIGH)
        rt.subscribe(keys.env_state(robot), self._on_state)
        self.env_alive = threading.Event()
        self.env_changes: list[bool] = []  # the token's comings and goings not yet shown, in order
        rt.watch_token(keys.alive("environment", robot), self._on_env)

    def _on_env(self, alive: bool) -> None:
        with self._lock:
            self.env_changes.append(alive)
        if alive:
            self.env_alive.set()
        else:
            self.env_alive.clear()

    def wait_for_environment(self, timeout: float | None, say=print) -> bool:
        """Block until the robot's environment is up (its liveliness token); False after `timeout` s."""
        if not self.env_alive.is_set():
            say(f"waiting for the environment of {self.robot} ({keys.alive('environment', self.robot)})", flush=True)
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.env_alive.wait(0.2):
            if self.rt.stopping or (deadline is not None and time.monotonic() > deadline):
                return False
        with self._lock:
            self.env_changes.clear()
        return True

    def news(self) -> list[str]:
        """Lines about the environment going away or coming back since last asked."""
        with self._lock:
            changes, self.env_changes = self.env_changes, []
        return [
            f"environment of {self.robot} {'back' if alive else 'gone: waiting for it to come back'}"
            for alive in changes
        ]

    def newest(self) -> StepResult | None:
        """The newest StepResult the environment published (None before the first)."""
        with self._lock:
            return self.latest

    def _on_state(self, sample) -> None:
        result = self.rt.decode_or_drop(StepResult, sample.payload, "env/state")
        if result is not None:
            with self._lock:
                self.latest = result

    def send(self, twist: Twist) -> None:
        self._pub.put(encode(twist))
        if self.recorder is not None:
            with self._lock:
                latest = self.latest
            self.recorder.add(latest, twist)

    def run_scripted(self, script: str) -> None:
        """One key per tick, then zero."""
        next_tick = time.monotonic()
        for key in script:
            if self.rt.stopping:
                break
            self.state = apply_key(self.state, key)
            self.send(self.state.twist())
            next_tick += self.period
            self.rt.stop_event.wait(max(0.0, next_tick - time.monotonic()))
        self.send(Twist())
