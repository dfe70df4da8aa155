"""The live view (services/view/, docs/view.md) on live systems: headless Chromium opens the web viewer that
`sarl up --view` serves and shows the arena with the agent's path (read as pixels of the path's colour);
the run's .rrd, read back through rerun's own reader, holds a pose per StepResult the metrics report; a
view killed with SIGKILL leaves its .rrd readable with every finished episode whole; a stopped view does
not slow training; a malformed message is counted and dropped; without the extra, one line says what to
install."""

from __future__ import annotations

import io
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from schemas import keys
from schemas.codec import encode
from schemas.messages import EpisodeMetrics, StepResult
from services.view.rerun_sink import INSTALL_HINT
from services.view.scene import DRIVER_COLOURS
from tests.helpers import (
    Collector,
    Lines,
    client,
    endpoint,
    free_port,
    observation,
    require_extra,
    router,
    rrd_rows,
    spawn,
    stop,
)

ROOT = Path(__file__).resolve().parents[2]
PATH_PIXELS = 150  # of the agent's colour in a 1280x800 screenshot: a path, not the robot's arrow alone
rerun = require_extra("rerun", "view")


def rrd_values(path: Path, entity: str) -> list[float]:
    """The scalars logged to `entity`, in order."""
    from rerun.chunk import RrdReader

    return [v for chunk in RrdReader(path).stream() if chunk.entity_path == entity
            for row in chunk.to_record_batch().column("Scalars:scalars").to_pylist() for v in row]  # fmt: skip


def browser():
    """Headless Chromium (Debian's, through chromedriver) with a software renderer; skips when there is
    none, except where SARL_REQUIRE_BROWSER is set (.ci/run)."""
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if not (chromium and driver):
        if os.environ.get("SARL_REQUIRE_BROWSER"):
            pytest.fail("chromium and chromedriver are needed here (apt-get install chromium chromium-driver)")
        pytest.skip("no chromium + chromedriver on this machine")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1280,800",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"):  # fmt: skip
        opts.add_argument(arg)
    return webdriver.Chrome(service=Service(driver), options=opts)


