"""The world_control service: serves the task catalog and applies tasks to environments.

Its keys are `world_control` in schemas/topology.toml. A TaskRequest(index i, robot r) on r's key
`sarl/r/world/task` is answered with the TaskSpec of task i after its dynamics were applied to environment r
through that environment's task query (the paper's taskIndex flow). Unknown indices, unreachable
environments and a request whose robot is not its key's are answered with an error reply naming the problem.
"""

from __future__ import annotations

import queue

from schemas import keys
from schemas.messages import TaskRequest, TaskSpec
from services.queries import QueryError, forward_code, reply_error, reply_ok
from services.runtime import ServiceRuntime
from services.world_control.tasks import TaskCatalog

SERVICE = "world_control"


class WorldControlService:
    def __init__(self, rt: ServiceRuntime, catalog: TaskCatalog, apply_timeout: float = 10.0):
        self.rt, self.catalog, self.apply_timeout = rt, catalog, apply_timeout
        self.jobs: queue.Queue = queue.Queue(maxsize=256)
        rt.queryable(keys.WORLD_TASK_ALL, self._on_task)

    def _on_task(self, q) -> None:
        req = self.rt.decode_query(q, TaskRequest, "world/task")
        if req is None:
            return
        if str(q.key_expr) != keys.world_task(req.robot):
            # the secure profile lets a robot's identity ask on its own key only: the key decides the robot
            reason = f"a TaskRequest for robot {req.robot!r} on {q.key_expr}: ask on {keys.world_task(req.robot)}"
            self.rt.count_drop("world/task", reason)
            reply_error(q, "invalid", reason)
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
                    reply_ok(q, keys.world_task(req.robot), self.handle(req))
                except ValueError as exc:  # no such task in the catalog
                    reply_error(q, "not_found", str(exc))
                except QueryError as exc:  # the environment's answer, passed on with its code
                    reply_error(q, forward_code(exc), f"{exc.key}: {exc.text}")
