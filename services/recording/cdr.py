"""CDR, the bytes of a ROS 2 message (little-endian XCDR1, as rmw writes it), from the definitions of
`ros2_msgs`: a 4-byte encapsulation header, then each field aligned to its own size counted from after the
header; a string is its length with the NUL, its bytes and the NUL; a sequence its count, then its items;
a fixed array its items alone. `encoder(datatype)` compiles a definition once into a function of the
message's fields (nested dicts, as `ros2_frames` makes them); a test holds its output to mcap-ros2-support's
byte for byte.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from functools import cache

from services.recording.ros2_msgs import FIELDS

HEADER = b"\x00\x01\x00\x00"  # CDR_LE
PRIMITIVES = {  # ROS 2 type: (struct code, size)
    "bool": ("?", 1), "byte": ("B", 1), "char": ("B", 1), "int8": ("b", 1), "uint8": ("B", 1),
    "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4), "uint32": ("I", 4), "int64": ("q", 8),
    "uint64": ("Q", 8), "float32": ("f", 4), "float64": ("d", 8),
}  # fmt: skip
BUILTIN = {"builtin_interfaces/Time": (("sec", "int32"), ("nanosec", "uint32")),
           "builtin_interfaces/Duration": (("sec", "int32"), ("nanosec", "uint32"))}  # fmt: skip

Write = Callable[[bytearray, object], None]


def _align(buf: bytearray, size: int) -> None:
    pad = -(len(buf) - len(HEADER)) % size
    if pad:
        buf += bytes(pad)


def _primitive(kind: str) -> Write:
    code, size = PRIMITIVES[kind]
    pack = struct.Struct("<" + code).pack

    def write(buf: bytearray, value) -> None:
        _align(buf, size)
        buf += pack(value)

    return write


def _string(buf: bytearray, value) -> None:
    data = value.encode()
    _align(buf, 4)
    buf += struct.pack("<I", len(data) + 1) + data + b"\x00"


def _fields(datatype: str) -> list[tuple[str, str]]:
    """(name, type) of a type's fields, constants left out; types in full (package/msg/Type)."""
    if datatype in BUILTIN:
        return list(BUILTIN[datatype])
    out = []
    for line in FIELDS[datatype].splitlines():
        kind, name = line.split()[:2]
        if "=" in name:  # a constant
            continue
        base = kind.split("[")[0]
        if "/" in base and not base.startswith("builtin_interfaces/"):
            package, msg = base.split("/")
            kind = kind.replace(base, f"{package}/msg/{msg}")
        out.append((name, kind))
    return out


def _field(kind: str) -> Write:
    base, _, rest = kind.partition("[")
    one = _string if base == "string" else _primitive(base) if base in PRIMITIVES else _message(base)
    if not rest:
        return one
    count = rest.rstrip("]")
    if base in PRIMITIVES:  # arrays of primitives: packed in one go
        code, size = PRIMITIVES[base]

        def array(buf: bytearray, values) -> None:
            raw = isinstance(values, bytes | bytearray)
            values = values if raw else list(values)
            if not count:
                _align(buf, 4)
                buf += struct.pack("<I", len(values))
            if len(values):
                _align(buf, size)
                buf += values if raw else struct.pack(f"<{len(values)}{code}", *values)

        return array

    def items(buf: bytearray, values) -> None:
        if not count:
            _align(buf, 4)
            buf += struct.pack("<I", len(values))
        for v in values:
            one(buf, v)

    return items


@cache
def _message(datatype: str) -> Write:
    writers = [(name, _field(kind)) for name, kind in _fields(datatype)]

    def write(buf: bytearray, message) -> None:
        for name, w in writers:
            w(buf, message[name])

    return write


@cache
def encoder(datatype: str) -> Callable[[dict], bytes]:
    """The CDR bytes of a `datatype` message given as nested dicts (every field present)."""
    write = _message(datatype)

    def encode(message: dict) -> bytes:
        buf = bytearray(HEADER)
        write(buf, message)
        return bytes(buf)

    return encode
