"""An inbox of typed jobs from several zenoh sources, taken one at a time on the service's main thread.

Three ways to receive (`Receive`), selectable per service because they trade latency, CPU and generality
(measured side by side by `sarl bench transport`; docs/transport.md):

- ``"channel"`` (default): each source is a zenoh channel handler the main thread pulls with `try_recv`;
  zenoh's receive thread never takes the GIL and no Python callback thread sits in between. Waiting
  first spins for `Wait.spin` seconds (yielding the CPU to any runnable thread), which keeps the process
  and its caches hot for a message that comes within a physics step. Nothing can wake a thread waiting on
  several channels, so then it polls every `Wait.sleep_min` seconds (with the thread's timer slack cut to
  1 ns so a poll sleeps what it asks), and once nothing has come for `Wait.idle_after` seconds, in steps
  doubling to `Wait.sleep_max`. A wait that usually lasts long (the agent's, through a physics step) can
  spin again from `Wait.spin_from` of its running average on, so the reply is taken at once and worked on
  hot, or first sleep `Wait.lead` of it in one go, so that it wakes a few times per step, not tens.
- ``"direct"``: a callback run on zenoh's own receive thread only appends the raw sample to one queue; the
  main thread decodes it, spinning on the queue first and then blocking on it (woken at once by an
  append). The receive thread must take the GIL for every sample.
- ``"callback"``: zenoh's default, a Python callback thread per source that decodes and puts the job on
  the queue: one thread hand-off more per message.

A source's `wrap` turns a Sample or Query into a job, or None when the message was malformed (it is then
counted by the runtime's decode helpers). A full queue drops the message and counts it. The usual jobs are
`Heard` (a published message, decoded) and `Asked` (a query's decoded request, with the query to answer),
which `subscribe_messages` and `serve_messages` make.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import zenoh

from services.queries import reply_error
from services.runtime import ServiceRuntime

Receive = Literal["channel", "direct", "callback"]
RECEIVE_MODES: tuple[str, ...] = ("channel", "direct", "callback")


@dataclass(frozen=True)
class Heard:
    """A published message, decoded, and when it was taken from zenoh (time.monotonic(), s)."""

    message: Any
    received: float


@dataclass(frozen=True)
class Asked:
    """A query's decoded request and the query to answer (`services.queries.reply_ok` / `reply_error`)."""

    request: Any
    query: zenoh.Query


def job_name(job: Any) -> str:
    """What a job is about, for the drop counters: its message's type name (`ResetRequest`, ...)."""
    inner = job.message if isinstance(job, Heard) else job.request if isinstance(job, Asked) else job
    return type(inner).__name__


@dataclass(frozen=True)
class Wait:
    """How an inbox waits: spin (yielding) first; a channel inbox then sleeps, short then doubling. Seconds."""

    spin: float = 0.002
    sleep_min: float = 0.0001
    idle_after: float = 0.02
    sleep_max: float = 0.005
    lead: float = 0.0  # share of the average wait slept in one go (channel mode); 0: poll throughout
    spin_from: float = 0.0  # share of the average wait after which to spin again until a job (0: never)

    def __post_init__(self) -> None:
        if not (self.spin >= 0 and self.idle_after >= 0 and 0 < self.sleep_min <= self.sleep_max):
            raise ValueError(f"need spin, idle_after >= 0 and 0 < sleep_min <= sleep_max, got {self}")
        if not (0 <= self.lead < 1 and 0 <= self.spin_from < 1):
            raise ValueError(f"lead and spin_from must be in [0, 1), got {self.lead} and {self.spin_from}")


def tighten_timer_slack() -> bool:
    """Ask Linux to wake this thread's sleeps on time (1 ns slack instead of 50 µs), so that a 0.1 ms poll
    sleeps 0.1 ms rather than 0.15 ms. Per thread; False where the call is not available."""
    try:
        return ctypes.CDLL(None).prctl(29, 1, 0, 0, 0) == 0  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        return False


