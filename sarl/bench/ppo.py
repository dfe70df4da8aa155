"""`sarl bench ppo`: what a Gymnasium user gets: Stable-Baselines3's PPO, defaults untouched, on
`TurtleBotRescue-v0` with the documented options for deep RL (`normalize=True`, the `progress` reward),
task 1, `--count` environment steps (200,000 by default), one seed per `--seeds`.

Every `EVAL_EVERY` steps the deterministic policy (`predict(deterministic=True)`) runs from the 50 held-out
evaluation starts (services/agent/evaluation.py's seeds, which no training episode uses); success is the
paper's test. Target (issue 10): 90% within 200,000 steps. Stable-Baselines3 (and with it PyTorch) is an
optional extra, not a dependency of sarl: `pip install -e '.[rl]'`.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

import services.environment as environment
from sarl.bench.options import PPOOptions
from sarl.bench.timing import median
from services.agent.evaluation import EVALUATION_STARTS, evaluation_seeds

EVAL_EVERY = 50_000
OPTIONS = {"normalize": True, "config": {"reward": "progress"}, "task": 1}


def _require_sb3():
    try:
        import stable_baselines3
    except ImportError as exc:
        raise SystemExit("sarl bench ppo needs Stable-Baselines3, an optional extra: pip install -e '.[rl]'") from exc
    return stable_baselines3


def evaluate(model, starts: int = EVALUATION_STARTS) -> dict[str, float]:
    """The deterministic policy from each held-out start: success rate, mean return (the paper's reward
    is not what the env returns here, so the return is the training reward's) and mean episode length."""
    env = gym.make(environment.CONTINUOUS_ID, **OPTIONS)
    successes, returns, lengths = [], [], []
    try:
        for seed in evaluation_seeds(starts):
            obs, _ = env.reset(seed=seed)
            total, steps, done, info = 0.0, 0, False, {}
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, truncated, info = env.step(action)
                total, steps, done = total + float(reward), steps + 1, terminated or truncated
            successes.append(bool(info["success"]))
            returns.append(total)
            lengths.append(steps)
    finally:
        env.close()
    return {"success_rate": float(np.mean(successes)), "mean_return": float(np.mean(returns)),
            "mean_steps": float(np.mean(lengths))}  # fmt: skip


def train(seed: int, steps: int) -> dict:
    sb3 = _require_sb3()
    env = gym.make(environment.CONTINUOUS_ID, **OPTIONS)
    model = sb3.PPO("MlpPolicy", env, seed=seed, verbose=0, device="cpu")
    curve, t0 = [], time.monotonic()
    try:
        done = 0
        while done < steps:
            chunk = min(EVAL_EVERY, steps - done)
            model.learn(total_timesteps=chunk, reset_num_timesteps=False)
            done += chunk
            curve.append({"steps": done, "seconds": time.monotonic() - t0, **evaluate(model)})
    finally:
        env.close()
    reached = next((c["steps"] for c in curve if c["success_rate"] >= 0.9), None)
    return {"seed": seed, "curve": curve, "steps_to_90": reached, "seconds": time.monotonic() - t0}


def run(count: int = PPOOptions.count, seeds: int = PPOOptions.seeds) -> dict:
    runs = [train(seed, count) for seed in range(seeds)]
    return {
        "options": OPTIONS,
        "steps": count,
        "runs": runs,
        "final_success_median": median([r["curve"][-1]["success_rate"] for r in runs]),
    }


def report(f: dict) -> str:
    lines = [f"PPO (Stable-Baselines3 defaults) on TurtleBotRescue-v0 {f['options']}, {f['steps']} steps:"]
    for r in f["runs"]:
        curve = ", ".join(f"{c['steps'] // 1000}k {c['success_rate']:.0%}" for c in r["curve"])
        lines.append(f"  seed {r['seed']}: {curve}; first >= 90% at {r['steps_to_90']}; {r['seconds']:.0f} s")
    lines.append(f"  final success, median over seeds: {f['final_success_median']:.0%} (target 90%)")
    return "\n".join(lines)
