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
| SARL_ZENOH_CREDENTIALS | a file holding `user:password` (mode 0600)     | (none)                  |
| SARL_ZENOH_TLS_CA     | the CA that signed the router's TLS certificate | (none)                  |
| SARL_ZENOH_TLS_CERT/KEY | this session's client certificate and key (mTLS) | (none)               |
| SARL_ZENOH_CONFIG     | a zenoh JSON5 file, applied first               | (none)                  |
| SARL_ZENOH_SHM        | 1: send every message through shared memory     | (zenoh's: above 3 KiB)  |

A co-located agent and environment can also talk over a direct *peer link* (`with_peer_link`): both
become peers of the router, the environment listens on a Unix socket in a directory only its user can
enter, and the agent connects to it; their lockstep traffic then skips the router (docs/transport.md).

The secure profile (`sarl up --secure`, docs/security.md) gives every service a `tls/` endpoint, the CA
to check the router by, a credentials file and (with `sarl certs --mtls`) a client certificate:
`deploy/secure.py` builds the router's side.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import os
import socket
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh

from services.options import ConfigError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_LEASE_MS = 1500
Link = Literal["router", "peer"]
LINKS: tuple[str, ...] = ("router", "peer")


#: How a failed connect starts its message (and what to do about it follows the endpoints, `hint`).
NO_ROUTER = "no zenoh router answers"


def hint(exc: ConnectionError) -> str:
    """The one line a command prints for a session it could not open."""
    text = str(exc)
    if text.startswith(NO_ROUTER):
        text += " (start one with `sarl up` or `sarl router`, or point --connect / SARL_ZENOH_CONNECT at yours)"
    return text


@dataclass(frozen=True)
class SessionConfig:
    mode: str = "client"
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ()
    lease_ms: int = DEFAULT_LEASE_MS
    connect_timeout_ms: int = 1_000  # how long to wait for a router at open; -1 waits forever
    user: str | None = None
    password: str | None = None
    tls_ca: str | None = None  # root CA for tls/ endpoints
    tls_cert: str | None = None  # this session's client certificate (mutual TLS, `sarl certs --mtls`)
    tls_key: str | None = None  # and its private key
    config_file: str | None = None
    shm_all: bool = False  # shared memory for every message (off otherwise: see zenoh_config)
    max_message_bytes: int | None = None  # a bigger message is dropped before it is buffered whole
    extra: dict[str, str] = field(default_factory=dict)  # raw json5 inserts, key -> value text

    def __post_init__(self) -> None:
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"zenoh mode must be client, peer or router, got {self.mode!r}")
        if self.mode == "client" and not self.connect:
            raise ValueError("a client session needs at least one connect endpoint")
        if not 100 <= self.lease_ms <= 60_000:
            raise ValueError(f"lease_ms must be in [100, 60000], got {self.lease_ms}")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ConfigError("a client certificate needs its key: set both SARL_ZENOH_TLS_CERT and SARL_ZENOH_TLS_KEY")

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
        if env.get("SARL_ZENOH_CREDENTIALS"):
            kwargs["user"], kwargs["password"] = read_credentials(env["SARL_ZENOH_CREDENTIALS"])
        if env.get("SARL_ZENOH_TLS_CA"):
            kwargs["tls_ca"] = env["SARL_ZENOH_TLS_CA"]
        if env.get("SARL_ZENOH_TLS_CERT"):
            kwargs["tls_cert"] = check_client_certificate(env["SARL_ZENOH_TLS_CERT"])
        if env.get("SARL_ZENOH_TLS_KEY"):
            kwargs["tls_key"] = env["SARL_ZENOH_TLS_KEY"]
        if env.get("SARL_ZENOH_CONFIG"):
            kwargs["config_file"] = env["SARL_ZENOH_CONFIG"]
        if env.get("SARL_ZENOH_CONNECT_TIMEOUT_MS"):
            try:
                kwargs["connect_timeout_ms"] = int(env["SARL_ZENOH_CONNECT_TIMEOUT_MS"])
            except ValueError:
                value = env["SARL_ZENOH_CONNECT_TIMEOUT_MS"]
                raise ConfigError(
                    f"SARL_ZENOH_CONNECT_TIMEOUT_MS must be a whole number of ms, got {value!r}"
                ) from None
        if env.get("SARL_ZENOH_SHM"):
            kwargs["shm_all"] = env["SARL_ZENOH_SHM"] == "1"
        kwargs.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**kwargs)


