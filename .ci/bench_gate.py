"""CI gate: `sarl bench env --json` on stdin; fails (exit 1) when a control step's cost over its bare
physics regresses by more than the allowed share over the recorded baseline (issue 23)."""

import json
import pathlib
import sys

baseline = json.loads((pathlib.Path(__file__).parent / "bench_env_baseline.json").read_text())
figures = json.loads(sys.stdin.read())
limit = baseline["core_over_physics"] * (1 + baseline["allowed_regression"])
ratio = figures["core_over_physics"]
rest, rebuild = figures["rest_ms_per_step"], figures["rebuild_ms_per_episode"]
passed = ratio <= limit
verdict = "passed" if passed else "FAILED: the control step's cost over its physics regressed past the limit"
print(
    f"bench gate {verdict}: a control step costs {ratio:.3f}x its physics (baseline "
    f"{baseline['core_over_physics']}, limit {limit:.3f}; the rest {rest:.3f} ms a step, the rebuild "
    f"{rebuild:.2f} ms an episode)"
)
sys.exit(0 if passed else 1)
