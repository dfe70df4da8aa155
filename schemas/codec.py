"""The one codec of the wire contract: pydantic model <-> msgpack bytes.

A message is a msgpack map keyed by the model's field names. Nested models are nested maps, tuples
are arrays, and a numpy array is the map ``{"__ndarray__": true, "dtype": "<f8", "shape": [...],
"data": <bytes>}`` with little-endian C-order data, so a client in any language can speak it.

`decode` raises `CodecError` (a `ValueError`) and nothing else, whatever the input: random bytes,
truncated msgpack, a non-map, wrong field types (validated strictly: no str->float coercion),
NaN/inf, unknown fields, oversized arrays or payloads. The message names the model and the field.
"""

from __future__ import annotations

from typing import Any, TypeVar

import msgpack
import numpy as np
import pydantic

from schemas.arrays import DEFAULT_MAX_ELEMENTS
from schemas.errors import SarlError
from schemas.messages import Message

#: Largest payload `decode` accepts, bytes.
MAX_MESSAGE_BYTES = 64 * 1024 * 1024

_ARRAY_TAG = "__ndarray__"
_WIRE_DTYPES = {"<f8", "<f4", "<i8", "<i4", "|i1", "|u1", "|b1"}

M = TypeVar("M", bound=Message)


class CodecError(SarlError, ValueError):
    """A payload could not be encoded or decoded into the requested message type."""


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        if arr.dtype.byteorder == ">":
            arr = arr.astype(arr.dtype.newbyteorder("<"))
        return {_ARRAY_TAG: True, "dtype": arr.dtype.str, "shape": list(arr.shape), "data": arr.tobytes()}
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _unpack_hook(obj: dict) -> Any:
    if obj.get(_ARRAY_TAG) is not True:
        return obj
    if set(obj) != {_ARRAY_TAG, "dtype", "shape", "data"}:
        raise CodecError(f"array map needs exactly dtype, shape, data; got {sorted(obj)}")
    dtype, shape, data = obj["dtype"], obj["shape"], obj["data"]
    if dtype not in _WIRE_DTYPES:
        raise CodecError(f"array dtype {dtype!r} not supported (one of {sorted(_WIRE_DTYPES)})")
    if not isinstance(shape, list | tuple) or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise CodecError(f"array shape must be a list of non-negative integers, got {shape!r}")
    if len(shape) > 8:
        raise CodecError(f"array has {len(shape)} dimensions, at most 8 allowed")
    size = int(np.prod(shape, dtype=np.int64)) if shape else 1
    if size > DEFAULT_MAX_ELEMENTS:
        raise CodecError(f"array of shape {list(shape)} exceeds the limit of {DEFAULT_MAX_ELEMENTS} elements")
    if not isinstance(data, bytes) or len(data) != size * np.dtype(dtype).itemsize:
        raise CodecError(f"array data length does not match dtype {dtype} and shape {list(shape)}")
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def encode(model: Message) -> bytes:
    """Serialize a message to msgpack bytes."""
    if not isinstance(model, Message):
        raise CodecError(f"encode expects a schemas message, got {type(model).__name__}")
    try:
        return msgpack.packb(model.model_dump(mode="python"), default=_pack_default, use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as exc:
        raise CodecError(f"cannot encode {type(model).__name__}: {exc}") from exc


def _describe(exc: pydantic.ValidationError) -> str:
    parts = []
    for err in exc.errors()[:5]:
        loc = ".".join(str(p) for p in err["loc"]) or "<message>"
        parts.append(f"{loc}: {err['msg']}")
    more = exc.error_count() - len(parts)
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def _unpack(data: Any, label: str) -> Any:
    """bytes -> Python objects (arrays restored); any msgpack failure becomes a CodecError."""
    if hasattr(data, "to_bytes"):  # zenoh.ZBytes
        data = data.to_bytes()
    if not isinstance(data, bytes | bytearray | memoryview):
        raise CodecError(f"{label}: payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise CodecError(f"{label}: payload of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
    try:
        # arrays as tuples: every sequence field of the contract is a tuple, which strict validation wants
        return msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, use_list=False, object_hook=_unpack_hook)
    except CodecError as exc:
        raise CodecError(f"{label}: {exc}") from None
    except Exception as exc:  # msgpack raises many types (ExtraData, ValueError, TypeError, ...)
        raise CodecError(f"{label}: not valid msgpack ({type(exc).__name__}: {exc})") from None


def _kind(obj: Any) -> str:
    """What a msgpack value is, in msgpack's words where they differ from Python's."""
    return "array" if isinstance(obj, tuple) else type(obj).__name__


def _validate(model_type: type[M], obj: Any, where: str = "") -> M:
    if not isinstance(obj, dict):
        raise CodecError(f"{model_type.__name__}{where}: expected a msgpack map, got {_kind(obj)}")
    try:
        return model_type.model_validate(obj, strict=True)
    except pydantic.ValidationError as exc:
        raise CodecError(f"invalid {model_type.__name__}{where}: {_describe(exc)}") from None
    except (TypeError, ValueError, RecursionError) as exc:
        raise CodecError(f"invalid {model_type.__name__}{where}: {exc}") from None


def decode(model_type: type[M], data: bytes | bytearray | memoryview | Any) -> M:
    """Parse msgpack bytes into `model_type`, validating strictly. Raises CodecError on any problem,
    first of all a payload over `model_type.max_bytes` (not parsed at all). `data` may also be a zenoh
    payload (anything with `len` and `to_bytes()`): it is copied out only once it is within the limit, so
    a flood of oversized payloads costs no copies."""
    if len(data) > model_type.max_bytes:
        raise CodecError(
            f"{model_type.__name__}: payload of {len(data)} bytes is over its limit of {model_type.max_bytes}"
        )
    if not isinstance(data, bytes | bytearray | memoryview):
        data = data.to_bytes()
    return _validate(model_type, _unpack(data, model_type.__name__))


def decode_map(data: bytes, label: str = "payload") -> dict:
    """The raw msgpack map in `data`, unvalidated (arrays restored): for reading one field of a message
    that may not validate, such as an error reply's unknown code. Raises CodecError if it is not a map."""
    obj = _unpack(data, label)
    if not isinstance(obj, dict):
        raise CodecError(f"{label}: expected a msgpack map, got {_kind(obj)}")
    return obj


def encode_many(models: list[Message]) -> bytes:
    """Serialize a list of messages as one msgpack array of maps (used for demonstration files)."""
    for m in models:
        if not isinstance(m, Message):
            raise CodecError(f"encode_many expects schemas messages, got {type(m).__name__}")
    try:
        return msgpack.packb([m.model_dump(mode="python") for m in models], default=_pack_default, use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as exc:
        raise CodecError(f"cannot encode messages: {exc}") from exc


def decode_many(model_type: type[M], data: bytes) -> list[M]:
    """Parse a msgpack array of maps into `model_type` messages. Raises CodecError on any problem."""
    items = _unpack(data, f"{model_type.__name__} list")
    if not isinstance(items, tuple):
        raise CodecError(f"{model_type.__name__} list: expected a msgpack array, got {_kind(items)}")
    return [_validate(model_type, obj, f" at item {i}") for i, obj in enumerate(items)]
