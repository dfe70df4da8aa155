"""The secure profile (`sarl up --secure`, docs/security.md): TLS, one identity per service, and an
access control that lets each identity do only what `schemas/topology.toml` gives it.

- The router listens on `tls/` endpoints only, with the certificate `sarl certs` made, and checks every
  session's user and password against `users.txt` (zenoh's usrpwd authentication).
- Access control is deny-by-default. Each identity (a service or client of the topology; its zenoh user
  name) is allowed, on the keys the topology lists for it: to publish (`put`, `delete` in; the matching
  subscribers' declarations out, without which a publisher drops its puts unsent), to subscribe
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

from deploy.certs import CA_FILE, CREDENTIALS_DIR, DEFAULT_DAYS, ROUTER_CERT, ROUTER_KEY, USERS_FILE, make_material
from schemas.keys import KEYS
from schemas.topology import ServiceSpec, Topology, load_topology

PROFILE_PATH = Path(__file__).with_name("secure") / "profile.toml"


class SecureError(ValueError):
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

    def credentials(self, identity: str) -> Path:
        path = self.secrets / CREDENTIALS_DIR / identity
        if not path.is_file():
            raise SecureError(f"{path} is missing: {identity!r} has no credentials in {self.secrets}")
        return _private(path)

    def service_env(self, identity: str) -> dict[str, str]:
        """What a service started by the supervisor needs to reach the router as `identity`."""
        return {"SARL_ZENOH_TLS_CA": str(self.ca), "SARL_ZENOH_CREDENTIALS": str(self.credentials(identity))}

    def router_settings(self, topology: Topology) -> dict[str, str]:
        """zenoh JSON5 inserts (key path -> value) for the router."""
        return {
            "transport/link/tls/listen_certificate": json.dumps(str(self.secrets / ROUTER_CERT)),
            "transport/link/tls/listen_private_key": json.dumps(str(self.secrets / ROUTER_KEY)),
            "transport/auth/usrpwd/dictionary_file": json.dumps(str(self.secrets / USERS_FILE)),
            "adminspace/enabled": "false",
            "access_control": json.dumps(access_control(topology)),
        }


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


def make_secrets(out: Path | None, hosts: tuple[str, ...] = (), days: int = DEFAULT_DAYS) -> tuple[Path, list[Path]]:
    """`sarl certs`: the secrets for every identity of the topology in `out` (default: the profile's
    directory); (the directory, the files written). CertsError naming what is wrong."""
    directory = Path(out).expanduser() if out else default_secrets_dir()
    return directory, make_material(directory, identities(load_topology()), hosts, days)


def identities(topology: Topology) -> list[str]:
    """Every identity the secure profile knows: the topology's services, then its clients."""
    return [*topology.services, *topology.clients]


def _acl_keys(spec: ServiceSpec) -> dict[str, tuple[str, ...]]:
    """The spec's keys with every robot (and instance) a wildcard: one identity serves all robots."""
    out = {}
    for kind, names in spec.keys.items():
        own = {"service": spec.name} if kind == "queryables" else {}
        out[kind] = tuple(
            KEYS[n].selector(**{k: v for k, v in own.items() if k in KEYS[n].placeholders}) for n in names
        )
    out["token"] = (KEYS["alive"].selector(service=spec.name),)
    out["watches"] = tuple(KEYS["alive"].selector(service=w) for w in spec.watches)
    return out


#: kind -> ((messages, flow), ...): what the router lets an identity do with the keys of that kind.
GRANTS: dict[str, tuple[tuple[tuple[str, ...], str], ...]] = {
    # a publisher is told of matching subscribers, or it drops its puts unsent (write-side filtering)
    "publishes": ((("put", "delete"), "ingress"), (("declare_subscriber",), "egress")),
    "subscribes": ((("declare_subscriber",), "ingress"), (("put", "delete"), "egress")),
    "queryables": ((("declare_queryable", "reply"), "ingress"), (("query",), "egress")),
    "queries": ((("query",), "ingress"), (("reply", "declare_queryable"), "egress")),
    "token": ((("liveliness_token", "liveliness_query"), "ingress"), (("reply",), "egress")),
    "watches": (
        (("declare_liveliness_subscriber", "liveliness_query"), "ingress"),
        (("liveliness_token", "reply"), "egress"),
    ),
}


def access_control(topology: Topology) -> dict:
    """zenoh's `access_control` section: deny by default, each identity's grants from the topology."""
    rules, subjects, policies = [], [], []
    for identity in identities(topology):
        spec = topology.spec(identity)
        ids = []
        for kind, exprs in _acl_keys(spec).items():
            if not exprs:
                continue
            for n, (messages, flow) in enumerate(GRANTS[kind]):
                rule_id = f"{identity}.{kind}.{n}"
                rules.append(
                    {
                        "id": rule_id,
                        "messages": list(messages),
                        "flows": [flow],
                        "permission": "allow",
                        "key_exprs": list(exprs),
                    }
                )
                ids.append(rule_id)
        subjects.append({"id": identity, "usernames": [identity]})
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
