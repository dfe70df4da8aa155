"""A bare zenoh echo for `sarl bench transport`: what one round trip costs, without any sarl work.

`python -m sarl.bench.echo ENDPOINT` republishes every sample of ``bench/echo/in`` on ``bench/echo/out``
until it receives ``quit``.
"""

from __future__ import annotations

import queue
import sys
import time

import numpy as np

from services.session import SessionConfig, open_session


def serve(endpoint: str) -> None:
    with open_session(SessionConfig(connect=(endpoint,))) as session:
        pub = session.declare_publisher("bench/echo/out", express=True)
        inbox: queue.Queue[bytes] = queue.Queue()
        sub = session.declare_subscriber("bench/echo/in", lambda s: inbox.put(s.payload.to_bytes()))
        print("ready", flush=True)
        while (data := inbox.get()) != b"quit":
            pub.put(data)
        sub.undeclare()


def round_trips(session, n: int, idle: float) -> float:
    """Median round trip (s) of a 400-byte sample, with `idle` seconds of quiet before each one."""
    inbox: queue.Queue[float] = queue.Queue()
    sub = session.declare_subscriber("bench/echo/out", lambda s: inbox.put(time.perf_counter()))
    pub = session.declare_publisher("bench/echo/in", express=True)
    try:
        deadline = time.monotonic() + 10
        while True:  # until the echo's subscription has reached us through the router
            pub.put(b"warm-up")
            try:
                inbox.get(timeout=0.2)
                break
            except queue.Empty:
                if time.monotonic() > deadline:
                    raise RuntimeError("the echo process never answered") from None
        while not inbox.empty():  # late answers to the other warm-ups
            inbox.get_nowait()
        time.sleep(0.2)  # ... and any still on the way
        while not inbox.empty():
            inbox.get_nowait()
        rtts = []
        for _ in range(n):
            if idle:
                time.sleep(idle)  # the quiet a physics step leaves on the wire
            t0 = time.perf_counter()
            pub.put(b"x" * 400)
            rtts.append(inbox.get(timeout=10) - t0)
        return float(np.median(rtts))
    finally:
        pub.put(b"quit")
        sub.undeclare()
        pub.undeclare()


if __name__ == "__main__":
    serve(sys.argv[1])