#: How the two ends of a lockstep pair wait (their pace). `hot` is fastest for one pair on a host with a core
#: to spare; `economical` leaves more CPU to the physics when pairs outnumber half the cores (the
#: supervisor picks it then). docs/transport.md, and `sarl bench transport`, measure both.
PACES: dict[str, dict[str, Wait]] = {
    "hot": {"environment": Wait(spin=0.002), "agent": Wait(spin=0.0, spin_from=0.7)},
    "economical": {"environment": Wait(spin=0.0005), "agent": Wait(spin=0.0, lead=0.6)},
}


def choose_pace(pairs: int, cores: int | None = None) -> str:
    """The pace for `pairs` co-located agent+environment pairs on `cores` cores (default: this host's)."""
    cores = cores or os.cpu_count() or 1
    return "hot" if 2 * pairs <= cores else "economical"


_ASKED = object()  # in `_queue`: a query waits in `_asked`
ASKED_LIMIT = 1024  # queries waiting at once in an unbounded inbox; beyond, each is answered busy


class ByteBudget:
    """The bytes a byte-capped subscription's waiting samples hold (`Inbox.subscribe(max_bytes=...)`): `take`
    admits a sample if nothing waits or it fits under `cap` (so one alone, however large, always goes
    through), `give` returns its bytes once it is taken. Thread-safe: zenoh's receive thread takes, the
    main thread gives."""

    def __init__(self, cap: int):
        self.cap, self.held = cap, 0
        self._lock = threading.Lock()

    def take(self, size: int) -> bool:
        with self._lock:
            if self.held > 0 and self.held + size > self.cap:
                return False
            self.held += size
            return True

    def give(self, size: int) -> None:
        with self._lock:
            self.held -= size


class CountedRing:
    """The newest `size` samples of a subscription, filled on zenoh's receive thread (the callback only
    appends) and taken with `try_recv` like a zenoh channel; `counter[0]` counts the samples pushed out
    before anyone took them, which zenoh's own RingChannel drops without a trace."""

    def __init__(self, size: int):
        self._items: collections.deque = collections.deque(maxlen=size)
        self.counter = [0]

    def put(self, sample) -> None:
        if len(self._items) == self._items.maxlen:
            self.counter[0] += 1
        self._items.append(sample)

    def try_recv(self):
        try:
            return self._items.popleft()
        except IndexError:
            return None


