"""`sarl bench learn`: the learners in-process on the paper's tasks, each figure beside the paper's.

- Q-learning (2-D state, task 1): episodes until the 100-episode moving success rate reaches 90%, with
  the user policy (p = 0.2, q = 0.65) and without (p = 0.2, q = 0). Paper: about 1,700 for both.
  The user policy is built from 10 scripted demonstrations (turn toward the target, then go forward).
- REINFORCE (task 1): the paper's Table 2 schedule, `n_user` episodes following π_u then `n_learned`
  under π; episodes (of the π phase) until 90% moving success; then the average cumulative reward and
  steps of π against π_u, both run deterministically (mean action) on the same 25 starts.
- feature choice: two hand controllers on the skidding task 3, one linear in (d, ω, 1), one in φ.
- PG-ELLA jumpstart: trained on four paper tasks, a fifth (held out) warm-started at θ₀ = L s from one
  exploratory batch, against θ = 0 (the paper's "zero initialization of s") and the user policy θ_u.
- PG-ELLA: wall time of one `observe` at T = 10, 100 and 1,000 distinct tasks (d = 6, k = 3), and the
  memory its state holds at T = 1,000.
- optional `--grid`: the paper's Table 1, REINFORCE's (α_l, α_ω) grid search per task over a reduced U.
"""

from __future__ import annotations

import time

import numpy as np

from sarl.bench.stats import median
from services.agent.inprocess import evaluate, follow_schedule
from services.agent.rollout import run_discrete
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.learner.features import THETA_USER
from services.learner.grid_search import grid_search
from services.learner.pg_ella import PGELLA
from services.learner.q_learning import DemonstrationPolicy, QConfig, QLearning
from services.learner.reinforce import Reinforce, ReinforceConfig
from services.world_control.tasks import paper_task


def scripted_discrete_user(bins) -> int:
    """A user at the keyboard: Forward when roughly facing the target, else turn toward it."""
    omega_bin = bins[1]
    if omega_bin in (0, 1, 29):
        return 0
    return 1 if omega_bin < 15 else 2


def episodes_to(successes: list[bool], rate: float = 0.9, window: int = 100) -> int | None:
    """First episode count at which the moving success rate over `window` reaches `rate`."""
    s = np.asarray(successes, dtype=float)
    for n in range(window, len(s) + 1):
        if s[n - window : n].mean() >= rate:
            return n
    return None


def q_learning_run(q_user: float, cap: int, seed: int = 0) -> int | None:
    core = RescueEnvCore(EnvConfig(), paper_task(1))
    try:
        demo = DemonstrationPolicy()
        demo_rng = np.random.default_rng(1000 + seed)
        for _ in range(10):
            r = run_discrete(core, scripted_discrete_user, demo_rng, 1)
            demo.add(r.discrete_states[:-1], r.action_indices)
        learner = QLearning(QConfig(p_random=0.2, q_user=q_user), demo)
        rng, env_rng = np.random.default_rng(seed), np.random.default_rng(seed + 1)
        successes: list[bool] = []
        while len(successes) < cap:
            r = run_discrete(core, lambda b: learner.act(1, b, rng), env_rng, 1)
            learner.observe(1, r.discrete_states, r.action_indices, r.rewards, r.terminated)
            successes.append(r.success)
            if episodes_to(successes) is not None:
                break
        return episodes_to(successes)
    finally:
        core.close()


def reinforce_run(n_user: int, n_learned: int, task: int = 1, alpha=(1e-5, 1e-5), seed: int = 0) -> dict:
    core = RescueEnvCore(EnvConfig(), paper_task(task))
    try:
        learner = Reinforce(ReinforceConfig(alpha=alpha))
        rng, env_rng = np.random.default_rng(seed), np.random.default_rng(seed + 1)
        records = follow_schedule(learner, core, task, n_user, n_learned, rng, env_rng)
        learned = [r.success for r in records[n_user:]]
        pi = evaluate(learner.policy(task).theta, core, task, 25, np.random.default_rng(99))
        pi_u = evaluate(THETA_USER, core, task, 25, np.random.default_rng(99))
        tail = records[-25:]
        return {
            "episodes_to_90": episodes_to(learned),
            "pi": pi,
            "pi_u": pi_u,
            "train_tail_reward": float(np.mean([r.total_reward for r in tail])),
        }
    finally:
        core.close()


