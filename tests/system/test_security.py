"""The secure profile (docs/security.md): TLS, one identity per service, the topology's access control;
and the checks that hold whatever the profile (checkpoint names, the open-listen warning).

Real zenoh sessions over TLS on 127.0.0.1: a router built exactly as `sarl up --secure` builds it, and
clients authenticated as the topology's identities. Each refusal is checked beside the same message from
the identity that may send it, so a test cannot pass because nothing gets through at all.
"""

from __future__ import annotations

import contextlib
import io
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh

from deploy.certs import make_material
from deploy.secure import SecureProfile, identities
from deploy.supervisor import Supervisor
from sarl.status import gather
from schemas import keys
from schemas.messages import LearnerCommand, LearnerStatus
from schemas.topology import load_topology
from services.queries import query
from services.session import SessionConfig, open_session, read_credentials
from services.view.process import ViewProcess
from tests.helpers import Host, error_text, free_port, learner_status, service_env, stop, tls, wait_until

pytestmark = pytest.mark.timeout(240)
ROOT = Path(__file__).resolve().parents[2]
TOPOLOGY = load_topology()


def _as(secrets: Path, identity: str | None, port: int, password: str | None = None, endpoint: str | None = None):
    """A client session of `identity` (None: no credentials); raises ConnectionError if refused."""
    user = None
    if identity is not None:
        user, real = read_credentials(secrets / "credentials" / identity)
        password = password or real
    cfg = SessionConfig(connect=(endpoint or tls(port),), user=user, password=password, tls_ca=str(secrets / "ca.pem"))
    return open_session(cfg)


class Network:
    """A router built as `sarl up` builds it (`secure`: as `sarl up --secure` does) on a free port, the
    tokens it sees, and `connect(identity)`: a client session as that identity (the open profile has no
    identities: every client is anyone)."""

    def __init__(self, secrets: Path, secure: bool, extra: dict[str, str | None] | None = None):
        self.secrets, self.secure, self.port = secrets, secure, free_port()
        if secure:
            profile = SecureProfile(secrets, (tls(self.port),))
            settings = {**profile.router_settings(TOPOLOGY), **(extra or {})}  # extra: a test's changes
            settings = {k: v for k, v in settings.items() if v is not None}  # (None: that setting left out)
            cfg = SessionConfig(mode="router", connect=(), listen=profile.listen, extra=settings)
        else:
            cfg = SessionConfig(mode="router", connect=(), listen=(f"tcp/127.0.0.1:{self.port}",))
        self.session = open_session(cfg)
        self.tokens: set[str] = set()
        self.seen = threading.Condition()
        self.session.liveliness().declare_subscriber(keys.ALIVE_ALL, self._on_token, history=True)

    def _on_token(self, sample) -> None:
        with self.seen:
            (self.tokens.add if sample.kind == zenoh.SampleKind.PUT else self.tokens.discard)(str(sample.key_expr))
            self.seen.notify_all()

    def connect(self, identity: str):
        if self.secure:
            return _as(self.secrets, identity, self.port)
        return open_session(SessionConfig(connect=(f"tcp/127.0.0.1:{self.port}",)))

    def close(self) -> None:
        self.session.close()


@pytest.fixture()
def secure_router(secrets):
    """The router of `sarl up --secure` on a free port; yields (port, tokens it sees, their condition)."""
    net = Network(secrets, secure=True)
    try:
        yield net.port, net.tokens, net.seen
    finally:
        net.close()


@pytest.fixture(params=["open", "secure"])
def network(request, secrets):
    """Each attack under both profiles: it gets through the open one and not the secure one."""
    net = Network(secrets, secure=request.param == "secure")
    try:
        yield net
    finally:
        net.close()


# ---------------------------------------------------------------------------------- connecting


