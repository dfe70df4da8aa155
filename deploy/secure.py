"""The secure profile (`sarl up --secure`, docs/security.md): TLS, one identity per service (and per robot
for the per-robot ones), and an access control that lets each identity do only what `schemas/topology.toml`
gives it, on its own robot's keys.

- The router listens on `tls/` endpoints only, with the certificate `sarl certs` made, and checks every
  session's user and password against `users.txt` (zenoh's usrpwd authentication). With client
  certificates (`sarl certs --mtls`) it also requires one signed by the deployment's CA, whose common
  name is the session's user name.
- The fleet is the robots whose identities `users.txt` holds (`agent.tb0`, ...).
- Access control is deny-by-default. Each identity (a fleet-wide service or client of the topology, or a
  per-robot one bound to its robot; its zenoh user name) is allowed, on the keys the topology lists for
  it (a per-robot identity: with its robot in them, so `sarl/tb0/...` only): to publish (`put`, `delete`
  in; the matching subscribers' declarations out, without which a publisher drops its puts unsent), to subscribe
  (`declare_subscriber` in, `put`/`delete` out), to serve (`declare_queryable` and `reply` in, `query`
  out), to query (`query` in, `reply` and the queryables' declarations out), its own liveliness token,
  and the tokens it `watches`.
  "in" and "out" are as the router sees them (zenoh's ingress and egress flows).
- The admin space (`@/...`) is off and no rule opens it.

`open_listen_warning` is the open profile's side: what `sarl up` says when it listens beyond loopback.

Pure functions of the topology and the secrets directory, so a unit test reaches them without a network.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from ipaddress import ip_address
from pathlib import Path

from deploy.certs import (
    CA_FILE,
    CLIENT_CERTS_DIR,
    CREDENTIALS_DIR,
    DEFAULT_DAYS,
    ROUTER_CERT,
    ROUTER_KEY,
    USERS_FILE,
    CertsError,
    client_certificate_files,
    make_material,
)
from schemas.errors import SarlError
from schemas.keys import KEYS
from schemas.topology import ServiceSpec, Topology, load_topology

PROFILE_PATH = Path(__file__).with_name("secure") / "profile.toml"


class SecureError(SarlError, ValueError):
    """A secure profile that cannot be used (missing secret, plain endpoint): fails fast, naming it."""


@dataclass(frozen=True)
class SecureProfile:
    """The secrets directory `sarl certs` wrote, checked. listen: the router's tls/ endpoints."""

    secrets: Path
    listen: tuple[str, ...]

    def __post_init__(self) -> None:
        for name in (CA_FILE, ROUTER_CERT, ROUTER_KEY, USERS_FILE):
            if not (self.secrets / name).is_file():
                raise SecureError(
                    f"{self.secrets / name} is missing: make the secrets with `sarl certs {self.secrets}`"
                )
        for name in (ROUTER_KEY, USERS_FILE):
            _private(self.secrets / name)
        plain = [e for e in self.listen if not e.startswith("tls/")]
        if plain or not self.listen:
            raise SecureError(f"the secure profile listens on tls/ endpoints only, got {', '.join(plain) or 'none'}")

    @property
    def ca(self) -> Path:
        return self.secrets / CA_FILE

    @property
    def mtls(self) -> bool:
        """Whether `sarl certs --mtls` made client certificates: the router then requires them."""
        return (self.secrets / CLIENT_CERTS_DIR).is_dir()

    def user_names(self) -> list[str]:
        """The identities `users.txt` holds (its user names; the passwords are not read into anything)."""
        return [line.partition(":")[0] for line in (self.secrets / USERS_FILE).read_text().splitlines() if line]

    def fleet(self, topology: Topology) -> tuple[str, ...]:
        """The robots that have identities here, in the order `sarl certs` wrote them."""
        owners = (topology.identity_owner(u) for u in self.user_names())
        return tuple(dict.fromkeys(owner[1] for owner in owners if owner is not None and owner[1] is not None))

    def check_fleet(self, topology: Topology, robots: tuple[str, ...]) -> None:
        """SecureError naming the first robot of `robots` without every per-robot identity it needs here."""
        made, fleet = set(self.user_names()), self.fleet(topology)
        for robot in robots:
            lacking = [i for i in topology.identities((robot,)) if i not in made]
            if lacking:
                has = f"robots {', '.join(fleet)}" if fleet else "no per-robot identities (made before sarl had them)"
                raise SecureError(
                    f"robot {robot!r} has no identity in {self.secrets} ({', '.join(lacking)} missing; it holds "
                    f"{has}): make the fleet's secrets with `sarl certs NEW_DIR --robots {','.join(robots)}`"
                )

    def credentials(self, identity: str) -> Path:
        path = self.secrets / CREDENTIALS_DIR / identity
        if not path.is_file():
            raise SecureError(f"{path} is missing: {identity!r} has no credentials in {self.secrets}")
        return _private(path)

    def service_env(self, identity: str) -> dict[str, str]:
        """What a service started by the supervisor needs to reach the router as `identity`."""
        env = {"SARL_ZENOH_TLS_CA": str(self.ca), "SARL_ZENOH_CREDENTIALS": str(self.credentials(identity))}
        if self.mtls:
            cert, key = client_certificate_files(self.secrets / CLIENT_CERTS_DIR, identity)
            if not cert.is_file():
                raise SecureError(f"{cert} is missing: {identity!r} has no client certificate in {self.secrets}")
            env.update({"SARL_ZENOH_TLS_CERT": str(cert), "SARL_ZENOH_TLS_KEY": str(_private(key))})
        return env

    def router_settings(self, topology: Topology) -> dict[str, str]:
        """zenoh JSON5 inserts (key path -> value) for the router, its access control for this fleet."""
        settings = {
            "transport/link/tls/listen_certificate": json.dumps(str(self.secrets / ROUTER_CERT)),
            "transport/link/tls/listen_private_key": json.dumps(str(self.secrets / ROUTER_KEY)),
            "transport/auth/usrpwd/dictionary_file": json.dumps(str(self.secrets / USERS_FILE)),
            "adminspace/enabled": "false",
            "access_control": json.dumps(access_control(topology, self.fleet(topology), self.mtls)),
        }
        if self.mtls:  # every client shows a certificate the deployment's CA signed
            settings["transport/link/tls/enable_mtls"] = "true"
            settings["transport/link/tls/root_ca_certificate"] = json.dumps(str(self.ca))
        return settings


