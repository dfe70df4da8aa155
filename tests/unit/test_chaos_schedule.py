"""The fault schedule of `sarl bench chaos` without a network: seeded, within its bounds, overlapping and
hitting a restarting service sometimes, and a file that names an unknown service refused in one line."""

from __future__ import annotations

import itertools
import json

import pytest

from sarl.bench.chaos_schedule import (
    CUT_S,
    GAP_S,
    LINK,
    STOP_S,
    Fault,
    ScheduleError,
    as_json,
    load_schedule,
    make_schedule,
)

TARGETS = ("environment/tb0", "environment/tb1", "world_control", "learner", "agent/tb0", "agent/tb1")


def test_a_schedule_is_its_seeds_and_keeps_its_bounds():
    faults = make_schedule(30, 7, TARGETS)
    assert faults == make_schedule(30, 7, TARGETS) and faults != make_schedule(30, 8, TARGETS)
    assert 30 * 60 / GAP_S[1] <= len(faults) and faults == sorted(faults, key=lambda f: f.at)
    assert {f.kind for f in faults} == {"kill", "stop", "cut"}
    assert {f.target for f in faults if f.kind != "cut"} == set(TARGETS)  # every service is hit over 30 min
    for f in faults:
        if f.kind == "stop":
            assert STOP_S[0] <= f.seconds <= STOP_S[1]
        elif f.kind == "cut":
            assert f.target == LINK and CUT_S[0] <= f.seconds <= CUT_S[1]
        else:
            assert f.seconds == 0
    gaps = [b.at - a.at for a, b in itertools.pairwise(faults)]
    assert max(gaps) <= GAP_S[1] + STOP_S[1]


def test_faults_sometimes_overlap_and_sometimes_hit_a_service_while_it_restarts():
    faults = make_schedule(30, 0, TARGETS)
    overlapping = [b for a, b in itertools.pairwise(faults) if b.at < a.ends or b.at - a.at < 2.0]
    again = [b for a, b in itertools.pairwise(faults)
             if a.kind == b.kind == "kill" and a.target == b.target and b.at - a.at <= 2.0]  # fmt: skip
    assert overlapping and again, as_json(faults)


def test_a_schedule_file_is_checked_naming_what_is_wrong(tmp_path):
    path = tmp_path / "faults.json"
    good = [
        {"at": 12, "kind": "stop", "target": "learner", "seconds": 4},
        {"at": 3, "kind": "kill", "target": "agent/tb1"},
    ]
    path.write_text(json.dumps(good))
    assert load_schedule(path, TARGETS) == [Fault(3, "kill", "agent/tb1"), Fault(12, "stop", "learner", 4)]
    for bad, why in (
        ([{"at": 1, "kind": "kill", "target": "planner"}], "kill of unknown service 'planner'"),
        ([{"at": 1, "kind": "melt", "target": "learner"}], "unknown kind 'melt'"),
        ([{"at": -1, "kind": "kill", "target": "learner"}], "time -1.0 s is not >= 0"),
        ([{"at": 1, "kind": "stop", "target": "learner", "seconds": 0}], "a stop lasting 0.0 s"),
        ([{"at": 1, "kind": "cut", "target": "learner", "seconds": 3}], "cut of unknown service 'learner'"),
        ([{"kind": "kill"}], "not a list of faults"),
    ):
        path.write_text(json.dumps(bad))
        with pytest.raises(ScheduleError, match=why) as caught:
            load_schedule(path, TARGETS)
        assert str(path) in str(caught.value) and "\n" not in str(caught.value)


