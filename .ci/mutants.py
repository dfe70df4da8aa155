"""CI's mutation check: plant each known bug in a scratch copy of the repository and show that a test fails.

Each mutant is a textual change to one or more files (each `old` must occur exactly once, so a refactor that
moves the line fails the check loudly instead of planting nothing), and the tests that should catch it. For
each mutant: copy the tracked files to a scratch directory, apply it, run its tests with pytest (`-x`: the
first failure is enough), and report the test that failed. A mutant is caught only when pytest reports a
failing test (exit 1); a collection error or a clean pass is not a catch. The script exits 1 unless every
mutant is caught, and stops at its own time limit (`--minutes`).

    .venv/bin/python .ci/mutants.py [--minutes 20] [--only NAME ...] [--list]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    name: str
    changes: tuple[tuple[str, str, str], ...]  # (file, old, new)
    tests: tuple[str, ...]  # pytest node ids or files that should catch it


MUTANTS = (
    Mutant(
        "q-learning: the TD update's sign flipped (eq. Q2)",
        (("services/learner/q_learning.py", "Q[rows[h], a] += c.alpha * td_error",
          "Q[rows[h], a] -= c.alpha * td_error"),),
        ("tests/unit/test_q_learning.py",),
    ),
    Mutant(
        "reinforce: the step's sign flipped (eq. R4)",
        (("services/learner/reinforce.py", "return GaussianLinearPolicy(policy.theta + step,",
          "return GaussianLinearPolicy(policy.theta - step,"),),
        ("tests/unit/test_enac.py", "tests/unit/test_reinforce.py"),
    ),
    Mutant(
        "enac: the natural step's sign flipped",
        (("services/learner/enac.py", "theta = policy.theta + eta * w_theta", "theta = policy.theta - eta * w_theta"),),
        ("tests/unit/test_enac.py",),
    ),
    Mutant(
        "pgpe: the step on the mean's sign flipped (eq. P1)",
        (("services/learner/pgpe.py", "return alpha * direction(noises, returns, scale)",
          "return -alpha * direction(noises, returns, scale)"),),
        ("tests/unit/test_pgpe.py",),
    ),
    Mutant(
        "cma-es: the worst candidates recombined instead of the best (eq. C1)",
        (("services/learner/cma_es.py", "best = np.argsort(-returns, kind=\"stable\")",
          "best = np.argsort(returns, kind=\"stable\")"),),
        ("tests/unit/test_cma_es.py",),
    ),
    Mutant(
        "pg-ella: the base-learner step it takes into α reversed",
        (("services/learner/pg_ella.py", "return to_vec(stepped.theta), hessian, stepped.sigma",
          "return to_vec(2 * policy.theta - stepped.theta), hessian, stepped.sigma"),),
        ("tests/unit/test_pg_ella.py", "tests/learning/test_pg_ella_robot.py"),
    ),
    Mutant(
        "lpg-ftw: its steps on θ (a column task) and on s (a basis task) reversed",
        (("services/learner/lpg_ftw.py",
          "self.direct[task] = to_vec(theta_step(policy, pg, self.perturbations, task, returns))",
          "self.direct[task] = to_vec(2 * policy.theta - theta_step(policy, pg, self.perturbations, task, returns))"),
         ("services/learner/lpg_ftw.py", "self.codes[task] = soft(self.codes[task] + delta,",
          "self.codes[task] = soft(self.codes[task] - delta,"),
         ("services/learner/lpg_ftw.py", "self.direct[task], self.sigma[task] = to_vec(stepped.theta), stepped.sigma",
          "self.direct[task], self.sigma[task] = to_vec(2 * policy.theta - stepped.theta), stepped.sigma"),
         ("services/learner/lpg_ftw_basis.py", "return soft(s + eta * direction, eta * config.mu)",
          "return soft(s - eta * direction, eta * config.mu)")),
        ("tests/unit/test_lpg_ftw.py",),
    ),
    Mutant(
        "exactly-once: the ledger takes a duplicate as new",
        (("services/learner/exactly_once.py",
          "return traj.seq < self.watermark.get(stream, 0) or traj.seq in self.ahead.get(stream, ())",
          "return False"),),
        ("tests/unit/test_service_cores.py", "tests/unit/test_delivery.py"),
    ),
    Mutant(
        "learner intake: every fifth trajectory dropped",
        (("services/learner/service.py", '''    def _take(self, traj: Trajectory) -> None:
        """Take one trajectory (`LearnerCore.take`), publish what changed, send its receipt."""
''', '''    def _take(self, traj: Trajectory) -> None:
        """Take one trajectory (`LearnerCore.take`), publish what changed, send its receipt."""
        self._mutant_seen = getattr(self, "_mutant_seen", 0) + 1
        if self._mutant_seen % 5 == 0:
            return
'''),),
        ("tests/system/test_services.py::test_the_learner_answers_its_operator_between_two_trajectories_of_a_backlog",
         "tests/system/test_faults.py::test_a_killed_learner_loses_no_trajectory_and_applies_none_twice"),
    ),
    Mutant(
        "environment: the real-time clock at half its rate",
        (("services/environment/main.py", "service.run(1.0 / config.control_hz)",
          "service.run(2.0 / config.control_hz)"),),
        ("tests/system/test_services.py::test_realtime_mode_latest_command_wins_and_stops_when_stale",),
    ),
    Mutant(
        "bench gate: every figure passes",
        ((".ci/bench_gate.py", "passed = ratio <= limit", "passed = True"),),
        ("tests/system/test_bench.py::test_bench_env_prints_one_json_object",),
    ),
    Mutant(
        "supervisor: services stopped in forward start order",
        (("deploy/supervisor.py", "started.sort(key=lambda c: c.first_started, reverse=True)",
          "started.sort(key=lambda c: c.first_started)"),),
        ("tests/system/test_system.py::test_sarl_up_stops_everything_on_sigterm",),
    ),
)  # fmt: skip


def scratch_copy(into: Path) -> None:
    """The files of the working tree that git tracks or would (as they are now) under `into`."""
    files = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout.split(b"\0")
    for name in filter(None, files):
        source, target = ROOT / name.decode(), into / name.decode()
        if source.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)


def plant(mutant: Mutant, tree: Path) -> None:
    for file, old, new in mutant.changes:
        path = tree / file
        text = path.read_text()
        if text.count(old) != 1:
            raise SystemExit(f"mutant {mutant.name!r}: {file} holds {text.count(old)} copies of the line to change, "
                             f"not one: update .ci/mutants.py\n  {old.strip()[:100]}")  # fmt: skip
        path.write_text(text.replace(old, new))


def run_tests(mutant: Mutant, tree: Path, seconds: float) -> tuple[bool, str]:
    """(caught, what caught it or why not)."""
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONDONTWRITEBYTECODE": "1"}
    argv = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-rf",
            "--timeout", "300", *mutant.tests]  # fmt: skip
    try:
        done = subprocess.run(argv, cwd=tree, env=env, capture_output=True, text=True, timeout=seconds)
    except subprocess.TimeoutExpired:
        return False, f"its tests ran past the check's time limit ({seconds:.0f} s left)"
    failed = re.findall(r"^FAILED (\S+)", done.stdout, re.M)
    if done.returncode == 1 and failed:
        return True, failed[0]
    tail = " | ".join(done.stdout.strip().splitlines()[-3:])
    return False, f"pytest exit {done.returncode}: {tail}"


def check_imports_from(tree: Path) -> None:
    """The scratch copy, not the installed checkout, is what the tests import."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    where = subprocess.run([sys.executable, "-c", "import services; print(services.__file__)"], cwd=tree, env=env,
                           capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    if not where.startswith(str(tree)):
        raise SystemExit(f"the scratch copy's tests would import {where}, not the copy under {tree}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=20.0, help="the whole check's time limit")
    parser.add_argument("--only", nargs="*", default=None, help="mutants whose name starts with one of these")
    parser.add_argument("--list", action="store_true", help="list the mutants and their tests, run nothing")
    args = parser.parse_args()
    chosen = [m for m in MUTANTS if args.only is None or any(m.name.startswith(o) for o in args.only)]
    if args.list:
        for m in chosen:
            print(f"{m.name}\n    {' '.join(m.tests)}")
        return 0
    deadline, caught = time.monotonic() + 60 * args.minutes, []
    for mutant in chosen:
        with tempfile.TemporaryDirectory(prefix="sarl-mutant-") as tmp:
            tree = Path(tmp)
            scratch_copy(tree)
            check_imports_from(tree)
            plant(mutant, tree)
            t0 = time.monotonic()
            ok, what = run_tests(mutant, tree, max(1.0, deadline - t0))
        caught.append(ok)
        verdict = "caught by" if ok else "NOT CAUGHT:"
        print(f"mutant {mutant.name}: {verdict} {what} ({time.monotonic() - t0:.0f} s)", flush=True)
        if time.monotonic() > deadline:
            print(f"mutation check: stopped at its {args.minutes:g}-minute limit", flush=True)
            break
    missed = len(chosen) - sum(caught)
    print(f"mutation check: {sum(caught)} of {len(chosen)} mutants caught" + (f", {missed} not" if missed else ""))
    return 0 if missed == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
