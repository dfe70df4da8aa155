"""The fault schedule of `sarl bench chaos`, without a network: seeded, checked, and readable from a file.

A schedule is a list of `Fault`s, each at a time (s after the faults begin) on a target:

- ``kill``: `kill -9` of the target service's process (the supervisor restarts it; the learner, on its
  own host, is restarted by the bench as that host's supervisor would);
- ``stop``: SIGSTOP of it for `seconds` (3-8), then SIGCONT; a stop longer than the supervisor's hang
  limit gets the service killed and restarted instead, which is part of the test;
- ``cut``: the learner's link down for `seconds` (2-10), then up (target ``learner-link``).

`make_schedule` draws one fault every 10-40 s; with probability `OVERLAP` a second fault follows while the
first still lasts, and with probability `SAME_AGAIN` a kill is followed within 0.5-2 s by a second kill of
the same service, which is then still restarting.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from schemas.errors import SarlError

KINDS = ("kill", "stop", "cut")
LINK = "learner-link"
GAP_S, STOP_S, CUT_S = (10.0, 40.0), (3.0, 8.0), (2.0, 10.0)
OVERLAP, SAME_AGAIN = 0.25, 0.15
AGAIN_S = (0.5, 2.0)


class ScheduleError(SarlError, ValueError):
    """A schedule that cannot run: an unknown kind or service, a bad time. One line, naming it."""


@dataclass(frozen=True)
class Fault:
    at: float  # s after the faults begin
    kind: str  # one of KINDS
    target: str  # a service instance ("agent/tb1", "learner") or LINK
    seconds: float = 0.0  # how long a stop or a cut lasts (a kill: 0)

    @property
    def ends(self) -> float:
        return self.at + self.seconds


def check(faults: list[Fault], targets: tuple[str, ...]) -> list[Fault]:
    """The faults in time order; ScheduleError naming the first that names an unknown kind or target
    (`targets`: the run's service instances) or has a negative time or a bad duration."""
    for n, f in enumerate(faults):
        if f.kind not in KINDS:
            raise ScheduleError(f"fault {n}: unknown kind {f.kind!r} (one of {', '.join(KINDS)})")
        allowed = (LINK,) if f.kind == "cut" else targets
        if f.target not in allowed:
            raise ScheduleError(f"fault {n}: {f.kind} of unknown service {f.target!r} (one of {', '.join(allowed)})")
        if not f.at >= 0:
            raise ScheduleError(f"fault {n}: time {f.at!r} s is not >= 0")
        if (f.kind == "kill") != (f.seconds == 0) or not 0 <= f.seconds <= 600:
            raise ScheduleError(f"fault {n}: a {f.kind} lasting {f.seconds!r} s (a kill 0, a stop or cut 0-600)")
    return sorted(faults, key=lambda f: f.at)


def make_schedule(minutes: float, seed: int, targets: tuple[str, ...]) -> list[Fault]:
    """Faults over `minutes` of the run, from `seed` alone (same seed, same schedule)."""
    rng = np.random.default_rng(seed)
    faults: list[Fault] = []
    t = float(rng.uniform(*GAP_S))
    while t < minutes * 60:
        first = _fault(rng, t, targets)
        faults.append(first)
        if first.kind == "kill" and rng.random() < SAME_AGAIN:  # while the first restart is under way
            faults.append(Fault(first.at + float(rng.uniform(*AGAIN_S)), "kill", first.target))
        elif rng.random() < OVERLAP:
            faults.append(_fault(rng, first.at + float(rng.uniform(0.2, max(first.seconds, 2.0))), targets))
        t += float(rng.uniform(*GAP_S))
    return check(faults, targets)


def _fault(rng: np.random.Generator, at: float, targets: tuple[str, ...]) -> Fault:
    kind = KINDS[int(rng.integers(len(KINDS)))]
    if kind == "cut":
        return Fault(at, "cut", LINK, round(float(rng.uniform(*CUT_S)), 2))
    target = targets[int(rng.integers(len(targets)))]
    seconds = round(float(rng.uniform(*STOP_S)), 2) if kind == "stop" else 0.0
    return Fault(round(at, 2), kind, target, seconds)


def load_schedule(path: Path, targets: tuple[str, ...]) -> list[Fault]:
    """A schedule from a JSON list of {"at", "kind", "target", "seconds"}; ScheduleError naming the file
    and what is wrong."""
    try:
        raw = json.loads(Path(path).read_text())
        faults = [Fault(float(f["at"]), str(f["kind"]), str(f["target"]), float(f.get("seconds", 0))) for f in raw]
    except (OSError, ValueError, TypeError, KeyError) as exc:
        raise ScheduleError(f"{path}: not a list of faults ({type(exc).__name__}: {exc})") from None
    try:
        return check(faults, targets)
    except ScheduleError as exc:
        raise ScheduleError(f"{path}: {exc}") from None


def as_json(faults: list[Fault]) -> list[dict]:
    return [asdict(f) for f in faults]
