"""`sarl bench record`: what the wire codec and a recording cost per control step, in one process.

1. The codec (schemas/codec.py): encode and decode of an Action and a StepResult, µs per call.
2. A recording (services/recording/): per StepResult, decode + its ROS 2 messages + writing them to an MCAP
   file, with sarl's CDR encoder (what `sarl record` does) against mcap-ros2-support's own Writer on the
   very same messages, in interleaved rounds; and the bytes a step takes on disk.
3. The live view's own work (services/view/), with the view extra: per StepResult, decode, the scene's
   records, and rerun's logging into an .rrd (what `sarl view --rrd` does), the StepResults paced as the
   lockstep loop delivers them (VIEW_STEPS_PER_S: the path is redrawn by the wall clock).

The StepResults are those of paper-task episodes driven to their end in process (deterministic).
Figures are medians over rounds, each round the best of its repeats.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from sarl.bench.timing import interleaved, median
from schemas.codec import decode, encode
from schemas.messages import Action, ResetRequest, StepResult
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.recording.mcap_file import McapRecording
from services.recording.ros2_frames import RobotFrames
from services.recording.ros2_msgs import definition
from services.world_control.tasks import paper_task


def _payloads(episodes: int) -> tuple[list[bytes], bytes]:
    """(every StepResult of `episodes` paper-task-1 episodes, encoded; one Action, encoded)."""
    env = LockstepEnv(RescueEnvCore(EnvConfig(), paper_task(1)), "tb0")
    out = []
    for episode in range(episodes):
        result = env.reset(ResetRequest(robot="tb0", episode=episode, seed=episode))
        out.append(encode(result))
        for k in range(10_000):
            result = env.step(Action(robot="tb0", episode=episode, step=k, linear=0.3, angular=0.2))
            out.append(encode(result))
            if result.terminated or result.truncated:
                break
    env.core.close()
    return out, encode(Action(robot="tb0", episode=0, step=0, linear=0.3, angular=0.2))


def _per_call_us(fn, n: int, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, time.perf_counter() - t)
    return best / n * 1e6


def _recording_us(payloads: list[bytes], path: Path, ours: bool) -> float:
    """µs per StepResult: decode, frames, write (sarl's CDR into McapRecording, or mcap-ros2-support's)."""
    from mcap_ros2.writer import Writer

    frames = RobotFrames("tb0")
    if ours:
        rec = McapRecording(path)
        write, close = rec.write, rec.close
    else:
        out = path.open("wb")
        writer, schemas = Writer(out), {}

        def write(m) -> None:
            if m.datatype not in schemas:
                schemas[m.datatype] = writer.register_msgdef(m.datatype, definition(m.datatype))
            writer.write_message(m.topic, schemas[m.datatype], m.message, log_time=m.stamp_ns)

        def close() -> None:
            writer.finish()
            out.close()

    t = time.perf_counter()
    for payload in payloads:
        for m in frames.frames(decode(StepResult, payload)):
            write(m)
    seconds = time.perf_counter() - t
    close()
    return seconds / len(payloads) * 1e6


VIEW_STEPS_PER_S = 400.0  # about the lockstep loop's rate here (`sarl bench transport`)


def _view_us(payloads: list[bytes], path: Path) -> dict[str, float]:
    """µs per StepResult of each part of the live view's work: decode, scene, rerun (into `path`)."""
    from services.view.rerun_sink import RerunSink
    from services.view.scene import Scene

    sink, scene = RerunSink(path), Scene()
    t0 = time.perf_counter()
    results = [decode(StepResult, p) for p in payloads]
    t1 = time.perf_counter()
    records = [scene.step(r, now=k / VIEW_STEPS_PER_S) for k, r in enumerate(results)]
    t2 = time.perf_counter()
    for step_records in records:
        for record in step_records:
            sink.log(record)
    sink.close()
    t3 = time.perf_counter()
    n = len(payloads) / 1e6
    return {"decode": (t1 - t0) / n, "scene": (t2 - t1) / n, "rerun": (t3 - t2) / n}


def _view(payloads: list[bytes], tmp: Path, rounds: int) -> dict:
    try:
        import rerun  # noqa: F401
    except ImportError:
        return {"skipped": "the view extra (rerun-sdk) is not installed"}
    runs = [_view_us(payloads, tmp / f"view-{r}.rrd") for r in range(rounds)]
    return {part: median([run[part] for run in runs]) for part in ("decode", "scene", "rerun")}


def run(episodes: int = 3, rounds: int = 5) -> dict:
    payloads, action = _payloads(episodes)
    step = decode(StepResult, payloads[1])
    a = decode(Action, action)
    n = 2000
    codec = {
        "encode_action_us": _per_call_us(lambda: encode(a), n),
        "decode_action_us": _per_call_us(lambda: decode(Action, action), n),
        "encode_step_result_us": _per_call_us(lambda: encode(step), n),
        "decode_step_result_us": _per_call_us(lambda: decode(StepResult, payloads[1]), n),
    }
    with tempfile.TemporaryDirectory(prefix="sarl-bench-record-") as tmp:
        ours, theirs = Path(tmp) / "ours.mcap", Path(tmp) / "theirs.mcap"
        times = interleaved(rounds, {"sarl_cdr": lambda: _recording_us(payloads, ours, True),
                                     "mcap_ros2_writer": lambda: _recording_us(payloads, theirs, False)})  # fmt: skip
        size = ours.stat().st_size
        view = _view(payloads, Path(tmp), rounds)
    return {
        "step_results": len(payloads),
        "codec": codec,
        "record_us_per_step_result": {k: median(v) for k, v in times.items()},
        "record_rounds": times,
        "ratio": median(times["mcap_ros2_writer"]) / median(times["sarl_cdr"]),
        "bytes_per_step": size / len(payloads),
        "view_us_per_step_result": view,
    }


def report(f: dict) -> str:
    c, r = f["codec"], f["record_us_per_step_result"]
    return "\n".join([
        f"sarl bench record ({f['step_results']} StepResults of paper-task episodes; medians)",
        f"  codec, µs a call: Action encode {c['encode_action_us']:.1f}, decode {c['decode_action_us']:.1f}; "
        f"StepResult encode {c['encode_step_result_us']:.1f}, decode {c['decode_step_result_us']:.1f}",
        f"  recording, µs per StepResult: sarl's CDR {r['sarl_cdr']:.0f}, mcap-ros2-support's writer "
        f"{r['mcap_ros2_writer']:.0f} ({f['ratio']:.2f}x)",
        f"  on disk: {f['bytes_per_step']:.0f} bytes a step",
        _view_line(f["view_us_per_step_result"]),
    ])  # fmt: skip


def _view_line(v: dict) -> str:
    if "skipped" in v:
        return f"  live view: skipped ({v['skipped']})"
    return (f"  live view, µs per StepResult: decode {v['decode']:.0f}, scene {v['scene']:.0f}, rerun {v['rerun']:.0f} "
            f"({sum(v.values()):.0f} in all)")  # fmt: skip