def test_no_credentials_a_wrong_password_and_plain_tcp_cannot_connect(secrets, secure_router):
    port, _, _ = secure_router
    with _as(secrets, "teleop.tb0", port):  # the control: the right password over TLS gets in
        pass
    refused = {
        "no credentials": lambda: _as(secrets, None, port),
        "wrong password": lambda: _as(secrets, "teleop.tb0", port, password="not-the-password"),
        "another identity's password": lambda: _as(
            secrets, "learner", port, password=read_credentials(secrets / "credentials" / "teleop.tb0")[1]
        ),
        "another robot's password": lambda: _as(
            secrets, "teleop.tb1", port, password=read_credentials(secrets / "credentials" / "teleop.tb0")[1]
        ),
        "plain tcp to the TLS port": lambda: _as(secrets, "teleop.tb0", port, endpoint=f"tcp/127.0.0.1:{port}"),
    }
    for what, attempt in refused.items():
        with pytest.raises(ConnectionError, match="refused this session's credentials or TLS certificate"):
            attempt().close()
            pytest.fail(f"{what}: connected")


def test_a_client_without_the_deployments_ca_does_not_trust_the_router(secrets, secure_router, tmp_path):
    port, _, _ = secure_router
    other = tmp_path / "other"
    make_material(other, ["teleop.tb0"])
    user, password = read_credentials(secrets / "credentials" / "teleop.tb0")
    cfg = SessionConfig(connect=(tls(port),), user=user, password=password, tls_ca=str(other / "ca.pem"))
    with pytest.raises(ConnectionError, match=r"no zenoh router answers.*TLS certificate"):
        open_session(cfg).close()


# ------------------------------------------------------------------------------- access control


class _Received:
    """The payloads a session receives on `key`, in arrival order."""

    def __init__(self, session, key: str):
        self.got: list[bytes] = []
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        with self.cond:
            self.got.append(sample.payload.to_bytes())
            self.cond.notify_all()

    def wait(self, payload: bytes, timeout: float) -> bool:
        """True once `payload` has arrived, False if `timeout` s pass first."""
        with self.cond:
            return wait_until(self.cond, lambda: payload in self.got, timeout)

    def until(self, payload: bytes, send, timeout: float = 10.0) -> bool:
        """Send (`send()`) until `payload` arrives: the subscription may not be in place at first."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            send()
            if self.wait(payload, 0.2):
                return True
        return False


@pytest.mark.parametrize(
    ("key", "subscriber", "publisher"),
    [
        (keys.agent_trajectory("tb0"), "learner", "agent.tb0"),  # a forged trajectory, or a seq of 2**62
        (keys.env_action("tb0"), "environment.tb0", "agent.tb0"),
        (keys.learner_policy("reinforce", 1), "agent.tb0", "learner"),  # the policy a robot follows
        (keys.learner_ack("tb0"), "agent.tb0", "learner"),
    ],
)
def test_an_authenticated_teleop_cannot_publish_what_is_not_cmd_vel(network, key, subscriber, publisher):
    assert _forged_put_arrives(network, key, key, subscriber, "teleop.tb0", publisher) == (not network.secure)


def _forged_put_arrives(network, key: str, subscribed: str, subscriber: str, sender: str, rightful: str) -> bool:
    """Whether `sender`'s put on `key` reaches `subscriber` (subscribed to `subscribed`); the `rightful`
    identity's puts before and after it are the control that anything gets through at all."""
    with network.connect(subscriber) as sink, network.connect(sender) as other, network.connect(rightful) as own:
        received = _Received(sink, subscribed)
        assert received.until(b"genuine", lambda: own.put(key, b"genuine")), f"{rightful} cannot publish {key}"
        other.put(key, b"forged")
        own.put(key, b"after")
        assert received.wait(b"after", 10)
        # open: the forged put arrives (waited for as long as it takes); secure: it has not after 0.5 s more
        return received.wait(b"forged", 0.5 if network.secure else 10)


def _forged_action_arrives(network, sender) -> bool:
    """Whether an Action that `sender`'s session publishes reaches the environment; the agent's genuine
    ones before and after it are the control that the environment hears at all."""
    action = keys.env_action("tb1")
    with network.connect("environment.tb1") as env, network.connect("agent.tb1") as agent:
        actions = _Received(env, action)
        assert actions.until(b"genuine", lambda: agent.put(action, b"genuine"))
        sender.put(action, b"forged")
        agent.put(action, b"after")
        assert actions.wait(b"after", 10)
        return actions.wait(b"forged", 0.5 if network.secure else 10)


