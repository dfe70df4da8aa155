"""Under a flood, the environment's loops keep working and every flood message is accounted for (real
processes, real zenoh): refused stale Actions and oversized payloads are counted, Twists pushed out of the
newest-only ring unseen are counted as superseded. How much a flood slows a loop is `sarl bench flood`'s
to measure, not a test's."""

from __future__ import annotations

import pytest

from sarl.bench import flood
from services.inbox import CountedRing

pytestmark = pytest.mark.timeout(180)


def test_a_counted_ring_keeps_the_newest_and_counts_what_it_pushed_out():
    ring = CountedRing(2)
    for item in range(5):
        ring.put(item)
    assert ring.counter == [3] and [ring.try_recv(), ring.try_recv(), ring.try_recv()] == [3, 4, None]


def test_a_stale_action_flood_costs_the_lockstep_loop_no_step_and_is_all_counted():
    figures = flood.lockstep("stale", per_s=2000.0, steps=300, rounds=2)
    assert figures["sent"] > 500 and figures["unaccounted"] == 0, figures


def test_a_twist_flood_and_an_oversized_flood_are_all_counted_in_real_time():
    for kind, per_s in (("twist", 2000.0), ("oversized", 10.0)):
        figures = flood.realtime(kind, per_s=per_s, window=1.0, rounds=2)
        assert figures["sent"] > 5 and figures["unaccounted"] == 0, (kind, figures)
        assert figures["flooded"] > 5.0, (kind, figures)  # the 10 Hz clock still ticks
