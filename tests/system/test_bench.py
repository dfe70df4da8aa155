"""The benchmarks, shrunk: each runs end to end and reports its figures as JSON (`sarl bench ... --json`).
The figures themselves are measured by the benchmark commands, not asserted here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sarl.bench import learner_load, transport
from tests.helpers import require_extra

pytestmark = pytest.mark.timeout(240)


def test_bench_env_prints_one_json_object():
    out = subprocess.run(
        [sys.executable, "-m", "sarl.cli", "bench", "env", "--json", "--steps", "200", "--rounds", "1"],
        capture_output=True,
        text=True,
        timeout=200,
    )
    assert out.returncode == 0, out.stderr
    figures = json.loads(out.stdout)
    assert figures["bare_over_core"] > 0 and figures["two_process_total_steps_per_s"] > 0
    # the split: physics alone is a part of the core's step, so the core costs at least about its physics
    assert figures["physics_steps_per_s"] > 0 and figures["core_over_physics"] > 0.5
    assert figures["rebuild_ms_per_episode"] > 0
    root = Path(__file__).resolve().parents[2]
    baseline = json.loads((root / ".ci" / "bench_env_baseline.json").read_text())["core_over_physics"]

    def gate(ratio: float) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, ".ci/bench_gate.py"], capture_output=True, text=True, cwd=root,
                              input=json.dumps({**figures, "core_over_physics": ratio}), timeout=30)  # fmt: skip

    at_baseline = gate(baseline)  # figures equal to the baseline pass, and say so
    assert at_baseline.returncode == 0 and at_baseline.stdout.startswith("bench gate passed:"), at_baseline
    worse = gate(9.0)  # a step nine times its physics fails, with a line of its own
    assert worse.returncode == 1 and worse.stdout.startswith("bench gate FAILED:"), worse


def test_bench_record_times_the_codec_and_both_recording_writers():
    sarl = [sys.executable, "-m", "sarl.cli", "bench", "record"]
    out = subprocess.run([*sarl, "--json", "--episodes", "1", "--rounds", "1"], capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    figures = json.loads(out.stdout)
    assert figures["step_results"] > 1 and all(v > 0 for v in figures["codec"].values())
    assert set(figures["record_us_per_step_result"]) == {"sarl_cdr", "mcap_ros2_writer"} and figures["ratio"] > 0
    assert 50 < figures["bytes_per_step"] < 2000  # compressed ROS 2 messages, not nothing and not raw
    view = figures["view_us_per_step_result"]  # with the view extra, which `make test` installs
    assert set(view) == {"decode", "scene", "rerun"} and all(v > 0 for v in view.values()), view
    bad = subprocess.run([*sarl, "--episodes", "0"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--episodes and --rounds must be at least 1, got 0 and 5" in bad.stderr


def test_bench_learner_replays_trajectories_at_a_learner_service():
    figures = learner_load.run(count=60, recorded=2)  # 12 per task: past one PG batch of 10
    json.dumps(figures)
    assert set(figures["algorithms"]) == {"q-learning", "reinforce", "pg-ella", "enac", "lpg-ftw", "pgpe", "cma-es"}
    for a in figures["algorithms"].values():
        assert a["trajectories_per_s"] > 0 and a["robots_served"] == pytest.approx(a["trajectories_per_s"] * 20)
        assert a["payload_bytes"] > 200 * 16  # 200-step trajectories
        assert a["in_process_stale"] == 0  # every replayed trajectory was learned from, none skipped
        assert a["status_queries"] >= 1 and 0 < a["status_p50_s"] <= a["status_p99_s"] <= a["status_max_s"]
    report = learner_load.report(figures)
    assert "status while it works" in report and max(len(line) for line in report.splitlines()[2:]) <= 100


def test_bench_transport_compares_a_variant_with_the_in_process_loop():
    variants = [v for v in transport.VARIANTS if v.name in ("callback", transport.DEFAULT_VARIANT, "secure")]
    figures = transport.lockstep_ratios(steps=30, rounds=2, variants=variants)
    json.dumps(figures)
    assert set(figures) == {"callback", transport.DEFAULT_VARIANT, "secure"}
    for v in figures.values():
        assert 0 < v["ratio_min"] <= v["ratio"] <= v["ratio_max"]
        assert v["zenoh_steps_per_s"] > 0 and v["in_process_steps_per_s"] > 0
        assert v["same_steps_both_sides"] is True  # identical episodes on both sides of the ratio
        assert v["zenoh_step_ms"] > v["in_process_step_ms"] * 0.5 and v["agent_turnaround_zenoh_us"] > 0


def test_bench_cluster_measures_the_pool_one_node_and_two_on_the_same_episodes():
    done = subprocess.run(
        [sys.executable, "-m", "sarl.cli", "bench", "cluster", "--json", "--jobs", "2", "--episodes", "1",
         "--rounds", "1"], capture_output=True, text=True, timeout=240)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    figures = json.loads(done.stdout)
    assert set(figures["median_episodes_per_s"]) == {"pool", "one node", "two nodes"}
    assert all(rate > 0 for rate in figures["median_episodes_per_s"].values())
    assert figures["two_nodes_over_one"] > 0 and figures["one_node_over_pool"] > 0


def test_bench_transport_view_section_runs_the_loop_with_a_live_view_listening():
    require_extra("rerun", "view", module_level=False)
    from sarl.bench.view_cost import view_cost

    figures = view_cost(steps=60, rounds=2)
    assert 0.2 < figures["ratio"] < 5 and figures["steps_per_s_with_view"] > 0
    assert "bench: " in figures["view_summary_last_round"] and "dropped: none" in figures["view_summary_last_round"]


def test_bench_fuzz_big_payloads_leave_every_services_memory_where_it_was():
    """Hostile payloads, then 8 MB trajectories, payloads over their key's limit and two over 64 MiB: no
    service restarts or stops answering, each stays within 20 MiB of its size after the first payloads (the
    journaling learner, holding up to its 16 MiB byte cap waiting, within 50),
    the learner receipts the too-long trajectories as refused, and the environment's peak shows that no
    65 MiB payload ever landed in it whole (its receive limit is its schemas' 1 MiB). Then 30 valid
    trajectories of the longest episode on tasks of their own: the learner takes some, refuses the rest
    unread (busy), and stays within 50 MiB."""
    from sarl.bench import fuzz

    figures = fuzz.run(count=1_500, large=10, long=30, first=500)
    json.dumps(figures)
    assert figures["restarts"] == dict.fromkeys(fuzz.SERVICES, 0), figures
    assert figures["reached"] == sorted(fuzz.SERVICES)  # the real-time environment and the agent too
    assert set(figures["drops_counted"]) == set(fuzz.SERVICES), figures
    assert all(n > 0 for n in figures["drops_counted"].values()), figures  # each answered and counted
    assert figures["large_by_kind"]["8 MB trajectory"] == 10 and figures["large_by_kind"]["over 64 MiB"] == 2
    assert figures["refused_trajectories"] + figures["busy_before_long"] == 10, figures["drops_by_cause"]
    assert figures["refused_trajectories"] >= 1, figures["drops_by_cause"]
    assert set(figures["growth_mib"]) == set(fuzz.SERVICES), figures
    for service, growth in figures["growth_mib"].items():
        assert growth <= fuzz.GROWTH_TARGET[service], (service, figures["rss_mib"])
    rss = figures["rss_mib"]
    for env in ("environment/fz0", "environment/fz1"):
        assert rss["peak"][env] < rss["after_first"][env] + 40, rss
    long = figures["long"]
    assert long["sent"] == 30 and long["taken"] >= 1 and long["refused_busy"] >= 1, long
    assert long["learner_growth_mib"] <= 50, (long, rss)
    text = fuzz.report(figures)
    assert "big ones" in text and max(len(line) for line in text.splitlines()) <= 100, text


def test_bench_fuzz_as_an_insider_sends_only_on_its_own_keys_and_crashes_nothing():
    """`--as-identity agent.fz0`: under the secure profile, hostile payloads from the agent's own
    credentials, on the keys the topology lets it publish or query; every service counts its drops and
    stays up and within its memory bound."""
    from sarl.bench import fuzz

    figures = fuzz.run(count=800, large=3, as_identity="agent.fz0", first=300)
    assert set(figures["keys"]) == {"sarl/fz0/env/action", "sarl/fz0/agent/trajectory", "sarl/fz0/env/reset",
                                    "sarl/fz0/world/task", "sarl/learner/policy/*/1"}  # fmt: skip
    assert figures["reached"] == ["environment/fz0", "learner", "world_control"]  # not fz1's, not an agent's
    assert set(figures["restarts"].values()) == {0}, figures
    assert all(figures["drops_counted"][s] > 0 for s in figures["reached"]), figures
    assert figures["refused_trajectories"] + figures["busy_before_long"] == 3, figures
    assert all(g <= fuzz.GROWTH_TARGET[s] for s, g in figures["growth_mib"].items()), figures
    text = fuzz.report(figures)
    assert "as agent.fz0 (secure profile)" in text and max(len(line) for line in text.splitlines()) <= 100
