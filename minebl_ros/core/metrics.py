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


# ---------------------------------------------------------------------------------------------
# Continuity (issue 19): availability over frames, first fix, gaps, anchor-free stretches

RECOVERED_M = 0.03
"""An estimate is back after an anchor-free stretch once its position error is under this (m)."""


@dataclass(frozen=True)
class AnchorFreeStretch:
    """One run of consecutive anchor-free frames after the first fix, and the error in and after it.

    ``duration_s``: from its first frame to the frame the anchors return in (to the last frame when
    the run ends in it). Errors (m) are None where no frame with a pose and a truth lies there.
    ``after_s`` later: the error at the first frame at least that long after the anchors return.
    ``recovery_s``: from the anchors' return to the first error under ``RECOVERED_M`` (None: never).
    """

    start_s: float
    duration_s: float
    frames: int
    error_p95_m: float | None
    error_max_m: float | None
    error_at_end_m: float | None
    error_after_m: float | None
    recovery_s: float | None
    returned: bool


@dataclass(frozen=True)
class Continuity:
    """How continuously a run was posed, and how the error behaved without anchors (see :func:`continuity`)."""

    frames: int
    availability: float
    availability_after_first_fix: float | None
    first_fix_s: float | None
    first_fix_after_anchors_s: float | None
    longest_gap_s: float | None
    stretches: tuple[AnchorFreeStretch, ...]
    after_s: float

    @property
    def longest_stretch(self) -> AnchorFreeStretch | None:
        return max(self.stretches, key=lambda s: s.duration_s, default=None)

    def as_dict(self) -> dict:
        """JSON-ready (None for what does not apply); the worst over stretches beside the list."""
        st = self.stretches
        worst_p95 = _worst([s.error_p95_m for s in st])
        worst_after = _worst([s.error_after_m for s in st if s.returned])
        rec = [s.recovery_s for s in st if s.returned]
        return {
            "frames": self.frames,
            "availability": self.availability,
            "availability_after_first_fix": self.availability_after_first_fix,
            "first_fix_s": self.first_fix_s,
            "first_fix_after_anchors_s": self.first_fix_after_anchors_s,
            "longest_gap_s": self.longest_gap_s,
            "anchor_free_stretches": len(st),
            "longest_anchor_free_s": self.longest_stretch.duration_s if st else None,
            "anchor_free_error_p95_m": worst_p95,
            f"error_{self.after_s:g}s_after_anchors_m": worst_after,
            "recovery_s": None if not rec else (None if any(r is None for r in rec) else max(rec)),
            "stretches": [asdict(s) for s in st],
        }


def continuity(
    stamps_s: Sequence[float] | np.ndarray,
    posed: Sequence[bool] | np.ndarray,
    anchor_free: Sequence[bool] | np.ndarray,
    errors: Sequence[float] | np.ndarray | None = None,
    min_stretch_s: float = 1.0,
    after_s: float = 1.0,
) -> Continuity:
    """Continuity figures of one run, one entry per camera frame in stamp order.

    ``posed``: the frame got a pose; ``anchor_free``: the frame had no anchor (the caller says by what
    definition); ``errors``: the frame's position error (m; NaN without a pose or a truth).
    Availability is over all frames; ``first_fix_s`` is from the first frame, ``first_fix_after_anchors_s``
    from the first frame with an anchor. ``longest_gap_s``: the longest time between consecutive
    poses after the first fix (to the last frame if the run ends without one). Anchor-free stretches
    shorter than ``min_stretch_s`` (a frame or two without a detection) and those before the first
    fix are not counted.
    """
    t = np.asarray(stamps_s, dtype=float).reshape(-1)
    ok = np.asarray(posed, dtype=bool).reshape(-1)
    free = np.asarray(anchor_free, dtype=bool).reshape(-1)
    e = np.full(t.size, np.nan) if errors is None else np.asarray(errors, dtype=float).reshape(-1)
    if not (t.size == ok.size == free.size == e.size):
        raise MetricsError(f"per-frame series differ in length: {t.size}, {ok.size}, {free.size}, {e.size}")
    if t.size and np.any(np.diff(t) < 0):
        raise MetricsError("frame stamps are not in order")
    e = np.where(ok, e, np.nan)
    if t.size == 0:
        return Continuity(0, 0.0, None, None, None, None, (), after_s)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return Continuity(int(t.size), 0.0, 0.0, None, None, None, (), after_s)
    first = int(idx[0])
    seen = np.flatnonzero(~free)
    first_after = float(max(0.0, t[first] - t[seen[0]])) if seen.size else None
    ends = np.append(t[idx], t[-1]) if idx[-1] != t.size - 1 else t[idx]
    gap = float(np.max(np.diff(ends))) if ends.size > 1 else 0.0
    stretches = []
    i = first
    while i < t.size:
        if not free[i]:
            i += 1
            continue
        j = i
        while j < t.size and free[j]:
            j += 1
        returned = j < t.size
        t_back = float(t[j]) if returned else float(t[-1])
        if t_back - t[i] >= min_stretch_s:
            stretches.append(_stretch(t, e, i, j, returned, after_s))
        i = j
    return Continuity(
        frames=int(t.size),
        availability=float(ok.mean()),
        availability_after_first_fix=float(ok[first:].mean()),
        first_fix_s=float(t[first] - t[0]),
        first_fix_after_anchors_s=first_after,
        longest_gap_s=gap,
        stretches=tuple(stretches),
        after_s=after_s,
    )


def _stretch(t: np.ndarray, e: np.ndarray, i: int, j: int, returned: bool, after_s: float) -> AnchorFreeStretch:
    inside = e[i:j][np.isfinite(e[i:j])]
    after = recovery = None
    if returned:
        later = np.flatnonzero((t >= t[j] + after_s - 1e-9) & np.isfinite(e))
        after = float(e[later[0]]) if later.size else None
        back = np.flatnonzero((np.arange(t.size) >= j) & (e < RECOVERED_M))
        recovery = float(t[back[0]] - t[j]) if back.size else None
    return AnchorFreeStretch(
        start_s=float(t[i] - t[0]),
        duration_s=float((t[j] if returned else t[-1]) - t[i]),
        frames=int(j - i),
        error_p95_m=float(np.percentile(inside, 95)) if inside.size else None,
        error_max_m=float(np.max(inside)) if inside.size else None,
        error_at_end_m=float(inside[-1]) if inside.size else None,
        error_after_m=after,
        recovery_s=recovery,
        returned=returned,
    )


def _worst(values: Sequence[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return max(v) if v else None
