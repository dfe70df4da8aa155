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
from schemas.topology import TOPOLOGY_PATH, load_topology
from services.learner.persistence import CheckpointError, named_checkpoint
from services.session import read_credentials

pytestmark = pytest.mark.timeout(240)
ROOT = Path(__file__).resolve().parents[2]
TOPOLOGY = load_topology()


def test_the_access_control_grants_each_identity_only_its_part_of_the_topology():
    acl = access_control(TOPOLOGY, ("tb0", "tb1"))
    assert acl["enabled"] and acl["default_permission"] == "deny"

    def who(message: str, flow: str, key: str) -> set[str]:
        expr = zenoh.KeyExpr(key)
        return {
            r["id"].rsplit(".", 2)[0]  # `<identity>.<kind>.<n>`, the identity itself maybe `agent.tb0`
            for r in acl["rules"]
            if message in r["messages"]
            and flow in r["flows"]
            and any(zenoh.KeyExpr(k).intersects(expr) for k in r["key_exprs"])
        }

    assert who("put", "ingress", keys.agent_trajectory("tb0")) == {"agent.tb0"}
    assert who("put", "ingress", keys.agent_trajectory("tb1")) == {"agent.tb1"}
    assert who("put", "ingress", keys.learner_policy("pg-ella", 3)) == {"learner"}
    assert who("put", "ingress", keys.learner_ack("tb1")) == {"learner"}
    # a robot's commands: its teleop and its ROS 2 bridge (docs/ros2.md), no other robot's
    assert who("put", "ingress", keys.env_cmd_vel("tb0")) == {"teleop.tb0", "ros2_bridge.tb0"}
    assert who("put", "egress", keys.env_state("tb0")) & {"ros2_bridge.tb0", "ros2_bridge.tb1"} == {"ros2_bridge.tb0"}
    bridge = {k for r in acl["rules"] if r["id"].startswith("ros2_bridge.tb1.") and r["flows"] == ["ingress"]
              for k in r["key_exprs"]}  # fmt: skip  # what it may do itself: with tb1's keys only
    assert bridge and all("/tb1/" in k or k.endswith("/tb1") for k in bridge), bridge
    assert who("query", "ingress", keys.LEARNER_CONTROL) == {"operator"}
    assert who("query", "ingress", keys.world_task("tb1")) == {"agent.tb1"}
    assert who("query", "egress", keys.env_reset("tb1")) == {"environment.tb1"}  # whom tb1's reset reaches
    assert who("put", "egress", keys.env_state("tb1")) >= {"agent.tb1", "teleop.tb1", "recorder", "viewer"}
    assert "agent.tb0" not in who("put", "egress", keys.env_state("tb1"))
    assert who("liveliness_token", "ingress", keys.alive("learner", "0")) == {"learner"}
    assert who("liveliness_token", "ingress", keys.alive("agent", "tb1")) == {"agent.tb1"}
    teleop = {tuple(r["messages"]) for r in acl["rules"] if r["id"].startswith("teleop.") and "ingress" in r["flows"]}
    assert ("put", "delete") in teleop and not any("query" in m or "declare_queryable" in m for m in teleop)
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["agent.tb1"] == {"id": "agent.tb1", "usernames": ["agent.tb1"]}
    mtls = {s["id"]: s for s in access_control(TOPOLOGY, ("tb0",), mtls=True)["subjects"]}
    assert mtls["agent.tb0"]["cert_common_names"] == ["agent.tb0"] and "agent.tb1" not in mtls


