"""Anchor map: surveyed reflective balls (base stations) in the map frame, and geometry checks on it."""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from minebl_ros.core.errors import MineblError

MIN_ANCHORS = 4
MIN_SEPARATION = 1e-3
DEFAULT_RADIUS = 0.035
DEGENERACY_REL_TOL = 1e-3
DEGENERACY_ABS_TOL = 0.005


class AnchorMapError(MineblError, ValueError):
    """Anchor ids, positions or radius that cannot form a usable map."""


class Degeneracy(NamedTuple):
    """Shape of a point set: ``kind`` is "ok", "coplanar" or "collinear".

    ``singular_values`` are the RMS extents (m) of the centred points along their principal axes,
    largest first, always three of them.
    """

    kind: str
    singular_values: np.ndarray
    message: str


def degeneracy(positions: np.ndarray) -> Degeneracy:
    """Classify points (N, 3) as spread in 3D, coplanar or collinear.

    An axis counts as flat when its RMS extent is below ``DEGENERACY_REL_TOL`` times the largest
    extent or below ``DEGENERACY_ABS_TOL`` metres. Coplanar anchors leave the distance from their
    plane unobservable in the linear multilateration of Eq. 10; collinear ones leave a rotation
    about their line. Coincident points are reported as collinear.
    """
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
        raise AnchorMapError(f"positions must have shape (N, 3) with N >= 1, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise AnchorMapError("positions contain NaN or inf")
    s = np.zeros(3)
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False) / np.sqrt(p.shape[0])
    s[: sv.size] = sv
    tol = max(DEGENERACY_REL_TOL * s[0], DEGENERACY_ABS_TOL)
    extents = ", ".join(f"{v:.4g}" for v in s)
    if s[1] < tol:
        if s[0] < tol:
            msg = f"all {p.shape[0]} points coincide within {tol:.3g} m (RMS extents {extents} m)"
        else:
            msg = f"{p.shape[0]} points are collinear: RMS extents {extents} m, tolerance {tol:.3g} m"
        return Degeneracy("collinear", s, msg)
    if s[2] < tol:
        msg = f"{p.shape[0]} points are coplanar: RMS extents {extents} m, tolerance {tol:.3g} m"
        return Degeneracy("coplanar", s, msg)
    return Degeneracy("ok", s, f"{p.shape[0]} points span 3D: RMS extents {extents} m")


class AnchorIds(tuple):
    """The anchors' ids in map order: a tuple whose ``in`` is a set look-up (O(1) for a 10,000-anchor map)."""

    def __new__(cls, ids) -> AnchorIds:
        self = super().__new__(cls, ids)
        self._set = frozenset(self)
        return self

    def __contains__(self, item: object) -> bool:
        return item in self._set

    def __getnewargs__(self) -> tuple:
        return (tuple(self),)