def _query_answered(network, asker, key: str, server: str, rightful: str) -> bool:
    """Whether `asker`'s query on `key` reaches `server`; the `rightful` identity's reaching it is the
    control that the server answers at all."""
    with network.connect(server) as serving, network.connect(rightful) as control:
        serving.declare_queryable(key, lambda q: q.reply(key, b"ok"))
        deadline = time.monotonic() + 10
        while not (answered := _replies(control, key)) and time.monotonic() < deadline:
            pass
        assert answered, f"{server} answers nobody"
        return _replies(asker, key) != []


def test_the_recorder_hears_every_robots_state_and_may_send_nothing(network):
    """`sarl record`'s identity: env/state of any robot reaches it; what it publishes reaches nobody and its
    queries reach no server (a task request could apply a task)."""
    state = keys.env_state("tb1")
    with network.connect("recorder") as recorder, network.connect("environment.tb1") as env:
        heard = _Received(recorder, state)
        assert heard.until(b"state", lambda: env.put(state, b"state")), "the recorder hears no StepResult"
        assert _forged_action_arrives(network, recorder) == (not network.secure)
        answered = _query_answered(network, recorder, keys.world_task("tb0"), "world_control", "agent.tb0")
        assert answered == (not network.secure)


def test_the_viewer_hears_the_robots_and_the_learner_and_may_send_nothing(network):
    """`sarl view`'s identity: states, tasks, metrics and policies reach it; what it publishes reaches
    nobody and its queries reach no server."""
    heard_keys = [(keys.env_state("tb1"), "environment.tb1"), (keys.env_world("tb1"), "environment.tb1"),
                  (keys.agent_metrics("tb1"), "agent.tb1"), (keys.learner_policy("pg-ella", 3), "learner")]  # fmt: skip
    with network.connect("viewer") as viewer:
        for key, publisher in heard_keys:
            with network.connect(publisher) as source:
                heard = _Received(viewer, key)
                assert heard.until(b"data", lambda s=source, k=key: s.put(k, b"data")), f"the viewer hears no {key}"
        assert _forged_action_arrives(network, viewer) == (not network.secure)
        answered = _query_answered(network, viewer, keys.LEARNER_CONTROL, "learner", "operator")
        assert answered == (not network.secure)


def test_teleop_drives_the_robot_with_cmd_vel(secrets, secure_router):
    port, _, _ = secure_router
    with _as(secrets, "environment.tb0", port) as env, _as(secrets, "teleop.tb0", port) as teleop:
        received = _Received(env, keys.env_cmd_vel("tb0"))
        assert received.until(b"twist", lambda: teleop.put(keys.env_cmd_vel("tb0"), b"twist"))


def _replies(session, key: str, payload: bytes = b"") -> list:
    return [r for r in session.get(key, payload=payload, timeout=1.5) if r.ok is not None]


@pytest.mark.parametrize(
    ("key", "server", "rightful"),
    [
        (keys.LEARNER_CONTROL, "learner", "operator"),  # swap, checkpoint
        (keys.env_reset("tb0"), "environment.tb0", "agent.tb0"),  # reset the robot
        (keys.world_task("tb0"), "world_control", "agent.tb0"),  # change the task
    ],
)
def test_only_the_identity_the_topology_names_sends_a_query(network, key, server, rightful):
    asked: list[bytes] = []
    others = [  # another robot's agent among them: it may not reset tb0 or change its task
        "teleop.tb0",
        *(
            i
            for i in ("agent.tb1", "agent.tb0", "environment.tb0", "world_control", "operator")
            if i not in (server, rightful)
        ),
    ]
    with network.connect(server) as serving:

        def serve(q) -> None:
            asked.append(q.payload.to_bytes() if q.payload is not None else b"")
            q.reply(key, b"ok")

        serving.declare_queryable(key, serve)
        with network.connect(rightful) as s:
            deadline = time.monotonic() + 10
            while not _replies(s, key, rightful.encode()) and time.monotonic() < deadline:
                pass
        for identity in others:
            with network.connect(identity) as s:
                assert (_replies(s, key, identity.encode()) != []) == (not network.secure), identity
    assert rightful.encode() in asked
    assert (set(asked) == {rightful.encode()}) == network.secure, asked  # secure: nobody else reached it


