"""`sarl up`, `sarl router`, `sarl certs` and `sarl status`: the system as a whole."""

from __future__ import annotations

import sys

from services.options import add_options, endpoints, from_namespace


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
    p.set_defaults(func=certs)

    p = sub.add_parser("status", help="the live services, their restarts, drops by cause and counters")
    p.add_argument("--connect", help="router endpoint(s), comma-separated (default tcp/127.0.0.1:7447)")
    p.add_argument(
        "--timeout", type=float, default=DEFAULT_TIMEOUT, help="s to wait for the answers (default: %(default)s)"
    )
    p.set_defaults(func=status)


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
        out, written = make_secrets(args.dir, tuple(args.host), args.days)
    except CertsError as exc:
        print(f"sarl: {exc}", file=sys.stderr)
        return 2
    print(f"secrets in {out} (keep them there; copy ca.pem and one credentials/<identity> to each other host):")
    for path in written:
        print(f"  {path}")
    return 0


def status(args, parser) -> int:
    from sarl.status import main

    return main(endpoints(args.connect), args.timeout)
