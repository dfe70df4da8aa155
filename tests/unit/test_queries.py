"""Typed error replies without a network: every way a query can fail becomes one QueryError with a code."""

from __future__ import annotations

import msgpack
import pytest

from schemas.codec import CodecError, decode, decode_map, encode
from schemas.messages import ERROR_CODES, ErrorReply
from services.queries import NO_ANSWER, TRANSIENT_CODES, ZENOH_TIMEOUT, QueryError, error_from_payload, forward_code


@pytest.mark.parametrize("code", ERROR_CODES)
def test_each_code_round_trips_and_only_busy_and_unavailable_are_worth_asking_again(code):
    exc = error_from_payload("sarl/k", encode(ErrorReply(code=code, text="why")), 5.0)
    assert (exc.key, exc.code, exc.text) == ("sarl/k", code, "why")
    assert str(exc) == f"sarl/k: {code}: why"
    assert exc.transient == (code in ("busy", "unavailable"))
    assert forward_code(exc) == code


def test_the_wire_form_is_a_plain_msgpack_map_any_client_reads():
    raw = msgpack.unpackb(encode(ErrorReply(code="teleop_holds", text="teleop holds the robot")))
    assert raw == {"code": "teleop_holds", "text": "teleop holds the robot"}
    assert decode(ErrorReply, msgpack.packb({"code": "refused"})) == ErrorReply(code="refused", text="")


def test_zenohs_own_timeout_is_unavailable_and_says_how_long():
    exc = error_from_payload("sarl/world/task", ZENOH_TIMEOUT, 2.5)
    assert exc.code == "unavailable" and exc.transient
    assert "no answer within 2.5 s (timed out)" in str(exc)


def test_an_unknown_code_is_a_clear_error_naming_it_and_not_retried():
    exc = error_from_payload("sarl/k", msgpack.packb({"code": "overheated", "text": "too hot"}), 5.0)
    assert exc.code == "overheated" and not exc.transient
    assert "unknown error code 'overheated'" in str(exc) and "busy" in str(exc)
    assert forward_code(exc) == "internal"  # a forwarding service answers only with codes of the set


@pytest.mark.parametrize("payload", [b"teleop holds the robot", b"\x93\x01\x02\x03", msgpack.packb({"text": "x"})])
def test_an_error_reply_that_is_no_error_reply_says_so_with_the_payload(payload):
    exc = error_from_payload("sarl/k", payload, 5.0)
    assert exc.code == "" and not exc.transient
    assert "not an ErrorReply" in str(exc) and repr(payload[:10])[2:-1] in str(exc)


def test_the_text_is_bounded_and_the_code_closed():
    with pytest.raises(ValueError, match="code"):
        ErrorReply(code="maybe", text="")
    with pytest.raises(ValueError, match="4096"):
        ErrorReply(code="busy", text="x" * 4097)
    assert set(ERROR_CODES) >= TRANSIENT_CODES
    assert "is it running" in NO_ANSWER


def test_decode_map_reads_a_map_and_refuses_anything_else():
    assert decode_map(msgpack.packb({"code": "x", "n": 1})) == {"code": "x", "n": 1}
    with pytest.raises(CodecError, match="expected a msgpack map"):
        decode_map(msgpack.packb([1, 2]))
    with pytest.raises(CodecError, match="not valid msgpack"):
        decode_map(b"\xc1")


def test_query_error_without_a_code_reads_as_its_text():
    assert str(QueryError("sarl/k", "", "something")) == "sarl/k: something"
