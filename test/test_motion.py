"""The constant-velocity prediction of the camera pose (core.motion)."""

from __future__ import annotations

import numpy as np
import pytest

from minebl_ros.core.motion import MotionPredictor
from minebl_ros.core.transforms import Transform, yaw_to_rotation


def test_motion_predictor_extrapolates_and_grows_its_covariance() -> None:
    pr = MotionPredictor(accel_sigma=0.5, angular_accel_sigma=0.5, max_age=2.0)
    assert pr.predict(0.0) is None
    cov = np.eye(6) * 1e-6
    for k in range(20):
        pr.update(Transform(yaw_to_rotation(0.1 * k * 0.1), np.array([0.05 * k, 0.0, 0.0])), cov, 0.1 * k)
    v, w = pr.velocity
    assert np.allclose(v, [0.5, 0, 0], atol=0.02) and np.allclose(w, [0, 0, 0.1], atol=0.01)
    p1, p2 = pr.predict(2.0), pr.predict(2.9)
    assert np.allclose(p1.camera_in_map.translation, [1.0, 0, 0], atol=0.02)
    assert np.allclose(p2.camera_in_map.translation, [1.45, 0, 0], atol=0.05)
    assert p2.age == pytest.approx(1.0) and np.all(np.diag(p2.covariance) > np.diag(p1.covariance))
    assert pr.predict(1.9 + 2.5) is None  # too old
    assert not pr.update(Transform.identity(), cov, 1.0)  # older than the latest