def test_recovery_is_until_the_hit_robots_next_receipt_and_the_checks_follow_the_runs():
    """The bench's arithmetic without a run: recovery per fault, the instance of a command line, and the
    checks and report from two runs' figures (a state that differs by one bit fails its check)."""
    import numpy as np

    from sarl.bench import chaos
    from sarl.bench.chaos_faults import _instance, add_recovery, recovery_figures
    from schemas.messages import LearnerStatus

    applied = [{"kind": "stop", "target": "agent/tb1", "applied": True, "ended_at": 10.0},
               {"kind": "kill", "target": "learner", "applied": True, "ended_at": 20.0},
               {"kind": "kill", "target": "agent/tb0", "applied": False}]  # fmt: skip
    add_recovery(applied, {"tb0": [10.5, 21.0], "tb1": [9.0, 12.0, 23.5]})
    assert [a.get("recovery_s") for a in applied] == [2.0, 3.5, None]  # the learner: both robots back
    assert recovery_figures(applied) == {"n": 2, "median": 3.5, "max": 3.5}
    assert _instance(["python", "-u", "-m", "services.agent", "--robot", "tb1", "--sync"]) == "agent/tb1"
    assert _instance(["ip", "x", "python", "-m", "sarl.cli", "learner", "--connect", "tcp/x"]) == "learner"

    meta = np.frombuffer(b'{"meta": {"order": [1, 6], "updates": {"1": 3}}}', dtype=np.uint8)
    state = {"__meta__": meta, "theta/1": np.array([0.5, 1.0])}
    planned = {"tb0": 5, "tb1": 5}
    status = LearnerStatus(active="reinforce", trajectories_consumed=10, consumed_per_robot=planned,
                           policy_version=3, duplicates=4)  # fmt: skip
    watch = {"memory_growth_mib": {"learner": 1.0}, "memory_mib": {}, "journal_max_bytes": 10,
             "journal_bound_bytes": 100, "outbox_max_bytes": 10, "outbox_bound_bytes": 100, "disk_series": [],
             "twin_samples": 0}  # fmt: skip
    run = {"seconds": 60.0, "status": status, "state": state, "applied": applied, "left": [], "failure": None,
           "watch": watch, "restarts": {"learner": 1, "agent/tb0": 0}}  # fmt: skip
    reordered = np.frombuffer(b'{"meta": {"order": [6, 1], "updates": {"1": 3}}}', dtype=np.uint8)
    same = chaos._figures(3, 0, [], planned, run, {**run, "state": {**state, "__meta__": reordered}}, "/tmp/x")
    assert same["holds"], same["checks"]  # the order tasks were first seen in is no seed's
    off = {**state, "theta/1": np.array([0.5, np.nextafter(1.0, 2.0)])}
    differs = chaos._figures(3, 0, [], planned, run, {**run, "state": off}, "/tmp/x")
    assert not differs["holds"] and not differs["checks"]["state equals the undisturbed run's"]["holds"]
    text = chaos.report(differs)
    assert "FAIL state equals" in text and "a check failed" in text
    one_lost = {**run, "status": status.model_copy(update={"lost": 1})}
    assert not chaos._figures(3, 0, [], planned, run, one_lost, "/tmp/x")["checks"]["lost"]["holds"]
    assert max(len(line) for line in text.splitlines()) <= 100, text


def test_the_curriculum_is_sized_so_that_the_recorded_runs_need_no_second_reference():
    """At the rates the recorded runs measured (results/chaos: 8.97 episodes/s a robot over 30 minutes,
    8.2 over 10, 8.9 in .ci/run's 3), the undisturbed run lasts between 0.6 and 1.3 times the length asked
    for: not so short that `run` sizes it again, not so long that CI waits."""
    from sarl.bench.chaos import TASKS, episodes_per_task

    for minutes, rate in ((3, 8.9), (10, 8.2), (30, 8.97)):
        seconds = len(TASKS["tb0"]) * episodes_per_task(minutes) / rate
        assert 0.6 * minutes * 60 <= seconds <= 1.3 * minutes * 60, (minutes, seconds)
    assert episodes_per_task(30, 4.5) == round(30 * 60 * 4.5 / 5)  # a measured rate is taken as given
