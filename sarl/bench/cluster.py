"""`sarl bench cluster`: episodes per second of experiment jobs on Ray, beside the local process pool
(needs the cluster extra).

Measured side by side on one Ray cluster of two nodes on this host (`ray.cluster_utils.Cluster`, one CPU
each), interleaved round by round in one run:

- pool: the local process pool of one worker (`sarl/workers.py`);
- one node: the same jobs as Ray tasks, every one pinned to the head node;
- two nodes: the same jobs spread over both nodes.

A job is `episodes` episodes of the environment core under a fixed steering rule (the same work whatever
runs it). A rate counts from the first job submitted to the last result back, so it includes Ray's
scheduling and the return of each job's episodes. The cluster's start is reported apart.
"""

from __future__ import annotations

import os
import time

import numpy as np

from sarl.bench.timing import interleaved, median, rate
from sarl.workers import run_jobs

#: Targets of issue 23: two nodes against one, and Ray on one node against the pool.
SCALING_TARGET, OVERHEAD_TARGET = 1.8, 0.95


def episodes_job(job: tuple[int, int]) -> dict:
    """(seed, n): n episodes of paper task 1 (at most 200 control steps each) steering toward the target;
    the steps run and the successes."""
    from services.environment.config import EnvConfig
    from services.environment.core import RescueEnvCore
    from services.world_control.tasks import paper_task

    seed, n = job
    core, rng, steps, successes = RescueEnvCore(EnvConfig(), paper_task(1)), np.random.default_rng(seed), 0, 0
    try:
        for _ in range(n):
            o = core.reset(rng, max_steps=200)
            while not (o.terminated or o.truncated):
                o = core.step(0.4, float(np.clip(np.radians(o.reading[1]), -1.0, 1.0)))
                steps += 1
            successes += o.success
    finally:
        core.close()
    return {"steps": steps, "successes": successes}


def run(jobs: int = 8, episodes: int = 15, rounds: int = 5) -> dict:
    from ray.cluster_utils import Cluster

    from sarl import cluster
    from sarl.cluster import require_ray

    ray = require_ray()
    work = [(seed, episodes) for seed in range(jobs)]
    t0 = time.perf_counter()
    env = {"RAY_worker_niceness": "0"}
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False, "env_vars": env})
    c.add_node(num_cpus=1, env_vars=env)
    c.wait_for_nodes()
    ray.init(address=c.address, log_to_driver=False, logging_level="WARNING")
    try:
        nodes = cluster.check_nodes()
        started = time.perf_counter() - t0
        head = next(n["NodeID"] for n in ray.nodes() if n["Alive"] and n["Resources"].get("node:__internal_head__"))
        assert len(nodes) == 2, nodes
        expected = run_jobs(work, episodes_job, 1)

        def timed(fn) -> float:
            t = time.perf_counter()
            results = fn()
            assert results == expected, "a backend changed the episodes"  # same work, same outcome
            return rate(jobs * episodes, time.perf_counter() - t)

        rates = interleaved(rounds, {
            "pool": lambda: timed(lambda: run_jobs(work, episodes_job, 1)),
            "one node": lambda: timed(lambda: _on_ray(ray, work, head)),
            "two nodes": lambda: timed(lambda: _on_ray(ray, work, None)),
        })  # fmt: skip
    finally:
        ray.shutdown()
        c.shutdown()
    med = {k: median(v) for k, v in rates.items()}
    by_round = lambda a, b: median([x / y for x, y in zip(rates[a], rates[b], strict=True)])  # noqa: E731
    return {"jobs": jobs, "episodes_per_job": episodes, "rounds": rounds, "cluster_start_s": started,
            "episodes_per_s": rates, "median_episodes_per_s": med,
            "two_nodes_over_one": med["two nodes"] / med["one node"],
            "one_node_over_pool": med["one node"] / med["pool"],
            "two_nodes_over_one_by_round": by_round("two nodes", "one node"),
            "one_node_over_pool_by_round": by_round("one node", "pool"), "cpus_here": os.cpu_count()}  # fmt: skip


def _on_ray(ray, work: list, node: str | None) -> list[dict]:
    """The jobs as tasks of one CPU, pinned to `node` or spread; their results in job order."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    from sarl.cluster import run_remote

    task = ray.remote(num_cpus=1)(run_remote)
    if node is not None:
        task = task.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False))
    out = ray.get([task.remote(episodes_job, job) for job in work])
    return [result for result, _, _ in out]


def report(f: dict) -> str:
    m = f["median_episodes_per_s"]
    lines = [
        f"sarl bench cluster: {f['jobs']} jobs x {f['episodes_per_job']} episodes x {f['rounds']} interleaved rounds, "
        f"one CPU per node (cluster start {f['cluster_start_s']:.1f} s)",
        f"  local pool, one worker     {m['pool']:7.2f} episodes/s",
        f"  Ray, one node              {m['one node']:7.2f} episodes/s   ({f['one_node_over_pool']:.3f}x the pool; "
        f"target >= {OVERHEAD_TARGET}x)",
        f"  Ray, two nodes             {m['two nodes']:7.2f} episodes/s   ({f['two_nodes_over_one']:.3f}x one node; "
        f"target >= {SCALING_TARGET}x)",
        f"  ratios within each round, median: two nodes / one {f['two_nodes_over_one_by_round']:.3f}, one node / pool "
        f"{f['one_node_over_pool_by_round']:.3f}",
    ]
    return "\n".join(lines)
