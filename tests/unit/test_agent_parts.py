"""The agent's parts without a network: the policy cache (the three ways to get a policy), delivery (outbox,
receipts, resends, the learner coming and going) and the one retry loop (`queries.ask_again`)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from schemas.codec import encode
from schemas.messages import PolicyParams, TrajectoryAck
from services.agent.delivery import Delivery
from services.agent.outbox import Outbox
from services.agent.policy_cache import PolicyCache
from services.agent.rollout import StopRequested
from services.learner.core import LearnerCore
from services.queries import QueryError, ask_again
from tests.helpers import trajectory


class Learner:
    """The learner's policy query as a function: answers with `core`'s policy, or fails with `fail`."""

    def __init__(self, fail: list[str] | None = None):
        self.core, self.fail, self.asked = LearnerCore("reinforce"), list(fail or ()), []

    def __call__(self, task: int, timeout: float) -> PolicyParams:
        self.asked.append((task, timeout))
        if self.fail:
            raise QueryError("sarl/learner/policy/*/1", self.fail.pop(0), "no")
        return self.core.policy(task)


def test_get_asks_once_for_a_new_task_then_uses_the_newest_held():
    learner, drops = Learner(), []
    cache = PolicyCache(learner, lambda where, why: drops.append(where))
    first = cache.get(1)
    assert first is not None and learner.asked == [(1, 1.0)]
    newer = learner.core.active.policy_params(1, 7)
    assert cache.offer(newer) and cache.get(1).version == 7 and len(learner.asked) == 1
    assert not cache.offer(learner.core.active.policy_params(1, 3))  # an older publication is not kept
    assert PolicyCache(Learner(fail=["unavailable"]), drops.append).get(2) is None  # nobody answered: none yet


def test_an_unusable_policy_is_counted_and_dropped():
    drops = []
    cache = PolicyCache(Learner(), lambda where, why: drops.append((where, why)))
    good = Learner().core.policy(1)
    bad = good.model_copy(update={"theta": np.zeros((3, 3)), "version": 9})
    assert not cache.offer(bad) and cache.latest.get(1) is None
    assert drops and drops[0][0] == "learner/policy" and "unusable reinforce policy" in drops[0][1]


def test_fresh_asks_now_and_falls_back_to_the_newest_held():
    learner = Learner()
    cache = PolicyCache(learner, lambda *a: None)
    cache.offer(learner.core.active.policy_params(1, 4))
    learner.core.version = 9
    assert cache.fresh(1).version == 9 and learner.asked == [(1, 5.0)]
    learner.fail = ["unavailable"]
    assert cache.fresh(1).version == 9  # no answer: the one held


def test_synced_asks_until_answered_and_a_stop_interrupts_it():
    learner, pauses = Learner(fail=["unavailable", "busy"]), []
    cache = PolicyCache(learner, lambda *a: None, pause=pauses.append)
    assert cache.synced(1) is not None and len(learner.asked) == 3 and pauses == [0.5, 0.5]
    stopped = PolicyCache(Learner(fail=["unavailable"]), lambda *a: None, stopping=lambda: True)
    with pytest.raises(StopRequested, match="learner's policy"):
        stopped.synced(1)


def _delivery(limit: int = 1000, stopping=lambda: False) -> tuple[Delivery, list[bytes]]:
    sent: list[bytes] = []
    return Delivery("tb0", Outbox(resend_after=1.0, limit=limit), sent.append, stopping), sent


def test_a_trajectory_is_kept_until_its_receipt_and_resent_while_the_learner_is_up():
    delivery, sent = _delivery()
    payload = delivery.send(trajectory("tb0", 0))
    assert sent == [payload] and len(delivery.outbox.pending) == 1
    assert delivery.resend_due(1e9) == 0  # the learner is not up: its return resends everything
    assert delivery.learner(True) == 1  # it came: all pending due at once
    assert delivery.resend_due(0.0) == 1 and sent == [payload, payload]
    assert (
        delivery.receipt(TrajectoryAck(robot="tb1", run="", applied_through=1))
        == "a receipt for robot tb1 on tb0's key"
    )
    assert len(delivery.outbox.pending) == 1  # another robot's receipt forgets nothing
    assert delivery.receipt(TrajectoryAck(robot="tb0", run="", applied_through=1)) is None
    assert not delivery.outbox.pending and delivery.resend_due(1e9) == 0
    assert delivery.drain(10.0) == 0


def test_a_full_outbox_holds_the_agent_back_until_a_receipt_or_a_stop():
    delivery, sent = _delivery(limit=1)
    delivery.send(trajectory("tb0", 0))
    receipt = threading.Timer(0.2, lambda: delivery.receipt(TrajectoryAck(robot="tb0", run="", applied_through=1)))
    receipt.start()
    delivery.send(trajectory("tb0", 1))  # waits for the receipt of 0
    receipt.join()
    assert [p for p in sent] == [encode(trajectory("tb0", 0)), encode(trajectory("tb0", 1))]
    stopped, _ = _delivery(limit=1, stopping=lambda: True)
    stopped.send(trajectory("tb0", 0))
    with pytest.raises(StopRequested, match="receipts"):
        stopped.send(trajectory("tb0", 1))
    with pytest.raises(StopRequested, match="receipts"):
        stopped.wait_receipted()
    assert stopped.drain(10.0) == 1  # stopping: no wait for the last receipts


def _failing(codes: list[str], answer: str = "ok"):
    calls: list[float] = []

    def call(left: float) -> str:
        calls.append(left)
        if codes:
            raise QueryError("sarl/k", codes.pop(0), "no")
        return answer

    return call, calls


def test_ask_again_retries_what_is_transient_and_raises_the_rest():
    call, calls = _failing(["busy", "unavailable"])
    pauses: list[float] = []
    assert ask_again(call, 10.0, lambda: False, pauses.append, interval=0.1) == "ok"
    assert len(calls) == 3 and pauses == [0.1, 0.1] and all(c > 9 for c in calls)
    for final in ("invalid", "not_found", "refused", "internal", "teleop_holds"):
        call, calls = _failing([final])
        with pytest.raises(QueryError, match=f"sarl/k: {final}: no") as raised:
            ask_again(call, 10.0, lambda: False, pauses.append)
        assert raised.value.code == final and len(calls) == 1


def test_ask_again_gives_up_when_its_patience_or_the_service_is_gone():
    call, calls = _failing(["unavailable"] * 100)
    with pytest.raises(QueryError, match="unavailable"):
        ask_again(call, 0.0, lambda: False, lambda s: None)
    assert len(calls) == 1 and calls[0] == 0.1  # a query is never given less than `least`
    call, calls = _failing(["busy"] * 100)
    with pytest.raises(QueryError, match="busy"):
        ask_again(call, 10.0, lambda: True, lambda s: None)
    assert len(calls) == 1


def test_ask_again_waits_as_long_as_waiting_accepts_and_then_answers():
    call, calls = _failing(["teleop_holds"] * 5 + ["busy"])
    retries: list[str] = []
    answer = ask_again(call, 0.5, lambda: False, lambda s: None, waiting=lambda e: e.code == "teleop_holds",
                       on_retry=lambda e: retries.append(e.code))  # fmt: skip
    assert answer == "ok" and len(calls) == 7 and retries == ["teleop_holds"] * 5 + ["busy"]
