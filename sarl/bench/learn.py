"""`sarl bench learn`: the learners in-process on the paper's tasks, each figure beside the paper's.

- Q-learning (2-D state, task 1): episodes until the 100-episode moving success rate reaches 90%, with
  the user policy (p = 0.2, q = 0.65) and without (p = 0.2, q = 0). Paper: about 1,700 for both.
  The user policy is built from 10 scripted demonstrations (turn toward the target, then go forward).
- REINFORCE (task 1): the paper's Table 2 schedule, `n_user` episodes following π_u then `n_learned`
  under π; episodes (of the π phase) until 90% moving success; then the average cumulative reward and
  steps of π against π_u, both run deterministically (mean action) on the same 25 starts.
- feature choice: two hand controllers on the skidding task 3, one linear in (d, ω, 1), one in φ.

Every episode is the agent's own rollout on the in-process `LockstepEnv`, every learner is fed through
the `consume` the learner service calls, and every evaluation is the deterministic policy on the
evaluation starts (`services.agent.evaluation`).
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
from services.agent.curriculum import Curriculum, Stage, UserPolicies
from services.agent.evaluation import evaluate, evaluation_seeds
from services.agent.rollout import EpisodeTag, rollout
from services.agent.runner import AgentRunner
from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.learner.grid_search import grid_search
from services.learner.pg_ella import PGELLA
from services.learner.pg_ella_learner import PGELLALearner
from services.learner.q_learning import QConfig, QLearning
from services.learner.reinforce import Reinforce, ReinforceConfig
from services.policies import THETA_USER, DemonstrationPolicy, GaussianLinearPolicy, ProportionalController
from services.world_control.tasks import paper_task


class ScriptedUser:
    """A user at the keyboard (discrete): Forward when roughly facing the target, else turn toward it."""

    mode = "discrete"

    def act(self, observation, rng):
        from services.policies import Command

        b = observation.omega_bin
        return Command(discrete=0 if b in (0, 1, 29) else (1 if b < 15 else 2))

    def deterministic(self):
        return self


def episodes_to(successes: list[bool], rate: float = 0.9, window: int = 100) -> int | None:
    """First episode count at which the moving success rate over `window` reaches `rate`."""
    s = np.asarray(successes, dtype=float)
    for n in range(window, len(s) + 1):
        if s[n - window : n].mean() >= rate:
            return n
    return None


def _env(task: int = 1) -> LockstepEnv:
    return LockstepEnv(RescueEnvCore(EnvConfig(), paper_task(task)), "tb0")


def _schedule(env: LockstepEnv, learner, tasks, n_user: int, n_learned: int, algorithm: str, seed: int = 0):
    """The paper's schedule through the agent's loop: `n_user` episodes of π_u, then learned, per task."""
    stage = Stage(tasks=tuple(tasks), episodes_per_task=n_user + n_learned, policy="mix", user_episodes=n_user)
    out = []

    def emit(t):
        out.append(t)
        learner.consume(t)

    curriculum = Curriculum(stages=(stage,), default_algorithm=algorithm, seed=seed)
    AgentRunner(
        env, curriculum, lambda t: learner.policy_params(t, 0), lambda i: env.set_task(paper_task(i)), emit
    ).run()
    return out


def q_learning_run(q_user: float, cap: int, seed: int = 0) -> int | None:
    env = _env(1)
    try:
        demo = DemonstrationPolicy()
        demo_rng = np.random.default_rng(1000 + seed)
        for i in range(10):
            t = rollout(env, ScriptedUser(), demo_rng, EpisodeTag(episode=i, task=1), int(demo_rng.integers(2**62)))
            demo.add(t.discrete_states[:-1], t.action_indices)
        learner = QLearning(QConfig(p_random=0.2, q_user=q_user))
        stage = Stage(tasks=(1,), episodes_per_task=cap, policy="mix")
        curriculum = Curriculum(stages=(stage,), default_algorithm="q-learning", seed=seed)
        successes: list[bool] = []

        def emit(t):
            learner.consume(t)
            successes.append(t.success)

        runner = AgentRunner(
            env,
            curriculum,
            lambda t: learner.policy_params(t, 0),
            lambda i: env.set_task(paper_task(i)),
            emit,
            user=UserPolicies(demonstrations=demo),
        )
        env.set_task(paper_task(1))
        while len(successes) < cap and episodes_to(successes) is None:
            runner.run_episode(1, stage, len(successes))
        return episodes_to(successes)
    finally:
        env.core.close()


def reinforce_run(n_user: int, n_learned: int, task: int = 1, alpha=(1e-5, 1e-5), seed: int = 0) -> dict:
    env = _env(task)
    try:
        learner = Reinforce(ReinforceConfig(alpha=alpha))
        records = _schedule(env, learner, (task,), n_user, n_learned, "reinforce", seed)
        learned = [r.success for r in records[n_user:]]
        seeds = evaluation_seeds(25)
        pi = evaluate(env, learner.policy(task), task, seeds)
        pi_u = evaluate(env, GaussianLinearPolicy(THETA_USER), task, seeds)
        tail = records[-25:]
        return {
            "episodes_to_90": episodes_to(learned),
            "pi": pi,
            "pi_u": pi_u,
            "train_tail_reward": float(np.mean([r.rewards.sum() for r in tail])),
        }
    finally:
        env.core.close()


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


def pg_ella_jumpstart(held_out: int, seed: int = 0) -> dict:
    """Train PG-ELLA on the other four paper tasks (10 π_u + 40 learned episodes each), then warm-start the
    held-out task from one exploratory batch (θ₀ = L s, L untouched) and evaluate θ₀, θ = 0 and θ_u
    deterministically on the same 20 evaluation starts."""
    env = _env(1)
    learner = PGELLALearner()
    try:
        _schedule(env, learner, [t for t in range(1, 6) if t != held_out], 10, 40, "pg-ella", seed)
        env.set_task(paper_task(held_out))
        explore, rng = learner.acting_policy(held_out), np.random.default_rng(seed)
        batch = []
        for i in range(20):
            t = rollout(env, explore, rng, EpisodeTag(episode=i, task=held_out), int(rng.integers(2**62)))
            batch.append((t.states, t.actions, t.rewards))
        theta0 = learner.warm_start(batch)
        seeds = evaluation_seeds(20)
        return {
            name: evaluate(env, GaussianLinearPolicy(theta), held_out, seeds)
            for name, theta in (("theta0", theta0), ("zero", np.zeros((2, 3))), ("user", THETA_USER))
        }
    finally:
        env.core.close()


def feature_choice(task: int = 3, episodes: int = 20) -> dict[str, float]:
    """Why φ has d·cos ω: success of two hand controllers on the skidding task, same evaluation starts.
    (v = 0.8 d, v_ω = 2 ω) is linear in (d, ω, 1); (v = 0.3 d cos ω, v_ω = 2 ω) is linear in φ."""
    controllers = {
        "v = 0.8 d": ProportionalController(0.8, 2.0),
        "v = 0.3 d cos ω": ProportionalController(0.3, 2.0, along_heading=True),
    }
    env = _env(task)
    try:
        return {
            name: evaluate(env, c, task, evaluation_seeds(episodes)).success_rate for name, c in controllers.items()
        }
    finally:
        env.core.close()


def grid_table(grid=(1e-4, 1e-5, 1e-6), n_user: int = 20, n_learned: int = 60) -> dict[int, tuple]:
    out = {}
    for task in range(1, 6):

        def score(pair, task=task):
            env = _env(task)
            try:
                rs = _schedule(env, Reinforce(ReinforceConfig(alpha=pair)), (task,), n_user, n_learned, "reinforce")
                return float(np.mean([r.rewards.sum() for r in rs[-25:]]))
            finally:
                env.core.close()

        best, scores = grid_search(score, grid)
        out[task] = (best, scores[best])
    return out


def run(cap: int = 2000, n_user: int = 400, n_learned: int = 400, grid: bool = False) -> dict:
    """Every figure of the benchmark, as a JSON-ready dict."""
    t0 = time.perf_counter()
    rf = reinforce_run(n_user, n_learned)
    pe = pg_ella_timing()
    out = {
        "q_learning_episodes_to_90": {"with_user": q_learning_run(0.65, cap), "without_user": q_learning_run(0.0, cap)},
        "q_learning_cap": cap,
        "reinforce": {
            "n_user": n_user,
            "n_learned": n_learned,
            "episodes_to_90": rf["episodes_to_90"],
            "pi": vars(rf["pi"]),
            "pi_u": vars(rf["pi_u"]),
        },
        "feature_choice_task3_success": feature_choice(),
        "pg_ella_jumpstart": {t: {k: vars(v) for k, v in pg_ella_jumpstart(t).items()} for t in (5, 4)},
        "pg_ella_observe_s": {str(k): v for k, v in pe["observe_s"].items()},
        "pg_ella_observe_ratio_T1000_T10": pe["observe_s"][1000] / pe["observe_s"][10],
        "pg_ella_memory_bytes_T1000": pe["memory_bytes"],
    }
    if grid:
        out["reinforce_grid"] = {t: {"best": b, "reward": v} for t, (b, v) in grid_table().items()}
    out["seconds"] = time.perf_counter() - t0
    return out


def report(f: dict) -> str:
    q, rf, cap = f["q_learning_episodes_to_90"], f["reinforce"], f["q_learning_cap"]
    lines = [
        "sarl bench learn (in-process, seeded; paper figures in brackets)",
        "Q-learning, 2-D state, task 1: episodes until 100-episode moving success >= 90%",
        f"  with the user policy (p=.2, q=.65)   {q['with_user'] or f'> {cap}'}   [about 1,700]",
        f"  without it (p=.2, q=0)               {q['without_user'] or f'> {cap}'}   [about 1,700]",
        f"REINFORCE, task 1, {rf['n_user']} episodes following π_u then {rf['n_learned']} under π:",
        f"  episodes of π until 90% moving success   {rf['episodes_to_90'] or 'not reached'}",
        f"  π   average cumulative reward {rf['pi']['mean_return']:7.3f}, steps {rf['pi']['mean_steps']:6.3f}, "
        f"success {rf['pi']['success_rate']:.0%}   [π 93.839 / 17.088]",
        f"  π_u average cumulative reward {rf['pi_u']['mean_return']:7.3f}, steps {rf['pi_u']['mean_steps']:6.3f}, "
        f"success {rf['pi_u']['success_rate']:.0%}   [π_u 92.394 / 16.198]",
        "Feature choice, task 3 (10, 0.1), 20 evaluation starts: success "
        + ", ".join(f"{name}: {rate:.0%}" for name, rate in f["feature_choice_task3_success"].items()),
        "PG-ELLA jumpstart on a held-out task (trained on the other four; 20 starts; success / return):",
        *[
            f"  task {t}: θ₀ = L s {j['theta0']['success_rate']:.0%} / {j['theta0']['mean_return']:6.1f}   "
            f"θ = 0 {j['zero']['success_rate']:.0%} / {j['zero']['mean_return']:6.1f}   "
            f"θ_u {j['user']['success_rate']:.0%} / {j['user']['mean_return']:6.1f}"
            for t, j in f["pg_ella_jumpstart"].items()
        ],
        "PG-ELLA observe (d=6, k=3):",
        *[f"  T = {int(T):5d}: {s * 1e6:8.1f} µs" for T, s in f["pg_ella_observe_s"].items()],
        f"  T = 1000 / T = 10: {f['pg_ella_observe_ratio_T1000_T10']:.2f}x   (target <= 1.5x)",
        f"  memory of the learner at T = 1000: {f['pg_ella_memory_bytes_T1000'] / 1024:.1f} KiB",
    ]
    if "reinforce_grid" in f:
        lines.append("REINFORCE grid search (Table 1), U = {1e-4, 1e-5, 1e-6}: best (α_l, α_ω), avg reward")
        paper = {1: 77.84, 2: 87.60, 3: 51.12, 4: 77.32, 5: 78.32}
        for task, g in f["reinforce_grid"].items():
            lines.append(f"  task {task}: {tuple(g['best'])}, {g['reward']:.2f}   [{paper[task]}]")
    lines.append(f"(took {f['seconds']:.0f} s)")
    return "\n".join(lines)
