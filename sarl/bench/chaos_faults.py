"""What `sarl bench chaos` does to a run and what it watches (`chaos.py` holds the run and the checks).

- `RestartedProcess`: the learner on its own host, restarted 1 s after it exits, as that host's own
  supervisor would.
- `apply`: the schedule's faults at their times (kills, stops ended by SIGCONT, link cuts ended by
  bringing the link up), each recorded as applied or skipped with why.
- `Watch`: every 2 s, each service instance's resident memory, the journal's and the outboxes' size on
  disk, and the run's processes (two of one instance at once: a twin); on the router, the learner's
  receipts (when it took a trajectory: progress) and the size of the trajectories.
"""

from __future__ import annotations

import bisect
import contextlib
import os
import re
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

from sarl.bench.chaos_schedule import Fault
from schemas import keys

MARKER = "SARL_CHAOS_RUN"


class RestartedProcess:
    def __init__(self, argv: list[str], env: dict[str, str], log: Path):
        self.argv, self.env, self.log = argv, env, log
        self.proc: subprocess.Popen | None = None
        self.restarts = 0
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._keep, daemon=True, name="restarter")

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None and self.proc.poll() is None else None

    def start(self) -> None:
        self._spawn()
        self._thread.start()

    def _spawn(self) -> None:
        with self.log.open("a") as out:
            self.proc = subprocess.Popen(self.argv, env=self.env, stdout=out, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True)  # fmt: skip

    def _keep(self) -> None:
        while not self._stopping.wait(0.2):
            if self.proc is not None and self.proc.poll() is not None and not self._stopping.wait(1.0):
                self.restarts += 1
                self._spawn()

    def stop(self) -> None:
        self._stopping.set()
        self._thread.join(timeout=5)
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)  # a stopped learner cannot take its SIGTERM
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def _pid_of(target: str, sup, learner: RestartedProcess) -> int | None:
    """The running process of a target instance, or None (restarting, or finished)."""
    if target == "learner":
        return learner.pid
    child = next(c for c in sup.children if c.name == target)
    return child.proc.pid if child.proc is not None and child.proc.poll() is None and not child.done else None


def apply(faults: list[Fault], sup, learner: RestartedProcess, host, stop: Callable[[], bool]) -> list[dict]:
    """Apply `faults` at their times from now until they are done or `stop()` holds (the run ended); every
    stop and cut is ended before this returns. One record per fault."""
    t0, applied, timers, cuts = time.monotonic(), [], [], [0]
    lock, pause = threading.Lock(), threading.Event()  # `pause` is never set: a wait that a stop cuts short

    def mend_link() -> None:
        with lock:
            cuts[0] -= 1
            if cuts[0] == 0:
                host.link(True)

    def resume(pid: int) -> None:
        with contextlib.suppress(ProcessLookupError):  # killed meanwhile (a long stop is taken for a hang)
            os.kill(pid, signal.SIGCONT)

    for fault in faults:
        while time.monotonic() - t0 < fault.at and not stop():
            pause.wait(min(0.2, max(0.0, fault.at - (time.monotonic() - t0))))
        record = {**fault.__dict__, "applied": False, "at_s": round(time.monotonic() - t0, 2)}
        record["overlaps"] = any(a["applied"] and a["at"] + a["seconds"] > fault.at for a in applied)
        applied.append(record)
        if stop():
            record["why_not"] = "the run had ended"
            continue
        if fault.kind == "cut":
            with lock:
                cuts[0] += 1
                host.link(False)
            timers.append(threading.Timer(fault.seconds, mend_link))
        else:
            pid = _pid_of(fault.target, sup, learner)
            if pid is None:
                record["why_not"] = "not running (restarting or finished)"
                continue
            os.kill(pid, signal.SIGKILL if fault.kind == "kill" else signal.SIGSTOP)
            if fault.kind == "stop":
                timers.append(threading.Timer(fault.seconds, resume, args=(pid,)))
        if fault.kind != "kill":
            timers[-1].start()
        record["applied"], record["ended_at"] = True, time.monotonic() + fault.seconds
    for timer in timers:
        timer.join()
    return applied


def add_recovery(applied: list[dict], receipts: dict[str, list[float]]) -> None:
    """Each applied fault's recovery: from its end until the learner next took a trajectory of the robot it
    hit (of every robot, for a fleet-wide service or the link), s; None if it never did."""
    for record in applied:
        if not record["applied"]:
            continue
        robot = record["target"].partition("/")[2]
        waits = []
        for times in [receipts.get(robot, [])] if robot else list(receipts.values()):
            i = bisect.bisect_right(times, record["ended_at"])
            waits.append(times[i] - record["ended_at"] if i < len(times) else None)
        record["recovery_s"] = None if not waits or None in waits else round(max(waits), 2)