def test_a_forged_liveliness_token_from_another_identity_is_refused(network):
    forged, genuine = keys.alive("learner", "0"), keys.alive("teleop", "tb0")
    with network.connect("teleop.tb0") as teleop:
        held = [teleop.liveliness().declare_token(forged), teleop.liveliness().declare_token(genuine)]
        with network.seen:
            assert network.seen.wait_for(lambda: genuine in network.tokens, timeout=10), network.tokens
            passed = network.seen.wait_for(lambda: forged in network.tokens, timeout=0.5 if network.secure else 10)
        assert passed == (not network.secure), network.tokens
        del held
    with network.connect("learner") as learner:
        held = learner.liveliness().declare_token(forged)  # the learner's own token: the control
        with network.seen:
            assert network.seen.wait_for(lambda: forged in network.tokens, timeout=10), network.tokens
        del held


ADMIN_ON, NO_ACL = {"adminspace/enabled": "true"}, {"access_control": None}


@pytest.mark.parametrize(
    ("router", "change", "answers"),
    [
        ("as sarl up --secure builds it", {}, False),
        ("with its admin space on", ADMIN_ON, False),  # the access control alone keeps it closed
        ("with its admin space on and no access control", {**ADMIN_ON, **NO_ACL}, True),  # the control
    ],
)
def test_the_admin_space_is_closed_to_every_identity(secrets, router, change, answers):
    """`@/**` from each identity over TLS: the secure router answers no one, and would not with its admin
    space on either; with both of its closures undone it answers every one (the control: the query does
    reach a router that answers, so the closed cases cannot pass by reaching nothing)."""
    net = Network(secrets, secure=True, extra=change)
    try:
        for identity in ("teleop.tb0", "operator"):
            with net.connect(identity) as s:
                # a session answers about its own transports itself; only the router can answer beside it
                others = [r for r in _replies(s, "@/**") if str(r.replier_id.zid) != str(s.zid())]
                routers = {str(r.replier_id.zid) for r in others}
                assert routers == ({str(net.session.zid())} if answers else set()), (router, identity, routers)
    finally:
        net.close()


# ------------------------------------------------------------------ one robot's identity, another's keys


@pytest.mark.parametrize(
    ("key", "subscribed", "subscriber", "sender", "rightful"),
    [  # subscribed: the key expression the real subscriber declares (the learner hears every robot)
        (keys.agent_trajectory("tb1"), keys.AGENT_TRAJECTORY_ALL, "learner", "agent.tb0", "agent.tb1"),
        (keys.agent_metrics("tb1"), keys.AGENT_METRICS_ALL, "operator", "agent.tb0", "agent.tb1"),
        (keys.env_action("tb1"), keys.env_action("tb1"), "environment.tb1", "agent.tb0", "agent.tb1"),
        # a receipt: tb1's agent would drop a trajectory the learner never had from its outbox
        (keys.learner_ack("tb1"), keys.learner_ack("tb1"), "agent.tb1", "agent.tb0", "learner"),
        (keys.env_cmd_vel("tb1"), keys.env_cmd_vel("tb1"), "environment.tb1", "teleop.tb0", "teleop.tb1"),
        # tb0's ROS 2 bridge drives tb0 only (docs/ros2.md, "Secure profile")
        (keys.env_cmd_vel("tb1"), keys.env_cmd_vel("tb1"), "environment.tb1", "ros2_bridge.tb0", "ros2_bridge.tb1"),
    ],
)
def test_a_robots_identity_cannot_publish_for_another_robot(network, key, subscribed, subscriber, sender, rightful):
    assert _forged_put_arrives(network, key, subscribed, subscriber, sender, rightful) == (not network.secure)


