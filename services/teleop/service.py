"""Keyboard teleop: keys become Twists on the robot's cmd_vel key at 10 Hz (express, high priority).

Zero velocity is sent when no key arrived within `--key-timeout` and on exit. With `--record FILE` the
(state, twist) pairs are saved as demonstrations (appended to FILE) that the Q-learning and PG user
policies load. When stdin is not a terminal it says so and exits with status 2, unless `--keys` gives a
script (one key per 10 Hz tick, for tests). Connect to a remote router with `--connect tcp/HOST:7447`.

It says it is ready only once the robot's environment is up (its liveliness token), and says so when the
environment goes away and comes back. In a terminal it shows the keys, then one status line redrawn in
place: the speed scales, what it sends, who drives (teleop or the agent), the task, episode and step, the
robot's (d, ω) and pose (`screen.py`).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import sys
import termios
import threading
import time
import tty
from pathlib import Path

import zenoh

from schemas import keys
from schemas.codec import encode
from schemas.messages import StepResult, Twist
from services.runtime import ServiceRuntime, run_command, setup_logging
from services.session import SessionConfig
from services.teleop.demonstration_recorder import DemonstrationRecorder
from services.teleop.keys import TeleopState, apply_key
from services.teleop.screen import banner, status_line

SERVICE = "teleop"


@contextlib.contextmanager
def raw_terminal(fd: int):
    """cbreak mode (keys one at a time, no echo, Ctrl-C still a signal); always restored."""
    old = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def read_key(fd: int, timeout: float) -> str | None:
    ready, _, _ = select.select([fd], [], [], timeout)
    if not ready:
        return None
    data = os.read(fd, 1)
    return data.decode(errors="ignore") if data else ""  # "" is EOF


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

    def run_terminal(self, fd: int, out=sys.stdout) -> None:
        """Keys from the terminal `fd`; the banner, then a status line redrawn in place at every tick."""
        if not self.wait_for_environment(None, say=lambda *a, **k: print(*a, file=out, **k)):
            return
        last_key = time.monotonic()
        with raw_terminal(fd):
            print(banner(self.robot), file=out, flush=True)  # keys are read one by one now: ready
            print(f"ready: Twists go to {keys.env_cmd_vel(self.robot)}", file=out, flush=True)
            while not self.rt.stopping:
                for line in self.news():
                    print(f"\r\x1b[K{line}", file=out, flush=True)
                with self._lock:
                    latest = self.latest
                print(f"\r\x1b[K{status_line(self.state, latest)}", end="", file=out, flush=True)
                key = read_key(fd, self.period)
                now = time.monotonic()
                if key == "":
                    break  # EOF
                if key is not None:
                    if key == "\x03":
                        break
                    self.state = apply_key(self.state, key)
                    last_key = now
                elif now - last_key > self.key_timeout:
                    self.state = apply_key(self.state, "k")  # dead-man: no key, no motion
                self.send(self.state.twist())
        print(file=out, flush=True)
        self.send(Twist())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sarl teleop", description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    parser.add_argument("--connect", help="router endpoint, e.g. tcp/192.0.2.10:7447")
    parser.add_argument("--keys", help="scripted keys, one per tick (no terminal needed)")
    parser.add_argument("--rate", type=float, default=10.0, help="Twist rate, Hz")
    parser.add_argument("--key-timeout", type=float, default=0.5, help="stop after this long without a key, s")
    parser.add_argument("--record", type=Path, help="append demonstrations to this file")
    parser.add_argument(
        "--wait", type=float, default=10.0, help="--keys: s to wait for the environment before giving up (exit 1)"
    )
    args = parser.parse_args(argv)
    if args.keys is None and not sys.stdin.isatty():
        print(
            "sarl teleop: stdin is not a terminal; run it in a terminal, or pass --keys for a script", file=sys.stderr
        )
        return 2
    setup_logging()
    session = SessionConfig.from_env(connect=tuple(args.connect.split(",")) if args.connect else None)
    recorder = DemonstrationRecorder(args.robot) if args.record else None
    with ServiceRuntime(SERVICE, args.robot, session) as rt:
        rt.announce()
        teleop = Teleop(rt, args.robot, args.rate, args.key_timeout, recorder)
        try:
            if args.keys is not None:
                say = lambda *a, **k: print(*a, file=sys.stderr, **k)  # noqa: E731
                if not teleop.wait_for_environment(args.wait, say):
                    print(f"sarl teleop: no environment of {args.robot} within {args.wait:.0f} s", file=sys.stderr)
                    return 1
                teleop.run_scripted(args.keys)
            else:
                teleop.run_terminal(sys.stdin.fileno())
        finally:
            teleop.send(Twist())  # whatever happened, the robot stops
    if recorder is not None:
        from services.demonstrations import load_demonstrations, save_demonstrations

        demos = recorder.finish()
        previous = load_demonstrations(args.record) if args.record.exists() else []
        save_demonstrations(args.record, previous + demos)
        print(
            f"recorded {len(demos)} demonstration(s), {sum(len(d.action_indices) for d in demos)} steps, "
            f"to {args.record}",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_command(main, "sarl teleop"))
