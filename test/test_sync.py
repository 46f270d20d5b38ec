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
