"""`sarl status`: the live services (from their liveliness tokens), the supervisor's restarts, and each
service's own account (`sarl/status/<service>/<instance>`: drops by cause, the newest error, its
counters). One liveliness query, then one status query per live service, all bounded by `--timeout`."""

from __future__ import annotations

import dataclasses
import sys
import time

from schemas import keys
from schemas.codec import CodecError, decode
from schemas.messages import ServiceStatus
from services.session import SessionConfig, open_session


def gather(session, timeout: float) -> tuple[list[str], list[ServiceStatus]]:
    """(live tokens as "service/instance", the statuses that answered) within `timeout` s.

    Each live service (and the supervisor, which has no token) is asked at its own status key, all at
    once: under the secure profile's access control a query reaches only the service whose key it names.
    """
    tokens = session.liveliness().get(keys.ALIVE_ALL, timeout=timeout)
    alive = sorted(str(r.ok.key_expr).removeprefix(f"{keys.ROOT}/alive/") for r in tokens if r.ok is not None)
    asks = []
    for name in [*alive, "supervisor/0"]:
        try:
            asks.append(session.get(keys.service_status(*name.split("/", 1)), timeout=timeout))
        except ValueError:  # a token whose name is not a service's: listed, not asked
            continue
    out = []
    for replies in asks:
        for reply in replies:
            if reply.ok is not None:
                try:
                    out.append(decode(ServiceStatus, reply.ok.payload.to_bytes()))
                except CodecError:
                    continue  # a status we cannot read is as good as none; the token still lists the service
    return alive, sorted(out, key=lambda s: (s.service, s.instance))


def report(alive: list[str], statuses: list[ServiceStatus]) -> str:
    by_name = {f"{s.service}/{s.instance}": s for s in statuses}
    supervisor = by_name.pop("supervisor/0", None)
    lines = []
    if supervisor is not None:
        lines.append(f"supervisor (pid {supervisor.pid}, up {supervisor.uptime_s:.0f} s)")
        if supervisor.last_error:
            lines.append(f"  failure: {supervisor.last_error}")
    else:
        lines.append("no supervisor answered (services started by hand, or on another host)")
    restarts = supervisor.restarts if supervisor else {}
    for name in sorted(set(alive) | set(by_name)):
        s = by_name.get(name)
        restart = restarts.get(name)
        live = "alive" if name in alive else "NO TOKEN"
        head = f"{name:24s} {live:8s}"
        if restart is not None:
            head += f" restarts {restart}"
        if s is None:
            lines.append(head + "  (no status reply)")
            continue
        lines.append(f"{head}  pid {s.pid}, up {s.uptime_s:.0f} s")
        if s.figures:
            lines.append("    " + ", ".join(f"{k} {v}" for k, v in s.figures.items()))
        causes = ", ".join(f"{k} {v}" for k, v in s.dropped.items())
        lines.append(f"    dropped {sum(s.dropped.values())}" + (f": {causes}" if causes else ""))
        if s.last_error:
            lines.append(f"    last error {s.last_error}")
    return "\n".join(lines)


#: s `sarl status` waits for the services' answers.
DEFAULT_TIMEOUT = 0.8


def main(connect: tuple[str, ...] | None, timeout: float = DEFAULT_TIMEOUT) -> int:
    """Print the report; 1 with one clear line when no router answers."""
    t0 = time.monotonic()
    cfg = dataclasses.replace(SessionConfig.from_env(connect=connect), mode="client", connect_timeout_ms=1000)
    try:
        session = open_session(cfg)
    except ConnectionError as exc:
        print(f"sarl status: {exc} (is `sarl up` running? --connect names another router)", file=sys.stderr)
        return 1
    try:
        alive, statuses = gather(session, timeout)
    finally:
        session.close()
    print(report(alive, statuses))
    print(f"({len(alive)} live, {len(statuses)} answered, {time.monotonic() - t0:.2f} s)")
    return 0