def test_another_robots_environment_is_not_asked_for_a_reset(network):
    """tb0's environment serving tb1's reset key: under the secure profile the router never routes tb1's
    resets to it, while tb1's own environment answers them."""
    key, reached_tb0 = keys.env_reset("tb1"), []

    def ask(agent) -> set[bytes]:
        return {r.ok.payload.to_bytes() for r in agent.get(key, target=zenoh.QueryTarget.ALL, timeout=1.5) if r.ok}

    with network.connect("environment.tb1") as own, network.connect("environment.tb0") as other:
        own.declare_queryable(key, lambda q: q.reply(key, b"tb1"))
        other.declare_queryable(key, lambda q: (reached_tb0.append(1), q.reply(key, b"tb0")))
        with network.connect("agent.tb1") as agent:
            deadline, answered = time.monotonic() + (4 if network.secure else 10), set()
            while answered != {b"tb1", b"tb0"} and time.monotonic() < deadline:
                answered |= ask(agent)  # the secure profile: 4 s of tb1's resets, none reaching tb0
    assert b"tb1" in answered, "tb1's environment answers nobody"
    assert (b"tb0" in answered) == (bool(reached_tb0)) == (not network.secure), answered


def test_every_rightful_message_gets_through_on_both_robots(secrets, secure_router):
    """The controls of the refusals above, for each robot: its agent, environment and teleop reach what
    the topology gives them on their own robot's keys, and world_control and the learner reach both."""
    port, _, _ = secure_router

    def heard(subscriber: str, publisher: str, key: str, subscribed: str | None = None) -> bool:
        with _as(secrets, subscriber, port) as sink, _as(secrets, publisher, port) as source:
            return _Received(sink, subscribed or key).until(b"ok", lambda: source.put(key, b"ok"))

    def answered(server: str, asker: str, key: str, served: str | None = None) -> bool:
        with _as(secrets, server, port) as serving, _as(secrets, asker, port) as asking:
            serving.declare_queryable(served or key, lambda q: q.reply(key, b"ok"))
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                if _replies(asking, key):
                    return True
            return False

    for robot in ("tb0", "tb1"):
        agent, env, teleop = f"agent.{robot}", f"environment.{robot}", f"teleop.{robot}"
        assert heard("learner", agent, keys.agent_trajectory(robot), keys.AGENT_TRAJECTORY_ALL), robot
        assert heard("viewer", agent, keys.agent_metrics(robot), keys.AGENT_METRICS_ALL), robot
        assert heard("recorder", env, keys.env_state(robot), keys.KEYS["env_state"].selector()), robot
        assert heard(agent, "learner", keys.learner_ack(robot)), robot
        assert heard(agent, "learner", keys.learner_policy("reinforce", 2)), robot
        assert heard(agent, env, keys.env_state(robot)), robot
        assert heard(env, agent, keys.env_action(robot)), robot
        assert heard(env, teleop, keys.env_cmd_vel(robot)), robot
        assert heard(teleop, env, keys.env_state(robot)), robot
        assert answered(env, agent, keys.env_reset(robot)), robot
        assert answered("world_control", agent, keys.world_task(robot), keys.WORLD_TASK_ALL), robot
        assert answered(env, "world_control", keys.env_task(robot)), robot


def test_a_service_under_another_robots_credentials_stops_in_one_line(secrets):
    """`sarl teleop --robot tb1` with tb0's teleop credentials: refused before it connects, naming both."""
    env = {**service_env(free_port()), "SARL_ZENOH_CREDENTIALS": str(secrets / "credentials" / "teleop.tb0")}
    run = subprocess.run([sys.executable, "-m", "sarl.cli", "teleop", "--robot", "tb1", "--keys", "i"], cwd=ROOT,
                         env=env, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert run.returncode == 1 and "Traceback" not in run.stderr, run.stderr
    assert "are those of 'teleop.tb0', but this teleop serves robot 'tb1'" in run.stderr, run.stderr
    assert "credentials/teleop.tb1" in run.stderr


def test_sarl_up_secure_refuses_a_robot_without_an_identity(secrets, tmp_path):
    def up(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "sarl.cli", "up", "--secure", *argv], cwd=ROOT,
                              capture_output=True, text=True, timeout=60)  # fmt: skip

    run = up("--secrets", str(secrets), "--robots", "tb0,tb5")
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    assert "robot 'tb5' has no identity in" in run.stderr and "it holds robots tb0, tb1" in run.stderr, run.stderr
    old = tmp_path / "old"
    make_material(old, ["environment", "world_control", "learner", "agent", "teleop", "operator", "viewer"])
    run = up("--secrets", str(old))  # made before identities were per robot
    assert run.returncode == 2 and "robot 'tb0' has no identity" in run.stderr, run.stderr
    assert "no per-robot identities" in run.stderr
    run = up("--secrets", str(secrets), "--robots", "tb0,tb 1")
    assert run.returncode == 2 and "robot id 'tb 1' does not match" in run.stderr, run.stderr


