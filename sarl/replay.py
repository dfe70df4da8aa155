"""`sarl replay RUN_DIR --episode N`: a recorded episode drawn top-down (PNG) and rendered (GIF).

The recording (`services.agent.trajectory_recorder`) holds the trajectory, its task and the seed its start was drawn
from. The replay draws the same start on the same task in a fresh simulator and applies the recorded
actions one by one (pybullet in DIRECT mode is deterministic), which gives the robot's poses for the
drawing and the scenes for the frames (pybullet's TinyRenderer, headless). It checks itself: the replayed
(d, ω) must match the recorded states, and the figure reports the largest deviation.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas.errors import SarlError
from schemas.messages import TaskSpec, Trajectory
from services.agent.trajectory_recorder import read_records


class ReplayError(SarlError):
    """A run directory or episode that cannot be replayed: the CLI prints it as one line."""


@dataclass
class Replayed:
    poses: np.ndarray  # (H+1, 3) x m, y m, yaw rad
    target: tuple[float, float]
    max_state_error: tuple[float, float]  # largest |Δd| m, |Δω| deg against the recording
    frames: list  # PIL images, empty without rendering


def find_episode(run_dir: Path, episode: int, robot: str | None = None) -> tuple[Trajectory, TaskSpec, int]:
    """The recorded episode `episode` (of `robot`, or of the only robot that has it)."""
    logs = sorted(run_dir.glob("trajectories/trajectories-*.log")) + sorted(run_dir.glob("trajectories-*.log"))
    if not run_dir.is_dir():
        raise ReplayError(f"{run_dir} is not a directory")
    if not logs:
        raise ReplayError(
            f"{run_dir} has no recorded trajectories (trajectories/trajectories-<robot>.log: sarl demo "
            "writes them, and sarl agent --record DIR)"
        )
    found, episodes = [], set()
    for log in logs:
        try:
            for traj, task, seed in read_records(log):
                episodes.add(traj.episode)
                if traj.episode == episode and (robot is None or traj.robot == robot):
                    found.append((traj, task, seed))
        except ValueError as exc:
            raise ReplayError(str(exc)) from exc
    if not found:
        have = sorted(episodes)
        span = f"{have[0]}-{have[-1]}" if have else "none"
        raise ReplayError(
            f"{run_dir} has no recorded episode {episode}"
            + (f" of {robot}" if robot else "")
            + f" (recorded episodes: {span}; evaluation episodes are not recorded)"
        )
    robots = sorted({t.robot for t, _, _ in found})
    if len(robots) > 1:
        raise ReplayError(f"episode {episode} was recorded for robots {', '.join(robots)}: choose one with --robot")
    return found[-1]  # a resent episode is recorded once more: the same episode


def rerun(traj: Trajectory, task: TaskSpec, start_seed: int, frames: int = 0, size: int = 240) -> Replayed:
    """Run the recorded actions again from the recorded start; `frames` > 0 renders that many scenes."""
    from services.environment.config import EnvConfig
    from services.environment.core import RescueEnvCore  # pybullet: only once there is an episode to run

    core = RescueEnvCore(EnvConfig())
    try:
        core.set_task(task)
        outcome = core.reset(np.random.default_rng(start_seed), traj.mode)
        poses, states = [(outcome.x, outcome.y, outcome.yaw)], [outcome.state]
        render_at = set(np.linspace(0, len(traj.rewards), frames, dtype=int).tolist()) if frames else set()
        images = [_render(core, size)] if 0 in render_at else []
        for i in range(len(traj.rewards)):
            if traj.mode == "discrete":
                outcome = core.step_discrete(int(traj.action_indices[i]))
            else:
                outcome = core.step(float(traj.actions[i, 0]), float(traj.actions[i, 1]))
            poses.append((outcome.x, outcome.y, outcome.yaw))
            states.append(outcome.state)
            if i + 1 in render_at:
                images.append(_render(core, size))
        error = np.abs(np.array(states) - traj.states[: len(states)])
        return Replayed(np.array(poses), outcome.target, (float(error[:, 0].max()), float(error[:, 1].max())), images)
    finally:
        core.close()


def _render(core, size: int):
    """One scene from above and behind the robot, by pybullet's TinyRenderer (no display needed)."""
    import pybullet as pb
    from PIL import Image

    cid = core.sim._client
    x, y, _ = core.sim.pose()
    tx, ty = core.last.target
    cx, cy = (x + tx) / 2, (y + ty) / 2
    view = pb.computeViewMatrixFromYawPitchRoll((cx, cy, 0.0), 5.0, -90 + 35, -55, 0, 2, physicsClientId=cid)
    projection = pb.computeProjectionMatrixFOV(60, 1.0, 0.1, 30.0, physicsClientId=cid)
    _, _, rgba, _, _ = pb.getCameraImage(
        size, size, view, projection, renderer=pb.ER_TINY_RENDERER, physicsClientId=cid
    )
    pixels = np.reshape(np.asarray(rgba, dtype=np.uint8), (size, size, 4))[:, :, :3]
    return Image.fromarray(pixels)


