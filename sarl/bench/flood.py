"""`sarl bench flood`: what a flooding client does to the environment's two loops, side by side in one run.

A flood is one client process publishing, through the router, `--rate` messages per second (5,000 by
default) of one kind:

- ``stale``: valid Actions of an episode long gone (the lockstep loop must refuse each, counted);
- ``twist``: valid Twists on `cmd_vel` (the real-time loop keeps only the newest);
- ``oversized``: 1 MiB of garbage on the key the loop listens to (refused by the size limit before parsing).

The lockstep loop is the agent's own rollout of π_u through the environment service over the peer link
(`sarl bench transport`'s default variant); the real-time loop is the environment's 10 Hz clock, its rate
the StepResults per second a subscriber sees. Blocks with the flood on and off alternate, and a figure is
the median over rounds of (flooded rate) / (quiet rate). On this 2-core machine the flooder and the router
compete with the loop for the CPU, so the lockstep figure also has a control block: the same flood to a
key the environment does not take; flooded / control is the environment's own share. Beside it: the
messages the flooder put, and those
the environment accounted for in its `ServiceStatus` (refused stale Actions and oversized payloads; Twists
latched, or pushed out of the newest-only ring unseen), so that a message lost uncounted shows.
Target (issue 9): no loop slower by more than 10%, every drop counted.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from sarl.bench.lockstep import DEFAULT_VARIANT, ROBOT, VARIANTS, remote_env, steps_of
from sarl.bench.options import FloodOptions
from sarl.bench.timing import interleaved, median, rate
from schemas import keys
from schemas.codec import encode
from schemas.messages import Action, ServiceStatus, Twist, Vector3
from services.queries import query
from services.session import SessionConfig, free_port, open_session

KINDS = tuple(FloodOptions.sections.split(","))
VOID_KEY = "sarl/bench/void"
OVERSIZED_BYTES = 1 << 20


def _payload(kind: str, loop: str) -> tuple[str, bytes]:
    """(key, payload) of one flood message of `kind` against the `loop` (lockstep or realtime)."""
    key = keys.env_action(ROBOT) if loop == "lockstep" else keys.env_cmd_vel(ROBOT)
    if kind == "stale":
        return key, encode(Action(robot=ROBOT, episode=0, step=0, linear=0.1, angular=0.0))
    if kind == "twist":
        return key, encode(Twist(linear=Vector3(x=0.05), angular=Vector3(z=0.0)))
    return key, os.urandom(OVERSIZED_BYTES)


def _flooder(endpoint: str, key: str, payload: bytes, per_s: float, active, stop, sent) -> None:
    """A client process: while `active` is set, put `payload` on `key` `per_s` times a second, in bursts
    every 10 ms (a sleep per message would cost the flooder, on this machine's two cores, more CPU than
    the flood costs the environment)."""
    session = open_session(SessionConfig(connect=(endpoint,)))
    pub = session.declare_publisher(key)
    tick = 0.01
    try:
        while not stop.is_set():
            if not active.wait(0.05):
                continue
            start, done = time.perf_counter(), 0
            while active.is_set():
                due = int((time.perf_counter() - start) * per_s) + 1  # messages owed so far
                for _ in range(due - done):
                    pub.put(payload)
                with sent.get_lock():
                    sent.value += due - done
                done = due
                time.sleep(tick)
    finally:
        session.close()


@contextlib.contextmanager
def _flood(endpoint: str, kind: str, loop: str, per_s: float, key: str | None = None):
    """A flooder process for `kind` against `loop` (or, with `key`, the same payloads to that key);
    yields (active event, sent counter)."""
    ctx = mp.get_context("spawn")
    active, stop, sent = ctx.Event(), ctx.Event(), ctx.Value("q", 0)
    target, payload = _payload(kind, loop)
    key = key or target
    proc = ctx.Process(target=_flooder, args=(endpoint, key, payload, per_s, active, stop, sent), daemon=True)
    proc.start()
    try:
        yield active, sent
    finally:
        stop.set()
        active.clear()
        proc.join(timeout=10)
        if proc.is_alive():
            proc.kill()


def _accounted(session, kind: str) -> int:
    """How many flood messages of `kind` the environment has accounted for so far: refused stale Actions,
    oversized payloads refused by the size limit, or Twists latched or superseded unseen."""
    status = query(session, keys.service_status("environment", ROBOT), None, ServiceStatus, 5.0)
    if kind == "stale":
        return status.dropped.get("stale action", 0)
    if kind == "oversized":
        return status.dropped.get("env/action", 0) + status.dropped.get("env/cmd_vel", 0)
    superseded = sum(v for k, v in status.dropped.items() if k.endswith("superseded unseen"))
    return status.figures.get("commands_taken", 0) + superseded


def _flooded(active, run):
    """`run()` with the flood on."""
    active.set()
    try:
        return run()
    finally:
        active.clear()


def lockstep(kind: str, per_s: float, steps: int, rounds: int) -> dict:
    """Lockstep steps/s with and without a `kind` flood, and the flood's sent and counted totals."""
    variant = next(v for v in VARIANTS if v.name == DEFAULT_VARIANT)
    with remote_env(variant) as env:
        endpoint = env.rt.session_config.connect[0]
        count = [0]
        steps_of(env, 100, np.random.default_rng(99), count)  # warm-up
        # the control: the same flood to a key only a channel in this process takes (no Python runs per
        # message), so the flooder's and the router's own CPU fall on the loop as in a flooded block
        sink = env.rt.session.declare_subscriber(VOID_KEY, zenoh.handlers.RingChannel(1))
        with (
            _flood(endpoint, kind, "lockstep", per_s) as (active, sent),
            _flood(endpoint, kind, "lockstep", per_s, key=VOID_KEY) as (void, _),
        ):
            before = _accounted(env.rt.session, kind)
            rng_q, rng_v, rng_f = (np.random.default_rng(0) for _ in range(3))  # the same episodes in each
            runs = interleaved(
                rounds,
                {
                    "quiet": lambda: steps_of(env, steps, rng_q, count),
                    "void": lambda: _flooded(void, lambda: steps_of(env, steps, rng_v, count)),
                    "flooded": lambda: _flooded(active, lambda: steps_of(env, steps, rng_f, count)),
                },
            )
            time.sleep(0.5)  # let the last flood messages in flight arrive before counting
            counted = _accounted(env.rt.session, kind) - before
            put = sent.value
        sink.undeclare()
    ratios = [f / q for f, q in zip(runs["flooded"], runs["quiet"], strict=True)]
    out = _figures("lockstep steps/s", runs, ratios, put, counted)
    out["void"] = median(runs["void"])
    out["ratio_to_void"] = median([f / v for f, v in zip(runs["flooded"], runs["void"], strict=True)])
    return out


