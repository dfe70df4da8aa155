"""The world_control service: serves the task catalog and applies tasks to environments.

Its keys are `world_control` in schemas/topology.toml. A TaskRequest(index i, robot r) is answered with the
TaskSpec of task i after its dynamics were applied to environment r through that environment's task
query (the paper's taskIndex flow). Unknown indices and unreachable environments are answered with an
error reply naming the problem.
"""

from __future__ import annotations

import argparse
import queue

from schemas import keys
from schemas.messages import TaskRequest, TaskSpec
from services.queries import QueryError, forward_code, reply_error, reply_ok
from services.runtime import ServiceRuntime, run_command, setup_logging
from services.session import SessionConfig
from services.world_control.tasks import FAMILIES, TaskCatalog

SERVICE = "world_control"


class WorldControlService:
    def __init__(self, rt: ServiceRuntime, catalog: TaskCatalog, apply_timeout: float = 10.0):
        self.rt, self.catalog, self.apply_timeout = rt, catalog, apply_timeout
        self.jobs: queue.Queue = queue.Queue(maxsize=256)
        rt.queryable(keys.WORLD_TASK, self._on_task)

    def _on_task(self, q) -> None:
        req = self.rt.decode_query(q, TaskRequest, "world/task")
        if req is None:
            return

        try:
            self.jobs.put_nowait((req, q))
        except queue.Full:
            reply_error(q, "busy", f"world_control holds {self.jobs.maxsize} requests already")

    def handle(self, req: TaskRequest) -> TaskSpec:
        """Look task i up and, if asked, apply it to the robot's environment. Raises ValueError/QueryError."""
        task = self.catalog.get(req.index)
        if req.apply:
            applied = self.rt.query(keys.env_task(req.robot), task, TaskSpec, timeout=self.apply_timeout)
            self.rt.log.info("task %d applied to %s: %s", req.index, req.robot, applied.name)
            return applied
        return task

    def run(self) -> None:
        self.rt.announce()
        while not self.rt.stopping:
            try:
                req, q = self.jobs.get(timeout=0.1)
            except queue.Empty:
                continue
            with self.rt.guard("TaskRequest", q):
                try:
                    reply_ok(q, keys.WORLD_TASK, self.handle(req))
                except ValueError as exc:  # no such task in the catalog
                    reply_error(q, "not_found", str(exc))
                except QueryError as exc:  # the environment's answer, passed on with its code
                    reply_error(q, forward_code(exc), str(exc))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sarl world_control", description="serve and apply the task catalog")
    parser.add_argument("--connect", help="zenoh endpoint(s), comma-separated")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampled task family")
    parser.add_argument("--family", default="skid", choices=tuple(FAMILIES), help="sampled task family (tasks.py)")
    parser.add_argument("--terrain", default="none", help="terrain layout: none, sand_carpet")
    parser.add_argument("--obstacles", default="none", help="obstacle layout: none, walls, maze")
    args = parser.parse_args(argv)
    setup_logging()
    catalog = TaskCatalog(seed=args.seed, terrain=args.terrain, obstacles=args.obstacles, family=args.family)
    session = SessionConfig.from_env(connect=tuple(args.connect.split(",")) if args.connect else None)
    with ServiceRuntime(SERVICE, "0", session) as rt:
        WorldControlService(rt, catalog).run()
    return 0


if __name__ == "__main__":
    raise SystemExit(run_command(main, "sarl world_control"))
