"""One error root: every exception class sarl defines derives from `schemas.errors.SarlError` (and keeps its
builtin type), but the one that must end a process (`TwinError`, a SystemExit)."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

from schemas.errors import SarlError

PACKAGES = ("schemas", "services", "deploy", "sarl")
OUTSIDE = {"services.process_guard.TwinError"}  # a SystemExit: no handler of sarl's errors may swallow it


def _defined_exceptions() -> dict[str, type]:
    found = {}
    for package in PACKAGES:
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            if info.name.endswith(".__main__"):  # (running one starts a service)
                continue
            module = importlib.import_module(info.name)
            for name, value in vars(module).items():
                if inspect.isclass(value) and issubclass(value, BaseException) and value.__module__ == info.name:
                    found[f"{info.name}.{name}"] = value
    return found


def test_every_error_sarl_defines_has_one_root():
    found = _defined_exceptions()
    outside = {name for name, cls in found.items() if not issubclass(cls, SarlError)}
    assert outside == OUTSIDE, outside - OUTSIDE
    assert len(found) >= 27
    from services.learner.core import TrajectoryRefused
    from services.queries import QueryError

    assert issubclass(TrajectoryRefused, ValueError) and issubclass(QueryError, RuntimeError)  # builtin types kept
