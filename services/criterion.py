"""Train to criterion's one rule, shared by the agent that stops a task and the learner that folds it
(docs/lifelong.md, "Train to criterion")."""


def solves(successes: int, episodes: int, criterion: float) -> bool:
    """A check round solves its task: at least `criterion` (a share in (0, 1]) of its `episodes` succeeded."""
    return successes >= criterion * episodes
