"""Simulation scenario: tunnel geometry, robot and target motion, camera and noise settings.

A :class:`Scenario` is built from a plain dict (the caller parses YAML) and is fully validated
there, so the renderer can trust every field. Unknown keys are rejected to catch typos.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from minebl_ros.core.transforms import OPTICAL_IN_BODY, yaw_to_rotation


class ScenarioError(ValueError):
    """A scenario dict has an unknown key, a missing key or a bad value."""


def _default_camera_in_base() -> tuple[float, ...]:
    """Optical frame 0.2 m forward, 0.5 m up, looking along base x and pitched up 5 degrees."""
    rot = yaw_to_rotation(0.0, math.radians(-5.0)) @ OPTICAL_IN_BODY
    q = Rotation.from_matrix(rot).as_quat()
    q = -q if q[3] < 0 else q
    return (0.2, 0.0, 0.5, *(float(v) for v in q))


# ---------------------------------------------------------------------------------------------
# Parsing helpers: every error names the dotted key path and the offending value.


def _check_keys(d: Mapping[str, Any], allowed: set[str], where: str) -> None:
    if not isinstance(d, Mapping):
        raise ScenarioError(f"{where or 'scenario'}: expected a mapping, got {type(d).__name__}")
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ScenarioError(f"{where or 'scenario'}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _num(
    d: Mapping[str, Any],
    key: str,
    default: float,
    where: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
) -> float:
    path = f"{where}.{key}" if where else key
    value = d.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{path} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(f"{path} must be finite, got {value!r}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ScenarioError(f"{path} must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ScenarioError(f"{path} must be <= {hi}, got {value!r}")
    return value


def _int(d: Mapping[str, Any], key: str, default: int, where: str, *, lo: int) -> int:
    path = f"{where}.{key}" if where else key
    value = d.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ScenarioError(f"{path} must be an integer, got {value!r}")
    if value < lo:
        raise ScenarioError(f"{path} must be >= {lo}, got {value!r}")
    return int(value)


# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TunnelSpec:
    """Axis-aligned rectangular corridor: x in [0, length], y in [-width/2, width/2], z in [0, height]."""

    length: float = 40.0
    width: float = 5.0
    height: float = 3.0

    @property
    def lo(self) -> np.ndarray:
        return np.array([0.0, -self.width / 2.0, 0.0])

    @property
    def hi(self) -> np.ndarray:
        return np.array([self.length, self.width / 2.0, self.height])

    def contains(self, p: np.ndarray, margin: float = 0.0) -> bool:
        """True if point p (3,) is inside the box shrunk by margin."""
        p = np.asarray(p, dtype=float)
        return bool(np.all(p >= self.lo + margin) and np.all(p <= self.hi - margin))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TunnelSpec:
        w = "tunnel"
        _check_keys(d, {"length", "width", "height"}, w)
        return cls(
            length=_num(d, "length", cls.length, w, lo=1.0, lo_open=False),
            width=_num(d, "width", cls.width, w, lo=0.5),
            height=_num(d, "height", cls.height, w, lo=0.5),
        )


@dataclass(frozen=True)
class RobotTrajectory:
    """Robot drives along +x on the floor, weaving gently: heading yaw(t) = atan(tan(A) cos(wt)).

    The lateral offset y(t) = start_y + (speed tan(A) / w) sin(wt) is the matching path, so the
    heading is always tangent to the path (a unicycle could drive it).
    """

    start_x: float = 1.0
    start_y: float = 0.0
    speed: float = 0.5
    yaw_amplitude_deg: float = 4.0
    yaw_period_s: float = 8.0
    dwell_s: float = 0.0

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """(x, y, yaw) of base_link in map at time t (s); standing at the start for dwell_s first."""
        t = max(0.0, t - self.dwell_s)
        amp = math.radians(self.yaw_amplitude_deg)
        w = 2.0 * math.pi / self.yaw_period_s
        x = self.start_x + self.speed * t
        y = self.start_y + self.speed * math.tan(amp) / w * math.sin(w * t)
        yaw = math.atan(math.tan(amp) * math.cos(w * t))
        return x, y, yaw

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RobotTrajectory:
        w = "robot"
        _check_keys(d, {"start_x", "start_y", "speed", "yaw_amplitude_deg", "yaw_period_s", "dwell_s"}, w)
        return cls(
            start_x=_num(d, "start_x", cls.start_x, w),
            start_y=_num(d, "start_y", cls.start_y, w),
            speed=_num(d, "speed", cls.speed, w, lo=0.0, hi=5.0),
            yaw_amplitude_deg=_num(d, "yaw_amplitude_deg", cls.yaw_amplitude_deg, w, lo=0.0, hi=45.0),
            yaw_period_s=_num(d, "yaw_period_s", cls.yaw_period_s, w, lo=0.1, lo_open=True),
            dwell_s=_num(d, "dwell_s", cls.dwell_s, w, lo=0.0),
        )


@dataclass(frozen=True)
class TargetSpec:
    """A person carrying a ball at `height` (m), walking along x and swaying sideways.

    The person is a vertical cylinder of `body_radius` from the floor up to `height - head_gap`
    (dark clothing) that occludes whatever is behind it. At the tunnel ends the person turns round.
    """

    id: int | str
    start_x: float
    start_y: float
    height: float = 1.4
    speed: float = 0.4
    sway_amplitude: float = 0.1
    sway_period_s: float = 3.0
    body_radius: float = 0.22
    head_gap: float = 0.3

    @property
    def body_top(self) -> float:
        return self.height - self.head_gap

    def position_at(self, t: float, tunnel: TunnelSpec) -> np.ndarray:
        """Ball centre (3,) in map at time t (s); x bounces between 0.5 m from either end."""
        lo, hi = 0.5, tunnel.length - 0.5
        span = hi - lo
        s = (self.start_x - lo) + self.speed * t
        s = s % (2.0 * span)
        x = lo + (s if s <= span else 2.0 * span - s)
        y = self.start_y + self.sway_amplitude * math.sin(2.0 * math.pi * t / self.sway_period_s)
        return np.array([x, y, self.height])

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], index: int) -> TargetSpec:
        w = f"targets[{index}]"
        allowed = {
            "id",
            "start_x",
            "start_y",
            "height",
            "speed",
            "sway_amplitude",
            "sway_period_s",
            "body_radius",
            "head_gap",
        }
        _check_keys(d, allowed, w)
        for key in ("id", "start_x", "start_y"):
            if key not in d:
                raise ScenarioError(f"{w}.{key} is required")
        tid = d["id"]
        if isinstance(tid, bool) or not isinstance(tid, (int, str)):
            raise ScenarioError(f"{w}.id must be an int or a string, got {tid!r}")
        height = _num(d, "height", cls.height, w, lo=0.2)
        return cls(
            id=tid,
            start_x=_num(d, "start_x", 0.0, w),
            start_y=_num(d, "start_y", 0.0, w),
            height=height,
            speed=_num(d, "speed", cls.speed, w, lo=0.0, hi=5.0),
            sway_amplitude=_num(d, "sway_amplitude", cls.sway_amplitude, w, lo=0.0, hi=1.0),
            sway_period_s=_num(d, "sway_period_s", cls.sway_period_s, w, lo=0.1, lo_open=True),
            body_radius=_num(d, "body_radius", cls.body_radius, w, lo=0.0, hi=1.0),
            head_gap=_num(d, "head_gap", cls.head_gap, w, lo=0.0, hi=height),
        )


@dataclass(frozen=True)
class NoiseSpec:
    """Sensor noise and lighting.

    sigma_d_px: stereo disparity noise (px); depth sigma is z^2 sigma_d / (f B).
    color_sigma: colour noise std (0..255 levels) at 250 lux, growing as sqrt(250 / lux).
    lux: ambient light level; 0 means only the robot's lamp lights the scene.
    ball_hole_prob / ball_hole_frac: chance per ball and frame that the inner fraction of the
    ball's image radius reads depth 0 (IR saturation on the retroreflector).
    depth_dropout: fraction of random pixels with no depth reading.
    """

    sigma_d_px: float = 0.08
    color_sigma: float = 2.0
    lux: float = 250.0
    ball_hole_prob: float = 0.7
    ball_hole_frac: float = 0.4
    depth_dropout: float = 0.002

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> NoiseSpec:
        w = "noise"
        _check_keys(
            d, {"sigma_d_px", "color_sigma", "lux", "ball_hole_prob", "ball_hole_frac", "depth_dropout"}, w
        )
        return cls(
            sigma_d_px=_num(d, "sigma_d_px", cls.sigma_d_px, w, lo=0.0, hi=10.0),
            color_sigma=_num(d, "color_sigma", cls.color_sigma, w, lo=0.0, hi=100.0),
            lux=_num(d, "lux", cls.lux, w, lo=0.0, hi=1.0e5),
            ball_hole_prob=_num(d, "ball_hole_prob", cls.ball_hole_prob, w, lo=0.0, hi=1.0),
            ball_hole_frac=_num(d, "ball_hole_frac", cls.ball_hole_frac, w, lo=0.0, hi=1.0),
            depth_dropout=_num(d, "depth_dropout", cls.depth_dropout, w, lo=0.0, hi=1.0),
        )


_TOP_KEYS = {
    "name",
    "seed",
    "rate_hz",
    "duration_s",
    "width",
    "height",
    "hfov_deg",
    "tunnel",
    "ball_radius",
    "robot",
    "camera_in_base",
    "targets",
    "noise",
}


@dataclass(frozen=True)
class Scenario:
    """Everything the simulator needs except the anchor map (which comes from the caller)."""

    name: str = "default"
    seed: int = 0
    rate_hz: float = 30.0
    duration_s: float = 20.0
    width: int = 848
    height: int = 480
    hfov_deg: float = 90.0
    tunnel: TunnelSpec = field(default_factory=TunnelSpec)
    ball_radius: float = 0.035
    robot: RobotTrajectory = field(default_factory=RobotTrajectory)
    camera_in_base: tuple[float, ...] = field(default_factory=_default_camera_in_base)
    targets: tuple[TargetSpec, ...] = ()
    noise: NoiseSpec = field(default_factory=NoiseSpec)

    @property
    def num_frames(self) -> int:
        return max(1, int(round(self.duration_s * self.rate_hz)))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Scenario:
        """Build and validate; raises ScenarioError naming the bad key or value."""
        _check_keys(d, _TOP_KEYS, "")
        name = d.get("name", cls.name)
        if not isinstance(name, str) or not name:
            raise ScenarioError(f"name must be a non-empty string, got {name!r}")
        cam = d.get("camera_in_base", None)
        if cam is None:
            cam_t = _default_camera_in_base()
        else:
            if isinstance(cam, (str, bytes, Mapping)) or not hasattr(cam, "__len__") or len(cam) != 7:
                raise ScenarioError(
                    f"camera_in_base must be 7 numbers [x, y, z, qx, qy, qz, qw], got {cam!r}"
                )
            vals = []
            for i, v in enumerate(cam):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ScenarioError(f"camera_in_base[{i}] must be a finite number, got {v!r}")
                vals.append(float(v))
            if math.sqrt(sum(v * v for v in vals[3:])) < 1e-9:
                raise ScenarioError(f"camera_in_base quaternion has zero norm: {vals[3:]}")
            cam_t = tuple(vals)
        raw_targets = d.get("targets", [])
        if raw_targets is None:
            raw_targets = []
        if isinstance(raw_targets, (str, Mapping)) or not isinstance(raw_targets, (list, tuple)):
            raise ScenarioError(f"targets must be a list, got {raw_targets!r}")
        targets = tuple(TargetSpec.from_dict(t, i) for i, t in enumerate(raw_targets))
        ids = [t.id for t in targets]
        if len(set(ids)) != len(ids):
            raise ScenarioError(f"targets: duplicate id(s) in {ids}")
        sc = cls(
            name=name,
            seed=_int(d, "seed", cls.seed, "", lo=0),
            rate_hz=_num(d, "rate_hz", cls.rate_hz, "", lo=0.0, lo_open=True, hi=1000.0),
            duration_s=_num(d, "duration_s", cls.duration_s, "", lo=0.0, lo_open=True),
            width=_int(d, "width", cls.width, "", lo=16),
            height=_int(d, "height", cls.height, "", lo=16),
            hfov_deg=_num(d, "hfov_deg", cls.hfov_deg, "", lo=10.0, hi=170.0),
            tunnel=TunnelSpec.from_dict(d.get("tunnel", {}) or {}),
            ball_radius=_num(d, "ball_radius", cls.ball_radius, "", lo=0.001, hi=1.0),
            robot=RobotTrajectory.from_dict(d.get("robot", {}) or {}),
            camera_in_base=cam_t,
            targets=targets,
            noise=NoiseSpec.from_dict(d.get("noise", {}) or {}),
        )
        sc._check_geometry()
        return sc

    def _check_geometry(self) -> None:
        """The robot's camera and every target must stay inside the tunnel for the whole run."""
        tun = self.tunnel
        cam_xyz = np.array(self.camera_in_base[:3])
        for t in (0.0, self.duration_s):
            x, y, yaw = self.robot.pose_at(t)
            cam = np.array([x, y, 0.0]) + yaw_to_rotation(yaw) @ cam_xyz
            if not tun.contains(cam, 0.05):
                raise ScenarioError(
                    f"robot: camera at t={t:.2f}s is at {np.round(cam, 3).tolist()}, outside the tunnel"
                    f" (length {tun.length}, width {tun.width}, height {tun.height});"
                    " check robot.start_x/speed"
                )
        amp = self.robot.speed * math.tan(math.radians(self.robot.yaw_amplitude_deg))
        amp /= 2.0 * math.pi / self.robot.yaw_period_s
        if abs(self.robot.start_y) + amp > tun.width / 2.0 - 0.1:
            raise ScenarioError(
                f"robot: weaving reaches |y| = {abs(self.robot.start_y) + amp:.2f} m, off the floor"
            )
        for i, tg in enumerate(self.targets):
            if not 0.0 <= tg.start_x <= tun.length:
                raise ScenarioError(f"targets[{i}].start_x = {tg.start_x} is outside [0, {tun.length}]")
            if abs(tg.start_y) + tg.sway_amplitude + tg.body_radius > tun.width / 2.0:
                raise ScenarioError(f"targets[{i}].start_y = {tg.start_y} puts the person into a wall")
            if tg.height + self.ball_radius > tun.height:
                raise ScenarioError(f"targets[{i}].height = {tg.height} puts the ball through the roof")