class Inbox:
    def __init__(
        self, rt: ServiceRuntime, receive: Receive = "channel", wait: Wait | None = None, capacity: int = 1024
    ):
        if receive not in RECEIVE_MODES:
            raise ValueError(f"receive must be one of {RECEIVE_MODES}, got {receive!r}")
        self.rt, self.receive, self.wait = rt, receive, wait or Wait()
        self._sources: list[tuple[Any, Callable[[Any], Any]]] = []  # channel mode
        self._queue: queue.Queue = queue.Queue(maxsize=capacity)  # direct: (wrap, raw); callback: jobs
        # queries jump the queue: a status, swap or checkpoint is answered between two messages, not after
        # a backlog of them (a learner working off 2,000 trajectories); `_queue` then carries a wake-up mark
        self._asked: collections.deque = collections.deque()
        self._asked_limit = capacity or ASKED_LIMIT  # a bounded inbox bounds its queries alike
        self._typical_wait = 0.0  # running average of how long a channel wait took until a job, s
        self._budget: ByteBudget | None = None  # of a byte-capped subscription (`subscribe(max_bytes=...)`)
        if receive == "channel":
            tighten_timer_slack()  # the thread that will poll is the one building the inbox

    # ------------------------------------------------------------------------------ sources

    def subscribe(
        self,
        key: str,
        wrap: Callable[[zenoh.Sample], Any],
        ring: int | None = None,
        fifo: int = 256,
        newest: int | None = None,
        max_bytes: int | None = None,
        refuse: Callable[[zenoh.Sample], None] | None = None,
    ):
        """Take samples of `key`. In channel mode `fifo` bounds the channel: a full one holds zenoh's receive
        back rather than drop, which stalls every key of the session until the main thread pulls. So a
        stream that may come while the main thread pulls nothing takes `ring=N` (the newest N, each pushed
        out unseen counted as superseded, through a callback on zenoh's receive thread) or `newest=N`
        (zenoh's own ring channel, pulled like a fifo; pushed out unseen, uncounted).

        `max_bytes` (direct mode): the payload bytes of this key's samples waiting to be taken are capped. A
        sample that would take them past the cap (when any wait: one alone is always taken) is counted as a
        drop under "over the byte cap" and handed to `refuse(sample)` on zenoh's receive thread, which must be
        light (the learner notes whom to tell it is busy)."""
        if max_bytes is not None:
            if self.receive != "direct":
                raise ValueError(f"a byte cap needs the direct receive mode, not {self.receive!r}")
            if self._budget is not None:
                raise ValueError("an inbox holds one byte-capped subscription")
            self._budget, over = ByteBudget(max_bytes), refuse or (lambda _sample: None)
            return self.rt.subscribe(key, zenoh.handlers.Callback(lambda s: self._put_capped(wrap, s, over),
                                                                  indirect=False))  # fmt: skip
        if newest and self.receive == "channel":
            entity = self.rt.subscribe(key, zenoh.handlers.RingChannel(newest))
            self._sources.append((entity, wrap))
            return entity
        if self.receive == "direct":
            put = lambda s: self._put((wrap, s, 0), None)  # noqa: E731
            return self.rt.subscribe(key, zenoh.handlers.Callback(put, indirect=False))
        if self.receive == "callback":
            return self.rt.subscribe(key, lambda s: self._put(wrap(s), None))
        if ring:
            source = CountedRing(ring)
            self.rt.subscribe(key, zenoh.handlers.Callback(source.put, indirect=False))
            self.rt.counters[f"{key}: superseded unseen"] = source.counter
            self._sources.append((source, wrap))
            return source
        entity = self.rt.subscribe(key, zenoh.handlers.FifoChannel(fifo))
        self._sources.append((entity, wrap))
        return entity

    def serve(self, key: str, wrap: Callable[[zenoh.Query], Any], fifo: int = 64):
        """Answer queries on `key`; `wrap` must answer malformed ones itself (ServiceRuntime.decode_query)."""
        if self.receive == "direct":
            return self.rt.queryable(key, zenoh.handlers.Callback(lambda q: self._put((wrap, q, 0), q), indirect=False))
        if self.receive == "callback":
            return self.rt.queryable(key, lambda q: self._put(wrap(q), q))
        entity = self.rt.queryable(key, zenoh.handlers.FifoChannel(fifo))
        self._sources.insert(0, (entity, wrap))  # queries before messages, as in the other modes
        return entity

    def subscribe_messages(
        self,
        key: str,
        model: type,
        where: str,
        ring: int | None = None,
        fifo: int = 256,
        max_bytes: int | None = None,
        refuse: Callable[[zenoh.Sample], None] | None = None,
    ):
        """`subscribe` with each sample decoded as `model` into a `Heard` (a malformed one counted under
        `where` and dropped)."""

        def heard(sample) -> Heard | None:
            message = self.rt.decode_or_drop(model, sample.payload, where)
            return None if message is None else Heard(message, time.monotonic())

        return self.subscribe(key, heard, ring=ring, fifo=fifo, max_bytes=max_bytes, refuse=refuse)

    def serve_messages(self, key: str, model: type, where: str, fifo: int = 64):
        """`serve` with each query's payload decoded as `model` into an `Asked` (a malformed one counted
        under `where` and answered with an `invalid` error)."""

        def asked(q: zenoh.Query) -> Asked | None:
            request = self.rt.decode_query(q, model, where)
            return None if request is None else Asked(request, q)

        return self.serve(key, asked, fifo=fifo)

    def _put_capped(self, wrap, sample: zenoh.Sample, refuse) -> None:
        size, budget = len(sample.payload), self._budget
        assert budget is not None
        if not budget.take(size):
            why = f"a {size}-byte message refused: {budget.held} bytes wait, the cap is {budget.cap} (busy)"
            self.rt.count_drop("over the byte cap", why)
            refuse(sample)
            return
        self._put((wrap, sample, size), None)

    @property
    def held_bytes(self) -> int:
        """Payload bytes the byte-capped subscription holds, waiting to be taken."""
        return self._budget.held if self._budget is not None else 0

    def _put(self, item: Any, q: zenoh.Query | None) -> None:
        if item is None:
            return
        if q is not None:
            if len(self._asked) >= self._asked_limit:
                self.rt.count_drop("queue full", f"a query refused: {self._asked_limit} wait already")
                reply_error(q, "busy", f"the service's inbox is full ({self._asked_limit} queries wait)")
                return
            self._asked.append(item)
            with contextlib.suppress(queue.Full):  # the wake-up; a full queue wakes the consumer anyway
                self._queue.put_nowait(_ASKED)
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.rt.count_drop("queue full", f"a message dropped: the inbox holds {self._queue.maxsize}")
            if q is not None:
                reply_error(q, "busy", f"the service's inbox is full ({self._queue.maxsize} jobs)")

    # -------------------------------------------------------------------------------- taking

    def next(self, timeout: float) -> Any | None:
        """The next job, or None after `timeout` seconds (or once the service is stopping)."""
        if self.receive == "channel":
            return self._next_from_channels(timeout)
        deadline = time.perf_counter() + timeout
        while True:
            item = self._take(deadline)
            if item is None:
                return None
            if self.receive == "callback":
                return item
            wrap, raw, size = item
            try:
                job = wrap(raw)
            finally:
                if size and self._budget is not None:
                    self._budget.give(size)
            if job is not None:
                return job

    def _take(self, deadline: float) -> Any | None:
        """The next item: a waiting query first, else the queue's next message."""
        spin_until = min(time.perf_counter() + self.wait.spin, deadline)
        while time.perf_counter() < spin_until:
            if (item := self._first()) is not None:
                return item
            os.sched_yield()
        while not self.rt.stopping:
            if (item := self._first()) is not None:
                return item
            left = deadline - time.perf_counter()
            if left <= 0:
                return None
            try:
                item = self._queue.get(timeout=min(left, 0.1))  # wakes on a put; 0.1 s to notice a stop
            except queue.Empty:
                continue
            if item is not _ASKED:
                return item
        return None

    def _first(self) -> Any | None:
        try:
            return self._asked.popleft()
        except IndexError:
            pass
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return None
            if item is not _ASKED:  # (a mark whose query was taken already)
                return item
            try:
                return self._asked.popleft()
            except IndexError:
                continue

    def _next_from_channels(self, timeout: float) -> Any | None:
        start = time.perf_counter()
        spin_until, deadline = start + self.wait.spin, start + timeout
        idle_from, sleep = start + self.wait.idle_after, self.wait.sleep_min
        nap = self.wait.lead * self._typical_wait  # one sleep through most of a wait that is usually long
        if self.wait.spin_from:  # and the end of a usual wait spun through, so the reply is taken hot
            late_spin, late_end = start + self.wait.spin_from * self._typical_wait, start + 2.0 * self._typical_wait
        else:
            late_spin = late_end = start
        while True:
            for entity, wrap in self._sources:
                item = entity.try_recv()
                if item is not None:
                    job = wrap(item)
                    if job is not None:
                        self._typical_wait += 0.1 * (time.perf_counter() - start - self._typical_wait)
                        return job
                    now = time.perf_counter()  # a dropped message counts as activity
                    spin_until, idle_from, sleep = now + self.wait.spin, now + self.wait.idle_after, self.wait.sleep_min
            now = time.perf_counter()
            if now >= deadline or self.rt.stopping:
                return None
            if now < spin_until or late_spin <= now < late_end:
                os.sched_yield()
                continue
            if nap > sleep:
                time.sleep(min(nap, deadline - now, self.wait.sleep_max))
                nap = 0.0
                continue
            time.sleep(min(sleep, deadline - now))
            if now > idle_from:
                sleep = min(sleep * 2.0, self.wait.sleep_max)
