"""Detections scored against one frame's ground truth: which balls were found, which detections are false.

Shared by the detection benchmark and training (validation), so both count the same way: a truth
is counted when at least half of its pixels are unhidden and its range is at most 10 m; it is found
when a detection lies within max(3 px, its radius), one detection per truth, nearest first; a
detection is true when it lies within max(3 px, 1.5 radii) of any ball centre in front of the camera.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from minebl_ros.core.detection.classical import Detection

MAX_RANGE_M = 10.0
MIN_VISIBLE = 0.5
FX_848 = 424.0  # D455 at 848 px and 90 degrees
BALL_RADIUS_M = 0.035


class FrameMatch(NamedTuple):
    """truth_hit (K,): 1 found, 0 missed, -1 not counted; det_true (D,): 1 on a ball, 0 false;
    det_range (D,): range of the matched truth, else the range implied by the radius;
    centre_error (K, 2): detection minus true centre (px) of each found truth, NaN for the rest;
    truth_det (K,): index of the detection matched to each truth, -1 for none."""

    n_truth: int
    truth_hit: np.ndarray
    det_true: np.ndarray
    det_range: np.ndarray
    centre_error: np.ndarray
    truth_det: np.ndarray


def match_frame(dets: list[Detection], positives: np.ndarray, frac: np.ndarray, others: np.ndarray) -> FrameMatch:
    """Match detections to one frame's ground truth (see the module docstring)."""
    pos = np.asarray(positives, dtype=float).reshape(-1, 4)
    oth = np.asarray(others, dtype=float).reshape(-1, 3)
    counted = (np.asarray(frac) >= MIN_VISIBLE) & (pos[:, 3] <= MAX_RANGE_M)
    hit = np.where(counted, 0, -1)
    du = np.array([[d.u, d.v, d.radius] for d in dets]).reshape(-1, 3)
    det_true = np.zeros(len(dets), dtype=int)
    det_range = FX_848 * BALL_RADIUS_M / np.maximum(du[:, 2], 0.3)
    centre_error = np.full((len(pos), 2), np.nan)
    truth_det = np.full(len(pos), -1)
    if len(dets) and len(pos):
        dist = np.hypot(pos[:, None, 0] - du[None, :, 0], pos[:, None, 1] - du[None, :, 1])
        gate = np.maximum(3.0, pos[:, 2])[:, None]
        pairs = sorted((dist[i, j], i, j) for i, j in zip(*np.nonzero(dist <= gate), strict=True))
        used_t, used_d = set(), set()
        for _, i, j in pairs:
            if i in used_t or j in used_d:
                continue
            used_t.add(i)
            used_d.add(j)
            truth_det[i] = j
            if counted[i]:
                hit[i] = 1
                centre_error[i] = du[j, :2] - pos[i, :2]
            det_true[j] = 1
            det_range[j] = pos[i, 3]
    balls = np.vstack([pos[:, :3], oth])
    if len(dets) and len(balls):
        dist = np.hypot(balls[:, None, 0] - du[None, :, 0], balls[:, None, 1] - du[None, :, 1])
        near = (dist <= np.maximum(3.0, 1.5 * balls[:, 2])[:, None]).any(axis=0)
        det_true = np.maximum(det_true, near.astype(int))
    return FrameMatch(int(counted.sum()), hit, det_true, det_range, centre_error, truth_det)
