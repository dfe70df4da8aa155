"""`sarl learner status|checkpoint|swap`: one control query to the running learner, as the operator."""

from __future__ import annotations

import sys

from schemas import keys
from schemas.messages import LearnerCommand, LearnerStatus
from services.queries import QueryError
from services.runtime import ServiceRuntime
from services.session import SessionConfig


def control(command: LearnerCommand, connect: tuple[str, ...] | None, timeout: float) -> int:
    """Send `command`, print the LearnerStatus as JSON (exit 0) or the refusal in one line (exit 1)."""
    session = SessionConfig.from_env(connect=connect)
    with ServiceRuntime("operator", "0", session, handle_signals=False) as rt:
        try:
            status = rt.query(keys.LEARNER_CONTROL, command, LearnerStatus, timeout=timeout)
        except QueryError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    print(status.model_dump_json(indent=2))
    return 0
