"""Load and check `deploy/topology.toml`: the services, their commands, dependencies and keys."""

from __future__ import annotations

import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

TOPOLOGY_PATH = Path(__file__).with_name("topology.toml")
KEY_KINDS = ("publishes", "subscribes", "queryables", "queries")


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    command: tuple[str, ...]
    depends_on: tuple[str, ...]
    per_robot: bool
    keys: dict[str, tuple[str, ...]]
    remote_ok: bool = False
    finishes: bool = False

    def argv(self, robot: str) -> list[str]:
        return [part.replace("{python}", sys.executable).replace("{robot}", robot) for part in self.command]

    def keys_for(self, robot: str) -> dict[str, set[str]]:
        return {kind: {k.replace("{robot}", robot) for k in self.keys[kind]} for kind in KEY_KINDS}


@dataclass(frozen=True)
class Topology:
    router_listen: tuple[str, ...]
    services: dict[str, ServiceSpec]
    clients: dict[str, ServiceSpec]

    def start_order(self) -> list[str]:
        """Services with their dependencies first (a topological order); raises on a cycle."""
        order: list[str] = []
        visiting: set[str] = set()

        def visit(name: str) -> None:
            if name in order:
                return
            if name in visiting:
                raise ValueError(f"dependency cycle through {name!r}")
            visiting.add(name)
            for dep in self.services[name].depends_on:
                visit(dep)
            visiting.discard(name)
            order.append(name)

        for name in self.services:
            visit(name)
        return order


def _spec(name: str, raw: dict, client: bool) -> ServiceSpec:
    try:
        keys = {kind: tuple(raw.get(kind, ())) for kind in KEY_KINDS}
        return ServiceSpec(
            name=name,
            command=tuple(raw.get("command", ())) if not client else (),
            depends_on=tuple(raw.get("depends_on", ())),
            per_robot=bool(raw.get("per_robot", False)),
            keys=keys,
            remote_ok=bool(raw.get("remote_ok", False)),
            finishes=bool(raw.get("finishes", False)),
        )
    except TypeError as exc:
        raise ValueError(f"topology: service {name!r} is malformed: {exc}") from exc


def load_topology(path: Path = TOPOLOGY_PATH) -> Topology:
    """Parse and validate; a bad file fails fast naming the field."""
    try:
        raw = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{path}: {exc}") from exc
    services = {n: _spec(n, s, False) for n, s in raw.get("services", {}).items()}
    clients = {n: _spec(n, s, True) for n, s in raw.get("clients", {}).items()}
    for s in services.values():
        if not s.command:
            raise ValueError(f"{path}: services.{s.name}.command is empty")
        for dep in s.depends_on:
            if dep not in services:
                raise ValueError(f"{path}: services.{s.name}.depends_on names unknown service {dep!r}")
    listen = tuple(raw.get("router", {}).get("listen", ()))
    if not listen:
        raise ValueError(f"{path}: router.listen is empty")
    topo = Topology(listen, services, clients)
    topo.start_order()
    return topo
