"""Data types the ranging, identification, localization and ROS conversion modules share.

A measured ball (:class:`NodeMeasurement`, camera optical frame), a range between two nodes
(:class:`Range`, Eq. 7) and a camera pose prior (:class:`PosePrior`); pose covariances follow
:mod:`minebl_ros.core.pose` (6x6 over [x, y, z, rx, ry, rz], a left perturbation about the map axes).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from minebl_ros.core.transforms import Transform


class NodeMeasurement(NamedTuple):
    """One ball centre in the camera optical frame.

    independent_variance: the part of the range variance (along the centre ray, m^2) that is
    independent from frame to frame (the pixels' matcher noise), which averaging over frames
    reduces; the rest (sphere model, detector centre, disparity offset) it does not. NaN: unknown.
    radius_px: the detection's image radius the centre was measured from (the targets' size test);
    NaN when unknown (a centre received in a message).
    """

    u: float
    v: float
    position: np.ndarray
    covariance: np.ndarray
    num_pixels: int
    independent_variance: float = float("nan")
    radius_px: float = float("nan")


class Range(NamedTuple):
    """Distance between two measured nodes and its variance."""

    range: float
    variance: float


class PosePrior(NamedTuple):
    """A camera pose in the map with its 6x6 covariance; ``age`` (s) since the pose it was predicted from."""

    camera_in_map: Transform
    covariance: np.ndarray
    age: float = 0.0
