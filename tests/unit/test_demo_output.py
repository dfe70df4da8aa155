"""What `sarl demo` prints fits 80 columns: its table by construction, its prose wrapped between words (a
path kept whole), and rich left to wrap nothing, whatever width its console has."""

from __future__ import annotations

import io

from rich.console import Console

from sarl.demo import summarize
from sarl.supervised_run import COLUMNS, say


def _task(robot: str, starts: str, episodes: int, pi_u, start, end) -> dict:
    cell = lambda s, r: None if s is None else {"success": s, "return": r}  # noqa: E731
    return {"robot": robot, "starts_from": starts, "training_episodes": episodes, "pi_u": cell(*pi_u),
            "start": cell(*start), "end": cell(*end)}  # fmt: skip


def test_the_table_fits_80_columns_with_the_widest_cells():
    figures = {"3": _task("tb0", "π_u", 250, (0.16, -43.2), (0.16, -43.2), (1.0, 90.9)),
               "47": _task("tb2", "expert basis", 120, (0.0, -141.9), (1.0, 86.1), (1.0, 86.6)),
               "4": _task("tb1", "PG-ELLA basis", 999999, (None, 0), (1.0, 90.2), (1.0, 90.7))}  # fmt: skip
    lines = summarize(figures, "exit").splitlines()
    assert max(map(len, lines)) <= COLUMNS, lines
    assert lines[3].split()[:3] == ["3", "tb0", "π_u"] and "-141.9" in lines[4]


def test_prose_is_wrapped_between_words_and_rich_wraps_nothing():
    out = io.StringIO()
    console = Console(file=out, width=200)  # a wide terminal: the lines still fit 80
    footer = ("1100 episodes (750 of them evaluation) in 228 s; learner consumed 330 trajectories (duplicates "
              "dropped 0, lost 0, awaiting resend 0, stale 27); PG-ELLA saw tasks [1, 2, 3, 4, 5]")  # fmt: skip
    say(console, footer)
    say(console, "results: runs/20261225-101010/ (metrics.csv, run.mcap, run.rrd, learning_curve.png, checkpoint/)")
    lines = out.getvalue().splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("results:"))
    assert first >= 2 and max(map(len, lines)) <= COLUMNS, lines
    assert " ".join(line.strip() for line in lines[:first]) == footer  # every word kept, none cut
    assert all(line.startswith("  ") for line in lines[1:first])  # a continued line is indented
    narrow = io.StringIO()
    say(Console(file=narrow, width=40), footer)  # a narrow console does not re-wrap (soft wrap): still 80
    assert narrow.getvalue().splitlines() == lines[:first]
