"""Localization error statistics against ground truth, paired by timestamp."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from minebl_ros.core.errors import MineblError


class MetricsError(MineblError, ValueError):
    """Estimates and truths that cannot be compared."""


@dataclass(frozen=True)
class ErrorSummary:
    """Position error statistics (m) and yaw error (rad) over paired samples."""

    count: int
    median: float
    p90: float
    p95: float
    max: float
    mean: float
    yaw_median: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    def format(self) -> str:
        return (
            f"poses={self.count} median={self.median:.3f} m p90={self.p90:.3f} m p95={self.p95:.3f} m "
            f"max={self.max:.3f} m yaw_median={np.degrees(self.yaw_median):.2f} deg"
        )


def pair_by_stamp(
    est_stamps: Sequence[int], truth_stamps: Sequence[int], tolerance_ns: int = 1_000_000
) -> list[tuple[int, int]]:
    """Index pairs (i_est, j_truth) whose stamps agree within tolerance, nearest truth first."""
    truth = np.asarray(truth_stamps, dtype=np.int64)
    if truth.size == 0:
        return []
    order = np.argsort(truth)
    ts = truth[order]
    pairs = []
    for i, s in enumerate(np.asarray(est_stamps, dtype=np.int64)):
        k = int(np.searchsorted(ts, s))
        best = None
        for c in (k - 1, k):
            if 0 <= c < ts.size and (best is None or abs(ts[c] - s) < abs(ts[best] - s)):
                best = c
        if best is not None and abs(ts[best] - s) <= tolerance_ns:
            pairs.append((i, int(order[best])))
    return pairs


def summarize(errors: np.ndarray, yaw_errors: np.ndarray | None = None) -> ErrorSummary:
    """Statistics of position errors (N,) and optional absolute yaw errors (N,)."""
    e = np.asarray(errors, dtype=float)
    if e.size == 0:
        raise MetricsError("no paired poses to summarise")
    if not np.all(np.isfinite(e)):
        raise MetricsError("position errors contain NaN or inf")
    yaw = np.abs(np.asarray(yaw_errors, dtype=float)) if yaw_errors is not None and len(yaw_errors) else np.zeros(1)
    return ErrorSummary(
        count=int(e.size),
        median=float(np.median(e)),
        p90=float(np.percentile(e, 90)),
        p95=float(np.percentile(e, 95)),
        max=float(np.max(e)),
        mean=float(np.mean(e)),
        yaw_median=float(np.median(yaw)),
    )


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi
