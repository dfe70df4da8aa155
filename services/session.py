"""The one place that sets up zenoh sessions: endpoints, mode, lease, credentials, the embedded default.

Every service is, by default, a *client* of one router on ``tcp/127.0.0.1:7447`` (zenoh's default port;
the supervisor runs it), with multicast scouting off (peers in other namespaces would otherwise find
each other by themselves) and a 1.5 s lease, so a hung or unplugged service drops out of liveliness
within 1.5 s. Settings come from arguments or the environment:

| variable              | meaning                                         | default                 |
|-----------------------|-------------------------------------------------|-------------------------|
| SARL_ZENOH_CONNECT    | comma-separated endpoints to connect to         | tcp/127.0.0.1:7447      |
| SARL_ZENOH_MODE       | client, peer or router                          | client                  |
| SARL_ZENOH_LISTEN     | comma-separated endpoints to listen on          | (none)                  |
| SARL_ZENOH_USER/PASSWORD | usrpwd credentials                           | (none)                  |
| SARL_ZENOH_CONFIG     | a zenoh JSON5 file, applied first               | (none)                  |
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_LEASE_MS = 1500
MSGPACK = zenoh.Encoding("application/msgpack")


@dataclass(frozen=True)
class SessionConfig:
    mode: str = "client"
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ()
    lease_ms: int = DEFAULT_LEASE_MS
    connect_timeout_ms: int = 10_000  # -1 waits for the router forever
    user: str | None = None
    password: str | None = None
    config_file: str | None = None
    extra: dict[str, str] = field(default_factory=dict)  # raw json5 inserts, key -> value text

    def __post_init__(self) -> None:
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"zenoh mode must be client, peer or router, got {self.mode!r}")
        if self.mode == "client" and not self.connect:
            raise ValueError("a client session needs at least one connect endpoint")
        if not 100 <= self.lease_ms <= 60_000:
            raise ValueError(f"lease_ms must be in [100, 60000], got {self.lease_ms}")

    @classmethod
    def from_env(cls, **overrides) -> SessionConfig:
        env = os.environ
        split = lambda v: tuple(p.strip() for p in v.split(",") if p.strip())  # noqa: E731
        kwargs: dict = {}
        if env.get("SARL_ZENOH_CONNECT"):
            kwargs["connect"] = split(env["SARL_ZENOH_CONNECT"])
        if env.get("SARL_ZENOH_LISTEN"):
            kwargs["listen"] = split(env["SARL_ZENOH_LISTEN"])
        if env.get("SARL_ZENOH_MODE"):
            kwargs["mode"] = env["SARL_ZENOH_MODE"]
        if env.get("SARL_ZENOH_USER"):
            kwargs["user"], kwargs["password"] = env["SARL_ZENOH_USER"], env.get("SARL_ZENOH_PASSWORD", "")
        if env.get("SARL_ZENOH_CONFIG"):
            kwargs["config_file"] = env["SARL_ZENOH_CONFIG"]
        kwargs.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**kwargs)


def zenoh_config(cfg: SessionConfig) -> zenoh.Config:
    """Build the zenoh.Config; raises ValueError naming the bad setting."""
    try:
        c = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
        c.insert_json5("mode", json.dumps(cfg.mode))
        c.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
        c.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("transport/link/tx/lease", str(cfg.lease_ms))
        if cfg.mode == "client":
            c.insert_json5("connect/timeout_ms", str(cfg.connect_timeout_ms))
        if cfg.mode == "router":
            c.insert_json5("scouting/delay", "0")
        if cfg.user is not None:
            c.insert_json5("transport/auth/usrpwd/user", json.dumps(cfg.user))
            c.insert_json5("transport/auth/usrpwd/password", json.dumps(cfg.password or ""))
        for key, value in cfg.extra.items():
            c.insert_json5(key, value)
    except zenoh.ZError as exc:
        raise ValueError(f"bad zenoh setting: {exc}") from exc
    return c


def open_session(cfg: SessionConfig | None = None) -> zenoh.Session:
    """Open a session; a client raises ConnectionError naming the endpoints if no router answers."""
    cfg = cfg or SessionConfig.from_env()
    try:
        return zenoh.open(zenoh_config(cfg))
    except zenoh.ZError as exc:
        raise ConnectionError(f"cannot open a zenoh {cfg.mode} session to {list(cfg.connect)}: {exc}") from exc
