"""`sarl certs DIR`: the throw-away secrets of the secure profile (docs/security.md).

DIR (created with mode 0700; it must not exist) receives:

- ``ca.pem``: a certificate authority made for this deployment; its private key is never written, so
  nothing signs another certificate under it (run `sarl certs` again for new hosts);
- ``router.pem`` / ``router.key``: the router's TLS certificate, for the names and addresses it is
  reached by (localhost, 127.0.0.1, ::1 and every `--host`), and its key;
- ``users.txt``: the router's user/password dictionary, one `user:password` line per identity;
- ``credentials/<identity>``: that identity's own `user:password`, for `SARL_ZENOH_CREDENTIALS`;
- with `mtls`, ``certs/<identity>.pem`` / ``certs/<identity>.key``: that identity's client certificate
  (common name: the identity) and key, which the router then requires beside the password
  (`SARL_ZENOH_TLS_CERT`, `SARL_ZENOH_TLS_KEY`).

Identities are the topology's services and clients (`schemas/topology.toml`), the per-robot ones once per
robot (`agent.tb0`): each gets its own random password. Every file holding a secret is mode 0600.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
from collections.abc import Iterable
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from schemas.errors import SarlError

LOCAL_NAMES = ("localhost", "127.0.0.1", "::1")
CA_FILE, ROUTER_CERT, ROUTER_KEY, USERS_FILE, CREDENTIALS_DIR, CLIENT_CERTS_DIR = (
    "ca.pem",
    "router.pem",
    "router.key",
    "users.txt",
    "credentials",
    "certs",
)


#: How long the certificates `sarl certs` makes are valid, days.
DEFAULT_DAYS = 90


class CertsError(SarlError, ValueError):
    """A request `sarl certs` cannot satisfy (existing directory, bad host name): one line, exit 2."""


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        if not host or any(c.isspace() or c in "/:@" for c in host):
            raise CertsError(f"--host {host!r} is neither an IP address nor a DNS name") from None
        return x509.DNSName(host)


def _write_secret(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _certificate(subject: str, issuer: x509.Name, public_key, signing_key, days: int, extensions) -> x509.Certificate:
    now = datetime.datetime.now(datetime.UTC)
    builder = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
        .issuer_name(issuer)
        .public_key(public_key)
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))  # hosts' clocks differ a little
        .not_valid_after(now + datetime.timedelta(days=days))
    )
    for extension, critical in extensions:
        builder = builder.add_extension(extension, critical=critical)
    return builder.sign(signing_key, hashes.SHA256())


def make_material(
    out: Path, identities: Iterable[str], hosts: Iterable[str] = (), days: int = DEFAULT_DAYS, mtls: bool = False
) -> list[Path]:
    """Write the CA, the router's certificate and key, one password per identity and (`mtls`) one client
    certificate per identity into `out` (new). Returns the files written. Raises CertsError naming the
    problem."""
    if days < 1:
        raise CertsError(f"--days must be >= 1, got {days}")
    if out.exists() or out.is_symlink():
        raise CertsError(f"{out} already exists: choose a new directory (the secrets are made once, never merged)")
    names = list(dict.fromkeys([*LOCAL_NAMES, *hosts]))
    sans = [_san(h) for h in names]
    out.mkdir(mode=0o700, parents=True)
    os.chmod(out, 0o700)  # whatever the umask

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "sarl deployment CA")])
    usage = {k: False for k in ("content_commitment", "key_encipherment", "data_encipherment", "key_agreement")}
    ca = _certificate(
        "sarl deployment CA",
        ca_name,
        ca_key.public_key(),
        ca_key,
        days,
        [
            (x509.BasicConstraints(ca=True, path_length=0), True),
            (
                x509.KeyUsage(
                    digital_signature=True,
                    key_cert_sign=True,
                    crl_sign=True,
                    encipher_only=False,
                    decipher_only=False,
                    **usage,
                ),
                True,
            ),
            (x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False),
        ],
    )
    router_key = ec.generate_private_key(ec.SECP256R1())
    router = _certificate(
        "sarl router",
        ca_name,
        router_key.public_key(),
        ca_key,
        days,
        [
            (x509.SubjectAlternativeName(sans), False),
            (x509.BasicConstraints(ca=False, path_length=None), True),
            (x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), False),
            (x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False),
        ],
    )
    pem = serialization.Encoding.PEM
    (out / CA_FILE).write_bytes(ca.public_bytes(pem))
    (out / ROUTER_CERT).write_bytes(router.public_bytes(pem))
    key_bytes = router_key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    _write_secret(out / ROUTER_KEY, key_bytes)

    passwords = {identity: secrets.token_urlsafe(24) for identity in identities}
    _write_secret(out / USERS_FILE, "".join(f"{u}:{p}\n" for u, p in passwords.items()).encode())
    (out / CREDENTIALS_DIR).mkdir(mode=0o700)
    for identity, password in passwords.items():
        _write_secret(out / CREDENTIALS_DIR / identity, f"{identity}:{password}\n".encode())
    written = [out / CA_FILE, out / ROUTER_CERT, out / ROUTER_KEY, out / USERS_FILE]
    written += [out / CREDENTIALS_DIR / i for i in passwords]
    if mtls:
        (out / CLIENT_CERTS_DIR).mkdir(mode=0o700)
        for identity in passwords:
            written += _client_certificate(out / CLIENT_CERTS_DIR, identity, ca_name, ca_key, days)
    return written


def client_certificate_files(directory: Path, identity: str) -> tuple[Path, Path]:
    """(certificate, key) of `identity` in a `certs/` directory."""
    return directory / f"{identity}.pem", directory / f"{identity}.key"


def _client_certificate(directory: Path, identity: str, ca_name: x509.Name, ca_key, days: int) -> list[Path]:
    """`identity`'s client certificate, its common name the identity (the router's access control matches
    it beside the user name), and its key."""
    key = ec.generate_private_key(ec.SECP256R1())
    cert = _certificate(
        identity,
        ca_name,
        key.public_key(),
        ca_key,
        days,
        [
            (x509.BasicConstraints(ca=False, path_length=None), True),
            (x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH]), False),
            (x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False),
        ],
    )
    pem = serialization.Encoding.PEM
    cert_path, key_path = client_certificate_files(directory, identity)
    cert_path.write_bytes(cert.public_bytes(pem))
    _write_secret(key_path, key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
    return [cert_path, key_path]
