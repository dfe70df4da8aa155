"""`sarl view` / `python -m services.view`: the live view of a running system (docs/view.md).

It runs at a low priority (nice 10 unless --nice says otherwise): on a machine whose cores the robots keep
busy, the view takes what they leave, so it costs their lockstep loop what the bench's view section
measures and not the share of a core it uses. SIGTERM and Ctrl-C stop it alike: what came is drawn, the
file closed, the summary printed.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from services.options import comma_list, endpoints

READY = "(Ctrl-C stops)"  # the last line of the start: subscribed and serving
VIEW_NICE = 10


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", help="router endpoint(s), comma-separated (default tcp/127.0.0.1:7447)")
    p.add_argument("--robots", help="only these robots, comma-separated (default: every robot heard)")
    p.add_argument("--web", action="store_true", help="serve rerun's web viewer too (open the URL it prints)")
    p.add_argument("--web-port", type=int, default=0, help="the web viewer's port (default: a free one)")
    p.add_argument("--port", type=int, default=0, help="the relay's port, for `rerun --connect` (default: a free one)")
    p.add_argument("--bind", default="127.0.0.1", help="address to serve on (default: %(default)s)")
    p.add_argument("--rrd", help="also write the view to this .rrd file (`rerun FILE` replays it)")
    p.add_argument("--seconds", type=float, help="stop after this long (default: at Ctrl-C)")
    p.add_argument("--episodes", type=int, help="stop once this many episodes have ended, all robots together")
    p.add_argument("--nice", type=int, default=VIEW_NICE, help="scheduling niceness (default: %(default)s)")


def run(args) -> int:
    from schemas.topology import default_topology
    from services.runtime import set_from_signal_handler
    from services.session import SessionConfig, open_session
    from services.view.rerun_sink import RerunSink, ViewUnavailable
    from services.view.viewer import Viewer

    if (args.episodes is not None and args.episodes < 1) or (args.seconds is not None and args.seconds <= 0):
        print("sarl: --episodes and --seconds must be positive", file=sys.stderr)
        return 2
    if args.nice:
        os.nice(args.nice)  # before any thread starts: rerun's and zenoh's threads inherit it
    robots = comma_list(args.robots)
    try:
        sink = RerunSink(Path(args.rrd) if args.rrd else None, relay_port=args.port,
                         web_port=args.web_port if args.web else None, bind=args.bind)  # fmt: skip
    except ViewUnavailable as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    connect = endpoints(args.connect)
    try:
        limit = default_topology().spec("viewer").max_receive_bytes()
        session = open_session(
            SessionConfig.from_env(max_message_bytes=limit, **({"connect": connect} if connect else {}))
        )
    except ConnectionError as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    try:
        viewer = Viewer(session, sink, robots)
        for sig in (signal.SIGTERM, signal.SIGINT):  # a stop: what came is drawn, the file closed
            signal.signal(sig, lambda *_: set_from_signal_handler(viewer.stop))
        print(f"{sink.serving.text()}\n{READY}", flush=True)
        summary = viewer.run(args.seconds, args.episodes)
    finally:
        sink.close()
        session.close()
    print(summary.text(), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="sarl view", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))
