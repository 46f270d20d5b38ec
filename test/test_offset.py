"""Self-calibration of the disparity offset from identified anchors (core.offset)."""

from __future__ import annotations

import numpy as np
import pytest

from minebl_ros.core.camera_model import CameraIntrinsics
from minebl_ros.core.offset import DisparityOffsetEstimator
from minebl_ros.core.transforms import Transform, yaw_to_rotation

INTR = CameraIntrinsics.d455(848, 480)


def test_offset_estimator_recovers_a_disparity_offset() -> None:
    rng = np.random.default_rng(4)
    fb = INTR.fx * 0.095
    est = DisparityOffsetEstimator()
    cam_in_map = Transform(yaw_to_rotation(0.2), np.array([1.0, 0.5, 1.2]))
    for k in range(30):
        pts = np.column_stack([rng.uniform(-2, 2, 8), rng.uniform(-1, 1, 8), rng.uniform(2, 9, 8)])
        anchors = np.array([cam_in_map.apply(p) for p in pts])
        d = fb / pts[:, 2] + 0.05 - est.value  # a +0.05 px offset, minus the current correction
        z = fb / d
        sig = z**2 * 0.02 / fb
        meas = pts / pts[:, 2:3] * (z + rng.normal(0, sig))[:, None]
        g = meas * (meas[:, 2:3] / fb)
        common = est.variance * g[:, :, None] * g[:, None, :]
        covs = np.array([np.diag([1e-6, 1e-6, s**2]) for s in sig]) + common
        est.update(meas, covs, anchors, fb, 0.1 * k)
    assert est.value == pytest.approx(0.05, abs=4 * est.variance**0.5 + 0.002)
    assert est.variance**0.5 < 0.01
