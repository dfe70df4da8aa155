"""`sarl teleop` / `python -m services.teleop`: the keyboard client's options and start-up.

When stdin is not a terminal it says so and exits with status 2, unless `--keys` gives a script. With
`--record FILE` the drive's (state, twist) pairs are appended to FILE as demonstrations, which the
Q-learning and PG user policies load (`sarl agent --demos FILE`).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from schemas.keys import DEFAULT_ROBOT
from schemas.messages import Twist
from services.demonstrations import load_demonstrations, save_demonstrations
from services.options import connect_option, endpoints, option, parse_options
from services.runtime import ServiceRuntime, setup_logging
from services.session import SessionConfig
from services.teleop.demonstration_recorder import DemonstrationRecorder
from services.teleop.service import SERVICE, Teleop
from services.teleop.terminal import run_terminal


@dataclass(frozen=True)
class TeleopOptions:
    robot: str = option(DEFAULT_ROBOT, "the robot to drive")
    connect: str | None = connect_option()
    keys: str | None = option(None, "scripted keys, one per tick (no terminal needed)")
    rate: float = option(10.0, "Twist rate, Hz")
    key_timeout: float = option(0.5, "stop after this long without a key, s")
    record: Path | None = option(None, "append demonstrations to this file")
    wait: float = option(10.0, "--keys: s to wait for the environment before giving up (exit 1)")

    def __post_init__(self) -> None:
        if not (self.rate > 0 and self.key_timeout > 0 and self.wait >= 0):
            raise ValueError(f"--rate and --key-timeout must be > 0 and --wait >= 0, got {self.rate}, "
                             f"{self.key_timeout}, {self.wait}")  # fmt: skip


def run(opts: TeleopOptions) -> int:
    if opts.keys is None and not sys.stdin.isatty():
        print(
            "sarl teleop: stdin is not a terminal; run it in a terminal, or pass --keys for a script", file=sys.stderr
        )
        return 2
    setup_logging()
    recorder = DemonstrationRecorder(opts.robot) if opts.record else None
    with ServiceRuntime(SERVICE, opts.robot, SessionConfig.from_env(connect=endpoints(opts.connect))) as rt:
        rt.announce()
        teleop = Teleop(rt, opts.robot, opts.rate, opts.key_timeout, recorder)
        try:
            if opts.keys is not None:
                say = lambda *a, **k: print(*a, file=sys.stderr, **k)  # noqa: E731
                if not teleop.wait_for_environment(opts.wait, say):
                    print(f"sarl teleop: no environment of {opts.robot} within {opts.wait:.0f} s", file=sys.stderr)
                    return 1
                teleop.run_scripted(opts.keys)
            else:
                run_terminal(teleop, sys.stdin.fileno())
        finally:
            teleop.send(Twist())  # whatever happened, the robot stops
    if recorder is not None and opts.record is not None:
        demos = recorder.finish()
        previous = load_demonstrations(opts.record) if opts.record.exists() else []
        save_demonstrations(opts.record, previous + demos)
        steps = sum(len(d.action_indices) for d in demos)
        print(f"recorded {len(demos)} demonstration(s), {steps} steps, to {opts.record}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(parse_options(TeleopOptions, argv, "sarl teleop", "drive a robot from the keyboard"))
