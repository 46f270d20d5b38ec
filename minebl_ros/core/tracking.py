"""Persistent target ids: the balls that are not anchors, tracked in the map frame across frames.

Each track is a small constant-velocity Kalman filter (position and velocity, map frame, the
velocity a random walk of strength ``accel_sigma``). Per frame, the targets' measured positions
(with their map-frame covariances: the point's own plus the camera pose's) are assigned to the
predicted tracks by gated minimum-cost matching on the Mahalanobis distance of the innovation
(chi-square gate, 3 dof); unmatched measurements start tentative tracks. A track is *confirmed*
once it has been seen in ``confirm_hits`` of its last ``confirm_window`` updates, and is dropped
when not seen for ``timeout_s`` (a tentative track also when it can no longer reach
``confirm_hits`` within its first window). Only confirmed tracks should be published as targets.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from minebl_ros.core.errors import MineblError
from minebl_ros.core.stats import chi2_isf, chi2_ppf, f_isf

EVIDENCE_MIN_HITS = 5
"""Hits before a track's evidence is weighed: a constant-velocity fit (6 unknowns) needs 9 more values to be tested."""


def _z_isf(p: float) -> float:
    """The standard normal's upper p quantile."""
    return math.sqrt(chi2_isf(2.0 * p, 1)) if p < 0.5 else -math.sqrt(chi2_isf(2.0 * (1.0 - p), 1))


