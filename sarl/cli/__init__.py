"""The `sarl` command: one module per command group, each only parsing its options and calling a library
function (`info`: schema, tasks; `demo`; `system`: up, router, certs, status; `services`: the five services
and the learner's control commands; `experiments`: experiment, compare, replay; `bench`).

Every option's default lives once, in the library's option dataclass or function the module calls, and
`--help` shows it.
"""

from __future__ import annotations

import argparse
import signal
import sys

from sarl.cli import bench, demo, experiments, info, services, system
from services.runtime import run_command

GROUPS = (info, demo, system, services, experiments, bench)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sarl", description="Search-and-rescue lifelong RL on a simulated TurtleBot 2"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in GROUPS:
        group.add_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Ctrl-C (SIGINT) stops every command cleanly, even when it was started with SIGINT ignored (as a
    # shell's `cmd &` starts it): Python installs its KeyboardInterrupt handler only if SIGINT was not
    # ignored at start, and the services handle SIGINT themselves either way (services/runtime.py).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    return run_command(
        lambda: args.func(args, parser), f"sarl {args.command}" if args.command in services.NAMES else "sarl"
    )
