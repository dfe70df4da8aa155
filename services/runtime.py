"""What every service process shares: signals, one session, a liveliness token, decode-or-drop.

Usage, in a service's `main`:

    with ServiceRuntime("environment", robot, session_config) as rt:
        ... declare subscribers whose callbacks only decode and enqueue ...
        while not rt.stopping: do work from the queue

SIGINT and SIGTERM set the stop event; leaving the block undeclares everything and closes the session
(an unclosed session with Python callbacks hangs the interpreter at exit, notes/zenoh.md §1.9).
A malformed message is logged, counted in `rt.dropped` and dropped; the service keeps serving.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import signal
import threading
from typing import TypeVar

import zenoh

from schemas import keys
from schemas.codec import CodecError, decode
from schemas.messages import Message
from services.session import SessionConfig, open_session

M = TypeVar("M", bound=Message)


def setup_logging(level: int = logging.INFO) -> None:
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)-7s %(name)s: %(message)s", force=True)


class ServiceRuntime:
    def __init__(
        self, service: str, instance: str = "0", session: SessionConfig | None = None, handle_signals: bool = True
    ):
        self.service, self.instance = service, instance
        self.session_config = session or SessionConfig.from_env()
        self.log = logging.getLogger(f"sarl.{service}")
        self.stop_event = threading.Event()
        self.dropped: collections.Counter[str] = collections.Counter()
        self.session: zenoh.Session | None = None
        self._token = None
        self._declared: list = []
        self._handle_signals = handle_signals and threading.current_thread() is threading.main_thread()

    # ------------------------------------------------------------------------------- lifecycle

    def __enter__(self) -> ServiceRuntime:
        if self._handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._on_signal)
        self.session = open_session(self.session_config)
        return self

    def announce(self) -> None:
        """Declare the liveliness token: the supervisor starts dependants once it sees it."""
        assert self.session is not None
        self._token = self.session.liveliness().declare_token(keys.alive(self.service, self.instance))
        self.log.info("ready (%s)", keys.alive(self.service, self.instance))

    def __exit__(self, *exc) -> None:
        self.stop_event.set()
        for entity in [*reversed(self._declared), self._token]:
            if entity is not None:
                with contextlib.suppress(Exception):  # already gone with the session
                    entity.undeclare()
        if self.session is not None:
            self.session.close()
            self.session = None
        if self.dropped:
            self.log.info("dropped messages: %s", dict(self.dropped))

    def _on_signal(self, signum, _frame) -> None:
        self.log.info("got signal %d, stopping", signum)
        self.stop_event.set()

    @property
    def stopping(self) -> bool:
        return self.stop_event.is_set()

    def stop(self) -> None:
        self.stop_event.set()

    # ---------------------------------------------------------------------------- declarations

    def subscribe(self, key: str, callback, **kwargs):
        assert self.session is not None
        sub = self.session.declare_subscriber(key, callback, **kwargs)
        self._declared.append(sub)
        return sub

    def queryable(self, key: str, callback, **kwargs):
        assert self.session is not None
        q = self.session.declare_queryable(key, callback, **kwargs)
        self._declared.append(q)
        return q

    def publisher(self, key: str, **kwargs):
        assert self.session is not None
        pub = self.session.declare_publisher(key, **kwargs)
        self._declared.append(pub)
        return pub

    # -------------------------------------------------------------------------------- decoding

    def decode_or_drop(self, model: type[M], payload, where: str) -> M | None:
        """Decode a payload; on failure log it, count it under `where` and return None."""
        try:
            return decode(model, payload)
        except CodecError as exc:
            self._count(where, exc)
            return None

    def decode_query(self, q: zenoh.Query, model: type[M], where: str) -> M | None:
        """Decode a query's payload; a malformed one is counted and answered with the reason, and None returned."""
        try:
            return decode(model, q.payload.to_bytes() if q.payload is not None else b"")
        except CodecError as exc:
            self._count(where, exc)
            reply_error(q, f"malformed {model.__name__}: {exc}")
            return None

    def _count(self, where: str, exc: Exception) -> None:
        self.dropped[where] += 1
        self.log.warning("dropped malformed message on %s (%d so far): %s", where, self.dropped[where], exc)


class QueryError(RuntimeError):
    """A query got no reply, timed out, or was answered with an error."""


def query(session: zenoh.Session, key: str, request: Message | None, reply_type: type[M], timeout: float = 5.0) -> M:
    """Send `request` to the queryable on `key`, return the first reply decoded as `reply_type`.

    Raises QueryError: nobody serves the key, the timeout passed, or the server replied with an error
    (its text is in the message).
    """
    from schemas.codec import encode

    replies = session.get(key, payload=None if request is None else encode(request), timeout=timeout)
    for reply in replies:
        if reply.ok is not None:
            try:
                return decode(reply_type, reply.ok.payload.to_bytes())
            except CodecError as exc:
                raise QueryError(f"{key}: malformed reply: {exc}") from exc
        text = reply.err.payload.to_bytes().decode(errors="replace")
        raise QueryError(f"{key}: {text}")
    raise QueryError(f"{key}: no service answered (is it running?)")


def reply_error(q: zenoh.Query, message: str) -> None:
    """Answer a query with an error text, then finish it."""
    try:
        q.reply_err(message.encode())
    finally:
        q.drop()


def reply_ok(q: zenoh.Query, key: str, message: Message) -> None:
    from schemas.codec import encode

    try:
        q.reply(key, encode(message))
    finally:
        q.drop()
