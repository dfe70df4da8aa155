"""`sarl up`, `sarl router`, `sarl certs`, `sarl status`, `sarl record`, `sarl view` and `sarl bag`: the system
as a whole."""

from __future__ import annotations

import sys

from services.options import add_options, comma_list, endpoints, from_namespace


def add_parsers(sub) -> None:
    from deploy.certs import DEFAULT_DAYS
    from deploy.up import UpOptions
    from sarl.status import DEFAULT_TIMEOUT
    from services.session import DEFAULT_ENDPOINT

    p = sub.add_parser("up", help="the supervisor: router plus every service, until stopped")
    add_options(p, UpOptions)
    p.set_defaults(func=up)

    p = sub.add_parser("router", help="a bare zenoh router, for setups without the supervisor")
    p.add_argument("--listen", default=DEFAULT_ENDPOINT, help="endpoints, comma-separated (default: %(default)s)")
    p.set_defaults(func=router)

    p = sub.add_parser("certs", help="make the secure profile's throw-away CA, router certificate and passwords")
    p.add_argument("dir", nargs="?", help="a new directory for them (default ~/.sarl/secure)")
    where = "a name or address the router is reached by from other hosts (repeat; localhost is always in)"
    p.add_argument("--host", action="append", default=[], help=where)
    p.add_argument("--days", type=int, default=DEFAULT_DAYS, help="validity of the certificates (default: %(default)s)")
    fleet = "the fleet: an agent, environment and teleop identity per robot (default: the topology's robots)"
    p.add_argument("--robots", help=f"comma-separated robot ids, {fleet}")
    p.add_argument(
        "--mtls", action="store_true", help="a client certificate per identity too, which the router requires"
    )
    p.set_defaults(func=certs)

    p = sub.add_parser("status", help="the live services, their restarts, drops by cause and counters")
    p.add_argument("--connect", help="router endpoint(s), comma-separated (default tcp/127.0.0.1:7447)")
    p.add_argument(
        "--timeout", type=float, default=DEFAULT_TIMEOUT, help="s to wait for the answers (default: %(default)s)"
    )
    p.set_defaults(func=status)

    p = sub.add_parser("record", help="record a running system as MCAP with ROS 2 messages (docs/recordings.md)")
    p.add_argument("file", help="the .mcap file to write")
    p.add_argument("--connect", help="router endpoint(s), comma-separated (default tcp/127.0.0.1:7447)")
    p.add_argument("--robots", help="only these robots, comma-separated (default: every robot heard)")
    p.add_argument("--seconds", type=float, help="stop after this long (default: at Ctrl-C)")
    p.add_argument("--episodes", type=int, help="stop once this many episodes have ended, all robots together")
    p.set_defaults(func=record)

    from services.view.main import add_arguments

    p = sub.add_parser("view", help="the live view of a running system in rerun (the view extra; docs/view.md)")
    add_arguments(p)
    p.set_defaults(func=view)

    p = sub.add_parser("bag", help="a ROS 2 bag directory (metadata.yaml + the MCAP) from a recording")
    p.add_argument("recording", help="a .mcap file of sarl record or a run")
    p.add_argument("bag", help="the new bag directory (`ros2 bag play` it)")
    p.set_defaults(func=bag)


def record(args, parser) -> int:
    from pathlib import Path

    from services.recording.mcap_file import RecordingError
    from services.recording.recorder import record

    if (args.episodes is not None and args.episodes < 1) or (args.seconds is not None and args.seconds <= 0):
        print("sarl: --episodes and --seconds must be positive", file=sys.stderr)
        return 2
    robots = comma_list(args.robots)
    try:
        ready = lambda: print(f"recording to {args.file} (Ctrl-C stops)", flush=True)  # noqa: E731
        summary = record(Path(args.file), endpoints(args.connect), robots, args.seconds, args.episodes, ready)
    except (RecordingError, ConnectionError) as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    print(summary.text())
    return 0


def view(args, parser) -> int:
    from services.view.main import run

    return run(args)


def bag(args, parser) -> int:
    from pathlib import Path

    from services.recording.mcap_file import RecordingError, write_bag

    try:
        meta = write_bag(Path(args.recording), Path(args.bag))
    except (RecordingError, OSError) as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    print(f"a ROS 2 bag in {meta.parent}: ros2 bag info {meta.parent}; ros2 bag play {meta.parent}")
    return 0


def up(args, parser) -> int:
    from deploy.up import UpOptions, up

    try:
        options = from_namespace(UpOptions, args)
    except ValueError as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    return up(options)


def router(args, parser) -> int:
    from deploy.router import serve_router

    return serve_router(endpoints(args.listen) or ())


def certs(args, parser) -> int:
    from deploy.certs import CertsError
    from deploy.secure import make_secrets

    try:
        out, written = make_secrets(args.dir, tuple(args.host), args.days, comma_list(args.robots), args.mtls)
    except CertsError as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    cert = ", and its certs/<identity>.pem and .key" if args.mtls else ""
    print(f"secrets in {out} (keep them there; copy ca.pem and one credentials/<identity>{cert} to each other host):")
    for path in written:
        print(f"  {path}")
    return 0


def status(args, parser) -> int:
    from sarl.status import main

    return main(endpoints(args.connect), args.timeout)
