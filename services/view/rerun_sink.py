"""The scene's records into rerun (docs/view.md): a file (`run.rrd`), a relay that viewers connect to, and
the web viewer served locally. The only module of sarl that imports rerun; without the extra it says so.

A killed process leaves its `.rrd` readable to the last message flushed (rerun's reader stops at the
first incomplete one); `commit()` flushes, and the viewer commits at each episode's end, so the file holds
every finished episode. Logging never waits on a viewer: rerun batches on its own thread, and the relay
keeps at most `RELAY_MEMORY` for viewers that connect late (oldest data dropped first).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import numpy as np

from schemas.errors import SarlError
from services.session import free_port
from services.view.scene import Log

APPLICATION = "sarl"
RELAY_MEMORY = "512MiB"
COLUMN_KINDS = ("Scalars", "Arrows2D")  # the per-step records, sent as columns
COLUMN_S = 0.25  # s between sends of the columns: the live view lags the robots by about this
INSTALL_HINT = "the live view needs the view extra: pip install 'sarl[view]' (rerun-sdk>=0.47)"


class ViewUnavailable(SarlError, RuntimeError):
    """rerun-sdk is not installed, or a port or file the view needs cannot be had."""


def _rerun():
    try:
        import rerun
        import rerun.blueprint
    except ImportError as exc:
        raise ViewUnavailable(INSTALL_HINT) from exc
    return rerun


@dataclass(frozen=True)
class Serving:
    """Where viewers find the view: the relay's URL (`rerun --connect URL`) and the web viewer's, if served."""

    relay: str | None
    web: str | None

    def text(self) -> str:
        lines = []
        if self.web:
            lines.append(f"live view in a browser: {self.web}")
        if self.relay:
            lines.append(f"live view in rerun: rerun --connect {self.relay}")
        return "\n".join(lines)


class RerunSink:
    """Writes `Log`s to rerun: into `rrd` (a file, if given), to a relay on `bind:relay_port` (if `relay_port`
    is not None; 0 picks a free port), and a web viewer on `web_port` (needs the relay). ViewUnavailable
    without the extra or when a port is taken."""

    def __init__(self, rrd: Path | None = None, relay_port: int | None = None, web_port: int | None = None,
                 bind: str = "127.0.0.1"):  # fmt: skip
        rr = self.rr = _rerun()
        self.rec = rr.RecordingStream(APPLICATION, recording_id=f"sarl-{time.time_ns()}")
        sinks, relay, web = [], None, None
        if rrd is not None:
            try:
                Path(rrd).parent.mkdir(parents=True, exist_ok=True)
                sinks.append(rr.FileSink(str(rrd)))
            except (OSError, RuntimeError) as exc:
                raise ViewUnavailable(f"cannot write {rrd}: {exc}") from exc
        if relay_port is not None or web_port is not None:
            try:
                server = rr.RelayServerSink(bind, relay_port or free_port(), server_memory_limit=RELAY_MEMORY)
            except (OSError, RuntimeError) as exc:
                raise ViewUnavailable(f"cannot serve the view's relay on {bind}:{relay_port}: {exc}") from exc
            sinks.append(server)
            relay = server.uri
        if sinks:
            rr.set_sinks(*sinks, recording=self.rec)
        if web_port is not None:
            port = web_port or free_port()
            try:
                rr.serve_web_viewer(bind_ip=bind, web_port=port, open_browser=False, connect_to=relay)
            except (OSError, RuntimeError) as exc:
                raise ViewUnavailable(f"cannot serve the web viewer on {bind}:{port}: {exc}") from exc
            web = f"http://{bind}:{port}/?url={quote(relay or '', safe='')}"
        self.serving = Serving(relay, web)
        self.robots: tuple[str, ...] = ()
        self._columns: dict[tuple[str, str], list] = {}  # (entity, kind) -> [(sim s, wall s, fields)]
        self._sent = time.time()

    def blueprint(self, robots: tuple[str, ...]) -> None:
        """The layout: per robot its arena above its velocities and reward; the evaluations, the events and
        the learner beside them. Sent again when a robot first appears."""
        if robots == self.robots:
            return
        self.robots = robots
        rrb = self.rr.blueprint
        columns = [
            rrb.Vertical(
                rrb.Spatial2DView(origin=f"/{r}/arena", name=f"{r}: arena"),
                rrb.TimeSeriesView(origin=f"/{r}/velocity", name=f"{r}: velocity"),
                rrb.TimeSeriesView(origin=f"/{r}/reward", name=f"{r}: reward"),
                row_shares=[3, 1, 1],
            )
            for r in robots
        ]
        side = rrb.Vertical(
            rrb.TimeSeriesView(origin="/evaluation", name="evaluation success"),
            rrb.TextLogView(origin="/events", name="events"),
            rrb.Horizontal(
                rrb.TensorView(origin="/learner/theta", name="θ (newest policy)"),
                rrb.TensorView(origin="/learner/basis", name="L (shared basis)"),
                rrb.BarChartView(origin="/learner/code", name="s (its code)"),
            ),
        )
        layout = rrb.Horizontal(*columns, side, column_shares=[3] * len(columns) + [2])
        self.rec.send_blueprint(rrb.Blueprint(layout, collapse_panels=True), make_active=True)

    def log(self, item: Log) -> None:
        """Draw `item`: a robot's per-step record (Scalars, Arrows2D on its clock) joins its column, sent
        every COLUMN_S (one rerun call per entity and send, not one per record); anything else goes at once."""
        now = time.time()
        if item.kind in COLUMN_KINDS and item.sim_s is not None:
            self._columns.setdefault((item.entity, item.kind), []).append((item.sim_s, now, item.fields))
            if now - self._sent >= COLUMN_S:
                self._send_columns()
            return
        rr, rec = self.rr, self.rec
        rec.reset_time()
        rec.set_time("wall", timestamp=now)
        if item.sim_s is not None:
            rec.set_time("sim", duration=item.sim_s)
        fields = item.fields
        if item.kind == "TextLog":
            archetype = rr.TextLog(fields["text"], level=fields.get("level", "INFO"))
        elif item.kind == "Boxes2D" and not fields["mins"]:
            archetype = rr.Clear(recursive=False)  # a task without patches: the last task's go
        else:
            archetype = getattr(rr, item.kind)(**fields)
        rec.log(item.entity, archetype)

    def _send_columns(self) -> None:
        rr = self.rr
        for (entity, kind), rows in self._columns.items():
            times = [rr.TimeColumn("sim", duration=np.array([r[0] for r in rows])),
                     rr.TimeColumn("wall", timestamp=np.array([r[1] for r in rows]))]  # fmt: skip
            if kind == "Scalars":
                columns = rr.Scalars.columns(scalars=np.array([r[2]["scalars"] for r in rows], dtype=float))
            else:  # Arrows2D, one arrow a row
                columns = rr.Arrows2D.columns(**{name: np.array([r[2][name][0] for r in rows])
                                                 for name in ("origins", "vectors", "colors", "radii")})  # fmt: skip
            rr.send_columns(entity, times, columns, recording=self.rec)
        self._columns.clear()
        self._sent = time.time()

    def commit(self) -> None:
        """Everything logged so far onto the file and to the relay."""
        self._send_columns()
        self.rec.flush(timeout_sec=10.0)

    def close(self) -> None:
        self.commit()
        self.rec.disconnect()