def realtime(kind: str, per_s: float, window: float, rounds: int) -> dict:
    """The real-time clock's ticks/s with and without a `kind` flood."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(SessionConfig(mode="router", connect=(), listen=(endpoint,)))
    argv = [sys.executable, "-m", "services.environment", "--robot", ROBOT, "--mode", "realtime"]
    proc = subprocess.Popen(
        argv,
        env={**os.environ, "SARL_ZENOH_CONNECT": endpoint},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ticks, lock = [0], threading.Lock()

    def on_state(_sample) -> None:
        with lock:
            ticks[0] += 1

    def ticks_per_s() -> float:
        with lock:
            start = ticks[0]
        t0 = time.perf_counter()
        time.sleep(window)
        with lock:
            return rate(ticks[0] - start, time.perf_counter() - t0)

    try:
        sub = router.declare_subscriber(keys.env_state(ROBOT), on_state)
        deadline = time.monotonic() + 30
        while not list(router.liveliness().get(keys.alive("environment", ROBOT), timeout=1)):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("the real-time environment did not start")
        ticks_per_s()  # warm-up
        with _flood(endpoint, kind, "realtime", per_s) as (active, sent):
            before = _accounted(router, kind)
            runs = interleaved(rounds, {"quiet": ticks_per_s, "flooded": lambda: _flooded(active, ticks_per_s)})
            time.sleep(0.5)
            counted = _accounted(router, kind) - before
            put = sent.value
        sub.undeclare()
    finally:
        proc.terminate()
        proc.wait(timeout=20)
        router.close()
    ratios = [f / q for f, q in zip(runs["flooded"], runs["quiet"], strict=True)]
    return _figures("real-time ticks/s", runs, ratios, put, counted)


def _figures(what: str, runs: dict, ratios: list[float], put: int, counted: int) -> dict:
    return {
        "what": what,
        "ratio": median(ratios),
        "ratio_min": min(ratios),
        "quiet": median(runs["quiet"]),
        "flooded": median(runs["flooded"]),
        "sent": put,
        "accounted": counted,
        "unaccounted": put - counted,
    }


def run(
    kinds: tuple[str, ...] = KINDS,
    per_s: float = FloodOptions.rate,
    steps: int = FloodOptions.steps,
    rounds: int = FloodOptions.rounds,
) -> dict:
    out: dict[str, dict] = {}
    for kind in kinds:
        if kind != "twist":  # in lockstep a Twist is teleop taking the robot over, by design (takeover.py)
            out[f"lockstep/{kind}"] = lockstep(kind, per_s if kind != "oversized" else 20.0, steps, rounds)
        if kind != "stale":  # a real-time environment does not subscribe to actions
            out[f"realtime/{kind}"] = realtime(kind, per_s if kind != "oversized" else 20.0, 2.0, rounds)
    return out


def report(f: dict) -> str:
    lines = [
        "flood (flooded / quiet, median over rounds; messages the flooder sent, and those the environment "
        "counted: refused, or for Twists latched or superseded)"
    ]
    for name, r in f.items():
        lines.append(
            f"  {name:20s} {r['what']}: {r['flooded']:.1f} / {r['quiet']:.1f} = {r['ratio']:.3f} "
            f"(worst round {r['ratio_min']:.3f}); sent {r['sent']}, accounted for {r['accounted']}, "
            f"unaccounted {r['unaccounted']}"
        )
        if "void" in r:
            lines.append(
                f"  {'':20s} the same flood to a key the environment does not take: {r['void']:.1f} steps/s; "
                f"flooded / that = {r['ratio_to_void']:.3f} (the environment's own share of the cost)"
            )
    return "\n".join(lines)