def pg_ella_timing(d: int = 6, k: int = 3, checkpoints=(10, 100, 1000), repeats: int = 30) -> dict:
    rng = np.random.default_rng(0)
    model = PGELLA(d, k, mu=1e-3, lam=1e-5)

    def sample():
        M = rng.normal(size=(d, d))
        return rng.normal(size=d), M @ M.T + np.eye(d)

    times, task = {}, 0
    for T in checkpoints:
        while model.T < T - 1:
            model.observe(task, *sample())
            task += 1
        samples = []
        for _ in range(repeats):  # observe the T-th task, then take it out again: T stays at T
            alpha, gamma = sample()
            t0 = time.perf_counter()
            model.observe(task, alpha, gamma)
            samples.append(time.perf_counter() - t0)
            model.remove(task)
        times[T] = median(samples)
    model.observe(task, *sample())
    per_task = sum(m.alpha.nbytes + m.hessian.nbytes + m.s.nbytes for m in model.tasks.values())
    return {
        "observe_s": times,
        "memory_bytes": model.L.nbytes + model.A.nbytes + model.b.nbytes + per_task,
        "T": model.T,
    }


def pg_ella_jumpstart(held_out: int, seed: int = 0) -> dict[str, tuple[float, float, float]]:
    """Train PG-ELLA on the other four paper tasks (10 π_u + 40 learned episodes each), then warm-start the
    held-out task from one exploratory batch (θ₀ = L s, L untouched) and evaluate θ₀, θ = 0 and θ_u
    deterministically on the same 20 starts: (success rate, mean return, mean steps) each."""
    from services.agent.rollout import run_continuous
    from services.learner.pg_ella_learner import PGELLALearner

    core = RescueEnvCore(EnvConfig(), paper_task(1))
    learner = PGELLALearner()
    rng, env_rng = np.random.default_rng(seed), np.random.default_rng(seed + 1)
    try:
        for task in (t for t in range(1, 6) if t != held_out):
            core.set_task(paper_task(task))
            follow_schedule(learner, core, task, 10, 40, rng, env_rng)
        core.set_task(paper_task(held_out))
        explore = learner.acting_policy(held_out)
        batch = []
        for _ in range(20):
            r = run_continuous(core, lambda st: explore.sample(st, rng), env_rng, held_out)
            batch.append((r.states, r.actions, r.rewards))
        theta0 = learner.warm_start(batch)
        return {
            name: evaluate(theta, core, held_out, 20, np.random.default_rng(99))
            for name, theta in (("theta0", theta0), ("zero", np.zeros((2, 3))), ("user", THETA_USER))
        }
    finally:
        core.close()


def feature_choice(task: int = 3, episodes: int = 20) -> dict[str, float]:
    """Why φ has d·cos ω: success of two hand controllers on the skidding task, same seeded starts.
    (v = 0.8 d, v_ω = 2 ω) is linear in (d, ω, 1); (v = 0.3 d cos ω, v_ω = 2 ω) is linear in φ."""
    import math

    from services.agent.rollout import run_continuous

    controllers = {
        "v = 0.8 d": lambda st: (0.8 * st[0], 2.0 * math.radians(st[1])),
        "v = 0.3 d cos ω": lambda st: (0.3 * st[0] * math.cos(math.radians(st[1])), 2.0 * math.radians(st[1])),
    }
    core = RescueEnvCore(EnvConfig(), paper_task(task))
    try:
        out = {}
        for name, act in controllers.items():
            env_rng = np.random.default_rng(0)
            out[name] = float(np.mean([run_continuous(core, act, env_rng, task).success for _ in range(episodes)]))
        return out
    finally:
        core.close()


