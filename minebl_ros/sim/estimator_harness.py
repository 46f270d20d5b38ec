"""A ROS-free synthetic run for the estimator: sparse anchors, drifting odometry, a biased gyro, a late camera.

The robot drives along a tunnel (walls at y = +-half_width, roof at z = height) on a gently weaving
planar path. Anchors sit every 3 to 6 m, alternately on the walls and the roof, with one stretch
without any. The camera sees an anchor inside its field of view and depth range, measuring its
centre with a depth-dependent covariance (which the estimator is given, as the ranging computes
one); its frames reach the estimator ``camera_delay`` late. Wheel odometry integrates the true
motion with a scale error, a yaw-rate bias and white noise; the gyro has a constant bias and noise.
Labels are the true ones: identification is not what this measures.

:func:`run` returns per-frame records and :func:`summarize` the figures of issue 19 (availability
after the first fix, error while anchors are in view, drift in the anchor-free stretch against the
odometry's own, recovery time, NEES per degree of freedom).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from minebl_ros.core.estimator import AnchorObservation, Estimator, EstimatorConfig
from minebl_ros.core.pose import (
    compose_base_pose,
    estimate_camera_pose,
    matrix_to_rotvec,
    pose_error,
    rotvec_to_matrix,
)
from minebl_ros.core.transforms import OPTICAL_IN_BODY, Transform, yaw_to_rotation


@dataclass(frozen=True)
class SyntheticConfig:
    """The scenario and sensors of one synthetic run (defaults: the sparse scenario of issue 19)."""

    seed: int = 0
    duration: float = 40.0
    speed: float = 1.0
    weave_amplitude: float = 0.6
    weave_period: float = 20.0
    half_width: float = 2.5
    height: float = 3.0
    spacing: tuple[float, float] = (3.0, 6.0)
    gap: tuple[float, float] = (16.0, 10.0)
    """(start x, length) of the stretch of tunnel without anchors (m)."""
    camera_rate: float = 15.0
    camera_delay: tuple[float, float] = (0.03, 0.08)
    max_depth: float = 10.0
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    depth_noise: tuple[float, float] = (0.001, 0.0008)
    """Along the ray: sigma = a + b z^2 (m)."""
    lateral_noise: tuple[float, float] = (0.001, 0.0005)
    """Across the ray: sigma = a + b z (m)."""
    noise_correlation_time: float = 0.0
    lateral_correlated_fraction: float = 0.3
    """An anchor's error correlated over frames, as the rendered stereo's is (on the `sparse` scenario about
    0.7 s, along the ray all of it, across about 0.3): AR(1) with this time constant (s); 0: white."""
    odometry: bool = True
    odom_rate: float = 50.0
    odom_scale_error: float = 0.03
    odom_yaw_rate_bias: float = math.radians(0.5)
    odom_speed_noise: float = 0.02
    odom_rate_noise: float = 0.01
    imu: bool = True
    imu_rate: float = 200.0
    gyro_bias: float = math.radians(0.3)
    gyro_noise: float = 0.003
    bump_height: float = 0.01
    bump_tilt_deg: float = 0.3
    first_fix_anchors: int = 3
    """Anchors in one frame for the harness's first fix (a rigid alignment with the true labels)."""


CAMERA_IN_BASE = Transform(yaw_to_rotation(0.0, math.radians(-5.0)) @ OPTICAL_IN_BODY, np.array([0.2, 0.0, 0.5]))
"""Camera optical frame in base_link: 0.2 m forward, 0.5 m up, pitched up 5 degrees (the package default)."""


class FrameRecord(NamedTuple):
    """One camera frame: truth, the published estimate (or None), anchors in view, the estimator's source."""

    stamp: float
    truth: Transform
    estimate: Transform | None
    covariance: np.ndarray | None
    anchors: int
    accepted: int
    source: str
    odometry_pose: Transform | None


