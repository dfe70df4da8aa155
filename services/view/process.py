"""The live view beside a system that a process runs (`sarl up --view`, every `sarl demo` part's run.rrd):
`python -m services.view` as a child at low priority (services/view/main.py), started once the router is
up and before any service, so it misses nothing, and stopped with SIGTERM, which closes its file."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import threading
from pathlib import Path

from services.view.main import READY
from services.view.rerun_sink import INSTALL_HINT, ViewUnavailable

START_TIMEOUT_S = 60.0


class ViewProcess:
    """`rrd`: the file it writes (None: none); `web`: serve the web viewer (on `web_port`, 0 a free one);
    `nice`: its niceness, 0 by default, because a view that cannot keep up loses what the router drops for
    it, and a run's file should hold every step (a `sarl view` of one's own runs at 10: docs/view.md).
    ViewUnavailable at once without the extra or when `rrd` cannot be written."""

    def __init__(self, rrd: Path | None = None, web: bool = False, web_port: int = 0, nice: int = 0):
        try:
            found = importlib.util.find_spec("rerun") is not None
        except ValueError:  # (a module set to None in sys.modules: as good as missing)
            found = False
        if not found:
            raise ViewUnavailable(INSTALL_HINT)
        if rrd is not None:
            try:
                rrd.parent.mkdir(parents=True, exist_ok=True)
                rrd.touch()
            except OSError as exc:
                raise ViewUnavailable(f"cannot write {rrd}: {exc}") from exc
        self.rrd, self.web, self.web_port, self.nice = rrd, web, web_port, nice
        self.proc: subprocess.Popen | None = None
        self.lines: list[str] = []

    def start(self, endpoint: str, env: dict[str, str] | None = None) -> str:
        """Start it on the router at `endpoint` (`env`: what its session needs, e.g. the secure profile's
        viewer identity); returns where it serves, once it listens. ViewUnavailable if it does not start."""
        argv = [sys.executable, "-u", "-m", "services.view", "--connect", endpoint, "--nice", str(self.nice)]
        argv += ["--rrd", str(self.rrd)] if self.rrd is not None else []
        argv += ["--web", "--web-port", str(self.web_port)] if self.web else []
        child_env = {**os.environ, **(env or {})}
        self.proc = subprocess.Popen(argv, env=child_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        ready = threading.Event()
        self.reader = threading.Thread(target=self._read, args=(ready,), daemon=True)
        self.reader.start()
        if not ready.wait(START_TIMEOUT_S) or self.proc.poll() is not None:
            self.finish()
            raise ViewUnavailable("the live view did not start:\n" + "".join(self.lines))
        return "".join(ln for ln in self.lines if ln.startswith("live view")).rstrip()

    def _read(self, ready: threading.Event) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.strip() == READY:
                ready.set()
        ready.set()

    def finish(self, timeout: float = 30.0) -> str | None:
        """Stop it (its file closed); its last line, the summary (None if it never started)."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.reader.join(5.0)
        return self.lines[-1].strip() if self.lines else None