def draw(traj: Trajectory, task: TaskSpec, replayed: Replayed, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    h = task.arena_half_extent
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.add_patch(Rectangle((-h, -h), 2 * h, 2 * h, fill=False, lw=1.5))
    for p in task.patches:
        ax.add_patch(
            Rectangle(
                (p.x_min, p.y_min),
                p.x_max - p.x_min,
                p.y_max - p.y_min,
                alpha=0.25,
                color="tan" if p.kind == "sand" else "purple",
                label=p.kind,
            )
        )
    for o in task.obstacles:
        ax.add_patch(Rectangle((o.x_min, o.y_min), o.x_max - o.x_min, o.y_max - o.y_min, color="gray"))
    xy = replayed.poses[:, :2]
    points = ax.scatter(xy[:, 0], xy[:, 1], c=np.arange(len(xy)), cmap="viridis", s=8, zorder=3)
    ax.plot(xy[:, 0], xy[:, 1], color="gray", lw=0.6, zorder=2)
    every = max(1, len(xy) // 12)
    for x, y, yaw in replayed.poses[::every]:
        ax.arrow(x, y, 0.25 * np.cos(yaw), 0.25 * np.sin(yaw), head_width=0.08, color="black", zorder=4)
    ax.add_patch(Circle(replayed.target, 0.55, fill=False, ls="--", color="orangered", label="success radius"))
    ax.plot(*replayed.target, marker="*", ms=14, color="orangered", zorder=5)
    ax.plot(*xy[0], marker="o", ms=8, color="green", label="start", zorder=5)
    outcome = "reached the target" if traj.success else (traj.truncation_reason or "not reached")
    ax.set_title(
        f"{traj.robot} episode {traj.episode}, task {task.index} {task.name}\n{traj.policy_source} policy, "
        f"{len(traj.rewards)} steps, return {traj.rewards.sum():.1f}, {outcome}\n"
        f"replayed against the recording: |Δd| <= {replayed.max_state_error[0]:.3g} m, "
        f"|Δω| <= {replayed.max_state_error[1]:.3g} deg",
        fontsize=9,
    )
    fig.colorbar(points, ax=ax, shrink=0.7, label="control step")
    ax.set(xlim=(-h - 0.3, h + 0.3), ylim=(-h - 0.3, h + 0.3), aspect="equal", xlabel="x (m)", ylabel="y (m)")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def replay(
    run_dir: Path, episode: int, out: Path | None = None, frames: int = 40, gif: bool = True, robot: str | None = None
) -> list[Path]:
    """Write `episode-N.png` (and `episode-N.gif`) to `out` (default RUN_DIR/replay); returns the paths."""
    if episode < 0:
        raise ReplayError(f"--episode must be >= 0, got {episode}")
    if frames < 2:
        raise ReplayError(f"--frames must be >= 2, got {frames}")
    traj, task, seed = find_episode(run_dir, episode, robot)
    replayed = rerun(traj, task, seed, frames if gif else 0)
    out = out or run_dir / "replay"
    out.mkdir(parents=True, exist_ok=True)
    png = out / f"episode-{episode}.png"
    draw(traj, task, replayed, png)
    written = [png]
    if gif:
        path = out / f"episode-{episode}.gif"
        first, *rest = replayed.frames
        first.save(path, save_all=True, append_images=rest, duration=100, loop=0)
        written.append(path)
    return written
