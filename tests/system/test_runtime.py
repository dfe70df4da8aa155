"""The shared service runtime on real zenoh: the topology's key rules, the inbox in each receive mode, the
peer link, the signal-safe stop, and crash-safe writes."""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest
import zenoh

from schemas import keys
from schemas.codec import encode
from schemas.messages import Action, ResetRequest, StepResult
from services.inbox import PACES, RECEIVE_MODES, Inbox, Wait
from services.queries import reply_ok
from services.runtime import ServiceRuntime, UndeclaredKey
from services.session import SessionConfig, open_session, peer_socket, with_peer_link
from tests.helpers import client, endpoint, error_text, free_port, router

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def net():
    port = free_port()
    with router(port):
        yield port


def test_the_runtime_refuses_keys_the_topology_does_not_give(net):
    with ServiceRuntime("environment", "tb3", SessionConfig(connect=(endpoint(net),)), handle_signals=False) as rt:
        rt.publisher(keys.env_state("tb3"))  # its own
        with pytest.raises(UndeclaredKey, match=r"environment publishes sarl/tb4/env/state.*topology"):
            rt.publisher(keys.env_state("tb4"))  # another robot's
        with pytest.raises(UndeclaredKey, match="publishes"):
            rt.put(keys.agent_trajectory("tb3"), Action(episode=0, step=0))
        with pytest.raises(UndeclaredKey, match="queries"):
            rt.query(keys.LEARNER_CONTROL, None, StepResult)
    with ServiceRuntime("learner", "0", SessionConfig(connect=(endpoint(net),)), handle_signals=False) as rt:
        rt.subscribe(keys.AGENT_TRAJECTORY_ALL, lambda s: None)  # every robot's, as the topology says
        with pytest.raises(UndeclaredKey, match="subscribes"):
            rt.subscribe("sarl/**", lambda s: None)  # broader than allowed


def _until_subscribed(session, key: str, probe: bytes, inbox: Inbox) -> None:
    """Put `probe` until the inbox has one: the subscription has then reached the router."""
    deadline = time.monotonic() + 10
    while inbox.next(timeout=0.05) is None:
        assert time.monotonic() < deadline, f"{key}: the subscription never reached the router"
        session.put(key, probe)
    while inbox.next(timeout=0.1) is not None:  # the other probes on the way
        pass


@pytest.mark.parametrize("receive", RECEIVE_MODES)
def test_the_inbox_takes_jobs_from_several_sources_and_drops_malformed_ones(net, receive):
    with (
        ServiceRuntime("environment", "tb5", SessionConfig(connect=(endpoint(net),)), handle_signals=False) as rt,
        client(net) as other,
    ):
        inbox = Inbox(rt, receive, Wait(spin=0.001))

        def step(sample):
            action = rt.decode_or_drop(Action, sample.payload.to_bytes(), "env/action")
            return None if action is None else ("step", action)

        def reset(q):
            req = rt.decode_query(q, ResetRequest, "env/reset")
            return None if req is None else ("reset", req, q)

        inbox.subscribe(keys.env_action("tb5"), step, ring=8)
        inbox.serve(keys.env_reset("tb5"), reset)
        _until_subscribed(other, keys.env_action("tb5"), encode(Action(episode=0, step=99)), inbox)
        t0 = time.perf_counter()
        assert inbox.next(timeout=0.2) is None and time.perf_counter() - t0 >= 0.19  # nothing came
        other.put(keys.env_action("tb5"), b"\xc1 not msgpack")
        other.put(keys.env_action("tb5"), encode(Action(episode=1, step=3)))
        job = inbox.next(timeout=5)
        assert job is not None and job[0] == "step" and job[1].step == 3
        assert rt.dropped["env/action"] == 1  # the malformed one was counted, not returned
        replies = other.get(keys.env_reset("tb5"), payload=encode(ResetRequest(episode=2, seed=1)), timeout=5)
        job = inbox.next(timeout=5)
        assert job is not None and job[0] == "reset" and job[1].episode == 2
        reply_ok(job[2], keys.env_reset("tb5"), Action(episode=2, step=0))
        assert [r.ok is not None for r in replies] == [True]
        bad = other.get(keys.env_reset("tb5"), payload=b"junk", timeout=5)
        assert inbox.next(timeout=0.5) is None  # a malformed query becomes no job ...
        answers = list(bad)
        assert len(answers) == 1 and answers[0].err is not None  # ... but an error reply with the reason
        assert error_text(answers[0]).startswith("invalid: malformed ResetRequest")
        assert rt.dropped["env/reset"] == 1
        rt.stop()
        t0 = time.perf_counter()
        assert inbox.next(timeout=30) is None  # a stopping service is not kept waiting ...
        assert time.perf_counter() - t0 < 1.0  # ... the 30 s it asked for


@pytest.mark.parametrize("pace", sorted(PACES))
def test_every_pace_takes_a_job_that_arrives_mid_wait(net, pace):
    with (
        ServiceRuntime("agent", "tb8", SessionConfig(connect=(endpoint(net),)), handle_signals=False) as rt,
        client(net) as other,
    ):
        inbox = Inbox(rt, "channel", PACES[pace]["agent"])
        inbox.subscribe(keys.env_state("tb8"), lambda s: s.payload.to_bytes())
        _until_subscribed(other, keys.env_state("tb8"), b"probe", inbox)
        inbox._typical_wait = 0.02  # as if results usually took 20 ms: naps and late spins are planned
        for i in range(3):
            other.put(keys.env_state("tb8"), f"r{i}".encode())
            assert inbox.next(timeout=5) == f"r{i}".encode()
        assert inbox.next(timeout=0.05) is None