def recovery_figures(applied: list[dict]) -> dict:
    times = sorted(r["recovery_s"] for r in applied if r.get("recovery_s") is not None)
    if not times:
        return {"n": 0, "median": float("nan"), "max": float("nan")}
    return {"n": len(times), "median": times[len(times) // 2], "max": times[-1]}


def _instance(cmdline: list[str]) -> str | None:
    """`environment/tb1`, `learner`, ... from a process's command line, or None."""
    if "-m" not in cmdline:
        return None
    module = cmdline[cmdline.index("-m") + 1]
    name = cmdline[cmdline.index("-m") + 2] if module == "sarl.cli" and len(cmdline) > 2 else module
    name = name.removeprefix("services.")
    robot = cmdline[cmdline.index("--robot") + 1] if "--robot" in cmdline else None
    return f"{name}/{robot}" if robot else name


def processes_of(marker: str) -> list[tuple[int, str]]:
    """(pid, instance) of every live process whose environment carries this run's marker."""
    found, tag = [], f"{MARKER}={marker}".encode()
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            if tag not in Path(entry.path, "environ").read_bytes().split(b"\0"):
                continue
            if re.search(r"^State:\s+Z", Path(entry.path, "status").read_text(), re.M):
                continue
            cmdline = Path(entry.path, "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:  # gone meanwhile, or not ours to read
            continue
        found.append((int(entry.name), _instance(cmdline) or "?"))
    return found


def _rss_mib(pid: int) -> float | None:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    match = re.search(r"^VmRSS:\s+(\d+)", text, re.M)
    return int(match.group(1)) / 1024 if match else None


class Watch:
    def __init__(self, sup, learner: RestartedProcess, marker: str, out: Path, every: float):
        self.sup, self.learner, self.marker, self.out, self.every = sup, learner, marker, out, every
        self.receipts: dict[str, list[float]] = {}  # robot -> when the learner receipted its trajectories
        self.largest_trajectory = 0
        self.samples: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True, name="watch")
        self._subs = []

    def attach(self, router) -> None:
        """On the router, before any service: the learner's receipts and the trajectories' sizes."""
        self._subs.append(router.declare_subscriber(keys.KEYS["learner_ack"].selector(), self._on_receipt))
        self._subs.append(router.declare_subscriber(keys.AGENT_TRAJECTORY_ALL, self._on_trajectory))

    def _on_receipt(self, sample) -> None:
        self.receipts.setdefault(str(sample.key_expr).split("/")[1], []).append(time.monotonic())

    def _on_trajectory(self, sample) -> None:
        self.largest_trajectory = max(self.largest_trajectory, len(sample.payload))

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _sample(self) -> None:
        t0 = time.monotonic()
        while not self._stop.wait(self.every):
            pids = {c.name: c.proc.pid for c in self.sup.children if c.proc is not None and c.proc.poll() is None}
            if self.learner.pid is not None:
                pids["learner"] = self.learner.pid
            running: dict[str, int] = {}
            for _, instance in processes_of(self.marker):
                running[instance] = running.get(instance, 0) + 1
            self.samples.append({
                "t": round(time.monotonic() - t0, 1),
                "rss": {name: _rss_mib(pid) for name, pid in pids.items()},
                "journal": _size(self.out / "learner" / "journal.log"),
                "outbox": max((_size(p) for p in (self.out / "agents").glob("outbox-*.log")), default=0),
                "twins": sorted(i for i, n in running.items() if n > 1),
            })  # fmt: skip

    def figures(self, warmup_fraction: float, checkpoint_every: int) -> dict:
        """Memory after warm-up (the first sample past `warmup_fraction` of the run) and its largest later
        value per instance, disk sizes over time, twin samples, and the bounds the disk must keep."""
        samples = self.samples or [{"t": 0, "rss": {}, "journal": 0, "outbox": 0, "twins": []}]
        warm = next((s for s in samples if s["t"] >= warmup_fraction * samples[-1]["t"]), samples[0])
        after = [s for s in samples if s["t"] >= warm["t"]]
        memory = {}
        for name, mib in warm["rss"].items():
            later = [s["rss"].get(name) for s in after if s["rss"].get(name) is not None]
            if mib is not None and later:
                memory[name] = {"warm": round(mib, 1), "largest_after": round(max(later), 1)}
        largest = max(self.largest_trajectory, 1)
        return {
            "memory_mib": memory,
            "memory_growth_mib": {n: round(m["largest_after"] - m["warm"], 1) for n, m in memory.items()} or {"-": 0.0},
            "journal_max_bytes": max(s["journal"] for s in samples),
            "outbox_max_bytes": max(s["outbox"] for s in samples),
            # the journal holds what came since the last checkpoint (one every `checkpoint_every`, and the
            # resends of a restart); an outbox is rewritten after 64 receipts (services/agent/outbox.py), and
            # in sync mode holds a trajectory or two pending
            "journal_bound_bytes": 3 * checkpoint_every * (largest + 256),
            "outbox_bound_bytes": (64 + 8) * (largest + 256),
            "disk_series": [(s["t"], s["journal"], s["outbox"]) for s in samples[:: max(1, len(samples) // 40)]],
            "twin_samples": sum(1 for s in samples if s["twins"]),
        }


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0
