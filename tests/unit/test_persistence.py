"""Checkpoints: bit-exact round trips for every learner; corrupt, truncated, mismatched files refused;
an interrupted save leaves the previous checkpoint intact."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from schemas.messages import Trajectory
from services.learner import algorithms, persistence
from services.learner.gaussian_pg import PGConfig
from services.learner.lpg_ftw_basis import LPGFTWConfig
from services.learner.pg_ella import PGELLAConfig
from services.learner.pgpe import search_size


def _trajectory(rng, task, mode="continuous", source="learned", h=12, seq=0):
    return Trajectory(
        episode=seq,
        seq=seq,
        task_index=task,
        mode=mode,
        policy_source=source,
        states=np.column_stack([rng.uniform(0.5, 3, h + 1), rng.uniform(-90, 90, h + 1)]),
        discrete_states=np.column_stack([rng.integers(0, 4, h + 1), rng.integers(0, 30, (h + 1, 3))]),
        actions=rng.normal(size=(h, 2)),
        action_indices=rng.integers(0, 3, h) if mode == "discrete" else np.full(h, -1),
        rewards=rng.normal(size=h),
        terminated=bool(rng.integers(2)),
        truncated=False,
        success=False,
    )


def _fed(name, rng):
    if name == "q-learning":
        algo = algorithms.make(name)
        trajs = [_trajectory(rng, t, "discrete", seq=i) for i, t in enumerate([1, 2, 1])]
    elif name in ("reinforce", "enac"):
        algo = algorithms.make(name, config=PGConfig(batch_size=3))
        trajs = [_trajectory(rng, 1, source="user")] + [
            _trajectory(rng, t, seq=i) for i, t in enumerate([1, 1, 1, 2, 1])
        ]
    elif name == "pgpe":  # an odd session in progress: its z and the mirror asked for survive the round trip
        algo = algorithms.make(name, config=PGConfig(batch_size=2))
        m = search_size(algo.config)
        trajs = [_trajectory(rng, 1, source="user")] + [
            _trajectory(rng, t, seq=i).model_copy(update={"parameter_noise": rng.normal(size=m)})
            for i, t in enumerate([1, 1, 1, 2, 1])
        ]
    elif name == "cma-es":  # a generation of λ = 4 closed on task 1 and one in progress on tasks 1 and 2
        algo = algorithms.make(name, config=PGConfig(cma_population=4))
        m = search_size(replace(algo.config, mirror=False))
        trajs = [_trajectory(rng, t, seq=i).model_copy(update={"parameter_noise": rng.normal(size=m)})
                 for i, t in enumerate([1, 1, 2, 1, 1, 1, 2])]  # fmt: skip
    else:  # the lifelong learners: tasks 1, 2, 3, back to 1 (LPG-FTW folds at each switch)
        lifelong = LPGFTWConfig if name == "lpg-ftw" else PGELLAConfig
        algo = algorithms.make(name, config=lifelong(k=2, pg=PGConfig(batch_size=2)))
        trajs = [_trajectory(rng, 1, source="user")] + [
            _trajectory(rng, t, seq=i) for i, t in enumerate([1, 1, 2, 2, 2, 3, 1])
        ]
    for t in trajs:
        algo.consume(t)
    return algo


def _arrays(algo, path):
    algorithms.save(algo, path)
    return persistence.load(path, algo.name)


@pytest.mark.parametrize("name", algorithms.REGISTRY)
def test_round_trip_is_bit_exact(name, tmp_path):
    rng = np.random.default_rng(0)
    algo = _fed(name, rng)
    path = algorithms.save(algo, tmp_path / "ckpt.npz")
    loaded = algorithms.load(path)
    assert type(loaded) is type(algo)
    meta_a, arr_a = _arrays(algo, tmp_path / "a.npz")
    meta_b, arr_b = _arrays(loaded, tmp_path / "b.npz")
    assert meta_a == meta_b and arr_a.keys() == arr_b.keys()
    for key in arr_a:
        assert arr_a[key].dtype == arr_b[key].dtype and np.array_equal(arr_a[key], arr_b[key]), key
    # and they go on identically
    more = _trajectory(np.random.default_rng(5), 1, "discrete" if name == "q-learning" else "continuous", seq=50)
    assert algo.consume(more) == loaded.consume(more)
    for task in (1, 2):
        assert algo.policy_params(task, 3) == loaded.policy_params(task, 3)
    assert algo.known_tasks() == loaded.known_tasks()


def test_pg_ella_checkpoint_keeps_the_basis(tmp_path):
    algo = _fed("pg-ella", np.random.default_rng(1))
    assert algo.model.T >= 1
    loaded = algorithms.load(algorithms.save(algo, tmp_path / "p.npz"))
    assert np.array_equal(loaded.model.L, algo.model.L) and loaded.model.T == algo.model.T
    assert list(loaded.model.tasks) == list(algo.model.tasks)


def test_inconsistent_state_is_a_checkpoint_error(tmp_path):
    algo = _fed("q-learning", np.random.default_rng(4))
    meta, arrays = algo.state_dict()
    arrays["table/1"] = np.zeros((5, 3))  # a table that does not fit the state space
    path = persistence.save(tmp_path / "bad.npz", "q-learning", meta, arrays)
    with pytest.raises(persistence.CheckpointError, match=r"bad\.npz.*table/1"):
        algorithms.load(path)


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "empty"])
def test_damaged_files_raise_a_clear_error(damage, tmp_path):
    path = algorithms.save(_fed("reinforce", np.random.default_rng(2)), tmp_path / "r.npz")
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip":
        # flip bytes inside the array payload region (past the zip local headers)
        for pos in range(len(data) // 3, len(data) // 3 + 16):
            data[pos] ^= 0xFF
    elif damage == "garbage":
        data = bytearray(np.random.default_rng(0).bytes(500))
    else:
        data = bytearray()
    path.write_bytes(bytes(data))
    with pytest.raises(persistence.CheckpointError, match=r"r\.npz"):
        algorithms.load(path)


def test_mismatched_kind_and_missing_file(tmp_path):
    path = algorithms.save(_fed("q-learning", np.random.default_rng(3)), tmp_path / "q.npz")
    with pytest.raises(persistence.CheckpointError, match="expected 'reinforce'"):
        persistence.load(path, "reinforce")
    with pytest.raises(persistence.CheckpointError, match="no such checkpoint"):
        algorithms.load(tmp_path / "nothing.npz")


def test_failed_save_leaves_the_previous_checkpoint_intact(tmp_path):
    path = tmp_path / "keep.npz"
    persistence.save(path, "reinforce", {"x": 1}, {"a": np.arange(3)})
    before = path.read_bytes()
    with pytest.raises(persistence.CheckpointError, match="JSON"):
        persistence.save(path, "reinforce", {"x": object()}, {"a": np.arange(5)})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["keep.npz"]  # no temporary file left behind
    meta, arrays = persistence.load(path, "reinforce")
    assert meta == {"x": 1} and np.array_equal(arrays["a"], np.arange(3))


def test_demonstration_files_round_trip_and_fail_clearly(tmp_path):
    from schemas.messages import Demonstration
    from services.demonstrations import load_demonstrations, pg_pairs, save_demonstrations

    demos = [
        Demonstration(
            task_index=1,
            states=np.ones((3, 2)),
            discrete_states=np.zeros((3, 4), dtype=np.int64),
            twists=np.full((3, 2), 0.5),
            action_indices=np.array([0, 1, -1]),
            success=True,
        )
    ]
    path = save_demonstrations(tmp_path / "demos.msgpack", demos * 2)
    back = load_demonstrations(path)
    assert back == demos * 2
    states, twists = pg_pairs(back)
    assert states.shape == (6, 2) and twists.shape == (6, 2)
    path.write_bytes(path.read_bytes()[:-7])
    with pytest.raises(ValueError, match=r"demos\.msgpack"):
        load_demonstrations(path)
    with pytest.raises(ValueError, match="no such demonstration file"):
        load_demonstrations(tmp_path / "missing.msgpack")


def test_a_checkpoint_from_before_descriptors_loads_and_learns_on_with_zero_shot(tmp_path):
    """tests/data/checkpoint-before-descriptors: written by commit f1ebd51 (PG-ELLA active, REINFORCE
    beside it, tasks 1-3), before LPG-FTW, PolicyQuery and zero-shot existed. It restores with its state
    whole, zero-shot on by default, and takes described trajectories of a new task on top."""
    import shutil

    from schemas.messages import DESCRIPTOR_FIELDS
    from services.learner.core import LearnerCore
    from tests.helpers import trajectory

    source = Path(__file__).resolve().parents[1] / "data" / "checkpoint-before-descriptors"
    shutil.copytree(source, tmp_path / "ck")
    core = LearnerCore.restore(tmp_path / "ck")
    assert core.active_name == "pg-ella" and core.consumed == 70 and core.tasks_seen == {1, 2, 3}
    learner = core.active
    assert set(learner.model.tasks) >= {1} and learner.config.zero_shot and learner.descriptors == {}
    before = core.policy(2).theta
    m = tuple(float(i) for i in range(len(DESCRIPTOR_FIELDS)))
    assert core.policy(9, m) == core.policy(9)  # no task has a descriptor yet: as before
    for seq in range(70, 80):
        core.consume(trajectory("tb0", seq, task=9, h=6).model_copy(update={"policy_version": 10**6,
                                                                             "task_descriptor": m}))  # fmt: skip
    assert 9 in learner.descriptors and 9 in learner.alpha  # the new task's session was taken
    np.testing.assert_array_equal(core.policy(2).theta, before)  # an old task's policy stays
    core.checkpoint(tmp_path / "again")
    again = LearnerCore.restore(tmp_path / "again")
    assert np.array_equal(again.active.descriptors[9], np.array(m)) and again.consumed == 80


def test_a_restarted_learner_replays_its_journal_under_the_versions_it_was_made_with(tmp_path):
    """Found by `sarl bench chaos`: a learner restarted on its checkpoint directory jumped its policy
    versions before replaying the journal, so every journaled trajectory after the replay's first update
    looked stale (made under an older policy) and was not learned from; its state then differed from a
    learner that never stopped. Now: the same state, nothing stale, and the versions jump after the replay."""
    from services.learner.core import RESTORE_VERSION_GAP, LearnerCore
    from services.learner.journal import Journal
    from services.learner.main import LearnerOptions, open_learner
    from tests.helpers import trajectory

    opts = LearnerOptions(algorithm="reinforce", checkpoint_dir=tmp_path / "ck", set=("reinforce.batch_size=2",))

    def episode(core: LearnerCore, seq: int):  # as a synchronous agent makes it: under the newest policy
        return trajectory("tb0", seq, task=3, h=8).model_copy(update={"policy_version": core.published.get(3, 0)})

    reference = LearnerCore("reinforce", opts.factories())
    for seq in range(10):
        reference.take(episode(reference, seq))
    crashed, journal = LearnerCore("reinforce", opts.factories()), Journal(tmp_path / "ck")
    for seq in range(7):
        if seq == 2:
            crashed.checkpoint(tmp_path / "ck")
            journal.checkpointed()
        crashed.take(episode(crashed, seq), journal)
    journal.close()
    restarted, journal, said = open_learner(opts)  # the checkpoint after 2, the journal's 5 replayed
    assert "replayed 5 journaled trajectories" in said and restarted.stale == 0
    assert restarted.version > crashed.version + RESTORE_VERSION_GAP // 2  # never reused afterwards
    for seq in range(7, 10):
        restarted.take(episode(restarted, seq), journal)
    journal.close()
    assert restarted.stale == 0 and restarted.consumed == reference.consumed == 10
    np.testing.assert_array_equal(restarted.policy(3).theta, reference.policy(3).theta)
    np.testing.assert_array_equal(restarted.policy(3).sigma, reference.policy(3).sigma)
