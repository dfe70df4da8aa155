"""`sarl bench chaos`: random, overlapping faults through a training run, and a check of its final state.

Two robots train in the agents' synchronous mode (`sarl up --sync`: a run depends on its seed only,
docs/reliability.md) under a supervisor here, with the learner on a second host (a network namespace,
`sarl/netns.py`) that the bench restarts when it dies, as that host's supervisor would. The robots' tasks
are disjoint (tb0 the paper's five, tb1 five of the family), so the learner's per-task state does not
depend on how the two robots' trajectories interleave. A seeded schedule (`chaos_schedule.py`) of kills,
stops and link cuts runs through the run; an undisturbed run of the same curriculum is the reference.

Checked at the end (`checks`, each measured value beside what it must be):
- trajectories lost 0, and each robot's planned trajectories applied exactly once;
- the learner's final state equal, array for array, to the reference's (its checkpoint's meta too, but for
  the order in which it first saw the tasks: which robot's first trajectory arrives first is no seed's);
- every service's resident memory within 20 MiB of its size after warm-up;
- the learner's journal and the agents' outboxes bounded on disk (sampled every 2 s; the journal is
  emptied at each checkpoint);
- no process of the run left after it, and never two of one service instance at once.
"""

from __future__ import annotations

import collections
import json
import os
import sys
import tempfile
import textwrap
import threading
import time
import uuid
from pathlib import Path

import numpy as np

from deploy.supervisor import Supervisor
from sarl.bench import chaos_faults
from sarl.bench.chaos_schedule import Fault, as_json, load_schedule, make_schedule
from sarl.bench.options import ChaosOptions
from sarl.netns import SecondHost
from schemas import keys
from schemas.messages import LearnerCommand, LearnerStatus
from services.agent.curriculum import Curriculum, Stage
from services.process_guard import SUPERVISOR_PID_ENV
from services.queries import query
from services.session import SessionConfig, free_port, open_session

ROBOTS = ("tb0", "tb1")
TASKS = {"tb0": (1, 2, 3, 4, 5), "tb1": (6, 7, 8, 9, 10)}
TARGETS = ("environment/tb0", "environment/tb1", "world_control", "learner", "agent/tb0", "agent/tb1")
#: training episodes per second per robot, undisturbed, on this 2-core host (9.0 measured idle: 17,485 a
#: robot in 1,950 s, results/chaos/30min-seed1.txt; 4.5 before the step got cheaper, which made every run's
#: reference too short, so it ran twice): sizes the curriculum so that the undisturbed run takes about
#: --minutes; the disturbed one takes as long or longer, so every fault lands. `run` sizes it again on a
#: much faster host
EPISODES_PER_S = 9.0
CHECKPOINT_EVERY = 50
MEMORY_MIB, SAMPLE_S, WARMUP_FRACTION = 20.0, 2.0, 0.2
MARKER = chaos_faults.MARKER
REMOTE_CONFIG = Path(__file__).resolve().parents[2] / "deploy" / "remote-learner.json5"


def episodes_per_task(minutes: float, per_s: float = EPISODES_PER_S) -> int:
    """Each robot's episodes per task for an undisturbed run of about `minutes` at `per_s`."""
    return max(2, round(minutes * 60 * per_s / len(TASKS["tb0"])))


def _curricula(out: Path, episodes: int, seed: int) -> dict[str, Path]:
    paths = {}
    for robot in ROBOTS:
        stage = Stage(tasks=TASKS[robot], episodes_per_task=episodes, policy="mix", user_episodes=1)
        paths[robot] = out / f"curriculum-{robot}.json"
        paths[robot].write_text(Curriculum(stages=(stage,), seed=seed, default_algorithm="reinforce").model_dump_json())
    return paths