@dataclass(frozen=True)
class RunSummary:
    """The figures of one or more runs (NaN where a quantity does not apply)."""

    frames: int
    first_fix: float
    availability: float
    median_in_view: float
    p95_in_view: float
    gap_seconds: float
    gap_end_error: float
    gap_odometry_drift: float
    recovery: float
    nees_per_dof: float
    nees_position_per_dof: float
    divergences: int

    def format(self) -> str:
        return (
            f"availability {100 * self.availability:.1f} % after the first fix at {self.first_fix:.2f} s; "
            f"in view median {1000 * self.median_in_view:.1f} mm p95 {1000 * self.p95_in_view:.1f} mm; "
            f"gap {self.gap_seconds:.1f} s: error at its end {1000 * self.gap_end_error:.0f} mm "
            f"(odometry alone {1000 * self.gap_odometry_drift:.0f} mm), back under 3 cm in {self.recovery:.2f} s; "
            f"NEES/dof {self.nees_per_dof:.2f} (position {self.nees_position_per_dof:.2f}); "
            f"divergences {self.divergences}"
        )


def truth_pose(cfg: SyntheticConfig, t: float) -> tuple[Transform, float, float]:
    """base_link in map at t, and its forward speed (m/s) and yaw rate (rad/s).

    The floor is uneven (``bump_height`` m up and down, ``bump_tilt_deg`` of roll and pitch), which a
    planar wheel odometry does not see.
    """
    w = 2.0 * math.pi / cfg.weave_period
    x, y = cfg.speed * t, cfg.weave_amplitude * math.sin(w * t)
    dx, dy = cfg.speed, cfg.weave_amplitude * w * math.cos(w * t)
    ddy = -cfg.weave_amplitude * w * w * math.sin(w * t)
    yaw = math.atan2(dy, dx)
    speed = math.hypot(dx, dy)
    yaw_rate = (dx * ddy) / (dx * dx + dy * dy)
    tilt = math.radians(cfg.bump_tilt_deg)
    z = cfg.bump_height * math.sin(2.0 * math.pi * t / 3.7)
    pitch, roll = tilt * math.sin(2.0 * math.pi * t / 4.3), tilt * math.sin(2.0 * math.pi * t / 5.9)
    return Transform(yaw_to_rotation(yaw, pitch, roll), np.array([x, y, z])), speed, yaw_rate


def body_rate(cfg: SyntheticConfig, t: float, h: float = 1e-4) -> np.ndarray:
    """The true angular velocity (rad/s, base axes) at t, by central differences."""
    a, b = truth_pose(cfg, t - h)[0].rotation, truth_pose(cfg, t + h)[0].rotation
    return matrix_to_rotvec(a.T @ b) / (2.0 * h)


def anchor_map(cfg: SyntheticConfig) -> tuple[list[str], np.ndarray]:
    """Anchors on both walls, each wall one every spacing[0] to spacing[1] m at heights 0.8 to 2.8 m, with
    every third a roof anchor instead; none within the gap."""
    rng = np.random.default_rng(cfg.seed + 1000)
    end = cfg.speed * cfg.duration + cfg.max_depth
    pos = []
    g0, glen = cfg.gap
    for side in (1.0, -1.0):
        x, k = rng.uniform(0.5, 2.5), 0
        while x < end:
            if not g0 <= x <= g0 + glen:
                if k % 3 == 2:
                    pos.append([x, side * rng.uniform(0.3, 1.5), cfg.height])
                else:
                    pos.append([x, side * cfg.half_width, rng.uniform(0.8, 2.8)])
                k += 1
            x += rng.uniform(*cfg.spacing)
    pos.sort()
    return [f"a{i}" for i in range(len(pos))], np.array(pos, dtype=float)