def colour_pixels(png: bytes, rgb: tuple[int, int, int], tolerance: int = 40) -> int:
    """How many pixels of a screenshot are within `tolerance` (per channel) of `rgb`."""
    import matplotlib.image

    image = (matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(int)
    return int(np.all(np.abs(image - np.array(rgb)) <= tolerance, axis=-1).sum())


def test_the_browser_shows_the_arena_with_the_agents_path_and_the_rrd_holds_every_pose(tmp_path):
    port, rrd = free_port(), tmp_path / "run.rrd"
    up = spawn(["up", "--view", "--view-rrd", str(rrd), "--episodes", "1", "--listen", endpoint(port)], port)
    lines, driver = Lines(up), None
    try:
        assert lines.wait("live view in a browser: ", 60), lines.text
        url = next(ln for ln in lines.lines if "live view in a browser: " in ln).split(": ", 1)[1].strip()
        with client(port) as bus:
            metrics = Collector(bus, keys.AGENT_METRICS_ALL, EpisodeMetrics)
            assert lines.wait("curriculum done", 120), lines.text
            done = next(ln for ln in lines.lines if "curriculum done" in ln)
            episodes = int(done.split("curriculum done: ")[1].split(" episodes")[0])
            assert metrics.wait(episodes, 30), f"{len(metrics.items)} of {episodes} metrics"
        driver = browser()
        driver.get(url)
        deadline, seen = time.monotonic() + 90, tmp_path / "live-view.png"
        while colour_pixels(shot := driver.get_screenshot_as_png(), DRIVER_COLOURS["agent"]) < PATH_PIXELS:
            seen.write_bytes(shot)
            assert time.monotonic() < deadline, f"no path of the agent's colour on the page: see {seen}"
            time.sleep(0.5)  # the viewer draws at its own pace: nothing to wait on but its pixels
        seen.write_bytes(shot)
        if os.environ.get("SARL_VIEW_SCREENSHOT"):  # the README's picture: `SARL_VIEW_SCREENSHOT=docs/img/...`
            Path(os.environ["SARL_VIEW_SCREENSHOT"]).write_bytes(shot)
        assert colour_pixels(shot, DRIVER_COLOURS["teleop"]) < 50  # nobody took over: no teleop stretch
        rc, rest = stop(up, signal.SIGTERM, timeout=30)
    finally:
        if driver is not None:
            driver.quit()
        if up.poll() is None:
            stop(up, signal.SIGKILL)
    assert rc == 0, lines.text + rest
    rows = rrd_rows(rrd)
    reported = sum(m.steps + 1 for m in metrics.items)  # a StepResult per step, and the reset's
    assert rows["/tb0/arena/robot"] == reported, rows
    assert rows["/tb0/episode/steps"] == len(metrics.items) == episodes
    assert rows["/tb0/reward"] == sum(m.steps for m in metrics.items)
    assert rows["/tb0/arena/bounds"] >= 5 and rows["/tb0/arena/target"] == episodes  # five tasks, one target each
    assert rows["/events"] >= 5 and rows["/learner/theta"] >= 5  # a task switch and a policy per task at least
    assert rows["/learner/basis"] == rows["/learner/theta"]  # PG-ELLA's L, published with each of its policies


def test_a_killed_run_leaves_every_finished_episode_whole_and_a_stopped_view_does_not_stop_training(tmp_path):
    """`sarl up --view` and a second `sarl view` beside it: SIGSTOP of that view does not stop the agents
    (episodes keep coming); SIGKILL of the run leaves an .rrd that reads back, each episode it says
    finished whole."""
    port, rrd = free_port(), tmp_path / "run.rrd"
    up = spawn(["up", "--view", "--view-rrd", str(rrd), "--episodes", "3", "--listen", endpoint(port)], port)
    up_lines, view = Lines(up), None
    try:
        assert up_lines.wait("all services ready", 60), up_lines.text
        view = spawn(["view", "--connect", endpoint(port)], port)
        view_lines = Lines(view)
        assert view_lines.wait("live view in rerun", 60), view_lines.text
        with client(port) as bus:
            metrics = Collector(bus, keys.AGENT_METRICS_ALL, EpisodeMetrics)
            os.killpg(view.pid, signal.SIGSTOP)
            assert metrics.wait(3, 60), "training stalled while a view was stopped"
        deadline = time.monotonic() + 60
        while not rrd.exists() or rrd_rows(rrd)["/tb0/episode/steps"] < 2:
            assert time.monotonic() < deadline and up.poll() is None, up_lines.text
            time.sleep(0.2)  # a file growing has no event to wait on
        stop(up, signal.SIGKILL)
    finally:
        for proc in (view, up):
            if proc is not None and proc.poll() is None:
                stop(proc, signal.SIGKILL)
    steps = rrd_values(rrd, "/tb0/episode/steps")  # each finished episode's control steps
    whole, poses = sum(int(n) + 1 for n in steps), rrd_rows(rrd)["/tb0/arena/robot"]
    assert len(steps) >= 2 and whole <= poses <= whole + 201, (steps, poses)  # then a part of the next (≤ 200 steps)


def test_a_malformed_message_is_counted_and_dropped_and_the_view_draws_on(tmp_path):
    from services.view.rerun_sink import RerunSink
    from services.view.viewer import Viewer

    port = free_port()
    with router(port) as bus:
        sink = RerunSink(tmp_path / "v.rrd")
        viewer = Viewer(bus, sink)
        good = StepResult(robot="tb7", episode=0, step=0, observation=observation(), reward=0.0,
                          terminated=True, truncated=False, success=True)  # fmt: skip
        bus.put(keys.env_state("tb7"), b"\x93garbage")
        bus.put(keys.env_state("tb7"), b"x" * (StepResult.max_bytes + 1))
        bus.put(keys.env_state("tb7"), encode(good))
        summary = viewer.run(seconds=30, episodes=1)
        sink.close()
    assert summary.dropped == Counter({"bad StepResult": 1, "oversized StepResult": 1})
    assert summary.episodes["tb7"] == 1 and rrd_rows(tmp_path / "v.rrd")["/tb7/arena/robot"] == 1


def test_sarl_view_without_the_extra_says_what_to_install():
    code = "import sys; sys.modules['rerun'] = None; from sarl.cli import main; sys.exit(main(['view']))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 2 and INSTALL_HINT in done.stderr and "Traceback" not in done.stderr
