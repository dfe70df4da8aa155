"""Queries between services: the one way to ask (`query`), to answer (`reply_ok`) and to refuse
(`reply_error`).

A refusal is a zenoh error reply whose payload is an `ErrorReply` map `{"code": ..., "text": ...}`
(schemas/messages.py), so that a client in any language decides on the code and never on the words.
`query` turns every way a query can fail into one `QueryError` carrying a code:

| what happened                                   | `QueryError.code`          |
|-------------------------------------------------|----------------------------|
| the server refused with an ErrorReply           | its code                   |
| nobody serves the key                           | `unavailable`              |
| zenoh's own timeout (a plain "Timeout" reply)   | `unavailable`              |
| an ErrorReply with a code outside the set       | that code, named in the text |
| an error reply that is no ErrorReply at all     | `""`, the payload in the text |
| a reply that does not decode as the reply type  | `invalid`                  |

`QueryError.transient` says whether asking again may succeed (`busy`, `unavailable`); `ask_again` is the
one loop that does (the agent's task selection and reset).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

import zenoh

from schemas.codec import CodecError, decode, decode_map, encode
from schemas.errors import SarlError
from schemas.messages import ERROR_CODES, ErrorCode, ErrorReply, Message

M = TypeVar("M", bound=Message)

#: The codes worth asking again for, after a pause.
TRANSIENT_CODES = frozenset({"busy", "unavailable"})
#: The words of a query nobody answered (a forwarding service keeps them in its own reply's text).
NO_ANSWER = "no service answered (is it running?)"
#: The payload of the error reply zenoh itself gives a query whose timeout passed.
ZENOH_TIMEOUT = b"Timeout"


class QueryError(SarlError, RuntimeError):
    """A query that did not get its reply: `code` says why (an ErrorCode, an unknown code as sent, or ""
    for an error reply that was no ErrorReply), `text` says it for people, `key` is what was asked."""

    def __init__(self, key: str, code: str, text: str):
        super().__init__(f"{key}: {text}" if not code else f"{key}: {code}: {text}")
        self.key, self.code, self.text = key, code, text

    @property
    def transient(self) -> bool:
        """True if asking again later may succeed: the server was busy, or nobody answered."""
        return self.code in TRANSIENT_CODES


def error_from_payload(key: str, payload: bytes, timeout: float) -> QueryError:
    """The QueryError an error reply's payload stands for (the table in the module docstring)."""
    if payload == ZENOH_TIMEOUT:
        return QueryError(key, "unavailable", f"no answer within {timeout:g} s (timed out)")
    try:
        reply = decode(ErrorReply, payload)
    except CodecError as exc:
        try:
            code = decode_map(payload, "ErrorReply").get("code")
        except CodecError:
            code = None
        if isinstance(code, str) and code not in ERROR_CODES:
            return QueryError(key, code, f"unknown error code {code!r} (known: {', '.join(ERROR_CODES)})")
        return QueryError(key, "", f"an error reply that is not an ErrorReply ({exc}): {payload[:200]!r}")
    return QueryError(key, reply.code, reply.text)


def query(session: zenoh.Session, key: str, request: Message | None, reply_type: type[M], timeout: float = 5.0) -> M:
    """Send `request` to the queryable on `key` and return the first reply decoded as `reply_type`.
    Raises QueryError (module docstring)."""
    replies = session.get(key, payload=None if request is None else encode(request), timeout=timeout)
    for reply in replies:
        if reply.ok is not None:
            try:
                return decode(reply_type, reply.ok.payload.to_bytes())
            except CodecError as exc:
                raise QueryError(key, "invalid", f"malformed reply: {exc}") from exc
        raise error_from_payload(key, reply.err.payload.to_bytes(), timeout)
    raise QueryError(key, "unavailable", NO_ANSWER)


def reply_error(q: zenoh.Query, code: ErrorCode, text: str) -> None:
    """Refuse a query with an ErrorReply (`text` cut to the field's 4,096 characters), then finish it."""
    try:
        q.reply_err(encode(ErrorReply(code=code, text=text[:4096])))
    finally:
        q.drop()


def reply_key(q: zenoh.Query, key: str) -> str:
    """The key to answer `q` on: the query's own key when it names one key (a reply must intersect the
    query), else `key`, the one the answer is about."""
    own = str(q.key_expr)
    return own if not any(c in own for c in "*$") else key


def reply_ok(q: zenoh.Query, key: str, message: Message) -> None:
    """Answer a query with a message on `reply_key(q, key)`, then finish it."""
    try:
        q.reply(reply_key(q, key), encode(message))
    finally:
        q.drop()


def forward_code(exc: QueryError) -> ErrorCode:
    """The code a service answers with when a query it made on a client's behalf failed: the same code,
    or `internal` when the one it got is not in the set."""
    return exc.code if exc.code in ERROR_CODES else "internal"  # type: ignore[return-value]


def ask_again(
    call: Callable[[float], M],
    patience: float,
    stopping: Callable[[], bool],
    pause: Callable[[float], object],
    *,
    interval: float = 0.5,
    least: float = 0.1,
    waiting: Callable[[QueryError], bool] | None = None,
    on_retry: Callable[[QueryError], object] | None = None,
) -> M:
    """`call(s_left)` until it answers, for up to `patience` s; `s_left` (never under `least`) is what a
    query may wait. A transient QueryError is asked again after `interval` s (`pause`) while time is left;
    one that `waiting(exc)` accepts (the agent's reset while teleop holds the robot) starts the patience
    again; any other, or one on a stop, is raised. `on_retry(exc)` is told before each pause."""
    deadline = time.monotonic() + patience
    while True:
        left = deadline - time.monotonic()
        try:
            return call(max(left, least))
        except QueryError as exc:
            if waiting is not None and waiting(exc) and not stopping():
                deadline = time.monotonic() + patience
            elif not exc.transient or deadline - time.monotonic() <= least or stopping():
                raise
            if on_retry is not None:
                on_retry(exc)
        pause(interval)