def grid_table(grid=(1e-4, 1e-5, 1e-6), n_user: int = 20, n_learned: int = 60) -> dict[int, tuple]:
    out = {}
    for task in range(1, 6):

        def score(pair, task=task):
            core = RescueEnvCore(EnvConfig(), paper_task(task))
            try:
                learner = Reinforce(ReinforceConfig(alpha=pair))
                rs = follow_schedule(
                    learner, core, task, n_user, n_learned, np.random.default_rng(0), np.random.default_rng(1)
                )
                return float(np.mean([r.total_reward for r in rs[-25:]]))
            finally:
                core.close()

        best, scores = grid_search(score, grid)
        out[task] = (best, scores[best])
    return out


def run(cap: int = 2000, n_user: int = 400, n_learned: int = 400, grid: bool = False) -> str:
    t0 = time.perf_counter()
    with_user, without_user = q_learning_run(0.65, cap), q_learning_run(0.0, cap)
    rf = reinforce_run(n_user, n_learned)
    pe = pg_ella_timing()
    jump = {t: pg_ella_jumpstart(t) for t in (5, 4)}
    features = feature_choice()
    lines = [
        "sarl bench learn (in-process, seeded; paper figures in brackets)",
        "Q-learning, 2-D state, task 1: episodes until 100-episode moving success >= 90%",
        f"  with the user policy (p=.2, q=.65)   {with_user or f'> {cap}'}   [about 1,700]",
        f"  without it (p=.2, q=0)               {without_user or f'> {cap}'}   [about 1,700]",
        f"REINFORCE, task 1, {n_user} episodes following π_u then {n_learned} under π:",
        f"  episodes of π until 90% moving success   {rf['episodes_to_90'] or 'not reached'}",
        f"  π   average cumulative reward {rf['pi'][1]:7.3f}, steps {rf['pi'][2]:6.3f}, success {rf['pi'][0]:.0%}"
        "   [π 93.839 / 17.088]",
        f"  π_u average cumulative reward {rf['pi_u'][1]:7.3f}, steps {rf['pi_u'][2]:6.3f}, "
        f"success {rf['pi_u'][0]:.0%}   [π_u 92.394 / 16.198]",
        "Feature choice, task 3 (10, 0.1), 20 seeded starts: success "
        + ", ".join(f"{name}: {rate:.0%}" for name, rate in features.items()),
        "PG-ELLA jumpstart on a held-out task (trained on the other four; 20 starts; success / return):",
        *[
            f"  task {t}: θ₀ = L s {j['theta0'][0]:.0%} / {j['theta0'][1]:6.1f}   θ = 0 {j['zero'][0]:.0%} / "
            f"{j['zero'][1]:6.1f}   θ_u {j['user'][0]:.0%} / {j['user'][1]:6.1f}"
            for t, j in jump.items()
        ],
        "PG-ELLA observe (d=6, k=3):",
        *[f"  T = {T:5d}: {s * 1e6:8.1f} µs" for T, s in pe["observe_s"].items()],
        f"  T = 1000 / T = 10: {pe['observe_s'][1000] / pe['observe_s'][10]:.2f}x   (target <= 1.5x)",
        f"  memory of the learner at T = {pe['T']}: {pe['memory_bytes'] / 1024:.1f} KiB",
    ]
    if grid:
        lines.append("REINFORCE grid search (Table 1), U = {1e-4, 1e-5, 1e-6}: best (α_l, α_ω), avg reward")
        paper = {1: 77.84, 2: 87.60, 3: 51.12, 4: 77.32, 5: 78.32}
        for task, (best, value) in grid_table().items():
            lines.append(f"  task {task}: {best}, {value:.2f}   [{paper[task]}]")
    lines.append(f"(took {time.perf_counter() - t0:.0f} s)")
    return "\n".join(lines)
