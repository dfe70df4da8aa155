"""`sarl up`, `sarl router`, `sarl certs`, `sarl status`, `sarl record`, `sarl view` and `sarl bag`: the system
as a whole."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from deploy.certs import DEFAULT_DAYS
from sarl.status import DEFAULT_TIMEOUT
from services.options import REQUIRED, add_options, comma_list, connect_option, endpoints, from_namespace, option
from services.session import DEFAULT_ENDPOINT


@dataclass(frozen=True)
class RouterOptions:
    listen: str = option(DEFAULT_ENDPOINT, "endpoints, comma-separated")


@dataclass(frozen=True)
class CertsOptions:
    dir: Path | None = option(None, "a new directory for them (default ~/.sarl/secure)", positional=True)
    host: list[str] = option(
        (), "a name or address the router is reached by from other hosts (repeat; localhost is always in)", repeat=True
    )
    days: int = option(DEFAULT_DAYS, "validity of the certificates")
    robots: str | None = option(
        None,
        "comma-separated robot ids, the fleet: an agent, environment and teleop identity per robot (default: "
        "the topology's robots)",
    )
    mtls: bool = option(False, "a client certificate per identity too, which the router requires")


@dataclass(frozen=True)
class StatusOptions:
    connect: str | None = connect_option()
    timeout: float = option(DEFAULT_TIMEOUT, "s to wait for the answers")


@dataclass(frozen=True)
class RecordOptions:
    file: Path = option(REQUIRED, "the .mcap file to write", positional=True)
    connect: str | None = connect_option()
    robots: str | None = option(None, "only these robots, comma-separated (default: every robot heard)")
    seconds: float | None = option(None, "stop after this long (default: at Ctrl-C)")
    episodes: int | None = option(None, "stop once this many episodes have ended, all robots together")

    def __post_init__(self) -> None:
        if (self.episodes is not None and self.episodes < 1) or (self.seconds is not None and self.seconds <= 0):
            raise ValueError("--episodes and --seconds must be positive")


@dataclass(frozen=True)
class BagOptions:
    recording: Path = option(REQUIRED, "a .mcap file of sarl record or a run", positional=True)
    bag: Path = option(REQUIRED, "the new bag directory (`ros2 bag play` it)", positional=True)


def add_parsers(sub) -> None:
    from deploy.up import UpOptions
    from services.view.main import ViewOptions

    commands = (
        ("up", UpOptions, up, "the supervisor: router plus every service, until stopped"),
        ("router", RouterOptions, router, "a bare zenoh router, for setups without the supervisor"),
        ("certs", CertsOptions, certs, "make the secure profile's throw-away CA, router certificate and passwords"),
        ("status", StatusOptions, status, "the live services, their restarts, drops by cause and counters"),
        ("record", RecordOptions, record, "record a running system as MCAP with ROS 2 messages (docs/recordings.md)"),
        ("view", ViewOptions, view, "the live view of a running system in rerun (the view extra; docs/view.md)"),
        ("bag", BagOptions, bag, "a ROS 2 bag directory (metadata.yaml + the MCAP) from a recording"),
    )
    for name, options, func, text in commands:
        p = sub.add_parser(name, help=text)
        add_options(p, options)
        p.set_defaults(func=_checked(func, options), usage=p)


def _checked(func, options):
    """`func(opts)` on the parsed options; a bad value is one line and exit status 2."""

    def run(args, parser) -> int:
        try:
            opts = from_namespace(options, args)
        except ValueError as exc:
            print(f"sarl: {exc}", file=sys.stderr)
            return 2
        return func(opts)

    return run


def record(args: RecordOptions) -> int:
    from services.recording.mcap_file import RecordingError
    from services.recording.recorder import record

    robots = comma_list(args.robots)
    try:
        ready = lambda: print(f"recording to {args.file} (Ctrl-C stops)", flush=True)  # noqa: E731
        summary = record(Path(args.file), endpoints(args.connect), robots, args.seconds, args.episodes, ready)
    except (RecordingError, ConnectionError) as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    print(summary.text())
    return 0


def view(args) -> int:
    from services.view.main import run

    return run(args)


def bag(args: BagOptions) -> int:
    from services.recording.mcap_file import RecordingError, write_bag

    try:
        meta = write_bag(Path(args.recording), Path(args.bag))
    except (RecordingError, OSError) as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    print(f"a ROS 2 bag in {meta.parent}: ros2 bag info {meta.parent}; ros2 bag play {meta.parent}")
    return 0


def up(options) -> int:
    from deploy.up import up as run_up

    return run_up(options)


def router(args: RouterOptions) -> int:
    from deploy.router import serve_router

    return serve_router(endpoints(args.listen) or ())


def certs(args: CertsOptions) -> int:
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


def status(args: StatusOptions) -> int:
    from sarl.status import main

    return main(endpoints(args.connect), args.timeout)
