"""The secure profile without a network: the access control built from the topology, the secrets `sarl certs`
writes, the profile's fail-fast checks, the open profile's warning and checkpoint names."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest
import zenoh

from deploy.certs import CertsError, make_material
from deploy.secure import SecureError, SecureProfile, access_control, open_listen_warning
from schemas import keys
from schemas.topology import load_topology
from services.learner.persistence import CheckpointError, named_checkpoint
from services.session import read_credentials

pytestmark = pytest.mark.timeout(240)
ROOT = Path(__file__).resolve().parents[2]
TOPOLOGY = load_topology()


def test_the_access_control_grants_each_identity_only_its_part_of_the_topology():
    acl = access_control(TOPOLOGY)
    assert acl["enabled"] and acl["default_permission"] == "deny"

    def who(message: str, flow: str, key: str) -> set[str]:
        expr = zenoh.KeyExpr(key)
        return {
            r["id"].split(".")[0]
            for r in acl["rules"]
            if message in r["messages"]
            and flow in r["flows"]
            and any(zenoh.KeyExpr(k).intersects(expr) for k in r["key_exprs"])
        }

    assert who("put", "ingress", keys.agent_trajectory("tb0")) == {"agent"}
    assert who("put", "ingress", keys.learner_policy("pg-ella", 3)) == {"learner"}
    assert who("put", "ingress", keys.env_cmd_vel("tb0")) == {"teleop"}
    assert who("query", "ingress", keys.LEARNER_CONTROL) == {"operator"}
    assert who("liveliness_token", "ingress", keys.alive("learner", "0")) == {"learner"}
    teleop = {tuple(r["messages"]) for r in acl["rules"] if r["id"].startswith("teleop.") and "ingress" in r["flows"]}
    assert ("put", "delete") in teleop and not any("query" in m or "declare_queryable" in m for m in teleop)


def test_certs_writes_secrets_private_and_refuses_an_existing_directory(tmp_path):
    out = tmp_path / "s"
    written = make_material(out, ["agent", "teleop"], hosts=("robot.local", "10.0.0.7"))
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    for name in ("router.key", "users.txt", "credentials/agent", "credentials/teleop"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o600, name
    assert read_credentials(out / "credentials" / "agent")[0] == "agent"
    users = (out / "users.txt").read_text().splitlines()
    assert len(users) == 2 and len({u.split(":")[1] for u in users}) == 2  # a password per identity
    assert out / "ca.pem" in written and not list(out.glob("ca.key*"))  # the CA's key is never kept
    from cryptography import x509

    cert = x509.load_pem_x509_certificate((out / "router.pem").read_bytes())
    names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "robot.local" in names.get_values_for_type(x509.DNSName)
    assert {str(a) for a in names.get_values_for_type(x509.IPAddress)} >= {"10.0.0.7", "127.0.0.1"}
    with pytest.raises(CertsError, match="already exists"):
        make_material(out, ["agent"])
    with pytest.raises(CertsError, match="neither an IP address nor a DNS name"):
        make_material(tmp_path / "t", ["agent"], hosts=("tcp/1.2.3.4:7447",))


def test_the_secure_profile_fails_fast_on_missing_secrets_and_plain_endpoints(secrets, tmp_path):
    with pytest.raises(SecureError, match=r"ca\.pem is missing"):
        SecureProfile(tmp_path, ("tls/127.0.0.1:7448",))
    with pytest.raises(SecureError, match=r"tls/ endpoints only, got tcp/0\.0\.0\.0:7447"):
        SecureProfile(secrets, ("tls/127.0.0.1:7448", "tcp/0.0.0.0:7447"))
    loose = tmp_path / "loose"
    make_material(loose, ["agent"])
    (loose / "users.txt").chmod(0o644)
    with pytest.raises(SecureError, match=r"users\.txt is readable by others \(mode 644\)"):
        SecureProfile(loose, ("tls/127.0.0.1:7448",))
    partial = tmp_path / "partial"
    make_material(partial, ["environment", "world_control", "learner"])  # no agent
    with pytest.raises(SecureError, match="'agent' has no credentials"):
        SecureProfile(partial, ("tls/127.0.0.1:7448",)).credentials("agent")  # what the supervisor asks first


def test_listening_beyond_loopback_without_secure_warns():
    assert open_listen_warning(("tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447")) is None
    warning = open_listen_warning(("tcp/127.0.0.1:7447", "tcp/0.0.0.0:7447"))
    assert warning and "tcp/0.0.0.0:7447 without --secure" in warning and "full control" in warning
    assert "10.0.0.5" in open_listen_warning(("tcp/10.0.0.5:7447",))


def test_checkpoint_names_stay_inside_the_checkpoint_directory(tmp_path):
    root, outside = tmp_path / "ckpt", tmp_path / "outside"
    root.mkdir()
    outside.mkdir()
    made = named_checkpoint(root, "before-swap_1.2")
    assert made == root / "named" / "before-swap_1.2" and made.is_dir()
    for bad in ("/tmp/x", "../x", "a/b", "..", ".hidden", "", "x" * 65, "a\nb"):
        with pytest.raises(CheckpointError, match="must be 1-64 letters"):
            named_checkpoint(root, bad)
    (root / "named" / "evil").symlink_to(outside)
    with pytest.raises(CheckpointError, match="not a directory"):
        named_checkpoint(root, "evil")
    with pytest.raises(CheckpointError, match="no --checkpoint-dir"):
        named_checkpoint(None, "x")
    elsewhere = tmp_path / "ckpt2"
    elsewhere.mkdir()
    (elsewhere / "named").symlink_to(outside)
    with pytest.raises(CheckpointError, match="not a directory"):
        named_checkpoint(elsewhere, "x")
    assert list(outside.iterdir()) == []
