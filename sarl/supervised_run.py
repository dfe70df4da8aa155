"""One supervised system run to the end of its agents' curricula, with a progress bar: what `sarl demo`'s
two parts each are (demo.py, demo_unseen.py)."""

from __future__ import annotations

import io
import threading
from dataclasses import dataclass
from pathlib import Path

from deploy.supervisor import Supervisor, SupervisorError
from sarl.metrics_watcher import MetricsWatcher
from schemas import keys
from schemas.messages import EpisodeMetrics, LearnerCommand, LearnerStatus
from services.agent.curriculum import Curriculum
from services.recording.recorder import BackgroundRecording
from services.runtime import ServiceRuntime
from services.session import SessionConfig
from services.view.rerun_sink import ViewUnavailable


@dataclass
class SystemRun:
    """What one supervised run left: every episode's metrics, the learner's status after its checkpoint."""

    metrics: list[EpisodeMetrics]
    status: LearnerStatus | None
    interrupted: bool


def run_system(out: Path, label: str, curricula: dict[str, Curriculum], extra: dict[str, list[str]],
               listen: tuple[str, ...] | None, console, log_name: str = "supervisor.log",
               agent_args: tuple[str, ...] = (), recording: str = "run.mcap",
               view: bool = False) -> SystemRun:  # fmt: skip
    """One supervised system (router, the services, an agent per curriculum) until every agent's
    curriculum is done, with a progress bar; the learner checkpoints into its --checkpoint-dir at the end.
    Everything the environments report is recorded to out/`recording` (ROS 2 MCAP, docs/recordings.md) and
    drawn into the live view's file beside it (`run.rrd` for `run.mcap`, with the view extra: docs/view.md),
    which `view` also serves to a browser (ViewUnavailable without the extra).
    Ctrl-C keeps what was done. SupervisorError when a service fails."""
    extra = dict(extra)
    for robot, curriculum in curricula.items():
        path = out / "curricula" / f"{robot}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(curriculum.model_dump_json(indent=2))
        extra[f"agent/{robot}"] = ["--curriculum", str(path), "--record", str(out / "trajectories"), *agent_args]
    log = io.StringIO()
    sup = Supervisor(robots=tuple(curricula), listen=listen, out=log, extra_args=extra)
    total = sum(c.total_episodes + c.most_evaluation_episodes for c in curricula.values())
    watcher, recorder = MetricsWatcher(), BackgroundRecording(out / recording)
    drawing, no_view = _view(out / Path(recording).with_suffix(".rrd").name, view)
    serving = ""
    status: LearnerStatus | None = None
    interrupted = False

    def on_router(session) -> None:  # before any service: the watcher, the recorder and the view miss nothing
        nonlocal serving, no_view
        watcher.attach(session)
        recorder.attach(session)
        if drawing is not None:
            try:
                serving = drawing.start(sup.connect_endpoint())
            except ViewUnavailable as exc:
                if view:  # asked for: the run does not go on without it
                    raise
                no_view = f"{drawing.rrd.name} not written: {exc}"

    try:
        cold = sup.start(on_router=on_router)
        say(console, f"sarl demo, {label}: router and services up in {cold:.2f} s; results in {out}")
        if view:
            say(console, serving)
        operator = SessionConfig(connect=(sup.connect_endpoint(),))
        with ServiceRuntime("operator", "0", operator, handle_signals=False) as rt:
            runner = threading.Thread(target=sup.run, kwargs={"until": lambda: sup.finished("agent")}, daemon=True)
            runner.start()
            try:
                _follow(runner, watcher, total, console)
            except KeyboardInterrupt:  # Ctrl-C: keep what was done (the learner's checkpoint included)
                interrupted = True
            if sup.failure and not interrupted:
                raise SupervisorError(sup.failure)
            # into the learner's --checkpoint-dir (a query names no path)
            status = rt.query(keys.LEARNER_CONTROL, LearnerCommand(command="checkpoint"), LearnerStatus, 30.0)
    finally:
        # the view first, while the router still carries what a view behind a loaded host has not had yet
        drawn = drawing.finish() if drawing is not None else None
        sup.stop()
        recorded = recorder.finish()
        notes = [recorded.text()] * bool(recorded) + [drawn] * bool(drawn) + [no_view] * bool(no_view)
        (out / log_name).write_text(log.getvalue() + "".join(f"{n}\n" for n in notes))
    return SystemRun(list(watcher.items), status, interrupted)


def _view(rrd: Path, serve: bool):
    """(the run's ViewProcess, or None with the line saying why there is none)."""
    from services.view.process import ViewProcess

    try:
        return ViewProcess(rrd, web=serve), ""
    except ViewUnavailable as exc:
        if serve:
            raise
        return None, f"{rrd.name} not written: {exc}"


#: The widest line the demo prints: every terminal's, and rich's when output is not a terminal.
COLUMNS = 80


def say(console, text: str) -> None:
    """Print `text` wrapped at COLUMNS between words (a path stays whole), a continued line indented: each
    line is printed as it is, so rich never cuts a phrase where it would wrap it."""
    import textwrap

    for paragraph in str(text).splitlines() or [""]:
        wrapped = textwrap.wrap(paragraph, COLUMNS, subsequent_indent="  ", break_long_words=False,
                                break_on_hyphens=False)  # fmt: skip
        for line in wrapped or [""]:
            console.print(line, markup=False, highlight=False, soft_wrap=True)


def _follow(runner: threading.Thread, watcher: MetricsWatcher, total: int, console) -> None:
    """A progress bar over the episodes until the supervisor's run ends."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[info]}"),
    )
    with Progress(*columns, console=console) as progress:
        bar = progress.add_task("episodes", total=total, info="")
        while runner.is_alive():
            watcher.changed.wait(0.5)
            watcher.changed.clear()
            progress.update(bar, completed=len(watcher.items), info=watcher.info())
        progress.update(bar, completed=len(watcher.items))