def _private(path: Path) -> Path:
    """`path`, if only its owner may read it; SecureError otherwise (as ssh refuses a readable key)."""
    mode = path.stat().st_mode & 0o777
    if mode & 0o077:
        raise SecureError(f"{path} is readable by others (mode {mode:o}): `chmod 600 {path}`")
    return path


def load_profile(secrets: str | Path | None = None, listen: tuple[str, ...] | None = None) -> SecureProfile:
    """The profile of `deploy/secure/profile.toml`, with the secrets directory and listen endpoints given
    on the command line taking precedence."""
    raw = tomllib.loads(PROFILE_PATH.read_text())
    directory = Path(secrets or raw["secrets"]["dir"]).expanduser().resolve()
    return SecureProfile(directory, tuple(listen or raw["router"]["listen"]))


def default_secrets_dir() -> Path:
    return Path(tomllib.loads(PROFILE_PATH.read_text())["secrets"]["dir"]).expanduser()


def make_secrets(
    out: Path | None,
    hosts: tuple[str, ...] = (),
    days: int = DEFAULT_DAYS,
    robots: tuple[str, ...] | None = None,
    mtls: bool = False,
) -> tuple[Path, list[Path]]:
    """`sarl certs`: the secrets for every identity of the topology and the fleet `robots` (default: the
    topology's) in `out` (default: the profile's directory); (the directory, the files written).
    CertsError naming what is wrong."""
    directory = Path(out).expanduser() if out else default_secrets_dir()
    try:
        names = identities(load_topology(), robots)
    except ValueError as exc:  # a robot id outside the topology's pattern
        raise CertsError(f"--robots: {exc}") from None
    return directory, make_material(directory, names, hosts, days, mtls)


def identities(topology: Topology, robots: tuple[str, ...] | None = None) -> list[str]:
    """Every identity the secure profile knows for a fleet of `robots` (default: the topology's)."""
    return topology.identities(robots)


