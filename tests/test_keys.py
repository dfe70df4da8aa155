"""Key expressions: everything under sarl/, the contract keys exist, bad chunks are refused."""

from __future__ import annotations

import pytest

from schemas import keys
from schemas.messages import ALL_MESSAGES


def test_contract_keys():
    assert keys.env_cmd_vel("tb0") == "sarl/tb0/env/cmd_vel"
    assert keys.env_state("tb0") == "sarl/tb0/env/state"
    assert keys.agent_trajectory("tb1") == "sarl/tb1/agent/trajectory"
    assert keys.agent_metrics("tb0") == "sarl/tb0/agent/metrics"
    assert keys.LEARNER_CONTROL == "sarl/learner/control"
    assert keys.WORLD_TASK == "sarl/world/task"
    assert keys.learner_policy("pg-ella", 3) == "sarl/learner/policy/pg-ella/3"
    assert keys.LEARNER_POLICY_ALL == "sarl/learner/policy/**"
    assert keys.alive("learner", "0") == "sarl/alive/learner/0"
    assert keys.DEFAULT_ROBOT == "tb0"


def test_key_space_table_is_complete_and_rooted():
    names = {m.__name__ for m in ALL_MESSAGES}
    for spec in keys.KEY_SPACE:
        assert spec.pattern.startswith("sarl/")
        for model in (spec.request, spec.reply):
            assert model == "" or model in names
    patterns = {s.pattern for s in keys.KEY_SPACE}
    for required in (
        "sarl/<robot>/env/cmd_vel",
        "sarl/<robot>/env/state",
        "sarl/<robot>/agent/trajectory",
        "sarl/<robot>/agent/metrics",
        "sarl/learner/control",
        "sarl/world/task",
    ):
        assert required in patterns


@pytest.mark.parametrize("bad", ["", "tb/0", "tb*", "a b", "$x", "x" * 33])
def test_bad_robot_ids_are_refused(bad):
    with pytest.raises(ValueError, match="robot"):
        keys.env_state(bad)


def test_bad_policy_key_arguments():
    with pytest.raises(ValueError, match="algorithm"):
        keys.learner_policy("dqn", 1)
    with pytest.raises(ValueError, match="task index"):
        keys.learner_policy("reinforce", -1)


def test_task_of_policy_key():
    assert keys.task_of_policy_key(keys.learner_policy("pg-ella", 12)) == 12
    assert keys.task_of_policy_key("sarl/learner/policy/*/3") == 3
    for bad in ("sarl/learner/policy/x/notanumber", "sarl/learner/policy/3", "other/learner/policy/a/1"):
        with pytest.raises(ValueError, match="learner/policy"):
            keys.task_of_policy_key(bad)
