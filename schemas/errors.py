"""The root of every error sarl raises on purpose: `except SarlError` catches what sarl refuses or gives up
on (a bad message, config, file, request; a service that does not answer; a run that cannot go on) and
nothing else. Each error also keeps the builtin type it has always been (a bad value is still a
`ValueError`), so code that catches that goes on working.

The one exception outside the tree is `services.process_guard.TwinError`, a `SystemExit`: a twin of a live
service must end its process, and no handler of sarl's errors may swallow it.
"""

from __future__ import annotations


class SarlError(Exception):
    """An error sarl raises on purpose; its message names what is wrong."""