def _acl_keys(spec: ServiceSpec, robot: str | None) -> dict[str, tuple[str, ...]]:
    """The keys of one identity: a per-robot one's bound to its robot, a fleet-wide one's with every robot
    (and instance) a wildcard."""
    if spec.per_robot:
        out = dict(spec.allowed(robot))
        out["token"] = (KEYS["alive"].selector(service=spec.name, instance=robot),)
        return out
    return _fleet_keys(spec)


def _fleet_keys(spec: ServiceSpec) -> dict[str, tuple[str, ...]]:
    """The spec's keys with every robot (and instance) a wildcard; what it serves, under its own name."""
    out = {}
    for kind, names in spec.keys.items():
        own = {"service": spec.name} if kind == "queryables" else {}
        out[kind] = tuple(
            KEYS[n].selector(**{k: v for k, v in own.items() if k in KEYS[n].placeholders}) for n in names
        )
    out["token"] = (KEYS["alive"].selector(service=spec.name),)
    out["watches"] = tuple(KEYS["alive"].selector(service=w) for w in spec.watches)
    return out


#: kind -> ((messages, flow, any robot), ...): what the router lets an identity do with the keys of that
#: kind. "Any robot": on the kind's keys with the robot a wildcard, even for a per-robot identity. Only
#: declarations told *to* an identity are so widened: a publisher must hear of a subscriber to every robot's
#: key (the learner's `sarl/*/agent/trajectory`) or it drops its puts unsent (zenoh's write-side
#: filtering), and zenoh grants a declaration only on a rule key that includes it.
GRANTS: dict[str, tuple[tuple[tuple[str, ...], str, bool], ...]] = {
    "publishes": ((("put", "delete"), "ingress", False), (("declare_subscriber",), "egress", True)),
    "subscribes": ((("declare_subscriber",), "ingress", False), (("put", "delete"), "egress", False)),
    "queryables": ((("declare_queryable", "reply"), "ingress", False), (("query",), "egress", False)),
    "queries": (
        (("query",), "ingress", False),
        (("reply",), "egress", False),
        (("declare_queryable",), "egress", True),
    ),
    "token": ((("liveliness_token", "liveliness_query"), "ingress", False), (("reply",), "egress", False)),
    "watches": (
        (("declare_liveliness_subscriber", "liveliness_query"), "ingress", False),
        (("liveliness_token", "reply"), "egress", False),
    ),
}


def access_control(topology: Topology, robots: tuple[str, ...] | None = None, mtls: bool = False) -> dict:
    """zenoh's `access_control` section for a fleet of `robots` (default: the topology's): deny by default,
    each identity's grants from the topology. A subject is one identity: its user name and (`mtls`) its
    certificate's common name, both required (zenoh matches a subject's attributes together)."""
    rules, subjects, policies = [], [], []
    for identity in identities(topology, robots):
        spec, robot = topology.identity_owner(identity)
        bound, wide = _acl_keys(spec, robot), _fleet_keys(spec)
        ids = []
        for kind, exprs in bound.items():
            if not exprs:
                continue
            for n, (messages, flow, any_robot) in enumerate(GRANTS[kind]):
                rule_id = f"{identity}.{kind}.{n}"
                keys = wide[kind] if any_robot else exprs
                rule = {"id": rule_id, "messages": list(messages), "flows": [flow], "permission": "allow"}
                rules.append({**rule, "key_exprs": list(keys)})
                ids.append(rule_id)
        subject = {"id": identity, "usernames": [identity]}
        subjects.append({**subject, "cert_common_names": [identity]} if mtls else subject)
        policies.append({"id": identity, "rules": ids, "subjects": [identity]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def open_listen_warning(listen: tuple[str, ...]) -> str | None:
    """The warning for a plain router reachable beyond this host, or None."""
    exposed = []
    for endpoint in listen:
        host = endpoint.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
        try:
            local = host == "localhost" or ip_address(host).is_loopback
        except ValueError:  # a host name: it may resolve to anything
            local = False
        if not local:
            exposed.append(endpoint)
    if not exposed:
        return None
    return (
        f"WARNING: listening on {', '.join(exposed)} without --secure: anyone who reaches it on that network gets "
        "full control (drive and reset the robots, set their policies, swap the learner). A real deployment uses "
        "`sarl certs` and `sarl up --secure` (README, 'Security')."
    )
