"""Nothing lost, nothing applied twice, without a network: the crash-safe record log, the learner's
journal (a checkpoint plus the journal replayed is the state the learner had) and the agent's outbox
(kept on disk, resent with backoff until a receipt covers it)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from schemas.codec import encode
from schemas.messages import TrajectoryAck
from services.agent.outbox import Outbox
from services.learner.core import LearnerCore
from services.learner.journal import JOURNAL_NAME, Journal
from services.record_log import RecordLog
from tests.helpers import trajectory as _traj


def test_a_torn_last_record_is_cut_off_and_the_rest_kept(tmp_path):
    log = RecordLog(tmp_path / "x.log")
    for payload in (b"one", b"", b"three" * 1000):
        log.append(payload)
    log.close()
    whole = (tmp_path / "x.log").read_bytes()
    (tmp_path / "x.log").write_bytes(whole + whole[:9])  # a crash in the middle of a fourth record
    log = RecordLog(tmp_path / "x.log")
    assert log.records == [b"one", b"", b"three" * 1000] and log.torn == 9
    log.append(b"four")  # on a clean boundary again
    log.close()
    assert RecordLog(tmp_path / "x.log").records == [b"one", b"", b"three" * 1000, b"four"]
    flipped = bytearray(whole)
    flipped[-1] ^= 1  # a corrupt last record fails its CRC and is left out too
    (tmp_path / "y.log").write_bytes(bytes(flipped))
    assert RecordLog(tmp_path / "y.log").records == [b"one", b""]


def _learn(core: LearnerCore, trajectories, journal: Journal | None, checkpoint_dir, every: int) -> None:
    """The learner service's loop without the network: `take` each, checkpoint every `every` new ones."""
    for t in trajectories:
        if core.take(t, journal).new and core.consumed % every == 0:
            core.checkpoint(checkpoint_dir)
            journal.checkpointed()


@pytest.mark.parametrize("algorithm", ["reinforce", "pg-ella"])
def test_checkpoint_plus_journal_is_the_state_the_learner_had(tmp_path, algorithm):
    """A learner killed after 27 trajectories (checkpoint at 20) comes back from checkpoint + journal with
    the same θ, counts and receipts as one that never stopped; the agent's resends of what it took are
    duplicates, and training goes on to the same result."""
    trajectories = [_traj("tb0", s, task=1 + s % 2) for s in range(40)]
    uninterrupted = LearnerCore(algorithm)
    _learn(uninterrupted, trajectories, None, tmp_path / "unused", 10**9)

    core, journal = LearnerCore(algorithm), Journal(tmp_path)
    _learn(core, trajectories[:27], journal, tmp_path, 10)
    assert len(RecordLog(tmp_path / JOURNAL_NAME).records) == 7
    journal.close()  # kill -9 here: the process state is gone, the files stay

    restored = LearnerCore.restore(tmp_path)
    journal = Journal(tmp_path)
    assert journal.replay(restored.take) == 7
    assert restored.consumed == 27 and restored.receipt(trajectories[0]).applied_through == 27
    _learn(restored, trajectories[20:], journal, tmp_path, 10)  # resends from 20 on, then new ones
    assert restored.consumed == 40 and restored.duplicates == 7
    for task in (1, 2):
        np.testing.assert_array_equal(
            restored.policy(task).theta, uninterrupted.policy(task).theta, err_msg=f"task {task}"
        )


def test_outbox_keeps_resends_and_forgets_only_what_a_receipt_covers(tmp_path):
    box = Outbox(tmp_path / "out.log", resend_after=1.0, max_backoff=4.0)
    for seq in range(4):
        box.add("run-a", seq, encode(_traj("tb0", seq)), now=0.0)
    assert box.due(0.5) == []
    assert len(box.due(1.0)) == 4  # resent after 1 s, then after 2, then 4, 4, ...
    assert box.due(2.9) == [] and len(box.due(3.0)) == 4 and len(box.due(7.0)) == 4 and box.due(10.9) == []
    assert box.acknowledge(TrajectoryAck(robot="tb0", run="run-b", applied_through=4)) == 0  # another run's
    assert box.acknowledge(TrajectoryAck(robot="tb0", run="run-a", applied_through=1, seqs=(3,))) == 2
    box.close()  # the agent restarts: what had no receipt is still there, due at once
    box = Outbox(tmp_path / "out.log", resend_after=1.0)
    assert sorted(box.pending) == [("run-a", 1), ("run-a", 2)]
    assert box.due(0.0) == [encode(_traj("tb0", 1)), encode(_traj("tb0", 2))]
    box.resend_all()
    assert len(box.due(0.0)) == 2 and box.resent == 4


def test_outbox_compacts_its_log_and_holds_the_agent_back_when_full(tmp_path):
    box = Outbox(tmp_path / "out.log", limit=2)
    for seq in range(200):
        box.add("r", seq, b"x" * 100, now=0.0)
        box.acknowledge(TrajectoryAck(robot="tb0", run="r", applied_through=max(0, seq - 1)))
    assert sorted(box.pending) == [("r", 198), ("r", 199)]  # the receipts run one behind
    assert len(RecordLog(tmp_path / "out.log").records) < 200  # rewritten, not 400 records
    released = threading.Event()

    def agent():
        box.wait_for_room(lambda: False)
        released.set()

    threading.Thread(target=agent, daemon=True).start()
    assert not released.wait(0.3)  # two pending, limit two: the agent waits
    box.acknowledge(TrajectoryAck(robot="tb0", run="r", applied_through=199))
    assert released.wait(5.0)
    assert box.wait_for_room(lambda: True)  # room: returns at once even when stopping
    box.close()
    assert sorted(Outbox(tmp_path / "out.log").pending) == [("r", 199)]


def test_take_journals_and_receipts_a_refused_trajectory_and_a_duplicate(tmp_path):
    core, journal = LearnerCore("reinforce", max_steps=3), Journal(tmp_path)
    long = core.take(_traj("tb0", 0, h=5), journal)
    assert long.new and long.drop == "refused trajectory" and "over the learner's limit of 3" in long.reason
    assert long.receipt.applied_through == 1  # taken, so the agent forgets it
    again = core.take(_traj("tb0", 0, h=5), journal)
    assert not again.new and again.drop == "" and core.duplicates == 1
    journal.close()
    assert len(RecordLog(tmp_path / JOURNAL_NAME).records) == 1  # journaled once, as taken once


def test_a_busy_receipt_keeps_every_trajectory_and_backs_the_resends_off():
    """The learner refused trajectories unread (its byte cap): the agent forgets nothing, resends nothing
    until twice the interval has passed, and counts the notice."""
    from services.agent.delivery import Delivery

    sent: list[bytes] = []
    delivery = Delivery("tb0", Outbox(resend_after=2.0, max_backoff=30.0), sent.append)
    delivery.learner_alive = True
    for seq in range(3):
        delivery.send(_traj("tb0", seq).model_copy(update={"run": "r"}))
    now = next(iter(delivery.outbox.pending.values())).due - 2.0  # (when they were sent)
    assert delivery.receipt(TrajectoryAck(robot="tb0", run="", applied_through=0, busy=True)) is None
    assert len(delivery.outbox.pending) == 3 and delivery.busy == 1
    assert delivery.resend_due(now + 3.9) == 0  # not at the first interval (2 s), nor before twice it
    assert delivery.resend_due(now + 4.5) == 3
    assert len(sent) == 6
