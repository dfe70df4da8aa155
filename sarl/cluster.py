"""Experiments on a Ray cluster (`sarl experiment NAME --ray [ADDRESS]`, the optional extra `cluster`).

Each job is a Ray task on one CPU. It logs its episodes to a file on the node that runs it and sends them
back with its result, so the head writes `episodes/NNNN.csv` and `jobs/NNNN.json` exactly as the local
pool does and no filesystem is shared. A job lost with its node is run again by Ray (`max_retries`) from
the start, on another node; the head saves a job once, when its result arrives, so none counts twice. A
job that raises fails the run with its traceback: its draws are seeded, so a retry would fail the same
way. Before any job runs, every node must run the head's sarl version and message schemas
(docs/experiments.md, "On a Ray cluster").
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import socket
import tempfile
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import sarl
from schemas.errors import SarlError

#: Ray retries a task whose worker or node died this many times (a job's own exception is not retried).
NODE_RETRIES = 4
#: Seconds to reach an address given to --ray; and for every node to answer the version check (a node may
#: have to start a worker process first, which takes seconds on a loaded host).
CONNECT_TIMEOUT_S, NODE_CHECK_TIMEOUT_S = 10.0, 60.0
INSTALL_HINT = "Ray is not installed: pip install -e '.[cluster]' (on the head and on every node)"


class ClusterError(SarlError):
    """A cluster that cannot run the experiment (unreachable, not installed, another sarl version): the CLI
    prints it as one line and exits 2."""


class JobFailed(SarlError):
    """A job raised on the cluster: the message is the job's name and its traceback there."""


def schema_digest() -> str:
    """A digest of every message schema on the wire (`schemas/messages.py`'s pydantic models): two hosts
    with the same digest encode and validate every message alike."""
    from pydantic import BaseModel

    from schemas import messages

    ours = lambda cls: inspect.isclass(cls) and issubclass(cls, BaseModel) and cls.__module__ == messages.__name__  # noqa: E731
    models = sorted((name, cls) for name, cls in vars(messages).items() if ours(cls))
    text = json.dumps({name: cls.model_json_schema() for name, cls in models}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def identity() -> dict[str, str]:
    """What a node must share with the head: sarl's version and the schema digest."""
    return {"version": sarl.__version__, "schemas": schema_digest()}


def require_ray():
    """The `ray` module, or ClusterError naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise ClusterError(INSTALL_HINT) from None
    return ray


def _check_reachable(address: str) -> None:
    """ClusterError within CONNECT_TIMEOUT_S for a HOST:PORT (or ray://HOST:PORT) nobody listens on."""
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ClusterError(f"--ray {address}: give local, auto or HOST:PORT (the head's `ray start --head` port)")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise ClusterError(f"--ray {address}: no Ray head answers there ({exc.strerror or exc})") from None


def connect(address: str, cpus: int) -> None:
    """Start a local Ray instance of `cpus` CPUs (`address` "local"), or join the cluster at `address`
    ("auto": the one `ray start` made on this host; or HOST:PORT); then check every node's identity."""
    ray = require_ray()
    # The jobs print nothing of use (their failures come back as exceptions): keep the progress bar clean.
    kwargs = {"include_dashboard": False, "log_to_driver": False, "logging_level": "WARNING"}
    if address == "local":
        # Ray starts its workers at nice 15: on a host that also runs anything else they would starve
        # (17x slower here beside a running study). A cluster's own nodes take it from `ray start`'s
        # environment (docs/experiments.md).
        os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(num_cpus=cpus, **kwargs)
    else:
        if address != "auto":
            _check_reachable(address)
        try:
            ray.init(address=address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ClusterError(f"--ray {address}: {str(exc).splitlines()[0]}") from None
    try:
        check_nodes()
    except BaseException:
        ray.shutdown()
        raise


def _identity_task():
    return identity(), socket.gethostname()


def check_nodes() -> list[dict]:
    """Every alive node's identity, from a task pinned to it; ClusterError naming the first node whose sarl
    version or schemas differ from the head's, or that does not answer within NODE_CHECK_TIMEOUT_S."""
    ray = require_ray()
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    mine, probe = identity(), ray.remote(num_cpus=0)(_identity_task)
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    refs = [probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote()
            for n in nodes]  # fmt: skip
    ready, _ = ray.wait(refs, num_returns=len(refs), timeout=NODE_CHECK_TIMEOUT_S)
    answers = []
    for node, ref in zip(nodes, refs, strict=True):
        where = f"{node['NodeManagerAddress']} (node {node['NodeID'][:8]})"
        if ref not in ready:
            raise ClusterError(f"node {where} did not answer sarl's version check within {NODE_CHECK_TIMEOUT_S:.0f} "
                               "s: is sarl installed there?")  # fmt: skip
        try:
            theirs, host = ray.get(ref)
        except Exception as exc:
            raise ClusterError(f"node {where} failed sarl's version check ({type(exc).__name__}): is sarl "
                               "installed there?") from None  # fmt: skip
        if theirs != mine:
            raise ClusterError(f"node {where} on {host} runs sarl {theirs['version']} with schemas "
                               f"{theirs['schemas']}; the head runs {mine['version']} with {mine['schemas']}: "
                               "install the same sarl on every node")  # fmt: skip
        answers.append({"node": node["NodeManagerAddress"], "node_id": node["NodeID"], "host": host, **theirs})
    return answers


def shutdown() -> None:
    ray = require_ray()
    if ray.is_initialized():
        ray.shutdown()


def run_remote(fn: Callable[[Any], dict], job: Any) -> tuple[dict | None, bytes | None, str | None]:
    """In a Ray worker: run `job` with its episodes logged to a file of this node; (result, that file's bytes
    (the csv module's \r\n kept), None), or (None, None, the traceback there) if the job raised. Returned, not
    raised: Ray retries only what a lost node or worker cost."""
    try:
        if getattr(job, "log", None) is None:
            return fn(job), None, None
        with tempfile.TemporaryDirectory(prefix="sarl-job-") as tmp:
            log = Path(tmp) / "episodes.csv"
            result = fn(replace(job, log=str(log)))
            return result, log.read_bytes() if log.exists() else None, None
    except Exception:
        return None, None, f"on {socket.gethostname()}, pid {os.getpid()}:\n{traceback.format_exc()}"


def run_each(jobs: Sequence[Any], fn: Callable[[Any], dict]) -> Iterator[tuple[int, dict]]:
    """`fn(job)` for every job as Ray tasks of one CPU; yields (index into `jobs`, result) as each finishes,
    once each, after writing the episodes it logged to the job's own `log` path (on this host). A job that
    raises stops the run with JobFailed (its traceback) and cancels the others; so does Ctrl-C."""
    ray = require_ray()
    task = ray.remote(num_cpus=1, max_retries=NODE_RETRIES)(run_remote)
    pending = {task.remote(fn, job): i for i, job in enumerate(jobs)}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i = pending.pop(ref)
                try:
                    result, episodes, failure = ray.get(ref)
                except ray.exceptions.RayError as exc:  # its worker or node lost more often than Ray retries
                    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                    raise JobFailed(f"job {getattr(jobs[i], 'name', i)} was lost {NODE_RETRIES + 1} times "
                                    f"({type(exc).__name__}: {reason})") from None  # fmt: skip
                if failure is not None:
                    raise JobFailed(f"job {getattr(jobs[i], 'name', i)} failed {failure}")
                if episodes is not None:
                    _write(Path(jobs[i].log), episodes)
                yield i, result
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".part")
    tmp.write_bytes(data)
    os.replace(tmp, path)
