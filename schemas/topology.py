"""Load and check `deploy/topology.toml`: the services, their commands, dependencies and keys.

A service's keys are names of `schemas.keys.KEY_SPACE` entries; `ServiceSpec.allowed(robot)` turns them
into key expressions (the robot placeholder bound for a per-robot service, and in what it serves its own
service name and instance; every other placeholder a ``*``). `services.runtime.ServiceRuntime` refuses
any entity outside them.
"""

from __future__ import annotations

import sys
import tomllib
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from schemas.keys import KEYS

TOPOLOGY_PATH = Path(__file__).with_name("topology.toml")
KEY_KINDS = ("publishes", "subscribes", "queryables", "queries")


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    command: tuple[str, ...]
    depends_on: tuple[str, ...]
    per_robot: bool
    keys: dict[str, tuple[str, ...]]  # kind -> KEY_SPACE names
    remote_ok: bool = False
    finishes: bool = False
    peer_link: bool = False  # takes `--link peer` when the supervisor runs a co-located pair
    watches: tuple[str, ...] = ()  # services whose liveliness tokens it follows ("*": all of them)

    def argv(self, robot: str) -> list[str]:
        return [part.replace("{python}", sys.executable).replace("{robot}", robot) for part in self.command]

    def allowed(self, robot: str | None = None) -> dict[str, tuple[str, ...]]:
        """kind -> key expressions this service may use (robot bound only for a per-robot service)."""
        bind = {"robot": robot} if self.per_robot and robot is not None else {}
        # what a service serves about itself (its status) is bound to its own name and instance
        own = {**bind, "service": self.name, "instance": robot if robot is not None else "0"}
        out = {}
        for kind, names in self.keys.items():
            b = own if kind == "queryables" else bind
            out[kind] = tuple(
                KEYS[n].selector(**{k: v for k, v in b.items() if k in KEYS[n].placeholders}) for n in names
            )
        out["watches"] = tuple(KEYS["alive"].selector(service=w) for w in self.watches)
        return out


@dataclass(frozen=True)
class Topology:
    router_listen: tuple[str, ...]
    services: dict[str, ServiceSpec]
    clients: dict[str, ServiceSpec]

    def spec(self, name: str) -> ServiceSpec:
        """A service's or a client's spec; KeyError naming the known ones."""
        found = self.services.get(name) or self.clients.get(name)
        if found is None:
            known = ", ".join([*self.services, *self.clients])
            raise KeyError(f"{name!r} is not in the topology ({known})")
        return found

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


def _spec(path: Path, section: str, name: str, raw: dict, client: bool) -> ServiceSpec:
    keys = {}
    for kind in KEY_KINDS:
        names = raw.get(kind, [])
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise ValueError(f"{path}: {section}.{name}.{kind} must be a list of key names")
        unknown = [n for n in names if n not in KEYS]
        if unknown:
            raise ValueError(f"{path}: {section}.{name}.{kind} names unknown keys {unknown} (see schemas/keys.py)")
        keys[kind] = tuple(names)
    watches = raw.get("watches", [])
    if not isinstance(watches, list) or not all(isinstance(w, str) for w in watches):
        raise ValueError(f"{path}: {section}.{name}.watches must be a list of service names")
    command = raw.get("command", [])
    if not client and (not isinstance(command, list) or not command):
        raise ValueError(f"{path}: {section}.{name}.command must be a non-empty list")
    return ServiceSpec(
        name=name,
        command=tuple(command) if not client else (),
        depends_on=tuple(raw.get("depends_on", ())),
        per_robot=bool(raw.get("per_robot", False)),
        keys=keys,
        remote_ok=bool(raw.get("remote_ok", False)),
        finishes=bool(raw.get("finishes", False)),
        peer_link=bool(raw.get("peer_link", False)),
        watches=tuple(watches),
    )


def load_topology(path: Path = TOPOLOGY_PATH) -> Topology:
    """Parse and validate; a bad file fails fast naming the field."""
    try:
        raw = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{path}: {exc}") from exc
    services = {n: _spec(path, "services", n, s, False) for n, s in raw.get("services", {}).items()}
    clients = {n: _spec(path, "clients", n, s, True) for n, s in raw.get("clients", {}).items()}
    for s in services.values():
        for dep in s.depends_on:
            if dep not in services:
                raise ValueError(f"{path}: services.{s.name}.depends_on names unknown service {dep!r}")
    for section, specs in (("services", services), ("clients", clients)):
        for s in specs.values():
            unknown = [w for w in s.watches if w != "*" and w not in services]
            if unknown:
                raise ValueError(f"{path}: {section}.{s.name}.watches names unknown services {unknown}")
    listen = tuple(raw.get("router", {}).get("listen", ()))
    if not listen:
        raise ValueError(f"{path}: router.listen is empty")
    topo = Topology(listen, services, clients)
    topo.start_order()
    return topo


@cache
def default_topology() -> Topology:
    """`deploy/topology.toml`, loaded once per process."""
    return load_topology()
