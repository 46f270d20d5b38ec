"""Which measured ball is which anchor, and persistent ids for the balls that are targets.

The balls carry no IDs. This first labeller predicts where each anchor should appear from a
recent camera pose and assigns measured points to predicted anchors by gated minimum-cost
matching; balls matching no anchor are targets, kept under stable ids by nearest-neighbour
tracking in the map frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.transforms import Transform


class AssociationError(ValueError):
    """Inputs to anchor association that do not fit together."""


class Assignment(NamedTuple):
    """Anchor id (or None) per measured point, and the gated squared distances used."""

    anchor_ids: list[str | None]
    distances: np.ndarray


def associate_anchors(
    points_cam: np.ndarray,
    camera_in_map: Transform,
    anchors: AnchorMap,
    gate: float,
) -> Assignment:
    """Label points (N, 3, camera optical frame) with the nearest predicted anchor within gate metres."""
    pts = np.asarray(points_cam, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(pts)):
        raise AssociationError("measured points contain NaN or inf")
    if not np.isfinite(gate) or gate <= 0:
        raise AssociationError(f"gate must be a positive distance, got {gate}")
    labels: list[str | None] = [None] * len(pts)
    dists = np.full(len(pts), np.inf)
    if len(pts) == 0 or len(anchors) == 0:
        return Assignment(labels, dists)
    measured_map = camera_in_map.apply(pts)
    cost = np.linalg.norm(measured_map[:, None, :] - anchors.positions[None, :, :], axis=2)
    big = 1e6
    rows, cols = linear_sum_assignment(np.where(cost <= gate, cost, big))
    for r, c in zip(rows, cols, strict=True):
        if cost[r, c] <= gate:
            labels[r] = anchors.ids[c]
            dists[r] = cost[r, c]
    return Assignment(labels, dists)


@dataclass
class TargetTracker:
    """Gives unlabelled balls stable target ids by gated nearest-neighbour matching in the map frame."""

    gate: float = 0.6
    max_age: float = 2.0
    prefix: str = "T"
    _tracks: dict[str, tuple[np.ndarray, float]] = field(default_factory=dict)
    _next: int = 1

    def update(self, positions_map: np.ndarray, stamp: float) -> list[str]:
        """Return one id per position (M, 3); unmatched positions open new tracks."""
        pos = np.asarray(positions_map, dtype=float).reshape(-1, 3)
        self._tracks = {k: v for k, v in self._tracks.items() if 0.0 <= stamp - v[1] <= self.max_age}
        ids: list[str | None] = [None] * len(pos)
        keys = list(self._tracks)
        if keys and len(pos):
            prev = np.array([self._tracks[k][0] for k in keys])
            cost = np.linalg.norm(pos[:, None, :] - prev[None, :, :], axis=2)
            rows, cols = linear_sum_assignment(np.where(cost <= self.gate, cost, 1e6))
            for r, c in zip(rows, cols, strict=True):
                if cost[r, c] <= self.gate:
                    ids[r] = keys[c]
        out: list[str] = []
        for i, p in enumerate(pos):
            tid = ids[i]
            if tid is None:
                tid = f"{self.prefix}{self._next}"
                self._next += 1
            self._tracks[tid] = (p.copy(), stamp)
            out.append(tid)
        return out

    def reset(self) -> None:
        self._tracks.clear()


class PosePredictor:
    """Where the robot is expected at a frame's stamp, for predicting anchors into the camera.

    Holds the latest pose; at start-up, once it is older than ``reinit_after`` seconds, or when
    time goes back (a bag looping), it falls back to the initial pose. ``predict`` also returns the
    pose's age, by which the association gate is widened (the robot moves while no pose arrives).
    """

    def __init__(self, initial: Transform, reinit_after: float) -> None:
        self.initial = initial
        self.reinit_after = reinit_after
        self._pose: Transform | None = None
        self._stamp = 0.0

    def update(self, pose: Transform, stamp: float) -> None:
        self._pose, self._stamp = pose, stamp

    def predict(self, stamp: float) -> tuple[Transform, float, bool]:
        """(pose, age in s, reinitialised): reinitialised is True when a held pose was just dropped."""
        age = stamp - self._stamp
        if self._pose is not None and 0.0 <= age <= self.reinit_after:
            return self._pose, age, False
        dropped = self._pose is not None
        self._pose = None
        return self.initial, 0.0, dropped
