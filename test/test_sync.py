"""Stamp synchroniser: pairs matching stamps, never pairs stale inputs, survives time going back."""

from __future__ import annotations

import pytest

from minebl_ros.ros.sync import StampSynchronizer, SyncError

MS = 1_000_000


def make():
    out = []
    return StampSynchronizer(["a", "b"], lambda a, b: out.append((a, b)), slop_ns=2 * MS), out


def test_pairs_equal_stamps_in_any_order() -> None:
    s, out = make()
    assert not s.add("a", 100 * MS, "a1")
    assert s.add("b", 100 * MS, "b1")
    assert s.add("b", 133 * MS, "b2") is False
    assert s.add("a", 134 * MS, "a2")
    assert out == [("a1", "b1"), ("a2", "b2")]


def test_stale_inputs_not_paired() -> None:
    s, out = make()
    s.add("a", 100 * MS, "old")
    s.add("b", 200 * MS, "new")
    assert out == []
    s.add("a", 200 * MS, "a-new")
    assert out == [("a-new", "new")]
    # After emitting at 200 ms, a late message from 100 ms is refused.
    assert not s.add("b", 100 * MS, "late")
    assert s.dropped_backwards == 1


def test_reset_accepts_time_going_back() -> None:
    s, out = make()
    s.add("a", 500 * MS, 1)
    s.add("b", 500 * MS, 2)
    s.reset()
    s.add("a", 10 * MS, 3)
    s.add("b", 10 * MS, 4)
    assert out[-1] == (3, 4)


def test_unknown_stream_named() -> None:
    s, _ = make()
    with pytest.raises(SyncError, match="unknown stream 'c'"):
        s.add("c", 0, None)


def make_events(**kw):
    out, events = [], []
    s = StampSynchronizer(
        ["a", "b"], lambda a, b: out.append((a, b)), slop_ns=2 * MS, on_event=lambda k, m: events.append((k, m)), **kw
    )
    return s, out, events


def test_duplicate_and_out_of_order_frames_dropped_and_named() -> None:
    s, out, events = make_events()
    s.add("a", 100 * MS, "a1")
    s.add("b", 100 * MS, "b1")
    assert not s.add("a", 100 * MS, "dup") and not s.add("b", 100 * MS, "dup")
    assert not s.add("a", 60 * MS, "late")
    assert [k for k, _ in events] == ["duplicate", "duplicate", "out_of_order"]
    assert "not newer than the last paired frame" in events[0][1]
    s.add("a", 133 * MS, "a2")
    assert s.add("b", 133 * MS, "b2")
    assert out == [("a1", "b1"), ("a2", "b2")]


def test_bag_loop_resets_and_the_new_timeline_pairs() -> None:
    s, out, events = make_events(reset_back_ns=1000 * MS)
    for t in (5000, 5033):
        s.add("a", t * MS, t)
        s.add("b", t * MS, t)
    s.add("a", 100 * MS, "loop-a")  # 4.9 s back: a new timeline
    assert events[-1][0] == "time_backwards" and "went back 4.933 s" in events[-1][1]
    assert s.add("b", 100 * MS, "loop-b")
    assert out[-1] == ("loop-a", "loop-b") and s.resets == 1


def test_forward_jump_reported_before_the_set() -> None:
    order = []
    s = StampSynchronizer(
        ["a", "b"],
        lambda a, b: order.append(("set", a)),
        slop_ns=2 * MS,
        jump_ns=1000 * MS,
        on_event=lambda k, m: order.append((k, m)),
    )
    s.add("a", 100 * MS, 1)
    s.add("b", 100 * MS, 1)
    s.add("a", 5100 * MS, 2)
    s.add("b", 5100 * MS, 2)
    assert order[0] == ("set", 1) and order[1][0] == "time_jump" and "5.000 s" in order[1][1] and order[2] == ("set", 2)


def test_missing_stream_named_when_queues_fill() -> None:
    s, out, events = make_events(queue_size=4)
    for k in range(6):
        s.add("a", (100 + 33 * k) * MS, k)
    assert out == [] and s.waiting_for() == ["b"]
    assert events and events[-1][0] == "unpaired" and "waiting for b" in events[-1][1]
    assert s.dropped_unpaired == 2


def test_bad_configuration_named() -> None:
    with pytest.raises(SyncError, match="reset_back_ns 1000 must exceed slop_ns 5000000"):
        StampSynchronizer(["a"], print, reset_back_ns=1000)