def test_the_fleet_and_its_identities_come_from_the_topology_and_the_secrets(tmp_path):
    assert TOPOLOGY.robots == ("tb0",)
    assert TOPOLOGY.identities(("tb0", "tb1")).count("learner") == 1
    assert {"agent.tb1", "environment.tb1", "teleop.tb1"} <= set(TOPOLOGY.identities(("tb0", "tb1")))
    for bad, why in (("tb.1", "does not match"), ("", "does not match"), ("x" * 33, "does not match")):
        with pytest.raises(ValueError, match=why):
            TOPOLOGY.check_robots([bad])
    with pytest.raises(ValueError, match="repeat"):
        TOPOLOGY.check_robots(["tb0", "tb0"])
    assert TOPOLOGY.identity_owner("agent.tb3")[1] == "tb3" and TOPOLOGY.identity_owner("agent") is None
    assert TOPOLOGY.identity_owner("learner.tb0") is None and TOPOLOGY.identity_owner("nobody") is None
    out = tmp_path / "fleet"
    make_material(out, TOPOLOGY.identities(("tb0", "tb2")))
    profile = SecureProfile(out, ("tls/127.0.0.1:7448",))
    assert profile.fleet(TOPOLOGY) == ("tb0", "tb2") and not profile.mtls
    profile.check_fleet(TOPOLOGY, ("tb2",))
    with pytest.raises(SecureError, match=r"robot 'tb1' has no identity .*agent\.tb1.*it holds robots tb0, tb2"):
        profile.check_fleet(TOPOLOGY, ("tb0", "tb1"))
    strict = tmp_path / "strict.toml"
    strict.write_text(Path(TOPOLOGY_PATH).read_text().replace('robot_pattern = "[A-Za-z0-9_-]{1,32}"',
                                                               'robot_pattern = "tb[0-9]+"'))  # fmt: skip
    assert load_topology(strict).robot_pattern == "tb[0-9]+"
    with pytest.raises(ValueError, match="robot id 'rover' does not match the topology's robot_pattern 'tb"):
        load_topology(strict).check_robots(["tb1", "rover"])
    strict.write_text(Path(TOPOLOGY_PATH).read_text().replace('robots = ["tb0"]', 'robots = ["tb/0"]'))
    with pytest.raises(ValueError, match=r"fleet\.robots: robot id 'tb/0'"):
        load_topology(strict)


def test_a_client_certificate_past_its_expiry_is_one_line_naming_it(tmp_path, monkeypatch):
    import datetime

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    from services.options import ConfigError
    from services.session import SessionConfig

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "agent.tb0")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(1).not_valid_before(now - datetime.timedelta(days=10))
            .not_valid_after(now - datetime.timedelta(days=1)).sign(key, hashes.SHA256()))  # fmt: skip
    path = tmp_path / "agent.tb0.pem"
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    monkeypatch.setenv("SARL_ZENOH_TLS_CERT", str(path))
    monkeypatch.setenv("SARL_ZENOH_TLS_KEY", str(tmp_path / "agent.tb0.key"))
    with pytest.raises(ConfigError, match=rf"SARL_ZENOH_TLS_CERT: {path} expired on 20"):
        SessionConfig.from_env()
    path.write_text("not a certificate")
    with pytest.raises(ConfigError, match="is not a PEM certificate"):
        SessionConfig.from_env()
    monkeypatch.delenv("SARL_ZENOH_TLS_KEY")
    made = tmp_path / "made"
    make_material(made, ["agent.tb0"], mtls=True)
    monkeypatch.setenv("SARL_ZENOH_TLS_CERT", str(made / "certs" / "agent.tb0.pem"))
    with pytest.raises(ConfigError, match="needs its key"):
        SessionConfig.from_env()
    monkeypatch.setenv("SARL_ZENOH_TLS_KEY", str(made / "certs" / "agent.tb0.key"))
    assert SessionConfig.from_env().tls_cert.endswith("agent.tb0.pem")
    for private in ("certs/agent.tb0.key", "credentials/agent.tb0"):
        assert stat.S_IMODE((made / private).stat().st_mode) == 0o600, private
    issued = x509.load_pem_x509_certificate((made / "certs" / "agent.tb0.pem").read_bytes())
    assert issued.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "agent.tb0"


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