def read_credentials(path: str | os.PathLike) -> tuple[str, str]:
    """(user, password) from a file holding one line `user:password`; ConfigError naming the file."""
    try:
        text = Path(path).read_text().strip()
    except OSError as exc:
        raise ConfigError(f"SARL_ZENOH_CREDENTIALS: cannot read {path}: {exc.strerror}") from None
    user, sep, password = text.partition(":")
    if not sep or not user or not password or "\n" in text:
        raise ConfigError(f"SARL_ZENOH_CREDENTIALS: {path} must hold one line user:password")
    return user, password


def check_client_certificate(path: str | os.PathLike) -> str:
    """`path`, if it holds a PEM certificate valid now; ConfigError naming the file and its dates otherwise
    (the router would refuse it at the handshake with no reason given)."""
    from cryptography import x509  # only sessions with a client certificate need it

    try:
        cert = x509.load_pem_x509_certificate(Path(path).read_bytes())
    except OSError as exc:
        raise ConfigError(f"SARL_ZENOH_TLS_CERT: cannot read {path}: {exc.strerror}") from None
    except ValueError:
        raise ConfigError(f"SARL_ZENOH_TLS_CERT: {path} is not a PEM certificate") from None
    now = datetime.datetime.now(datetime.UTC)
    if now > cert.not_valid_after_utc:
        when = cert.not_valid_after_utc.isoformat(timespec="seconds")
        raise ConfigError(f"SARL_ZENOH_TLS_CERT: {path} expired on {when}: make new secrets with `sarl certs --mtls`")
    if now < cert.not_valid_before_utc:
        when = cert.not_valid_before_utc.isoformat(timespec="seconds")
        raise ConfigError(f"SARL_ZENOH_TLS_CERT: {path} is not valid before {when} (is this host's clock right?)")
    return str(path)


TX_DATA_BATCHES = 16


def zenoh_config(cfg: SessionConfig) -> zenoh.Config:
    """Build the zenoh.Config; raises ValueError naming the bad setting."""
    try:
        c = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
        c.insert_json5("mode", json.dumps(cfg.mode))
        c.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
        c.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("transport/link/tx/lease", str(cfg.lease_ms))
        # room for a burst of express messages (each a batch of its own) on a link whose reader is briefly
        # slow, instead of zenoh's 2 batches: a busy listener (the live view) drops nothing it could take
        # (docs/zenoh.md). Congestion control stays drop: a slow reader never holds the sender up.
        c.insert_json5("transport/link/tx/queue/size/data", str(TX_DATA_BATCHES))
        if cfg.mode == "client":
            c.insert_json5("connect/timeout_ms", str(cfg.connect_timeout_ms))
        if cfg.mode == "router":
            c.insert_json5("scouting/delay", "0")
        if cfg.shm_all:
            c.insert_json5("transport/shared_memory/enabled", "true")
            c.insert_json5("transport/shared_memory/transport_optimization/message_size_threshold", "1")
        else:
            # zenoh's default puts every message over 3 KiB through shared memory, where no receive limit
            # applies: a local sender's 65 MiB payload landed whole in the receiver (docs/zenoh.md)
            c.insert_json5("transport/shared_memory/enabled", "false")
        if cfg.max_message_bytes is not None:
            c.insert_json5("transport/link/rx/max_message_size", str(cfg.max_message_bytes))
        if cfg.user is not None:
            c.insert_json5("transport/auth/usrpwd/user", json.dumps(cfg.user))
            c.insert_json5("transport/auth/usrpwd/password", json.dumps(cfg.password or ""))
        if cfg.tls_ca is not None:
            c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(cfg.tls_ca))
        if cfg.tls_cert is not None:  # zenoh sends a client certificate only with enable_mtls on
            c.insert_json5("transport/link/tls/connect_certificate", json.dumps(cfg.tls_cert))
            c.insert_json5("transport/link/tls/connect_private_key", json.dumps(cfg.tls_key))
            c.insert_json5("transport/link/tls/enable_mtls", "true")
        for key, value in cfg.extra.items():
            c.insert_json5(key, value)
    except zenoh.ZError as exc:
        raise ValueError(f"bad zenoh setting: {exc}") from exc
    return c


