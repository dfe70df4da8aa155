"""Where an agent's run stands, and that record on disk (`sarl agent --state-dir`), so that a restarted
agent resumes the same run (`AgentRunner.resume`): the same run id and sequence numbers, so the learner's
exactly-once count goes on, and so the same draws (`runner.episode_rng`)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from services.agent.curriculum import Curriculum
from services.atomic_files import atomic_write


@dataclass(frozen=True)
class Progress:
    """run: the run id; episode, seq: the next episode and sequence numbers; units_done: curriculum
    steps completed (`AgentRunner._units`); task_solved: the task in progress met its stage's criterion, so
    its remaining training steps are skipped (a file from before criteria has none: False); trained, folded:
    the training episodes and fold rollouts sent (their draws' indices; -1: a file from before, every seq a
    training episode); last_check: the task's training episodes at its last check."""

    run: str
    episode: int
    seq: int
    units_done: int
    task_solved: bool = False
    trained: int = -1
    folded: int = 0
    last_check: int = 0


class ProgressFile:
    """`<state_dir>/agent-<robot>.json`, written atomically after every curriculum step and tied to the
    curriculum by a fingerprint (a progress count means nothing under another curriculum)."""

    def __init__(self, state_dir: Path, robot: str, curriculum: Curriculum):
        self.path = Path(state_dir) / f"agent-{robot}.json"
        self.fingerprint = hashlib.sha256(curriculum.model_dump_json().encode()).hexdigest()[:16]

    def load(self) -> Progress | None:
        """The saved progress, or None if there is none. SystemExit naming the file and the problem when it
        cannot be used (another curriculum's, unreadable, a field missing or of the wrong type)."""
        if not self.path.exists():
            return None
        try:
            data = json.loads(self.path.read_text())
            fields = {f.name: data[f.name] for f in dataclasses.fields(Progress) if f.name in data or
                      f.default is dataclasses.MISSING}  # fmt: skip
            fingerprint = data["curriculum"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise SystemExit(f"{self.path}: unreadable agent progress ({type(exc).__name__}: {exc})") from exc
        if fingerprint != self.fingerprint:
            raise SystemExit(f"{self.path}: saved for another curriculum; remove it or use another --state-dir")
        types = {"run": str, "task_solved": bool}
        wrong = [name for name, value in fields.items() if not isinstance(value, types.get(name, int))]
        if wrong:
            raise SystemExit(f"{self.path}: field(s) {wrong} of the wrong type")
        return Progress(**fields)

    def save(self, progress: Progress) -> None:
        record = {**dataclasses.asdict(progress), "curriculum": self.fingerprint}
        atomic_write(self.path, json.dumps(record).encode())
