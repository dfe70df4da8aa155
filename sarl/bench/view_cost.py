"""What the live view costs the lockstep loop (docs/view.md): `sarl bench transport`'s view section.

One environment service and the agent's own rollout over the default link (peer), as in the transport
bench's `peer` variant. Rounds alternate two blocks of the very same episodes: one with nobody else
listening, one with `sarl view` (a separate process, drawing into rerun with its relay serving) subscribed
to everything the system says, and a third without it again: the control, whose ratio to the first is the
noise floor. The view is started before its block (and draws 60 steps first) and stopped after it, outside
the timing; the order alternates by round. The cost is 1 - the median over rounds of (with view steps/s) /
(without view steps/s).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np

from sarl.bench.lockstep import DEFAULT_VARIANT, VARIANTS, remote_env, steps_of
from sarl.bench.timing import median
from services.view.main import VIEW_NICE


def _start_view(endpoint: str, nice: int) -> subprocess.Popen:
    """`sarl view --connect endpoint`, once it listens (its first line says where it serves)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    argv = [sys.executable, "-m", "sarl.cli", "view", "--connect", endpoint, "--nice", str(nice)]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()
    if "live view" not in line:
        proc.kill()
        raise RuntimeError(f"sarl view did not start: {line}{proc.communicate()[0]}")
    time.sleep(0.3)  # its subscriptions reach the router (no event marks that)
    return proc


def _stop_view(proc: subprocess.Popen) -> str:
    proc.terminate()
    return proc.communicate(timeout=30)[0]


def view_cost(steps: int = 300, rounds: int = 8, nice: int = VIEW_NICE) -> dict:
    """{"ratio": with/without view, median over rounds, "cost": 1 - ratio, and each side's steps/s}; or
    {"skipped": why} without the view extra."""
    try:
        import rerun  # noqa: F401
    except ImportError:
        return {"skipped": "the view extra (rerun-sdk) is not installed"}
    variant = next(v for v in VARIANTS if v.name == DEFAULT_VARIANT)
    without, control, with_view, drawn = [], [], [], []
    with remote_env(variant) as env:
        endpoint = env.rt.session_config.connect[0]
        count = [0]
        steps_of(env, 100, np.random.default_rng(99), count)  # warm-up

        def viewed(seed: int) -> float:
            view = _start_view(endpoint, nice)
            try:
                steps_of(env, 60, np.random.default_rng(seed + 10_000), count)  # the view settles (first draws)
                return steps_of(env, steps, np.random.default_rng(seed), count)
            finally:
                drawn.append(_stop_view(view).strip().splitlines()[-1])

        for r in range(rounds):
            seed = 1000 + r  # every block of a round runs the same episodes
            without.append(steps_of(env, steps, np.random.default_rng(seed), count))
            with_view.append(viewed(seed))
            control.append(steps_of(env, steps, np.random.default_rng(seed), count))
    # a round's view block against the mean of the blocks before and after it, so drift within the round
    # cancels; the two blocks without a view against each other give the noise floor
    ratios = [w / ((a + b) / 2) for w, a, b in zip(with_view, without, control, strict=True)]
    same = [b / a for a, b in zip(without, control, strict=True)]
    return {
        "ratio": median(ratios),
        "cost": 1.0 - median(ratios),
        "ratio_min": min(ratios),
        "ratio_max": max(ratios),
        "control_ratio": median(same),
        "control_min": min(same),
        "control_max": max(same),
        "steps_per_s_without_view": median(without),
        "steps_per_s_with_view": median(with_view),
        "view_summary_last_round": drawn[-1],
        "nice": nice,
    }


def report(f: dict) -> str:
    if "skipped" in f:
        return f"  live view: skipped ({f['skipped']})"
    return "\n".join([
        f"  live view (nice {f['nice']}) listening / not, same episodes over the peer link:",
        f"    {f['ratio']:.3f} ({f['ratio_min']:.2f}-{f['ratio_max']:.2f}), cost {100 * f['cost']:.1f}% (target <= 5%)",
        f"    steps/s {f['steps_per_s_with_view']:.0f} with, {f['steps_per_s_without_view']:.0f} without",
        f"    control, two blocks without: {f['control_ratio']:.3f} ({f['control_min']:.2f}-{f['control_max']:.2f})",
        f"    the view drew: {f['view_summary_last_round']}",
    ])  # fmt: skip