def _run(out: Path, episodes: int, seed: int, faults: list[Fault], host: SecondHost) -> dict:
    """One supervised run (faults or none); its figures, the learner's final state and status."""
    out.mkdir(parents=True)
    port, marker = free_port(), uuid.uuid4().hex
    env = {MARKER: marker}
    curricula = _curricula(out, episodes, seed)
    agent = ["--sync", "--step-timeout", "1", "--user-episodes", "1"]
    extra = {
        f"agent/{r}": [*agent, "--curriculum", str(curricula[r]), "--state-dir", str(out / "agents")] for r in ROBOTS
    }
    log = (out / "supervisor.log").open("w")
    listen = (f"tcp/127.0.0.1:{port}", f"tcp/{host.here_ip}:{port}")
    sup = Supervisor(robots=ROBOTS, listen=listen, skip=("learner",), out=log, extra_args=extra, env=env,
                     remote_timeout=120)  # fmt: skip
    learner_argv = ["learner", "--algorithm", "reinforce", "--set", "reinforce.batch_size=2", "--checkpoint-dir",
                    str(out / "learner"), "--checkpoint-every", str(CHECKPOINT_EVERY),
                    "--connect", f"tcp/{host.here_ip}:{port}"]  # fmt: skip
    learner_env = {**os.environ, MARKER: marker, SUPERVISOR_PID_ENV: str(os.getpid()),
                   "SARL_ZENOH_CONFIG": str(REMOTE_CONFIG)}  # fmt: skip
    learner_env.pop("SARL_ZENOH_CONNECT", None)
    learner = chaos_faults.RestartedProcess(host.command([sys.executable, "-m", "sarl.cli", *learner_argv]),
                                            learner_env, out / "learner.log")  # fmt: skip
    started = time.monotonic()
    watch = chaos_faults.Watch(sup, learner, marker, out, SAMPLE_S)
    try:
        learner.start()
        sup.start(on_router=watch.attach)
        runner = threading.Thread(target=sup.run, kwargs={"until": lambda: sup.finished("agent")}, daemon=True)
        runner.start()
        watch.start()
        applied = chaos_faults.apply(faults, sup, learner, host, stop=lambda: not runner.is_alive())
        runner.join()
        chaos_faults.add_recovery(applied, watch.receipts)
        seconds = time.monotonic() - started
        with open_session(SessionConfig(connect=(f"tcp/127.0.0.1:{port}",))) as session:
            final = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="checkpoint", path="final"),
                          LearnerStatus, 60).checkpoint_path  # fmt: skip
            status = query(session, keys.LEARNER_CONTROL, LearnerCommand(command="status"), LearnerStatus, 30)
    finally:
        watch.stop()
        sup.stop()
        learner.stop()
        log.close()
    left = chaos_faults.processes_of(marker)  # after every stop: none may be left
    with np.load(Path(final) / "reinforce.npz") as npz:
        state = {name: npz[name] for name in npz.files}
    return {"seconds": seconds, "status": status, "state": state, "applied": applied, "left": left,
            "failure": sup.failure, "watch": watch.figures(WARMUP_FRACTION, CHECKPOINT_EVERY),
            "restarts": {c.name: c.restarts for c in sup.children} | {"learner": learner.restarts}}  # fmt: skip


def run(minutes: float = ChaosOptions.minutes, seed: int = ChaosOptions.seed, schedule: str | None = None,
        out: str | None = None) -> dict:  # fmt: skip
    faults = load_schedule(Path(schedule), TARGETS) if schedule else make_schedule(minutes, seed, TARGETS)
    episodes = episodes_per_task(minutes)
    base = Path(out) if out else Path(tempfile.mkdtemp(prefix="sarl-chaos-"))
    with SecondHost(f"ch{os.getpid() % 10000}", 240 + os.getpid() % 10) as host:
        reference = _run(base / "reference", episodes, seed, [], host)
        if reference["seconds"] < 0.6 * minutes * 60:  # a much faster host: the faults need a longer run
            per_s = len(TASKS["tb0"]) * episodes / reference["seconds"]
            episodes = episodes_per_task(minutes, per_s)
            reference = _run(base / "reference-sized", episodes, seed, [], host)
        chaos = _run(base / "chaos", episodes, seed, faults, host)
    planned = {r: len(TASKS[r]) * episodes for r in ROBOTS}
    return _figures(minutes, seed, faults, planned, reference, chaos, base)