def _measure(
    cfg: SyntheticConfig, rng: np.random.Generator, pc: np.ndarray, state: np.ndarray | None, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The measured centre, its covariance and the anchor's correlated noise state (standard normal,
    AR(1) over frames dt apart; None starts it afresh)."""
    z = float(np.linalg.norm(pc))
    u = pc / z
    sa = cfg.depth_noise[0] + cfg.depth_noise[1] * z * z
    sl = cfg.lateral_noise[0] + cfg.lateral_noise[1] * z
    C = sl * sl * np.eye(3) + (sa * sa - sl * sl) * np.outer(u, u)
    # abs: frames arrive a little out of stamp order (an AR(1) sequence reads the same backwards)
    rho = math.exp(-abs(dt) / cfg.noise_correlation_time) if state is not None and cfg.noise_correlation_time else 0.0
    n = rng.normal(size=3) if state is None else rho * state + math.sqrt(1.0 - rho * rho) * rng.normal(size=3)
    white = rng.normal(size=2)
    a = np.cross(u, [0.0, 0.0, 1.0])
    a = a / np.linalg.norm(a) if np.linalg.norm(a) > 1e-9 else np.array([1.0, 0.0, 0.0])
    b = np.cross(u, a)
    f = cfg.lateral_correlated_fraction
    lat = math.sqrt(f) * n[1:] + math.sqrt(1.0 - f) * white
    return pc + sa * n[0] * u + sl * (lat[0] * a + lat[1] * b), C, n


def run(
    cfg: SyntheticConfig = SyntheticConfig(), estimator_config: EstimatorConfig | None = None
) -> tuple[list[FrameRecord], Estimator]:
    """Simulate the sensors and feed the estimator in arrival order; one record per camera frame."""
    rng = np.random.default_rng(cfg.seed)
    ids, A = anchor_map(cfg)
    est = Estimator(CAMERA_IN_BASE, estimator_config or EstimatorConfig())
    events: list[tuple[float, int, str, float]] = []
    for k in range(int(cfg.duration * cfg.camera_rate)):
        t = k / cfg.camera_rate
        heapq.heappush(events, (t + rng.uniform(*cfg.camera_delay), 2, "camera", t))
    if cfg.odometry:
        for k in range(int(cfg.duration * cfg.odom_rate) + 1):
            heapq.heappush(events, (k / cfg.odom_rate, 0, "odom", k / cfg.odom_rate))
    if cfg.imu:
        for k in range(int(cfg.duration * cfg.imu_rate) + 1):
            heapq.heappush(events, (k / cfg.imu_rate, 1, "imu", k / cfg.imu_rate))
    gyro_bias = rng.normal(0.0, cfg.gyro_bias, 3)
    odom = Transform.identity()
    odom_t = 0.0
    odom_at: dict[float, Transform] = {}
    odom_hist: list[tuple[float, Transform]] = []
    tan_h, tan_v = math.tan(math.radians(cfg.hfov_deg / 2)), math.tan(math.radians(cfg.vfov_deg / 2))
    twist_cov = np.diag([(cfg.odom_speed_noise) ** 2, 1e-6, 1e-6, 1e-6, 1e-6, cfg.odom_rate_noise**2])
    records: list[FrameRecord] = []
    noise: dict[int, tuple[float, np.ndarray]] = {}  # anchor -> (stamp, correlated noise state)
    while events:
        _, _, kind, t = heapq.heappop(events)
        if kind == "odom":
            if t > odom_t:
                # Integrate the true body motion with the odometry's errors, in small sub-steps.
                n = 5
                h = (t - odom_t) / n
                sp_noise = rng.normal(0.0, cfg.odom_speed_noise)
                yr_noise = rng.normal(0.0, cfg.odom_rate_noise)
                for i in range(n):
                    _, sp, yr = truth_pose(cfg, odom_t + (i + 0.5) * h)
                    v = (1.0 + cfg.odom_scale_error) * sp + sp_noise
                    r = yr + cfg.odom_yaw_rate_bias + yr_noise
                    step = Transform(rotvec_to_matrix(np.array([0.0, 0.0, r * h])), np.array([v * h, 0.0, 0.0]))
                    odom = odom @ step
                odom_t = t
            odom_at[t] = odom
            odom_hist.append((t, odom))
            est.add_odometry(t, odom, twist_cov)
        elif kind == "imu":
            g = body_rate(cfg, t) + gyro_bias + rng.normal(0.0, cfg.gyro_noise, 3)
            est.add_imu(t, g, cfg.gyro_noise**2)
        else:
            truth, _, _ = truth_pose(cfg, t)
            cam = truth @ CAMERA_IN_BASE
            pc = cam.inverse().apply(A)
            vis = (
                (pc[:, 2] > 0.4)
                & (pc[:, 2] < cfg.max_depth)
                & (np.abs(pc[:, 0]) < tan_h * pc[:, 2])
                & (np.abs(pc[:, 1]) < tan_v * pc[:, 2])
            )
            obs = []
            for j in np.flatnonzero(vis):
                prev = noise.get(j)
                z, C, n = _measure(cfg, rng, pc[j], None if prev is None else prev[1], t - (prev or (t, None))[0])
                noise[j] = (t, n)
                obs.append(AnchorObservation(ids[j], A[j], z, C))
            est_pose, cov, accepted, source = None, None, 0, ""
            if not est.initialized:
                if len(obs) >= max(3, cfg.first_fix_anchors):
                    fit = estimate_camera_pose(
                        np.array([o.position for o in obs]),
                        np.array([o.anchor_in_map for o in obs]),
                        np.array([o.covariance for o in obs]),
                    )
                    base, cov = compose_base_pose(fit.transform, CAMERA_IN_BASE, fit.covariance)
                    est.initialize(t, base, cov)
                    est_pose, source = base, "fix"
            else:
                out = est.add_frame(t, obs)
                if out.state is not None:
                    est_pose, cov, source = out.state.base_in_map, out.state.covariance, out.state.source
                    accepted = sum(u.accepted for u in out.updates)
                else:
                    source = out.reason
            records.append(FrameRecord(t, truth, est_pose, cov, len(obs), accepted, source, _odom_at(odom_hist, t)))
    records.sort(key=lambda r: r.stamp)
    return records, est


def _odom_at(hist: list[tuple[float, Transform]], t: float) -> Transform | None:
    """The latest odometry pose at or before t (the harness only compares it at camera stamps)."""
    for s, pose in reversed(hist[-200:]):
        if s <= t + 1e-9:
            return pose
    return None


def summarize(records: list[FrameRecord], min_gap: float = 3.0) -> RunSummary:
    """Issue 19's figures of one run (see :class:`RunSummary`)."""
    first = next((i for i, r in enumerate(records) if r.estimate is not None), None)
    if first is None:
        nan = float("nan")
        return RunSummary(len(records), nan, 0.0, nan, nan, 0.0, nan, nan, nan, nan, nan, 0)
    after = records[first:]
    avail = sum(r.estimate is not None for r in after) / len(after)
    err = np.array(
        [np.linalg.norm(r.estimate.translation - r.truth.translation) if r.estimate else np.nan for r in after]
    )
    in_view = np.array([r.anchors > 0 for r in after])
    ok = ~np.isnan(err)
    ev = err[in_view & ok]
    nees, neesp = [], []
    for r in after:
        if r.estimate is None or r.source == "fix":
            continue
        e = pose_error(r.estimate, r.truth)
        nees.append(float(e @ np.linalg.solve(r.covariance, e)) / 6.0)
        neesp.append(float(e[:3] @ np.linalg.solve(r.covariance[:3, :3], e[:3])) / 3.0)
    divergences = sum(
        1 for a, b in zip(after, after[1:], strict=False) if a.estimate is not None and b.estimate is None
    )
    # The longest anchor-free stretch, its error at the end against odometry dead-reckoned from the truth.
    best = (0, 0)
    i = 0
    while i < len(after):
        if after[i].anchors == 0:
            j = i
            while j < len(after) and after[j].anchors == 0:
                j += 1
            if j - i > best[1] - best[0]:
                best = (i, j)
            i = j
        else:
            i += 1
    gi, gj = best
    gap_s = after[gj - 1].stamp - after[gi].stamp if gj > gi else 0.0
    gap_end = drift = recovery = float("nan")
    if gap_s >= min_gap and gi > 0 and gj < len(after):
        start, end = after[gi - 1], after[gj - 1]
        gap_end = float(err[gj - 1])
        if start.odometry_pose is not None and end.odometry_pose is not None:
            dead = start.truth @ start.odometry_pose.inverse() @ end.odometry_pose
            drift = float(np.linalg.norm(dead.translation - end.truth.translation))
        t_back = after[gj].stamp
        rec = next((r.stamp for r, e in zip(after[gj:], err[gj:], strict=False) if e < 0.03), None)
        recovery = float("inf") if rec is None else rec - t_back
    return RunSummary(
        frames=len(records),
        first_fix=records[first].stamp,
        availability=avail,
        median_in_view=float(np.median(ev)) if ev.size else float("nan"),
        p95_in_view=float(np.percentile(ev, 95)) if ev.size else float("nan"),
        gap_seconds=gap_s,
        gap_end_error=gap_end,
        gap_odometry_drift=drift,
        recovery=recovery,
        nees_per_dof=float(np.mean(nees)) if nees else float("nan"),
        nees_position_per_dof=float(np.mean(neesp)) if neesp else float("nan"),
        divergences=divergences,
    )


def variant(cfg: SyntheticConfig, **changes) -> SyntheticConfig:
    """The same scenario with some fields changed (a shorthand for tests and benchmarks)."""
    return replace(cfg, **changes)
