"""The wire contract of sarl: message models (`messages`), key expressions (`keys`), codec (`codec`)."""

from schemas.codec import CodecError, decode, encode

__all__ = ["CodecError", "decode", "encode"]