# ----------------------------------------------------------------------------------- mutual TLS


@pytest.fixture(scope="module")
def mtls_secrets(tmp_path_factory):
    out = tmp_path_factory.mktemp("mtls") / "secrets"
    make_material(out, identities(TOPOLOGY, ("tb0", "tb1")), mtls=True)
    return out


def _with_cert(secrets: Path, identity: str, port: int, cert_of: str | None):
    """A session of `identity` (its password) showing `cert_of`'s client certificate (None: none)."""
    user, password = read_credentials(secrets / "credentials" / identity)
    cert = {} if cert_of is None else {"tls_cert": str(secrets / "certs" / f"{cert_of}.pem"),
                                      "tls_key": str(secrets / "certs" / f"{cert_of}.key")}  # fmt: skip
    cfg = SessionConfig(connect=(tls(port),), user=user, password=password, tls_ca=str(secrets / "ca.pem"), **cert)
    return open_session(cfg)


def test_mutual_tls_requires_each_identitys_own_certificate(mtls_secrets):
    """`sarl certs --mtls`: the router requires a client certificate from the deployment's CA whose
    name is the session's user: without one a session cannot connect, and with another identity's one
    what it sends reaches nobody."""
    profile = SecureProfile(mtls_secrets, (tls(free_port()),))
    assert profile.mtls and "SARL_ZENOH_TLS_CERT" in profile.service_env("agent.tb1")
    port = int(profile.listen[0].rsplit(":", 1)[1])
    router = open_session(SessionConfig(mode="router", connect=(), listen=profile.listen,
                                        extra=profile.router_settings(TOPOLOGY)))  # fmt: skip
    key = keys.agent_trajectory("tb1")
    try:
        with pytest.raises(ConnectionError, match="refused this session's credentials or TLS certificate"):
            _with_cert(mtls_secrets, "agent.tb1", port, None).close()
        with (
            _with_cert(mtls_secrets, "learner", port, "learner") as learner,
            _with_cert(mtls_secrets, "agent.tb1", port, "agent.tb1") as own,
            _with_cert(mtls_secrets, "agent.tb1", port, "teleop.tb1") as borrowed,  # a stolen password, alone
        ):
            received = _Received(learner, key)
            assert received.until(b"genuine", lambda: own.put(key, b"genuine"))
            borrowed.put(key, b"forged")
            own.put(key, b"after")
            assert received.wait(b"after", 10) and not received.wait(b"forged", 0.5), received.got
    finally:
        router.close()


def test_the_supervisor_starts_every_service_under_mutual_tls(mtls_secrets):
    """`sarl up --secure` with `sarl certs --mtls` secrets: each child gets its own certificate, connects,
    and announces itself (a child without one could not connect, and the start would time out)."""
    log = io.StringIO()
    profile = SecureProfile(mtls_secrets, (tls(free_port()),))
    sup = Supervisor(robots=("tb0", "tb1"), skip=("agent",), out=log, secure=profile)
    try:
        sup.start()
        assert "all services ready" in log.getvalue(), log.getvalue()
        assert {keys.alive("environment", "tb1"), keys.alive("learner", "0")} <= sup.alive, sup.alive
    finally:
        sup.stop()


# ------------------------------------------------------------------------------------ secrets


