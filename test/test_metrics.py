"""Error statistics and stamp pairing."""

from __future__ import annotations

import numpy as np
import pytest

from minebl_ros.core.metrics import MetricsError, pair_by_stamp, summarize, wrap_angle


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