def _figures(minutes, seed, faults, planned, reference, chaos, base) -> dict:
    status, ref_status = chaos["status"], reference["status"]
    equal = _same_state(reference["state"], chaos["state"])
    lost = status.lost
    watch = chaos["watch"]
    growth = watch["memory_growth_mib"]
    checks = {
        "lost": (lost, "== 0", lost == 0),
        "applied once": (status.consumed_per_robot, f"== {planned}", status.consumed_per_robot == planned),
        "state equals the undisturbed run's": (equal, "True", equal and ref_status.consumed_per_robot == planned),
        "memory growth, MiB (worst)": (max(growth.values()), f"<= {MEMORY_MIB}", max(growth.values()) <= MEMORY_MIB),
        "journal bounded, bytes (largest)": (watch["journal_max_bytes"], f"<= {watch['journal_bound_bytes']}",
                                             watch["journal_max_bytes"] <= watch["journal_bound_bytes"]),
        "outboxes bounded, bytes (largest)": (watch["outbox_max_bytes"], f"<= {watch['outbox_bound_bytes']}",
                                              watch["outbox_max_bytes"] <= watch["outbox_bound_bytes"]),
        "processes left after the run": (len(chaos["left"]), "== 0", not chaos["left"]),
        "twins seen": (watch["twin_samples"], "== 0", watch["twin_samples"] == 0),
        "the supervisor gave up": (chaos["failure"], "None", chaos["failure"] is None),
    }  # fmt: skip
    applied = chaos["applied"]
    return {
        "minutes": minutes,
        "seed": seed,
        "directory": str(base),
        "planned": planned,
        "faults_planned": len(faults),
        "faults_applied": collections.Counter(a["kind"] for a in applied if a["applied"]),
        "faults_skipped": sum(1 for a in applied if not a["applied"]),
        "overlapping": sum(1 for a in applied if a.get("overlaps")),
        "recovery_s": chaos_faults.recovery_figures(applied),
        "restarts": chaos["restarts"],
        "seconds": {"reference": reference["seconds"], "chaos": chaos["seconds"]},
        "memory_mib": watch["memory_mib"],
        "memory_growth_mib": growth,
        "disk_bytes": watch["disk_series"],
        "checks": {name: {"value": v, "must": must, "holds": bool(ok)} for name, (v, must, ok) in checks.items()},
        "holds": all(ok for _, _, ok in checks.values()),
        "schedule": as_json(faults),
        "applied": applied,
    }


def _same_state(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    """Every array equal, and the checkpoints' meta equal but for `order`: the order in which the learner
    first saw its tasks depends on which robot's first trajectory came first, which no seed decides."""
    if a.keys() != b.keys():
        return False
    meta_a, meta_b = (json.loads(bytes(x["__meta__"]).decode()) for x in (a, b))
    for meta in (meta_a, meta_b):
        meta["meta"].pop("order", None)
    return meta_a == meta_b and all(np.array_equal(a[k], b[k]) for k in a if k != "__meta__")


def report(f: dict) -> str:
    """The figures, within 100 columns."""
    applied = ", ".join(f"{n} {kind}" for kind, n in sorted(f["faults_applied"].items()))
    rec, restarts = f["recovery_s"], ", ".join(f"{k} {v}" for k, v in f["restarts"].items() if v)
    lines = [
        f"chaos: {f['minutes']:g} min of faults, seed {f['seed']}: {applied}",
        f"  {f['overlapping']} overlapping, {f['faults_skipped']} skipped (the run had ended); "
        f"{sum(f['planned'].values())} trajectories planned",
        f"  runs: undisturbed {f['seconds']['reference']:.0f} s, with faults {f['seconds']['chaos']:.0f} s",
        f"  restarts {sum(f['restarts'].values())}" + (f": {restarts}" if restarts else ""),
        f"  recovery (the hit robot's trajectories taken again), s: median {rec['median']:.1f}, "
        f"max {rec['max']:.1f} over {rec['n']} faults",
    ]
    for name, c in f["checks"].items():
        lines.append(f"  {'ok  ' if c['holds'] else 'FAIL'} {name}: {c['value']}")
        lines.append(f"       must be {c['must']}")
    lines.append(f"  {'every check holds' if f['holds'] else 'a check failed'}; logs in {f['directory']}")
    return "\n".join(textwrap.fill(ln, 100, subsequent_indent="       ") for ln in lines)


def to_json(f: dict) -> str:
    return json.dumps(f, indent=2, default=str)