def test_peer_link_connects_the_pair_directly_in_a_private_directory(net, tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    monkeypatch.setenv("SARL_RUN_DIR", str(run_dir))
    base = SessionConfig(connect=(endpoint(net),))
    sock = peer_socket("tb6", endpoint(net))
    assert sock.parent == run_dir and (run_dir.stat().st_mode & 0o777) == 0o700
    assert peer_socket("tb6", endpoint(free_port())) != sock  # another router, another socket
    env = open_session(with_peer_link(base, sock, serve=True))
    agent = open_session(with_peer_link(base, sock, serve=False))
    try:
        assert sock.is_socket()
        deadline = time.monotonic() + 10
        while env.info.zid() not in list(agent.info.peers_zid()) and time.monotonic() < deadline:
            time.sleep(0.02)  # polling zenoh's link table, with a deadline
        assert env.info.zid() in list(agent.info.peers_zid())  # a direct link, not only via the router
        assert list(agent.info.routers_zid())  # and the router for everything else
        got = agent.declare_subscriber(keys.env_state("tb6"), zenoh.handlers.FifoChannel(64))
        deadline, sample = time.monotonic() + 10, None
        while sample is None and time.monotonic() < deadline:  # until the subscription has reached the env
            env.put(keys.env_state("tb6"), b"x")
            time.sleep(0.01)  # polling the channel between puts, with a deadline
            sample = got.try_recv()
        assert sample is not None and sample.payload.to_bytes() == b"x"
        got.undeclare()
    finally:
        agent.close()
        env.close()
    os.chmod(run_dir, 0o755)  # anyone could then plant or reach the socket
    with pytest.raises(PermissionError, match="0700"):
        peer_socket("tb6", endpoint(net))


def test_a_peer_session_without_a_router_fails_fast():
    cfg = SessionConfig(mode="peer", connect=(endpoint(free_port()),), connect_timeout_ms=300)
    with pytest.raises(ConnectionError, match=f"no zenoh router answers at {cfg.connect[0]}"):
        open_session(cfg)


def test_signals_never_deadlock_a_thread_waiting_on_the_stop_event():
    """The handler may interrupt the main thread inside `stop_event.wait()`, which holds the event's own
    lock; setting the event in the handler would then deadlock. 300 signals into a tight wait loop."""
    child = textwrap.dedent(
        """
        import signal, sys, threading
        from services.runtime import set_from_signal_handler
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: set_from_signal_handler(stop))
        print("ready", flush=True)
        for _ in range(300):
            while not stop.wait(0.00001):
                pass
            stop.clear()
            print("ack", flush=True)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True, cwd=os.getcwd())
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln.strip()) for ln in proc.stdout], daemon=True).start()

    def next_line(what: str) -> str:  # each line within 10 s: a deadlocked child fails here, not at the timeout
        try:
            return lines.get(timeout=10)
        except queue.Empty:
            raise AssertionError(f"no line from the child within 10 s: {what}") from None

    try:
        assert next_line("its start") == "ready"
        for i in range(300):
            proc.send_signal(signal.SIGTERM)
            assert next_line(f"signal {i}") == "ack", f"no answer to signal {i}"
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_watchdog_stops_a_service_whose_supervisor_or_router_is_gone():
    from services.process_guard import Watchdog

    port = free_port()
    router_session = open_session(SessionConfig(mode="router", connect=(), listen=(endpoint(port),)))
    lost: list[str] = []
    event = threading.Event()

    def on_lost(reason: str) -> None:
        lost.append(reason)
        event.set()

    with client(port) as session, contextlib.ExitStack() as dogs:
        dog = Watchdog(session, os.getppid(), on_lost, grace=0.5, period=0.05).start()
        dogs.callback(dog.close)
        assert not event.wait(0.5), f"stopped with its router still up: {lost}"
        router_session.close()
        assert event.wait(10), "the watchdog never noticed the router had gone"
        assert "no router" in lost[0]
        orphaned = threading.Event()
        not_our_parent = os.getpid()
        orphan_dog = Watchdog(session, not_our_parent, lambda reason: orphaned.set(), period=0.05).start()
        dogs.callback(orphan_dog.close)
        assert orphaned.wait(5)


def test_a_byte_capped_subscription_refuses_past_its_cap_and_frees_what_it_hands_out(net):
    """Payloads waiting on a capped key never hold more than the cap (one alone is always let in): the rest
    are counted and handed to `refuse`; once taken, their bytes are free again."""
    from services.inbox import Inbox

    with (
        ServiceRuntime("learner", "0", SessionConfig(connect=(endpoint(net),)), handle_signals=False) as rt,
        client(net) as other,
    ):
        inbox, refused, both = Inbox(rt, "direct", capacity=0), [], threading.Event()

        def refuse(sample) -> None:
            refused.append(len(sample.payload))
            if len(refused) == 2:
                both.set()

        inbox.subscribe(keys.agent_trajectory("tb5"), lambda s: s.payload.to_bytes(), max_bytes=2500, refuse=refuse)
        _until_subscribed(other, keys.agent_trajectory("tb5"), b"p", inbox)
        block = zenoh.CongestionControl.BLOCK
        for size in (1000, 1000, 1000, 3000):  # the third would make 3000 waiting: refused; the big one too
            other.put(keys.agent_trajectory("tb5"), bytes(size), congestion_control=block)
        assert both.wait(10), refused
        assert refused == [1000, 3000] and inbox.held_bytes == 2000 and rt.dropped["over the byte cap"] == 2
        assert [len(inbox.next(timeout=5)) for _ in range(2)] == [1000, 1000] and inbox.held_bytes == 0
        other.put(keys.agent_trajectory("tb5"), bytes(3000), congestion_control=block)  # alone: let in
        assert len(inbox.next(timeout=5)) == 3000 and inbox.held_bytes == 0
        rt.stop()
