"""The lockstep loop over zenoh that `sarl bench transport` measures (its variants, docs/transport.md) and its
view section runs: an environment service in its own process, and the agent's rollout driving it."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sarl.bench.timing import rate
from schemas import keys
from services.agent.remote_env import RemoteEnv
from services.agent.rollout import Env, EpisodeTag, rollout
from services.inbox import PACES, Inbox, Wait
from services.policies import SIGMA_DEFAULT, THETA_USER, GaussianLinearPolicy
from services.runtime import ServiceRuntime
from services.session import SessionConfig, free_port, open_session, peer_socket, with_peer_link


@dataclass(frozen=True)
class Variant:
    name: str
    receive: str
    spin: float  # s the environment spins for the next action
    agent: Wait  # how the agent waits for a StepResult
    link: str
    shm: bool = False
    secure: bool = False


HOT, ECONOMICAL = PACES["hot"], PACES["economical"]
VARIANTS = (
    Variant("callback", "callback", 0.0, Wait(spin=0.0), "router"),
    Variant("channel", "channel", 0.0, Wait(spin=0.0), "router"),
    Variant("channel+spin", "channel", HOT["environment"].spin, HOT["agent"], "router"),
    Variant("direct+spin", "direct", HOT["environment"].spin, Wait(spin=0.0), "router"),
    Variant("peer", "channel", HOT["environment"].spin, HOT["agent"], "peer"),
    Variant("peer+shm", "channel", HOT["environment"].spin, HOT["agent"], "peer", shm=True),
    Variant("peer economical", "channel", ECONOMICAL["environment"].spin, ECONOMICAL["agent"], "peer"),
    Variant("secure", "channel", HOT["environment"].spin, HOT["agent"], "router", secure=True),
)
DEFAULT_VARIANT = "peer"
ROBOT = "bench"


def steps_of(env: Env, steps: int, rng: np.random.Generator, counter: list[int]) -> float:
    """Rollouts of π_u until at least `steps` control steps are done; returns steps/s. Two calls with
    equal generators run the very same episodes (the environment is deterministic)."""
    policy = GaussianLinearPolicy(THETA_USER, np.array(SIGMA_DEFAULT))
    done, t0 = 0, time.perf_counter()
    while done < steps:
        traj = rollout(env, policy, rng, EpisodeTag(robot=ROBOT, episode=counter[0], task=1), int(rng.integers(2**62)))
        counter[0] += 1
        done += traj.horizon
    return rate(done, time.perf_counter() - t0)


@contextlib.contextmanager
def remote_env(variant: Variant):
    """A router, the environment service in its own process, and a RemoteEnv to it from this one (the
    `secure` variant: the secure profile's router and identities, with throw-away secrets)."""
    ep = f"{'tls' if variant.secure else 'tcp'}/127.0.0.1:{free_port()}"
    env_vars = {**os.environ, "SARL_ZENOH_CONNECT": ep, "SARL_ZENOH_SHM": "1" if variant.shm else "0"}
    session, router_settings = SessionConfig(connect=(ep,), shm_all=variant.shm), {}
    with contextlib.ExitStack() as stack:  # unwinds: the environment, the router, the secrets
        if variant.secure:
            from deploy.certs import make_material
            from deploy.secure import SecureProfile, identities
            from schemas.topology import default_topology
            from services.session import read_credentials

            secrets = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sarl-bench-"))) / "secrets"
            topology = default_topology()
            make_material(secrets, identities(topology, (ROBOT,)))
            profile = SecureProfile(secrets, (ep,))
            router_settings = profile.router_settings(topology)
            env_vars.update(profile.service_env(topology.spec("environment").identity(ROBOT)))
            user, password = read_credentials(profile.credentials(topology.spec("agent").identity(ROBOT)))
            session = dataclasses.replace(session, user=user, password=password, tls_ca=str(profile.ca))
        router = open_session(SessionConfig(mode="router", connect=(), listen=(ep,), extra=router_settings))
        stack.callback(router.close)
        argv = [sys.executable, "-m", "services.environment", "--robot", ROBOT, "--receive", variant.receive]
        argv += ["--spin", str(variant.spin), "--link", variant.link]
        proc = subprocess.Popen(argv, env=env_vars, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        stack.callback(proc.wait, timeout=20)
        stack.callback(proc.terminate)
        if variant.link == "peer":
            session = with_peer_link(session, peer_socket(ROBOT, ep), serve=False)
        with ServiceRuntime("agent", ROBOT, session, handle_signals=False) as rt:
            deadline = time.monotonic() + 30
            # asked on the router's own session: the agent's identity may not watch the environment's token
            while not list(router.liveliness().get(keys.alive("environment", ROBOT), timeout=1)):
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError(f"environment service ({variant.name}) did not start")
            yield RemoteEnv(rt, ROBOT, Inbox(rt, variant.receive, variant.agent))
