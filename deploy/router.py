"""`sarl router`: a bare zenoh router, for set-ups without the supervisor (a router host of its own)."""

from __future__ import annotations

import signal
import threading

from schemas.topology import default_topology
from services.session import SessionConfig, open_session


def serve_router(listen: tuple[str, ...]) -> int:
    """A router on `listen` until SIGINT or SIGTERM (exit status 0); ConnectionError if it cannot listen."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    limit = default_topology().max_receive_bytes()
    session = open_session(SessionConfig(mode="router", connect=(), listen=listen, max_message_bytes=limit))
    print(f"sarl router: listening on {', '.join(listen)}; Ctrl-C stops it", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0
