"""The paper's learning-rate grid search (its Table 1): every (α_l, α_ω) in U×U, best average reward wins."""

from __future__ import annotations

from collections.abc import Callable, Sequence

#: The paper's grid, U = {1e-3, ..., 1e-8}.
PAPER_GRID = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)


def grid_search(
    evaluate: Callable[[tuple[float, float]], float], grid: Sequence[float] = PAPER_GRID
) -> tuple[tuple[float, float], dict[tuple[float, float], float]]:
    """Run `evaluate((α_l, α_ω)) -> average cumulative reward` on U×U; returns (best pair, all scores).

    Ties go to the pair met first (larger rates first in the paper's ordering).
    """
    if not grid:
        raise ValueError("the grid is empty")
    scores = {(a_l, a_w): float(evaluate((a_l, a_w))) for a_l in grid for a_w in grid}
    best = max(scores, key=lambda pair: scores[pair])
    return best, scores