@dataclass(frozen=True)
class AnchorMap:
    """Anchor ids with their ball-centre positions (N, 3) in the map frame (m) and the ball radius (m).

    ``map_id`` is a hash of all three (16 hex digits): two maps are the same map exactly when it matches.
    Built and checked in O(N log N) (a 10,000-anchor map: no N x N array anywhere).
    """

    ids: tuple[str, ...]
    positions: np.ndarray
    radius: float = DEFAULT_RADIUS

    def __post_init__(self) -> None:
        ids = tuple(self.ids)
        pos = np.array(self.positions, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise AnchorMapError(f"positions must have shape (N, 3), got {pos.shape}")
        if pos.shape[0] != len(ids):
            raise AnchorMapError(f"{pos.shape[0]} positions but {len(ids)} ids")
        _check_ids(ids)
        _check_positions(ids, pos)
        _check_radius(self.radius)
        pos.setflags(write=False)
        object.__setattr__(self, "ids", AnchorIds(ids))
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "_rows", {a: i for i, a in enumerate(ids)})
        h = hashlib.sha256("\n".join(ids).encode())
        h.update(np.ascontiguousarray(pos, dtype="<f8").tobytes())
        h.update(np.float64(self.radius).astype("<f8").tobytes())
        object.__setattr__(self, "map_id", h.hexdigest()[:16])

    @classmethod
    def from_flat(cls, ids: Sequence[str], flat: Sequence[float], radius: float = DEFAULT_RADIUS) -> AnchorMap:
        """Build from ROS parameters: ids and a flat [x0, y0, z0, x1, ...] list; raises AnchorMapError."""
        ids = tuple(ids)
        try:
            values = np.asarray(flat, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise AnchorMapError(f"anchor_positions must be numbers: {exc}") from None
        if values.size % 3 != 0:
            raise AnchorMapError(f"anchor_positions has {values.size} values, not a multiple of 3 (x, y, z per anchor)")
        n = values.size // 3
        if n != len(ids):
            raise AnchorMapError(
                f"anchor_positions has {values.size} values = {n} anchors but anchor_ids has {len(ids)} ids"
            )
        return cls(ids, values.reshape(n, 3), radius)

    def __len__(self) -> int:
        return len(self.ids)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, AnchorMap):
            return NotImplemented
        return self.ids == other.ids and self.radius == other.radius and np.array_equal(self.positions, other.positions)

    def __hash__(self) -> int:
        return hash((self.ids, self.positions.tobytes(), self.radius))

    def index(self, anchor_id: str) -> int:
        """Row of ``anchor_id`` in ``positions``; raises AnchorMapError for an unknown id."""
        try:
            return self._rows[anchor_id]
        except KeyError:
            raise AnchorMapError(f"unknown anchor id {anchor_id!r}") from None

    def __contains__(self, anchor_id: object) -> bool:
        return anchor_id in self._rows

    def position(self, anchor_id: str) -> np.ndarray:
        """Map-frame position (3,) of ``anchor_id``."""
        return self.positions[self.index(anchor_id)]

    def degeneracy(self) -> Degeneracy:
        return degeneracy(self.positions)


def validate_anchor_map(ids: Sequence[str], flat: Sequence[float], radius: float) -> str | None:
    """The reason the parameters do not form a valid map, or None (for a parameter-set callback)."""
    try:
        AnchorMap.from_flat(ids, flat, radius)
    except AnchorMapError as exc:
        return str(exc)
    return None


def _check_ids(ids: tuple[str, ...]) -> None:
    bad = [i for i, a in enumerate(ids) if not isinstance(a, str) or not a.strip()]
    if bad:
        raise AnchorMapError(f"anchor ids must be non-empty strings; bad entries at index {bad}")
    if len(ids) < MIN_ANCHORS:
        raise AnchorMapError(f"need at least {MIN_ANCHORS} anchors, got {len(ids)}")
    dups = sorted(a for a, k in Counter(ids).items() if k > 1)
    if dups:
        raise AnchorMapError(f"duplicate anchor ids: {', '.join(dups)}")


def _check_positions(ids: tuple[str, ...], pos: np.ndarray) -> None:
    bad_rows = np.flatnonzero(~np.all(np.isfinite(pos), axis=1))
    if bad_rows.size:
        i = int(bad_rows[0])
        raise AnchorMapError(f"anchor {ids[i]} has a non-finite position {pos[i].tolist()}")
    # Pairs closer than MIN_SEPARATION from a k-d tree: O(N log N), not an N x N distance matrix.
    close = cKDTree(pos).query_pairs(MIN_SEPARATION, output_type="ndarray")
    if len(close):
        close = close[np.lexsort((close.max(axis=1), close.min(axis=1)))]
        a, b = int(close[0].min()), int(close[0].max())
        d = float(np.linalg.norm(pos[a] - pos[b]))
        raise AnchorMapError(
            f"anchors {ids[a]} and {ids[b]} are {d * 1000:.3g} mm apart "
            f"(closer than {MIN_SEPARATION * 1000:.0f} mm): same position"
        )


def _check_radius(radius: float) -> None:
    try:
        r = float(radius)
    except (TypeError, ValueError):
        raise AnchorMapError(f"anchor_radius must be a number, got {radius!r}") from None
    if not np.isfinite(r) or r <= 0.0:
        raise AnchorMapError(f"anchor_radius must be finite and positive, got {r}")
