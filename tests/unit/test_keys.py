"""Key expressions: one KeySpec per key, everything under sarl/, placeholders validated, and the README's
key table generated from the same table."""

from __future__ import annotations

from pathlib import Path

import pytest

from schemas import keys
from schemas.messages import ALL_MESSAGES


def test_contract_keys():
    assert keys.env_cmd_vel("tb0") == "sarl/tb0/env/cmd_vel"
    assert keys.env_state("tb0") == "sarl/tb0/env/state"
    assert keys.agent_trajectory("tb1") == "sarl/tb1/agent/trajectory"
    assert keys.agent_metrics("tb0") == "sarl/tb0/agent/metrics"
    assert keys.LEARNER_CONTROL == "sarl/learner/control"
    assert keys.world_task("tb1") == "sarl/tb1/world/task" and keys.WORLD_TASK_ALL == "sarl/*/world/task"
    assert keys.learner_policy("pg-ella", 3) == "sarl/learner/policy/pg-ella/3"
    assert keys.learner_policy_query(3) == "sarl/learner/policy/*/3"
    assert keys.LEARNER_POLICY_ALL == "sarl/learner/policy/*/*"
    assert keys.AGENT_TRAJECTORY_ALL == "sarl/*/agent/trajectory"
    assert keys.alive("learner", "0") == "sarl/alive/learner/0"
    assert keys.DEFAULT_ROBOT == "tb0"


def test_key_space_is_complete_rooted_and_named_once():
    names = {m.__name__ for m in ALL_MESSAGES}
    assert len(keys.KEYS) == len(keys.KEY_SPACE)
    for spec in keys.KEY_SPACE:
        assert spec.pattern.startswith("sarl/")
        for model in (spec.request, spec.reply):
            assert model == "" or model in names
    displays = {s.display for s in keys.KEY_SPACE}
    for required in ("sarl/<robot>/env/cmd_vel", "sarl/<robot>/agent/trajectory", "sarl/learner/control"):
        assert required in displays


@pytest.mark.parametrize("bad", ["", "tb/0", "tb*", "a b", "$x", "x" * 33, "tb0/**"])
def test_bad_robot_ids_are_refused(bad):
    with pytest.raises(ValueError, match="robot"):
        keys.env_state(bad)


def test_bad_policy_key_arguments():
    with pytest.raises(ValueError, match="algorithm"):
        keys.learner_policy("dqn", 1)
    for task in (-1, 2**31, 18446744073709551616, True, "1"):
        with pytest.raises(ValueError, match="task index"):
            keys.learner_policy("reinforce", task)


def test_parse_policy_key_takes_ascii_digits_in_range_only():
    assert keys.parse_policy_key(keys.learner_policy("pg-ella", 12)) == ("pg-ella", 12)
    assert keys.parse_policy_key("sarl/learner/policy/*/3") == (None, 3)
    for bad, why in (
        ("sarl/learner/policy/x/1", "unknown algorithm 'x'"),
        ("sarl/learner/policy/reinforce/notanumber", "task index 'notanumber' is not an ASCII decimal integer"),
        ("sarl/learner/policy/3", "expected sarl/learner/policy/<algorithm>/<task>"),
    ):
        with pytest.raises(ValueError, match=why):
            keys.parse_policy_key(bad)
    for task in ("١", "²", "18446744073709551616", "-1", "+1", " 1"):
        with pytest.raises(ValueError, match="task index"):
            keys.parse_policy_key(f"sarl/learner/policy/*/{task}")


def test_readme_key_table_is_generated_from_the_key_space():
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    assert keys.markdown_table() in readme, "README key table is stale: paste `sarl schema --markdown`"
