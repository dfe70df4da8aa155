"""`sarl view` / `python -m services.view`: the live view of a running system (docs/view.md).

It runs at a low priority (nice 10 unless --nice says otherwise): on a machine whose cores the robots keep
busy, the view takes what they leave, so it costs their lockstep loop what the bench's view section
measures and not the share of a core it uses. SIGTERM and Ctrl-C stop it alike: what came is drawn, the
file closed, the summary printed.
"""

from __future__ import annotations

import os
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

from services.options import comma_list, connect_option, endpoints, option, parse_options

READY = "(Ctrl-C stops)"  # the last line of the start: subscribed and serving
VIEW_NICE = 10


@dataclass(frozen=True)
class ViewOptions:
    connect: str | None = connect_option()
    robots: str | None = option(None, "only these robots, comma-separated (default: every robot heard)")
    web: bool = option(False, "serve rerun's web viewer too (open the URL it prints)")
    web_port: int = option(0, "the web viewer's port (default: a free one)")
    port: int = option(0, "the relay's port, for `rerun --connect` (default: a free one)")
    bind: str = option("127.0.0.1", "address to serve on")
    rrd: Path | None = option(None, "also write the view to this .rrd file (`rerun FILE` replays it)")
    seconds: float | None = option(None, "stop after this long (default: at Ctrl-C)")
    episodes: int | None = option(None, "stop once this many episodes have ended, all robots together")
    nice: int = option(VIEW_NICE, "scheduling niceness")

    def __post_init__(self) -> None:
        if (self.episodes is not None and self.episodes < 1) or (self.seconds is not None and self.seconds <= 0):
            raise ValueError("--episodes and --seconds must be positive")


def run(args: ViewOptions) -> int:
    from schemas.topology import default_topology
    from services.runtime import set_from_signal_handler
    from services.session import SessionConfig, open_session
    from services.view.rerun_sink import RerunSink, ViewUnavailable
    from services.view.viewer import Viewer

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
    return run(parse_options(ViewOptions, argv, "sarl view", __doc__.splitlines()[0]))
