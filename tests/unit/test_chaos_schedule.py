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
