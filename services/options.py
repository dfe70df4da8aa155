"""A command's options as one typed dataclass: its fields are the flags, their defaults live there once,
and `--help` shows them (the CleanRL way: the config object is the documentation).

    @dataclass(frozen=True)
    class Options:
        robot: str = option("tb0", "the robot's id")
        episodes: int | None = option(None, "episodes per task of the default curriculum")
        sync: bool = option(False, "wait for the learner's receipts before each episode")

    opts = parse_options(Options, argv, prog="sarl agent", description="...")   # python -m services.agent
    add_options(parser, Options); opts = from_namespace(Options, args)          # the sarl command
    to_argv(Options(episodes=5))  -> ["--episodes", "5"]                         # what sarl up starts

A field `name_with_parts` is the flag `--name-with-parts`. Types: str, int, float, Path (each optionally
`| None`), bool (a switch, default False) and list[str] (`repeat=True`: the flag may be given many times).
A dataclass's `__post_init__` may raise ValueError naming the flag: `parse_options` turns it into the
usual one-line usage error (exit status 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from schemas.errors import SarlError

T = TypeVar("T")
#: The default of an option that has none: a positional argument that must be given.
REQUIRED = dataclasses.MISSING
#: The help of every command's --connect, written once.
CONNECT_HELP = "zenoh router endpoint(s), comma-separated (default: SARL_ZENOH_CONNECT, else tcp/127.0.0.1:7447)"


class ConfigError(SarlError, ValueError):
    """A bad configuration or file named on the command line (a curriculum, demonstrations, a learner
    config): `run_command` prints it as one line and exits 1, before anything starts."""


def option(
    default: Any,
    help: str,
    *,
    choices: Sequence[str] | None = None,
    metavar: str | None = None,
    positional: bool = False,
    repeat: bool = False,
    bare: str | None = None,
) -> Any:
    """A dataclass field that is also a command-line option (see the module docstring). `bare`: the value
    of the flag given without one (`--ray` alone means `--ray local`)."""
    meta = {"help": help, "choices": tuple(choices) if choices else None, "metavar": metavar}
    meta |= {"positional": positional, "repeat": repeat, "bare": bare}
    if repeat:
        return dataclasses.field(default_factory=lambda: list(default or ()), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def connect_option() -> Any:
    """The --connect field of a command that reaches a router (`endpoints` splits it)."""
    return option(None, CONNECT_HELP, metavar="ENDPOINTS")


def flag(field: dataclasses.Field) -> str:
    return "--" + field.name.replace("_", "-")


def _base_type(hint: Any) -> Any:
    """int for `int | None`, and so on."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0] if len(args) == 1 else str
    return hint


def _default_of(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return None


def _help(field: dataclasses.Field) -> str:
    text, default = field.metadata["help"], _default_of(field)
    if default not in (None, False, [], ()) and "default" not in text:
        text += f" (default: {default})"
    return text.replace("%", "%%")


def add_options(parser: argparse.ArgumentParser, cls: type) -> None:
    """One argument per field of the dataclass `cls`."""
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        if "help" not in field.metadata:
            continue
        meta, kind = field.metadata, _base_type(hints[field.name])
        kwargs: dict[str, Any] = {"help": _help(field)}
        if kind is bool:
            kwargs["action"] = "store_true"
        else:
            kwargs["type"] = {int: int, float: float, Path: Path}.get(kind, str)
            if meta["choices"]:
                kwargs["choices"] = meta["choices"]
            if meta["metavar"]:
                kwargs["metavar"] = meta["metavar"]
            if meta["repeat"]:
                kwargs["action"] = "append"
            if meta.get("bare") is not None:
                kwargs |= {"nargs": "?", "const": meta["bare"]}
        if meta["positional"]:
            parser.add_argument(field.name, nargs=None if field.default is dataclasses.MISSING else "?", **kwargs)
        else:
            parser.add_argument(flag(field), dest=field.name, default=None if meta["repeat"] else _default_of(field),
                                **kwargs)  # fmt: skip


def from_namespace(cls: type[T], args: argparse.Namespace) -> T:
    """The dataclass from parsed arguments (ValueError from its checks propagates)."""
    values = {}
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not hasattr(args, field.name):
            continue
        value = getattr(args, field.name)
        if field.metadata.get("repeat"):
            value = list(value or ())
        values[field.name] = value
    return cls(**values)


def parse_options(cls: type[T], argv: Sequence[str] | None, prog: str, description: str, epilog: str = "") -> T:
    """Parse `argv` into `cls`; a bad value is argparse's one-line usage error and exit status 2."""
    parser = argparse.ArgumentParser(prog=prog, description=description, epilog=epilog or None)
    add_options(parser, cls)
    args = parser.parse_args(argv)
    try:
        return from_namespace(cls, args)
    except ValueError as exc:
        parser.error(str(exc))


def to_argv(options: Any) -> list[str]:
    """The flags that give `options` to the command that parses its class: only those off their default."""
    out: list[str] = []
    for field in dataclasses.fields(options):
        if "help" not in field.metadata:
            continue
        value = getattr(options, field.name)
        if value == _default_of(field):
            continue
        if field.metadata["positional"]:
            out.append(str(value))
        elif isinstance(value, bool):
            out.append(flag(field))
        elif isinstance(value, list):
            out += [part for item in value for part in (flag(field), str(item))]
        elif value is not None:
            out += [flag(field), str(value)]
    return out


def comma_list(text: str | None) -> tuple[str, ...] | None:
    """`a, b,` as ("a", "b"); None when not given."""
    return tuple(e.strip() for e in text.split(",") if e.strip()) if text else None


def endpoints(text: str | None) -> tuple[str, ...] | None:
    """`--connect a,b` as a tuple of endpoints (None when not given)."""
    return comma_list(text)
