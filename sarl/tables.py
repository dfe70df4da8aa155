"""The tables `sarl demo --scripted` and `sarl tasks` print (rich, 120 columns)."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from sarl.scripted import run_scripted
from services.environment.signature import motion_signature
from services.world_control.tasks import TaskCatalog


def print_scripted(seed: int) -> None:
    """One scripted episode per paper task (the proportional controller, the same start for each)."""
    table = Table(title="One scripted episode per paper task (proportional controller, same start)")
    for col in ("task", "(μ1, μ2)", "steps", "driven m", "final d m", "final ω °", "reached", "return"):
        table.add_column(col, justify="right")
    for r in run_scripted(seed):
        table.add_row(
            str(r.task_index),
            f"({r.mu[0]:g}, {r.mu[1]:g})",
            str(r.steps),
            f"{r.distance_driven:.2f}",
            f"{r.final_d:.2f}",
            f"{r.final_omega_deg:+.1f}",
            "yes" if r.reached else "no",
            f"{r.total_reward:.1f}",
        )
    Console(width=120).print(table)


def print_catalog(count: int, seed: int, family: str) -> None:
    """The first `count` tasks of the catalog, each with its motion measured over 3 s."""
    catalog = TaskCatalog(seed=seed, family=family)
    table = Table(title="Task catalog: motion signatures over 3 s (straight 1.5 m/s; arc 1.5 m/s, 1.5 rad/s; spin)")
    for col in ("task", "name", "straight m", "arc yaw °", "arc side-slip m/s", "spin yaw °"):
        table.add_column(col, justify="right")
    for index in range(1, count + 1):
        task = catalog.get(index)
        s = motion_signature(task)
        table.add_row(
            str(index), task.name, f"{s.straight_m:.2f}", f"{s.arc_yaw_deg:.0f}", f"{s.arc_side_slip:.2f}",
            f"{s.spin_yaw_deg:.0f}",
        )  # fmt: skip
    Console(width=120).print(table)