class TrackingError(MineblError, ValueError):
    """Tracker parameters or inputs that cannot be used."""


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of :class:`TargetTracker` (ranging node parameters ``target_*``).

    ``gate_probability``: a target's measurement falls inside its track's gate with this
    probability (chi-square, 3 dof). ``confirm_hits`` of ``confirm_window`` updates confirm a
    track; ``timeout_s`` without a hit drops it. ``accel_sigma`` (m/s per sqrt(s)): how fast a
    target's velocity may change (a walking person: about 1). ``initial_speed_sigma`` (m/s):
    velocity uncertainty of a new track. ``default_sigma`` (m): measurement standard deviation
    used when no covariance is given. ``merge_distance`` (m): two tracks closer than this (and
    within each other's gate) follow the same ball, since two balls cannot overlap (default: one
    ball diameter); the younger is dropped.

    ``require_evidence``: a track is confirmed only once, besides M of N hits, it shows that it is a
    target: either it moves (its velocity differs from zero at significance ``evidence_p``,
    F test against the residual scatter of a constant-velocity fit, and exceeds ``static_speed``
    m/s, the most a static object's measured centre slides as the viewpoint changes), or it
    ranges like a ball, a fixed point consistent with all its measurements (chi-square at
    ``evidence_p``) seen over lines of sight at least ``evidence_view_deg`` apart. A saturated lamp
    whose measured centre scatters beyond its covariance fails both; without viewpoints
    (``update(..., viewpoints=None)``) only the motion counts.

    ``size_gate``: a track is confirmed only while its measurements' implied ball size is consistent
    with a ball's (``update(..., sizes=)``: log of implied over true radius, NaN unknown): the mean
    of its sizes minus ``size_log_bias`` (the detector's radius bias) must pass the two-sided z test
    at ``size_p`` with the sigma of an n-hit mean, sqrt(``size_log_sigma``^2 +
    ``size_frame_sigma``^2 / n): a ball's size error is mostly its own (lighting, blooming), the
    same in every frame, so averaging frames does not remove it. A small glint ranges like a
    smaller ball and fails. Without sizes it does not apply. Off by default: in the tunnel it costs
    5 points of recall of true targets (BENCHMARKS.md, survey).
    """

    gate_probability: float = 0.9999
    confirm_hits: int = 3
    confirm_window: int = 5
    timeout_s: float = 1.0
    accel_sigma: float = 1.0
    initial_speed_sigma: float = 1.5
    default_sigma: float = 0.05
    merge_distance: float = 0.07
    prefix: str = "target_"
    require_evidence: bool = True
    evidence_p: float = 1e-3
    static_speed: float = 0.05
    evidence_view_deg: float = 5.0
    size_gate: bool = False
    size_p: float = 0.01
    size_log_bias: float = 0.40
    size_log_sigma: float = 0.17
    size_frame_sigma: float = 0.11

    def __post_init__(self) -> None:
        if not 0.0 < self.gate_probability < 1.0:
            raise TrackingError(f"gate_probability must lie in (0, 1), got {self.gate_probability}")
        if not 1 <= self.confirm_hits <= self.confirm_window:
            raise TrackingError(
                f"need 1 <= confirm_hits <= confirm_window, got {self.confirm_hits} of {self.confirm_window}"
            )
        for name in ("timeout_s", "initial_speed_sigma", "default_sigma", "merge_distance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise TrackingError(f"{name} must be finite and positive, got {v}")
        if not 0.0 < self.evidence_p < 1.0:
            raise TrackingError(f"evidence_p must lie in (0, 1), got {self.evidence_p}")
        if not (math.isfinite(self.static_speed) and self.static_speed >= 0.0):
            raise TrackingError(f"static_speed must be finite and >= 0, got {self.static_speed}")
        if not (math.isfinite(self.evidence_view_deg) and 0.0 <= self.evidence_view_deg < 180.0):
            raise TrackingError(f"evidence_view_deg must lie in [0, 180), got {self.evidence_view_deg}")
        if not 0.0 < self.size_p < 1.0:
            raise TrackingError(f"size_p must lie in (0, 1), got {self.size_p}")
        if not (math.isfinite(self.size_log_sigma) and self.size_log_sigma > 0.0 and math.isfinite(self.size_log_bias)):
            raise TrackingError(f"size_log_sigma must be finite and positive, got {self.size_log_sigma}")
        if not (math.isfinite(self.size_frame_sigma) and self.size_frame_sigma >= 0.0):
            raise TrackingError(f"size_frame_sigma must be finite and >= 0, got {self.size_frame_sigma}")
        if not (math.isfinite(self.accel_sigma) and self.accel_sigma >= 0.0):
            raise TrackingError(f"accel_sigma must be finite and >= 0, got {self.accel_sigma}")

    @property
    def gate(self) -> float:
        """Chi-square gate (3 dof) on the innovation's squared Mahalanobis distance."""
        return chi2_ppf(self.gate_probability, 3)


class TrackState(NamedTuple):
    """A track after an update: filtered position, velocity (map frame) and their covariance."""

    id: str
    confirmed: bool
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray  # 3x3 of the position
    hits: int  # updates with a measurement since the track began
    age: float  # seconds since the track began
    stamp: float  # last time it was seen


@dataclass(eq=False)
class _Track:
    id: str
    x: np.ndarray  # [p, v]
    P: np.ndarray  # 6x6
    born: float
    seen: float
    stamp: float
    history: deque = field(default_factory=deque)
    hits: int = 1
    confirmed: bool = False
    # Evidence that it is a target: information sums of a fixed-point and of a constant-velocity fit
    # (block [[sum W, sum W t], [sum W t, sum W t^2]] and [sum W z, sum W z t], t from the track's
    # birth), and the lines of sight.
    info: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    info_z: np.ndarray = field(default_factory=lambda: np.zeros(6))
    info_c: float = 0.0
    sight: np.ndarray | None = None  # first unit line of sight
    view_cos: float = 1.0  # smallest cosine between it and a later one
    size_sum: float = 0.0  # sum of the log implied-size ratios seen, and how many
    size_n: int = 0

    def observe_size(self, size: float) -> None:
        if math.isfinite(size):
            self.size_sum += size
            self.size_n += 1

    def size_ok(self, cfg: TrackerConfig) -> bool:
        """Its mean implied size is consistent with a ball's (two-sided z test at size_p)."""
        if not cfg.size_gate or not self.size_n:
            return True
        mean = self.size_sum / self.size_n - cfg.size_log_bias
        sigma = math.sqrt(cfg.size_log_sigma**2 + cfg.size_frame_sigma**2 / self.size_n)
        return abs(mean) <= sigma * _z_isf(0.5 * cfg.size_p)

    def observe(self, z: np.ndarray, R: np.ndarray, stamp: float, viewpoint: np.ndarray | None) -> None:
        W = np.linalg.inv(R)
        t = stamp - self.born
        self.info[:3, :3] += W
        self.info[:3, 3:] += W * t
        self.info[3:, :3] += W * t
        self.info[3:, 3:] += W * (t * t)
        Wz = W @ z
        self.info_z[:3] += Wz
        self.info_z[3:] += Wz * t
        self.info_c += float(z @ Wz)
        if viewpoint is not None:
            d = z - viewpoint
            n = math.sqrt(float(d @ d))
            if n > 0:
                d = d / n
                if self.sight is None:
                    self.sight = d
                else:
                    self.view_cos = min(self.view_cos, float(d @ self.sight))

    def evidence(self, cfg: TrackerConfig) -> bool:
        """It moves, or it ranges as one fixed ball from lines of sight evidence_view_deg apart."""
        if self.hits < EVIDENCE_MIN_HITS:
            return False
        try:
            chi_static = self.info_c - float(self.info_z[:3] @ np.linalg.solve(self.info[:3, :3], self.info_z[:3]))
            theta = np.linalg.solve(self.info, self.info_z)
            chi_moving = self.info_c - float(self.info_z @ theta)
        except np.linalg.LinAlgError:
            return False
        v = theta[3:]
        # F test of the velocity: the improvement over the residual scatter, which a swaying walker or a
        # scattering lamp makes larger than the covariances say (never taken below them).
        dof = 3 * (self.hits - 2)
        scale = max(chi_moving / dof, 1.0)
        if (chi_static - chi_moving) / (3.0 * scale) > f_isf(cfg.evidence_p, dof) and math.sqrt(
            float(v @ v)
        ) > cfg.static_speed:
            return True
        if self.view_cos > math.cos(math.radians(cfg.evidence_view_deg)):
            return False
        return chi_static <= chi2_isf(cfg.evidence_p, 3 * (self.hits - 1))

    def state(self) -> TrackState:
        return TrackState(
            self.id,
            self.confirmed,
            self.x[:3].copy(),
            self.x[3:].copy(),
            self.P[:3, :3].copy(),
            self.hits,
            self.seen - self.born,
            self.seen,
        )


class TargetTracker:
    """Gives the non-anchor balls persistent ids (see the module docstring)."""

    def __init__(self, config: TrackerConfig = TrackerConfig()) -> None:
        self.config = config
        self._tracks: list[_Track] = []
        self._next = 1
        self._stamp: float | None = None
        self._fq: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}

    def reset(self) -> None:
        """Drop every track (ids keep counting up, so an old id never names a new target)."""
        self._tracks.clear()
        self._stamp = None

    @property
    def tracks(self) -> list[TrackState]:
        """Every live track, confirmed or not."""
        return [t.state() for t in self._tracks]

    @property
    def confirmed(self) -> list[TrackState]:
        return [t.state() for t in self._tracks if t.confirmed]

    def _predict(self, tr: _Track, stamp: float) -> tuple[np.ndarray, np.ndarray]:
        F, Q = self._transition(max(0.0, stamp - tr.stamp))
        return F @ tr.x, F @ tr.P @ F.T + Q

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Transition matrix F and process noise Q over dt (kept for the last few dt: tracks share them)."""
        key = (dt, self.config.accel_sigma)
        FQ = self._fq.get(key)
        if FQ is None:
            F = np.eye(6)
            F[:3, 3:] = dt * np.eye(3)
            q = self.config.accel_sigma**2
            Q = np.zeros((6, 6))
            Q[:3, :3] = q * dt**3 / 3.0 * np.eye(3)
            Q[:3, 3:] = Q[3:, :3] = q * dt**2 / 2.0 * np.eye(3)
            Q[3:, 3:] = q * dt * np.eye(3)
            if len(self._fq) >= 8:
                self._fq.clear()
            FQ = self._fq[key] = (F, Q)
        return FQ

    def update(
        self,
        positions_map: np.ndarray,
        stamp: float,
        covariances_map: np.ndarray | Sequence[np.ndarray] | None = None,
        viewpoints: np.ndarray | None = None,
        sizes: np.ndarray | Sequence[float] | None = None,
    ) -> list[TrackState]:
        """Assign this frame's target positions (M, 3) to tracks; one TrackState per position, in order.

        ``covariances_map`` (M, 3, 3): measurement covariances in the map frame (default
        isotropic ``default_sigma``). ``viewpoints``: the camera position (3,) or one per
        measurement (M, 3), for the evidence of a static ball. ``sizes`` (M,): log of each measurement's
        implied over true ball radius (NaN: unknown), for ``size_gate``. Time going back resets the tracker first.
        """
        cfg = self.config
        z = np.asarray(positions_map, dtype=float).reshape(-1, 3)
        if not np.all(np.isfinite(z)):
            raise TrackingError("target positions contain NaN or inf")
        if covariances_map is None:
            Rz = np.broadcast_to(cfg.default_sigma**2 * np.eye(3), (len(z), 3, 3))
        else:
            Rz = np.asarray(covariances_map, dtype=float).reshape(-1, 3, 3)
            if len(Rz) != len(z):
                raise TrackingError(f"{len(Rz)} covariances for {len(z)} positions")
        vp = None
        if viewpoints is not None:
            vp = np.broadcast_to(np.asarray(viewpoints, dtype=float), z.shape)
            if not np.all(np.isfinite(vp)):
                raise TrackingError("viewpoints contain NaN or inf")
        sz = np.full(len(z), np.nan) if sizes is None else np.asarray(sizes, dtype=float).reshape(-1)
        if len(sz) != len(z):
            raise TrackingError(f"{len(sz)} sizes for {len(z)} positions")
        if self._stamp is not None and stamp < self._stamp - 1e-6:
            self.reset()
        self._stamp = stamp
        # Drop tracks not seen for too long.
        self._tracks = [t for t in self._tracks if stamp - t.seen <= cfg.timeout_s]
        preds = [self._predict(t, stamp) for t in self._tracks]
        assigned = np.full(len(z), -1)
        if self._tracks and len(z):
            d2 = np.full((len(z), len(self._tracks)), np.inf)
            for j, (x, P) in enumerate(preds):
                e = z - x[:3]
                S = P[:3, :3] + Rz
                d2[:, j] = np.einsum("ni,ni->n", e, np.linalg.solve(S, e[..., None])[..., 0])
            gate = cfg.gate
            cost = np.where(d2 <= gate, d2, 1e12)
            r, c = linear_sum_assignment(cost)
            ok = cost[r, c] <= gate
            assigned[r[ok]] = c[ok]
        hit = np.zeros(len(self._tracks), bool)
        out: list[TrackState | None] = [None] * len(z)
        for i in np.flatnonzero(assigned >= 0):
            j = int(assigned[i])
            tr = self._tracks[j]
            x, P = preds[j]
            S = P[:3, :3] + Rz[i]
            K = np.linalg.solve(S, P[:3, :]).T
            tr.x = x + K @ (z[i] - x[:3])
            P = P - K @ S @ K.T
            tr.P = 0.5 * (P + P.T)
            tr.stamp = tr.seen = stamp
            tr.hits += 1
            tr.observe(z[i], Rz[i], stamp, None if vp is None else vp[i])
            tr.observe_size(float(sz[i]))
            hit[j] = True
        for j, tr in enumerate(self._tracks):
            if not hit[j]:
                tr.x, tr.P = preds[j]
                tr.stamp = stamp
            tr.history.append(bool(hit[j]))
            while len(tr.history) > cfg.confirm_window:
                tr.history.popleft()
            if not tr.confirmed and sum(tr.history) >= cfg.confirm_hits:
                tr.confirmed = (not cfg.require_evidence or tr.evidence(cfg)) and tr.size_ok(cfg)
        # A tentative track that can no longer reach confirm_hits within its first confirm_window updates
        # is dropped (this only happens on a miss, so no measurement loses its track here).
        keep = []
        for j, tr in enumerate(self._tracks):
            if tr.confirmed or sum(tr.history) + cfg.confirm_window - len(tr.history) >= cfg.confirm_hits:
                keep.append(tr)
            if hit[j]:
                out[int(np.flatnonzero(assigned == j)[0])] = tr.state()
        for i in np.flatnonzero(assigned < 0):
            P = np.zeros((6, 6))
            P[:3, :3] = Rz[i]
            P[3:, 3:] = cfg.initial_speed_sigma**2 * np.eye(3)
            tr = _Track(f"{cfg.prefix}{self._next}", np.concatenate([z[i], np.zeros(3)]), P, stamp, stamp, stamp)
            tr.history.append(True)
            tr.observe(z[i], Rz[i], stamp, None if vp is None else vp[i])
            tr.observe_size(float(sz[i]))
            tr.confirmed = cfg.confirm_hits <= 1 and not cfg.require_evidence and tr.size_ok(cfg)
            self._next += 1
            keep.append(tr)
            out[i] = tr.state()
        self._tracks = self._merge(keep)
        return [s for s in out if s is not None]

    def _merge(self, tracks: list[_Track]) -> list[_Track]:
        """Drop the younger of two tracks on the same ball (closer than merge_distance and within the gate)."""
        cfg = self.config
        order = sorted(tracks, key=lambda t: (-t.confirmed, t.born, -t.hits))
        kept: list[_Track] = []
        for tr in order:
            same = False
            for k in kept:
                d = tr.x[:3] - k.x[:3]
                if (
                    math.sqrt(d @ d) < cfg.merge_distance
                    and d @ np.linalg.solve(tr.P[:3, :3] + k.P[:3, :3], d) <= cfg.gate
                ):
                    same = True
                    break
            if not same:
                kept.append(tr)
        return [t for t in tracks if any(t is k for k in kept)]
