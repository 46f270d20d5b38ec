"""Error statistics and stamp pairing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from minebl_ros.core.metrics import MetricsError, continuity, pair_by_stamp, summarize, wrap_angle


def test_pairing_uses_nearest_stamp_within_tolerance() -> None:
    pairs = pair_by_stamp([100, 205, 400], [400, 100, 200], tolerance_ns=10)
    assert pairs == [(0, 1), (1, 2), (2, 0)]
    assert pair_by_stamp([100], [200], tolerance_ns=10) == []


def test_summary_percentiles() -> None:
    s = summarize(np.arange(1, 101) / 100.0, np.full(100, 0.1))
    assert s.count == 100
    assert s.median == pytest.approx(0.505)
    assert s.p90 == pytest.approx(0.901)
    assert s.max == pytest.approx(1.0)
    assert s.yaw_median == pytest.approx(0.1)


def test_empty_or_nan_errors_rejected() -> None:
    with pytest.raises(MetricsError, match="no paired"):
        summarize(np.zeros(0))
    with pytest.raises(MetricsError, match="NaN"):
        summarize(np.array([np.nan]))


def test_wrap_angle() -> None:
    assert wrap_angle(2 * np.pi + 0.1) == pytest.approx(0.1)
    assert wrap_angle(-np.pi - 0.1) == pytest.approx(np.pi - 0.1)


def _series(n: int = 100, rate: float = 10.0):
    t = 100.0 + np.arange(n) / rate
    return t, np.ones(n, bool), np.zeros(n, bool), np.full(n, 0.005)


def test_continuity_first_fix_availability_and_longest_gap() -> None:
    t, posed, free, err = _series()
    posed[:5] = False  # first fix at frame 5 (0.5 s)
    posed[40:43] = False  # three frames without a pose: poses at 3.9 s and 4.3 s
    free[:3] = True  # anchors seen from frame 3
    c = continuity(t, posed, free, err)
    assert c.frames == 100
    assert c.availability == pytest.approx(0.92)
    assert c.availability_after_first_fix == pytest.approx(92 / 95)
    assert c.first_fix_s == pytest.approx(0.5)
    assert c.first_fix_after_anchors_s == pytest.approx(0.2)
    assert c.longest_gap_s == pytest.approx(0.4)
    assert c.stretches == ()  # the anchor-free frames before the first fix are not a stretch
    # A run that ends without a pose: the gap runs to its last frame.
    posed[90:] = False
    assert continuity(t, posed, free, err).longest_gap_s == pytest.approx(1.0)


def test_continuity_anchor_free_stretch_error_during_and_after() -> None:
    t, posed, free, err = _series(120)
    free[30:60] = True  # 3 s without anchors, from 3.0 s; anchors back at 6.0 s
    err[30:60] = np.linspace(0.01, 0.10, 30)  # the error grows while dead-reckoning
    err[60:65] = [0.08, 0.06, 0.04, 0.025, 0.02]  # back under 3 cm 0.3 s after the anchors return
    free[80] = True  # one frame without a detection: not a stretch
    posed[31] = False  # no pose: its error does not count
    err[31] = 5.0
    c = continuity(t, posed, free, err, min_stretch_s=1.0, after_s=1.0)
    (s,) = c.stretches
    assert s.start_s == pytest.approx(3.0) and s.duration_s == pytest.approx(3.0) and s.frames == 30
    assert s.returned and s.recovery_s == pytest.approx(0.3)
    assert s.error_max_m == pytest.approx(0.10) and s.error_at_end_m == pytest.approx(0.10)
    inside = np.delete(np.linspace(0.01, 0.10, 30), 1)
    assert s.error_p95_m == pytest.approx(np.percentile(inside, 95))
    assert s.error_after_m == pytest.approx(0.005)  # frame 70, 1 s after the return
    d = c.as_dict()
    assert d["anchor_free_stretches"] == 1 and d["longest_anchor_free_s"] == pytest.approx(3.0)
    assert d["error_1s_after_anchors_m"] == pytest.approx(0.005) and d["recovery_s"] == pytest.approx(0.3)
    json.dumps(d)


def test_continuity_stretch_at_the_end_and_never_recovering() -> None:
    t, posed, free, err = _series(60)
    free[40:] = True  # the run ends without anchors
    c = continuity(t, posed, free, err)
    (s,) = c.stretches
    assert not s.returned and s.error_after_m is None and s.recovery_s is None
    assert c.as_dict()["recovery_s"] is None
    free[:] = False
    free[10:30] = True
    err[30:] = 0.05  # never back under 3 cm
    (s,) = continuity(t, posed, free, err).stretches
    assert s.returned and s.recovery_s is None and continuity(t, posed, free, err).as_dict()["recovery_s"] is None


def test_continuity_without_poses_and_bad_input() -> None:
    t, posed, free, err = _series(10)
    c = continuity(t, np.zeros(10, bool), free, err)
    assert c.availability == 0.0 and c.first_fix_s is None and c.longest_gap_s is None
    assert continuity([], [], [], []).frames == 0
    with pytest.raises(MetricsError, match="length"):
        continuity(t, posed[:5], free, err)
    with pytest.raises(MetricsError, match="order"):
        continuity(t[::-1], posed, free, err)
