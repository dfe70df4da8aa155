"""Load and check `schemas/topology.toml`: the services, their commands, dependencies and keys.

A service's keys are names of `schemas.keys.KEY_SPACE` entries; `ServiceSpec.allowed(robot)` turns them
into key expressions (the robot placeholder bound for a per-robot service, and in what it serves its own
service name and instance; every other placeholder a ``*``). `services.runtime.ServiceRuntime` refuses
any entity outside them.
"""

from __future__ import annotations

import re
import sys
import tomllib
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path

from schemas import messages
from schemas.keys import KEYS

TOPOLOGY_PATH = Path(__file__).with_name("topology.toml")
KEY_KINDS = ("publishes", "subscribes", "queryables", "queries")
IDENTITY_SEPARATOR = "."
FRAMING_BYTES = 64 * 1024  # a message's key, encoding and zenoh's headers, beyond its payload
_ROBOT_CHUNK = re.compile(r"[A-Za-z0-9_-]{1,32}")  # what a key chunk allows (schemas/keys.py)


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    command: tuple[str, ...]
    depends_on: tuple[str, ...]
    per_robot: bool
    keys: dict[str, tuple[str, ...]]  # kind -> KEY_SPACE names
    remote_ok: bool = False
    finishes: bool = False
    optional: bool = False  # started only when asked for (`Supervisor(enable=...)`, e.g. `sarl up --ros2`)
    peer_link: bool = False  # takes `--link peer` when the supervisor runs a co-located pair
    watches: tuple[str, ...] = ()  # services whose liveliness tokens it follows ("*": all of them)
    per_robot_peers: tuple[str, ...] = ()  # the topology's per-robot services (set by load_topology)

    def argv(self, robot: str) -> list[str]:
        return [part.replace("{python}", sys.executable).replace("{robot}", robot) for part in self.command]

    def identity(self, robot: str | None = None) -> str:
        """Its user name under the secure profile: `<name>.<robot>` for a per-robot service or client (one
        identity per robot; '.' is never in a robot id), the bare name for a fleet-wide one."""
        if self.per_robot:
            if robot is None or not _ROBOT_CHUNK.fullmatch(robot):
                raise ValueError(f"{self.name} is per robot: its identity needs a robot id, got {robot!r}")
            return f"{self.name}{IDENTITY_SEPARATOR}{robot}"
        return self.name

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
        out["watches"] = tuple(self._watched(w, robot) for w in self.watches)
        return out

    def max_receive_bytes(self) -> int:
        """The largest payload this service or client may be sent, bytes: the biggest `max_bytes` among the
        messages it subscribes to, serves or is answered with, plus room for zenoh's framing. Its session
        drops a bigger message before buffering it whole (`transport/link/rx/max_message_size`)."""
        received = [KEYS[n].request for n in self.keys["subscribes"] + self.keys["queryables"]]
        received += [KEYS[n].reply for n in self.keys["queries"]] + ["ErrorReply"]
        models = [getattr(messages, name) for name in received if name]
        return max(model.max_bytes for model in models) + FRAMING_BYTES

    def _watched(self, service: str, robot: str | None) -> str:
        """The liveliness tokens of `service` it follows: of its own robot only, when both are per robot."""
        per_robot = self.per_robot and robot is not None and service in self.per_robot_peers
        return KEYS["alive"].selector(service=service, **({"instance": robot} if per_robot else {}))


@dataclass(frozen=True)
class Topology:
    router_listen: tuple[str, ...]
    services: dict[str, ServiceSpec]
    clients: dict[str, ServiceSpec]
    robots: tuple[str, ...] = ("tb0",)  # [fleet] robots: the default of `sarl up` and `sarl certs`
    robot_pattern: str = _ROBOT_CHUNK.pattern  # [fleet] robot_pattern: every robot id matches it whole

    def check_robots(self, robots: tuple[str, ...] | list[str]) -> tuple[str, ...]:
        """The robot ids, checked against the pattern (and the key chunk rule); ValueError naming the first
        that is not one, or an empty or repeated list."""
        if not robots:
            raise ValueError("no robot ids given")
        for robot in robots:
            if not (_ROBOT_CHUNK.fullmatch(robot) and re.fullmatch(self.robot_pattern, robot)):
                raise ValueError(
                    f"robot id {robot!r} does not match the topology's robot_pattern {self.robot_pattern!r}"
                )
        if len(set(robots)) != len(robots):
            raise ValueError(f"robot ids repeat: {', '.join(robots)}")
        return tuple(robots)

    def identities(self, robots: tuple[str, ...] | None = None) -> list[str]:
        """Every identity of the secure profile for a fleet of `robots` (default: the topology's): each
        fleet-wide service and client once, each per-robot one once per robot; services first."""
        fleet = self.check_robots(tuple(self.robots if robots is None else robots))
        out: list[str] = []
        for spec in [*self.services.values(), *self.clients.values()]:
            out += [spec.identity(r) for r in fleet] if spec.per_robot else [spec.identity()]
        return out

    def identity_owner(self, identity: str) -> tuple[ServiceSpec, str | None] | None:
        """(the spec, its robot or None) an identity name stands for; None when it names nothing here."""
        name, sep, robot = identity.partition(IDENTITY_SEPARATOR)
        try:
            spec = self.spec(name)
        except KeyError:
            return None
        if spec.per_robot != bool(sep) or (sep and not _ROBOT_CHUNK.fullmatch(robot)):
            return None
        return spec, (robot if sep else None)

    def spec(self, name: str) -> ServiceSpec:
        """A service's or a client's spec; KeyError naming the known ones."""
        found = self.services.get(name) or self.clients.get(name)
        if found is None:
            known = ", ".join([*self.services, *self.clients])
            raise KeyError(f"{name!r} is not in the topology ({known})")
        return found

    def max_receive_bytes(self) -> int:
        """The largest message any service or client may be sent: the router's receive limit."""
        return max(spec.max_receive_bytes() for spec in [*self.services.values(), *self.clients.values()])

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
        optional=bool(raw.get("optional", False)),
        peer_link=bool(raw.get("peer_link", False)),
        watches=tuple(watches),
    )


def _fleet(path: Path, raw: dict) -> tuple[tuple[str, ...], str]:
    """[fleet]: (robots, robot_pattern), checked; ValueError naming the field."""
    pattern = raw.get("robot_pattern", _ROBOT_CHUNK.pattern)
    try:
        re.compile(pattern)
    except (re.error, TypeError) as exc:
        raise ValueError(f"{path}: fleet.robot_pattern {pattern!r} is not a regular expression: {exc}") from None
    robots = raw.get("robots", ["tb0"])
    if not isinstance(robots, list) or not all(isinstance(r, str) for r in robots):
        raise ValueError(f"{path}: fleet.robots must be a list of robot ids")
    try:
        Topology((), {}, {}, robot_pattern=pattern).check_robots(robots)
    except ValueError as exc:
        raise ValueError(f"{path}: fleet.robots: {exc}") from None
    return tuple(robots), pattern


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
    per_robot = tuple(n for n, s in services.items() if s.per_robot)
    services = {n: replace(s, per_robot_peers=per_robot) for n, s in services.items()}
    clients = {n: replace(s, per_robot_peers=per_robot) for n, s in clients.items()}
    topo = Topology(listen, services, clients, *_fleet(path, raw.get("fleet", {})))
    topo.start_order()
    return topo


@cache
def default_topology() -> Topology:
    """`schemas/topology.toml`, loaded once per process."""
    return load_topology()