def open_session(cfg: SessionConfig | None = None) -> zenoh.Session:
    """Open a session; raises ConnectionError naming the endpoints if no router answers.

    A client fails inside zenoh; a peer would open anyway and retry in the background, so a peer with
    connect endpoints waits up to `connect_timeout_ms` for a router and fails the same way.
    """
    cfg = cfg or SessionConfig.from_env()
    try:
        session = zenoh.open(zenoh_config(cfg))
    except zenoh.ZError as exc:
        if cfg.listen and (cfg.mode == "router" or "listen" in str(exc).lower() or "bind" in str(exc).lower()):
            where = ", ".join(cfg.listen)
            raise ConnectionError(
                f"cannot listen on {where} (in use by another process?): choose another with --listen"
            ) from exc
        refused = ""
        if cfg.user is not None or any(e.startswith("tls/") for e in cfg.connect):
            # zenoh reports a refused password or certificate as the same timeout as no router at all
            refused = " (or it refused this session's credentials or TLS certificate: see docs/security.md)"
        raise ConnectionError(f"{NO_ROUTER} at {', '.join(cfg.connect)}{refused}") from exc
    if cfg.mode == "peer" and cfg.connect:
        wait = float("inf") if cfg.connect_timeout_ms < 0 else cfg.connect_timeout_ms / 1000.0
        deadline = time.monotonic() + wait
        while not list(session.info.routers_zid()):
            if time.monotonic() > deadline:
                session.close()
                raise ConnectionError(f"{NO_ROUTER} at {', '.join(cfg.connect)}")
            time.sleep(0.01)  # polling zenoh's own link table, with a deadline
    return session


def peer_socket(robot: str, router: str) -> Path:
    """The Unix socket of robot `robot`'s peer link under router `router`: in a per-user 0700 directory,
    named by the router endpoint so that two systems on one host never share a socket."""
    base = Path(os.environ.get("SARL_RUN_DIR") or f"/tmp/sarl-{os.getuid()}")
    base.mkdir(mode=0o700, parents=True, exist_ok=True)
    info = base.lstat()
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid() or info.st_mode & 0o077:
        raise PermissionError(f"{base} must be a directory owned by uid {os.getuid()} with mode 0700")
    tag = hashlib.sha1(router.encode()).hexdigest()[:10]
    return base / f"{tag}-{robot}.sock"


def with_peer_link(cfg: SessionConfig, socket: Path, serve: bool) -> SessionConfig:
    """`cfg` as a peer of the same router that also listens on (`serve`) or connects to a Unix socket.

    Gossip is off so that peers link only where told to; the router still routes everything else.
    """
    endpoint = f"unixsock-stream/{socket}"
    if serve and socket.is_socket():
        socket.unlink()  # left by a killed environment; the bind would fail on it
    return dataclasses.replace(
        cfg,
        mode="peer",
        connect=cfg.connect + (() if serve else (endpoint,)),
        listen=cfg.listen + ((endpoint,) if serve else ()),
        extra={**cfg.extra, "scouting/gossip/enabled": "false"},
    )


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on `host` now (bound and released: another process may take it before we do)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]