def test_sarl_certs_makes_the_secrets_once_and_says_where(tmp_path):
    out = tmp_path / "made"

    def certs(*extra: str) -> subprocess.CompletedProcess:
        argv = [sys.executable, "-m", "sarl.cli", "certs", str(out), *extra]
        return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=60)

    made = certs("--host", "robot.local", "--robots", "tb0,tb1")
    assert made.returncode == 0, made.stderr
    assert str(out / "credentials" / "teleop.tb1") in made.stdout
    made_for = sorted(p.name for p in (out / "credentials").iterdir())
    assert made_for == sorted(identities(TOPOLOGY, ("tb0", "tb1")))
    assert {"agent.tb0", "agent.tb1", "environment.tb1", "teleop.tb0", "learner", "operator"} <= set(made_for)
    again = certs()
    assert again.returncode == 2 and "already exists" in again.stderr and "Traceback" not in again.stderr
    bad = certs("--days", "0")
    assert bad.returncode == 2 and "--days must be >= 1" in bad.stderr
    out = tmp_path / "bad-robot"
    bad = certs("--robots", "tb0,tb/1")
    assert bad.returncode == 2 and "robot id 'tb/1' does not match the topology's robot_pattern" in bad.stderr
    assert not out.exists()  # nothing written for a refused fleet


# ----------------------------------------------------------------------------- checkpoint names


# -------------------------------------------------------------------------- the whole system


