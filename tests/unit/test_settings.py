"""The learners' hyper-parameters from a file and --set: what is set arrives, what is wrong is named."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from schemas.messages import PolicyParams
from services.learner import algorithms
from services.learner.core import LearnerCore
from services.learner.enac import ENAC
from services.learner.gaussian_pg import PGConfig, refusal
from services.learner.lpg_ftw_basis import LPGFTWConfig
from services.learner.pg_ella import PGELLAConfig
from services.learner.pgpe import PGPE
from services.learner.q_learning import QConfig
from services.learner.settings import LearnerSettings, learner_factories


def test_file_and_overrides_reach_the_learners(tmp_path):
    path = tmp_path / "learner.toml"
    path.write_text('[enac]\nepsilon = 0.3\nbatch_size = 10\n[pg-ella]\nbase = "enac"\n[pg-ella.pg]\nepsilon = 0.05\n')
    factories = learner_factories(path, ("enac.batch_size=12", "pg-ella.base=reinforce", "reinforce.step_rule=fixed"))
    assert factories["enac"]["config"].epsilon == 0.3 and factories["enac"]["config"].batch_size == 12
    assert factories["pg-ella"]["config"].base == "reinforce" and factories["pg-ella"]["config"].pg.epsilon == 0.05
    assert factories["reinforce"]["config"].step_rule == "fixed"
    core = LearnerCore("reinforce", factories)
    assert core.active.config.step_rule == "fixed"
    core.swap("enac")  # a swap builds the new algorithm from the same settings
    assert core.active.name == "enac" and core.active.config.batch_size == 12


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (("enac.learning_rate=1",), "unknown policy-gradient setting"),
        (("sac.epsilon=1",), "unknown algorithm 'sac'"),
        (("enac.step_rule=adam",), "step rule must be one of fixed, kl"),
        (("pg-ella.base=ppo",), "base learner must be one of reinforce, enac"),
        (("enac.epsilon",), "expected algorithm.key=value"),
        (("q-learning.alpha=2",), "alpha must be in"),
    ],
)
def test_bad_settings_are_one_error_naming_the_choice(overrides, message):
    with pytest.raises(ValueError, match=message):
        learner_factories(None, overrides)


def test_unknown_table_and_unreadable_file_are_named(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[ddpg]\nx = 1\n")
    with pytest.raises(ValueError, match="unknown algorithm table"):
        learner_factories(bad)
    with pytest.raises(ValueError, match="cannot read"):
        learner_factories(tmp_path / "missing.toml")


def test_pg_ella_runs_either_base_learner():
    for base in ("reinforce", "enac"):
        assert algorithms.make("pg-ella", config=PGELLAConfig(base=base)).config.base == base


def test_a_policy_that_does_not_fit_is_refused_with_its_reason():
    """A swap offers every known task's policy to the new learner; what does not fit is refused and the
    swap's status says why."""
    wide = PolicyParams(algorithm="reinforce", task_index=4, version=0, features="other", theta=np.zeros((2, 5)))
    new = algorithms.make("reinforce")
    assert not new.adopt(wide) and 4 not in new.known_tasks()
    assert "shape (2, 5) on features 'other' does not fit dcos-omega (2, 2)" in refusal(wide, new.feature_map)
    rich = algorithms.make("reinforce", config=PGConfig(features="rich", mirror=False))
    assert not rich.adopt(new.policy_params(1, 0)) and "does not fit rich (2, 10)" in refusal(
        new.policy_params(1, 0), rich.feature_map
    )  # a policy of the paper's map does not start a task of the rich one
    old = algorithms.make("enac")
    old.tasks.policy(3)
    assert algorithms.carry_over(old, new) == ["policies of tasks [3] from enac"]
    q = algorithms.make("q-learning")
    q.table(2)
    assert algorithms.carry_over(q, algorithms.make("enac")) == [
        "not carried, tasks [2]: q-learning policy of task 2 has no theta (a Q table does not carry over)"
    ]
    assert algorithms.carry_over(old, q) == ["not carried, tasks [3]: Q-learning takes no PG policy"]


@pytest.mark.parametrize(
    "settings",
    [
        LearnerSettings("reinforce", PGConfig(initial="user", transfer="previous")),
        LearnerSettings("enac", dataclasses.replace(ENAC.default_config, epsilon=0.2, sigma_init=(0.25, 0.5))),
        LearnerSettings("pgpe", dataclasses.replace(PGPE.default_config, features="rich", mirror=False)),
        LearnerSettings("pg-ella", PGELLAConfig(base="pgpe", observe_tasks=4, pg=PGConfig(batch_size=2))),
        LearnerSettings("lpg-ftw", LPGFTWConfig(k=2, update_tasks=5, zero_shot_weights="success")),
        LearnerSettings("q-learning", QConfig(kind="3d", alpha=0.05)),
    ],
    ids=lambda s: s.algorithm,
)
def test_settings_written_as_the_learners_config_file_read_back_the_same(settings, tmp_path):
    """One typed object, written once as the learner's --config TOML (what a chain over the services hands
    its learner), reads back equal: every field, nested base-learner settings, tuples and None defaults."""
    path = tmp_path / "learner.toml"
    path.write_text(settings.to_toml())
    assert LearnerSettings.from_file(path, settings.algorithm) == settings
    assert type(settings.make()).__name__ == type(algorithms.make(settings.algorithm)).__name__


def test_settings_refuse_a_config_of_another_algorithm_or_an_unknown_algorithm():
    with pytest.raises(ValueError, match="pg-ella takes a PGELLAConfig, got a PGConfig"):
        LearnerSettings("pg-ella", PGConfig())
    with pytest.raises(ValueError, match="unknown algorithm 'ppo'"):
        LearnerSettings("ppo", PGConfig())