def test_sarl_up_secure_without_its_secrets_is_one_line_and_exit_2(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "sarl.cli", "up", "--secure", "--secrets", str(tmp_path / "none")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert "is missing: make the secrets with `sarl certs" in run.stderr


@pytest.mark.timeout(360)
def test_the_system_trains_under_the_secure_profile_with_the_learner_in_another_namespace(tmp_path):
    """`sarl up --secure --no-learner --robots tb0,tb1` here, each robot's services under that robot's
    identities, the learner in its own network namespace over TLS with its own identity; both robots' runs
    complete, and the operator (and only it) checkpoints the learner by name."""
    port, log = free_port(), io.StringIO()
    with Host() as host:
        secrets = tmp_path / "secrets"
        make_material(secrets, identities(TOPOLOGY, ("tb0", "tb1")), hosts=(host.robot_ip,))
        profile = SecureProfile(secrets, (tls(port), tls(port, host.robot_ip)))
        sup = Supervisor(
            robots=("tb0", "tb1"),  # each robot's services under that robot's own identities
            skip=("learner",),
            out=log,
            extra_args={"agent": ["--episodes", "3", "--user-episodes", "1"]},
            remote_timeout=60,
            secure=profile,
        )
        base_env = {k: v for k, v in service_env(port).items() if not k.startswith("SARL_ZENOH")}
        env = {**base_env, **profile.service_env("learner")}
        # the view under the viewer identity, up once the router is and before any robot drives (the agents
        # run as soon as they start: a view started after them on a busy host heard nothing)
        view = ViewProcess()
        up_first = lambda _: view.start(tls(port), {**base_env, **profile.service_env("viewer")})  # noqa: E731
        starter = threading.Thread(target=sup.start, kwargs={"on_router": up_first}, daemon=True)
        starter.start()
        argv = ["learner", "--algorithm", "reinforce", "--checkpoint-dir", str(tmp_path / "learner")]
        learner, outputs = host.sarl([*argv, "--connect", tls(port, host.robot_ip)], env), []
        try:
            starter.join(timeout=150)
            assert not starter.is_alive() and "all services ready" in log.getvalue(), log.getvalue()
            assert "secure profile" in log.getvalue()
            host.assert_apart(port)  # the learner that made the start possible is on another network stack
            runner = threading.Thread(target=sup.run, kwargs={"until": lambda: sup.finished("agent")}, daemon=True)
            runner.start()
            runner.join(timeout=240)
            assert sup.finished("agent"), log.getvalue()[-3000:]
            viewed = view.finish()  # the viewer identity drew the robots' episodes
            drawn = {robot: int(n) for robot, n in re.findall(r"(tb[01]): (\d+) episodes", viewed or "")}
            assert view.proc.returncode == 0 and drawn.keys() == {"tb0", "tb1"}, view.lines  # 15 episodes each ran
            assert all(1 <= n <= 15 for n in drawn.values()), view.lines
            with _as(secrets, "operator", port) as operator:
                status = learner_status(operator, 15)
                command = LearnerCommand(command="checkpoint", path="secure-run")
                written = query(operator, keys.LEARNER_CONTROL, command, LearnerStatus, 30).checkpoint_path
                # the operator laptop's teleop drives the robot, and `sarl status` sees every service
                teleop_env = {**env, **profile.service_env("teleop.tb0")}
                teleop = subprocess.run(
                    [sys.executable, "-m", "sarl.cli", "teleop", "--keys", "i" * 10, "--connect", tls(port)],
                    env=teleop_env,
                    capture_output=True,
                    text=True,
                    timeout=60,
                )
                assert teleop.returncode == 0, teleop.stdout + teleop.stderr
                alive, statuses = gather(operator, 2.0)
            answered = {f"{st.service}/{st.instance}": st for st in statuses}
        finally:
            with contextlib.ExitStack() as cleanup:  # each runs even when one before it raises
                cleanup.callback(lambda: outputs.append(stop(learner)))  # (callbacks run last-in first)
                cleanup.callback(sup.stop)
                cleanup.callback(view.finish)
    rc, out = outputs[0]
    assert status is not None and status.trajectories_consumed == 30 and "lost 0" in status.message, status
    assert written == str(tmp_path / "learner" / "named" / "secure-run")
    assert (Path(written) / "reinforce.npz").is_file()
    expected = {"environment/tb0", "environment/tb1", "world_control/0", "learner/0"}
    assert expected <= set(alive) & set(answered), (alive, answered)
    assert answered["environment/tb0"].figures["commands_taken"] > 0, answered["environment/tb0"]
    assert rc == 0, out
    assert "--link" not in " ".join(" ".join(c.argv) for c in sup.children)  # no unauthenticated peer link


def test_the_learner_refuses_checkpoint_paths_and_planted_symlinks_over_the_wire(services_net, tmp_path):
    """The attacks of the open profile on the file system, sent as learner commands to a real learner
    (running as root here): each is refused with a reply that names the rule, and nothing is written
    outside its checkpoint directory."""
    from services.queries import QueryError
    from tests.helpers import spawn

    port, session, tokens = services_net
    checkpoints, outside = tmp_path / "ck", tmp_path / "outside"
    outside.mkdir()
    learner = spawn(["learner", "--algorithm", "reinforce", "--checkpoint-dir", str(checkpoints)], port)
    try:
        assert tokens.wait(keys.alive("learner", "0"))

        def checkpoint(name: str) -> LearnerStatus:
            return query(session, keys.LEARNER_CONTROL, LearnerCommand(command="checkpoint", path=name), LearnerStatus)

        def refusal(path: str) -> str:  # sent as raw msgpack: the client-side schema would stop a long one
            payload = msgpack.packb({"command": "checkpoint", "path": path})
            replies = list(session.get(keys.LEARNER_CONTROL, payload=payload, timeout=10))
            assert len(replies) == 1 and replies[0].err is not None, path
            return error_text(replies[0])

        for path in (str(outside / "x"), str(tmp_path / "a/evil/../x")):
            assert "path" in refusal(path)
        for path in ("../outside/x", f"a/../../{outside.name}", "/etc"):
            assert "not a path" in refusal(path), refusal(path)
            with pytest.raises(QueryError, match="not a path"):
                checkpoint(path)
        (checkpoints / "named").mkdir(parents=True, exist_ok=True)
        (checkpoints / "named" / "planted").symlink_to(outside)
        with pytest.raises(QueryError, match="a symlink is not followed"):
            checkpoint("planted")
        good = checkpoint("before-swap")
        assert good.checkpoint_path == str(checkpoints / "named" / "before-swap")
    finally:
        rc, out = stop(learner)
    assert rc == 0, out
    assert list(outside.iterdir()) == [] and not (tmp_path / "a").exists()
    assert (checkpoints / "named" / "before-swap" / "reinforce.npz").is_file()
