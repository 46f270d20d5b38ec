"""Simulation scenario: scene geometry, distractors, robot and target motion, lighting, camera, noise.

A :class:`Scenario` is built from a plain dict (the caller parses YAML) and is fully validated
there, so the renderer can trust every field. Unknown keys are rejected to catch typos. Every
section and key has a default; ``Scenario.from_dict({})`` is the easy built-in scene.

Units: metres, seconds, lux (illuminance), candela (lamp intensity), nits = cd/m^2 (luminance),
cd/(lx m^2) (coefficient of retroreflection R_A).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from minebl_ros.core.errors import MineblError
from minebl_ros.core.transforms import OPTICAL_IN_BODY, yaw_to_rotation


class ScenarioError(MineblError, ValueError):
    """A scenario dict has an unknown key, a missing key or a bad value."""


def _default_camera_in_base() -> tuple[float, ...]:
    """Optical frame 0.2 m forward, 0.5 m up, looking along base x and pitched up 5 degrees."""
    rot = yaw_to_rotation(0.0, math.radians(-5.0)) @ OPTICAL_IN_BODY
    q = Rotation.from_matrix(rot).as_quat()
    q = -q if q[3] < 0 else q
    return (0.2, 0.0, 0.5, *(float(v) for v in q))


# ---------------------------------------------------------------------------------------------
# Parsing helpers: every error names the dotted key path and the offending value.


def _path(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _check_keys(d: Mapping[str, Any], allowed: set[str], where: str) -> None:
    if not isinstance(d, Mapping):
        raise ScenarioError(f"{where or 'scenario'}: expected a mapping, got {type(d).__name__}")
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ScenarioError(f"{where or 'scenario'}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _section(d: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    value = d.get(key, {})
    return {} if value is None else value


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
    path = _path(where, key)
    value = d.get(key, default)
    return _check_num(value, path, lo=lo, hi=hi, lo_open=lo_open)


def _check_num(
    value: Any, path: str, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False
) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ScenarioError(f"{path} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(f"{path} must be finite, got {value!r}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ScenarioError(f"{path} must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ScenarioError(f"{path} must be <= {hi}, got {value!r}")
    return value


def _int(d: Mapping[str, Any], key: str, default: int, where: str, *, lo: int, hi: int | None = None) -> int:
    path = _path(where, key)
    value = d.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ScenarioError(f"{path} must be an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        raise ScenarioError(f"{path} must be in [{lo}, {hi if hi is not None else 'inf'}], got {value!r}")
    return int(value)


def _bool(d: Mapping[str, Any], key: str, default: bool, where: str) -> bool:
    value = d.get(key, default)
    if not isinstance(value, bool):
        raise ScenarioError(f"{_path(where, key)} must be true or false, got {value!r}")
    return value


def _choice(d: Mapping[str, Any], key: str, default: str, where: str, choices: Sequence[str]) -> str:
    value = d.get(key, default)
    if value not in choices:
        raise ScenarioError(f"{_path(where, key)} must be one of {list(choices)}, got {value!r}")
    return str(value)


def _vec(
    d: Mapping[str, Any],
    key: str,
    default: tuple[float, ...],
    where: str,
    n: int,
    *,
    lo: float | None = None,
    hi: float | None = None,
) -> tuple[float, ...]:
    path = _path(where, key)
    value = d.get(key, default)
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (list, tuple)) or len(value) != n:
        raise ScenarioError(f"{path} must be a list of {n} numbers, got {value!r}")
    return tuple(_check_num(v, f"{path}[{i}]", lo=lo, hi=hi) for i, v in enumerate(value))


def _list(d: Mapping[str, Any], key: str, where: str) -> list[Any]:
    value = d.get(key, [])
    if value is None:
        return []
    if isinstance(value, (str, Mapping)) or not isinstance(value, (list, tuple)):
        raise ScenarioError(f"{_path(where, key)} must be a list, got {value!r}")
    return list(value)


# Light sources: camera-raw RGB of their spectrum relative to daylight (what white balance has to
# undo) and the near-infrared irradiance (W/m^2 in the D455 imagers' band) per lux they bring.
LIGHT_SOURCES: dict[str, tuple[tuple[float, float, float], float]] = {
    "daylight": ((1.0, 1.0, 1.0), 4.0e-4),
    "led": ((0.93, 1.0, 1.08), 1.5e-5),  # cool-white LED: almost no near-infrared
    "warm_led": ((1.0, 0.86, 0.62), 2.0e-5),
    "halogen": ((1.0, 0.78, 0.48), 2.5e-3),  # tungsten: mostly infrared
    "sodium": ((1.0, 0.66, 0.22), 2.5e-4),  # high-pressure sodium: orange, 819 nm lines
}
LIGHT_NAMES = tuple(LIGHT_SOURCES)


# ---------------------------------------------------------------------------------------------
# Scene


@dataclass(frozen=True)
class TunnelSpec:
    """The tunnel shell: x in [0, length], y in [-width/2, width/2], floor at z = 0.

    shape "box": rectangular corridor, ceiling at z = height. shape "arch": mine roadway with
    vertical walls up to wall_height and a circular-segment arch roof whose crown is at z = height
    (rise = height - wall_height; semicircular when the rise is width/2, segmental when less).
    Surface albedos are linear RGB reflectances; texture_contrast scales the rock texture.
    """

    length: float = 40.0
    width: float = 5.0
    height: float = 3.0
    shape: str = "box"
    wall_height: float | None = None
    wall_rgb: tuple[float, float, float] = (0.62, 0.60, 0.56)
    floor_rgb: tuple[float, float, float] = (0.42, 0.38, 0.33)
    roof_rgb: tuple[float, float, float] = (0.58, 0.58, 0.56)
    end_rgb: tuple[float, float, float] = (0.50, 0.47, 0.42)
    texture_contrast: float = 1.0

    @property
    def springing(self) -> float:
        """Height where the walls end (the ceiling for a box)."""
        if self.shape == "box" or self.wall_height is None:
            return self.height
        return self.wall_height

    @property
    def rise(self) -> float:
        return self.height - self.springing

    @property
    def arch_radius(self) -> float:
        """Radius of the arch's circle (inf for a box)."""
        if self.rise <= 0.0:
            return math.inf
        half = self.width / 2.0
        return (half * half + self.rise * self.rise) / (2.0 * self.rise)

    @property
    def arch_centre_z(self) -> float:
        return self.height - self.arch_radius

    @property
    def lo(self) -> np.ndarray:
        return np.array([0.0, -self.width / 2.0, 0.0])

    @property
    def hi(self) -> np.ndarray:
        return np.array([self.length, self.width / 2.0, self.height])

    def roof_z(self, y: float) -> float:
        """Height of the roof above lateral position y."""
        if self.rise <= 0.0:
            return self.height
        r = self.arch_radius
        return self.arch_centre_z + math.sqrt(max(r * r - y * y, 0.0))

    def contains(self, p: np.ndarray, margin: float = 0.0) -> bool:
        """True if point p (3,) is inside the shell shrunk by margin."""
        p = np.asarray(p, dtype=float)
        if not (np.all(p >= self.lo + margin) and np.all(p <= self.hi - margin)):
            return False
        if self.rise > 0.0 and p[2] > self.springing:
            r = self.arch_radius
            return bool(math.hypot(p[1], p[2] - self.arch_centre_z) <= r - margin)
        return True

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TunnelSpec:
        w = "tunnel"
        keys = {
            "length",
            "width",
            "height",
            "shape",
            "wall_height",
            "wall_rgb",
            "floor_rgb",
            "roof_rgb",
            "end_rgb",
            "texture_contrast",
        }
        _check_keys(d, keys, w)
        shape = _choice(d, "shape", cls.shape, w, ("box", "arch"))
        width = _num(d, "width", cls.width, w, lo=0.5)
        height = _num(d, "height", cls.height, w, lo=0.5)
        wall_height = None
        if shape == "arch":
            wall_height = _num(d, "wall_height", max(height - width / 2.0, 0.5), w, lo=0.5, hi=height)
            if height - wall_height > width / 2.0 + 1e-9:
                raise ScenarioError(
                    f"tunnel: arch rise {height - wall_height:.3f} m (height - wall_height) exceeds half the"
                    f" width {width / 2.0:.3f} m; a semicircle is the highest arch"
                )
        elif "wall_height" in d:
            raise ScenarioError("tunnel.wall_height applies to shape: arch only")
        rgb = {k: _vec(d, k, getattr(cls, k), w, 3, lo=0.0, hi=1.0) for k in ("wall_rgb", "floor_rgb")}
        rgb.update({k: _vec(d, k, getattr(cls, k), w, 3, lo=0.0, hi=1.0) for k in ("roof_rgb", "end_rgb")})
        return cls(
            length=_num(d, "length", cls.length, w, lo=1.0),
            width=width,
            height=height,
            shape=shape,
            wall_height=wall_height,
            texture_contrast=_num(d, "texture_contrast", cls.texture_contrast, w, lo=0.0, hi=3.0),
            **rgb,
        )


# ---------------------------------------------------------------------------------------------
# Motion


@dataclass(frozen=True)
class TurnSpec:
    """The robot stops, turns on the spot by yaw_deg (positive: to the left), holds, turns back.

    Timeline: it slows down over ramp_s before at_s (cosine speed profile, so nothing jumps),
    stands still while it turns out over turn_s (cosine yaw profile), holds for hold_s, turns back
    over turn_s, then speeds up again over ramp_s. With yaw_deg about 90 the camera faces a wall.
    """

    at_s: float
    yaw_deg: float = 90.0
    turn_s: float = 2.0
    hold_s: float = 2.0
    ramp_s: float = 1.0

    @property
    def stopped_s(self) -> float:
        return 2.0 * self.turn_s + self.hold_s

    @property
    def end_s(self) -> float:
        """Time the robot is back at full speed."""
        return self.at_s + self.stopped_s + self.ramp_s

    def lost_time(self, t: float) -> float:
        """Drive time lost to this turn up to time t (the integral of 1 - speed factor)."""
        r = self.ramp_s
        u = t - (self.at_s - r)
        if u <= 0.0:
            return 0.0
        if u < r:
            return u / 2.0 - r / (2.0 * math.pi) * math.sin(math.pi * u / r)
        lost = r / 2.0
        u -= r
        if u < self.stopped_s:
            return lost + u
        lost += self.stopped_s
        u -= self.stopped_s
        if u < r:
            return lost + u / 2.0 + r / (2.0 * math.pi) * math.sin(math.pi * u / r)
        return lost + r / 2.0

    def yaw_at(self, t: float) -> float:
        """Yaw (rad) added to the heading at time t."""
        u = t - self.at_s
        if u <= 0.0 or u >= self.stopped_s:
            return 0.0
        y = math.radians(self.yaw_deg)
        if u < self.turn_s:
            return y * (1.0 - math.cos(math.pi * u / self.turn_s)) / 2.0
        u -= self.turn_s
        if u < self.hold_s:
            return y
        u -= self.hold_s
        return y * (1.0 + math.cos(math.pi * u / self.turn_s)) / 2.0

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str) -> TurnSpec:
        _check_keys(d, {"at_s", "yaw_deg", "turn_s", "hold_s", "ramp_s"}, where)
        if "at_s" not in d:
            raise ScenarioError(f"{where}.at_s is required")
        return cls(
            at_s=_num(d, "at_s", 0.0, where, lo=0.0),
            yaw_deg=_num(d, "yaw_deg", cls.yaw_deg, where, lo=-180.0, hi=180.0),
            turn_s=_num(d, "turn_s", cls.turn_s, where, lo=0.1),
            hold_s=_num(d, "hold_s", cls.hold_s, where, lo=0.0),
            ramp_s=_num(d, "ramp_s", cls.ramp_s, where, lo=0.1),
        )


@dataclass(frozen=True)
class RobotTrajectory:
    """Robot drives along +x on the floor, weaving gently: heading yaw(t) = atan(tan(A) cos(wt)).

    The lateral offset y(t) = start_y + (speed tan(A) / w) sin(wt) is the matching path, so the
    heading is always tangent to the path (a unicycle could drive it). On a rough floor the body
    also rolls and pitches (bump_deg amplitude, two incommensurate sines with bump_period_s) while
    it drives; it stands still, level, at its start for dwell_s first. ``turns`` stop it for a turn
    on the spot and back (:class:`TurnSpec`); the path is driven in "drive time", which pauses
    while it stands, so without turns nothing changes.
    """

    start_x: float = 1.0
    start_y: float = 0.0
    speed: float = 0.5
    yaw_amplitude_deg: float = 4.0
    yaw_period_s: float = 8.0
    dwell_s: float = 0.0
    bump_deg: float = 0.0
    bump_period_s: float = 1.3
    turns: tuple[TurnSpec, ...] = ()

    def drive_time(self, t: float) -> float:
        """Time spent driving the path by time t (negative while dwelling at the start)."""
        tau = t - self.dwell_s
        for turn in self.turns:
            tau -= turn.lost_time(t)
        return tau

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """(x, y, yaw) of base_link in map at time t (s); standing at the start for dwell_s first."""
        turn_yaw = sum(turn.yaw_at(t) for turn in self.turns) if self.turns else 0.0
        t = max(0.0, self.drive_time(t)) if self.turns else max(0.0, t - self.dwell_s)
        amp = math.radians(self.yaw_amplitude_deg)
        w = 2.0 * math.pi / self.yaw_period_s
        x = self.start_x + self.speed * t
        y = self.start_y + self.speed * math.tan(amp) / w * math.sin(w * t)
        yaw = math.atan(math.tan(amp) * math.cos(w * t))
        if self.turns:
            yaw = math.atan2(math.sin(yaw + turn_yaw), math.cos(yaw + turn_yaw))
        return x, y, yaw

    def attitude_at(self, t: float) -> tuple[float, float]:
        """(roll, pitch) in rad of base_link at time t: floor bumps while driving, level while standing.

        While the robot stands for a turn the attitude holds where it stopped (drive time pauses).
        """
        t = self.drive_time(t) if self.turns else t - self.dwell_s
        if t <= 0.0 or self.bump_deg == 0.0 or self.speed == 0.0:
            return 0.0, 0.0
        a = math.radians(self.bump_deg)
        w = 2.0 * math.pi / self.bump_period_s
        ramp = min(1.0, t / self.bump_period_s)  # no step at the end of the dwell
        roll = a * ramp * (0.6 * math.sin(w * t) + 0.4 * math.sin(2.718 * w * t + 1.0))
        pitch = a * ramp * (0.6 * math.sin(1.414 * w * t + 2.0) + 0.4 * math.sin(3.14 * w * t))
        return roll, pitch

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RobotTrajectory:
        w = "robot"
        keys = {
            "start_x",
            "start_y",
            "speed",
            "yaw_amplitude_deg",
            "yaw_period_s",
            "dwell_s",
            "bump_deg",
            "bump_period_s",
            "turns",
        }
        _check_keys(d, keys, w)
        dwell = _num(d, "dwell_s", cls.dwell_s, w, lo=0.0)
        turns = tuple(TurnSpec.from_dict(x, f"{w}.turns[{i}]") for i, x in enumerate(_list(d, "turns", w)))
        prev_end = dwell
        for i, turn in enumerate(turns):
            if turn.at_s - turn.ramp_s < prev_end - 1e-9:
                raise ScenarioError(
                    f"{w}.turns[{i}]: its slow-down starts at {turn.at_s - turn.ramp_s:.2f} s, before"
                    f" {prev_end:.2f} s (the end of the dwell or of the previous turn); turns must be in order"
                )
            prev_end = turn.end_s
        return cls(
            start_x=_num(d, "start_x", cls.start_x, w),
            start_y=_num(d, "start_y", cls.start_y, w),
            speed=_num(d, "speed", cls.speed, w, lo=0.0, hi=5.0),
            yaw_amplitude_deg=_num(d, "yaw_amplitude_deg", cls.yaw_amplitude_deg, w, lo=0.0, hi=45.0),
            yaw_period_s=_num(d, "yaw_period_s", cls.yaw_period_s, w, lo=0.1, lo_open=True),
            dwell_s=dwell,
            bump_deg=_num(d, "bump_deg", cls.bump_deg, w, lo=0.0, hi=10.0),
            bump_period_s=_num(d, "bump_period_s", cls.bump_period_s, w, lo=0.05),
            turns=turns,
        )


TARGET_KINDS = ("person", "equipment")


@dataclass(frozen=True)
class TargetSpec:
    """A person with a ball on the helmet, or a piece of equipment with a ball on a mast on its roof.

    The ball centre is at `height` (m). It moves along x at `speed` between walk_min_x and
    walk_max_x (turning round at either; default 0.5 m from the tunnel ends), swaying sideways.
    A person is a vertical cylinder of body_radius (dark clothing) from the floor to
    height - head_gap, a head of head_radius whose helmet top touches the ball, and with
    `strips` two retroreflective safety bands round the body; walking bobs the ball by
    bob_amplitude at two steps a second. Equipment is a box body_length x 2 body_radius, its roof
    head_gap below the ball, which sits on a thin mast (a ball lying on a long roof would be hidden
    from a low camera by the roof's edge); `strips` puts a reflective band round the box.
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
    kind: str = "person"
    head_radius: float = 0.11
    strips: bool = False
    walk_min_x: float | None = None
    walk_max_x: float | None = None
    bob_amplitude: float = 0.0
    body_length: float = 1.2

    @property
    def body_top(self) -> float:
        return self.height - self.head_gap

    def walk_bounds(self, tunnel: TunnelSpec) -> tuple[float, float]:
        lo = 0.5 if self.walk_min_x is None else self.walk_min_x
        hi = tunnel.length - 0.5 if self.walk_max_x is None else self.walk_max_x
        return lo, hi

    def position_at(self, t: float, tunnel: TunnelSpec) -> np.ndarray:
        """Ball centre (3,) in map at time t (s); x bounces between the walk bounds."""
        lo, hi = self.walk_bounds(tunnel)
        span = hi - lo
        if span <= 0.0:
            x = lo
        else:
            s = (min(max(self.start_x, lo), hi) - lo) + self.speed * t
            s = s % (2.0 * span)
            x = lo + (s if s <= span else 2.0 * span - s)
        y = self.start_y + self.sway_amplitude * math.sin(2.0 * math.pi * t / self.sway_period_s)
        z = self.height
        if self.bob_amplitude > 0.0 and self.speed > 0.0:
            z += self.bob_amplitude * (abs(math.sin(2.0 * math.pi * t)) - 2.0 / math.pi)
        return np.array([x, y, z])

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], index: int, where: str = "targets", need_id: bool = True):
        w = f"{where}[{index}]"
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
            "kind",
            "head_radius",
            "strips",
            "walk_min_x",
            "walk_max_x",
            "bob_amplitude",
            "body_length",
        }
        _check_keys(d, allowed, w)
        for key in ("id", "start_x", "start_y") if need_id else ("start_x", "start_y"):
            if key not in d:
                raise ScenarioError(f"{w}.{key} is required")
        tid = d.get("id", f"worker{index}")
        if isinstance(tid, bool) or not isinstance(tid, (int, str)):
            raise ScenarioError(f"{w}.id must be an int or a string, got {tid!r}")
        kind = _choice(d, "kind", cls.kind, w, TARGET_KINDS)
        height = _num(d, "height", cls.height if kind == "person" else 1.0, w, lo=0.2)
        bounds = [None if d.get(k) is None else _num(d, k, 0.0, w) for k in ("walk_min_x", "walk_max_x")]
        if bounds[0] is not None and bounds[1] is not None and bounds[1] < bounds[0]:
            raise ScenarioError(f"{w}: walk_max_x {bounds[1]} is below walk_min_x {bounds[0]}")
        return cls(
            id=tid,
            start_x=_num(d, "start_x", 0.0, w),
            start_y=_num(d, "start_y", 0.0, w),
            height=height,
            speed=_num(d, "speed", cls.speed, w, lo=0.0, hi=5.0),
            sway_amplitude=_num(
                d, "sway_amplitude", cls.sway_amplitude if kind == "person" else 0.0, w, lo=0.0, hi=1.0
            ),
            sway_period_s=_num(d, "sway_period_s", cls.sway_period_s, w, lo=0.1, lo_open=True),
            body_radius=_num(d, "body_radius", cls.body_radius if kind == "person" else 0.5, w, lo=0.0, hi=1.5),
            head_gap=_num(d, "head_gap", cls.head_gap, w, lo=0.0, hi=height),
            kind=kind,
            head_radius=_num(d, "head_radius", cls.head_radius, w, lo=0.0, hi=0.3),
            strips=_bool(d, "strips", cls.strips, w),
            walk_min_x=bounds[0],
            walk_max_x=bounds[1],
            bob_amplitude=_num(d, "bob_amplitude", cls.bob_amplitude, w, lo=0.0, hi=0.1),
            body_length=_num(d, "body_length", cls.body_length, w, lo=0.1, hi=10.0),
        )


# ---------------------------------------------------------------------------------------------
# Light, camera, noise


@dataclass(frozen=True)
class LightingSpec:
    """Ambient light, the robot's lamp and the depth camera's infrared projector.

    lux: ambient illuminance on every surface (the paper's levels: 1, 50, 250, 1250, 2500, 3750,
    5000); ambient: its source (LIGHT_NAMES), which sets its colour and its near-infrared.
    lamp_cd: the robot's lamp beside the lens, on-axis intensity (cd), falling to half at
    lamp_half_angle_deg off axis; lamp: its source. projector_w_sr: the D455 projector's radiant
    intensity in its band (W/sr), which lights the infrared image and the retroreflectors in it.
    """

    lux: float = 250.0
    ambient: str = "led"
    lamp_cd: float = 1500.0
    lamp_half_angle_deg: float = 35.0
    lamp: str = "led"
    projector_w_sr: float = 0.2

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], legacy_lux: float | None) -> LightingSpec:
        w = "lighting"
        _check_keys(d, {"lux", "ambient", "lamp_cd", "lamp_half_angle_deg", "lamp", "projector_w_sr"}, w)
        if legacy_lux is not None and "lux" in d:
            raise ScenarioError("give the ambient light level once: lighting.lux (noise.lux is the old name)")
        lux = legacy_lux if legacy_lux is not None else _num(d, "lux", cls.lux, w, lo=0.0, hi=1.2e5)
        return cls(
            lux=lux,
            ambient=_choice(d, "ambient", cls.ambient, w, LIGHT_NAMES),
            lamp_cd=_num(d, "lamp_cd", cls.lamp_cd, w, lo=0.0, hi=1.0e6),
            lamp_half_angle_deg=_num(d, "lamp_half_angle_deg", cls.lamp_half_angle_deg, w, lo=5.0, hi=89.0),
            lamp=_choice(d, "lamp", cls.lamp, w, LIGHT_NAMES),
            projector_w_sr=_num(d, "projector_w_sr", cls.projector_w_sr, w, lo=0.0, hi=10.0),
        )


@dataclass(frozen=True)
class SensorSpec:
    """The D455 colour sensor and its auto exposure, and the infrared imager.

    Colour: a global-shutter Bayer sensor; a scene luminance L (nits) exposed for t seconds at
    gain 1 fills saturation_nit_s / (L t) of the full well (full_well_e electrons, read_noise_e
    of read noise). Auto exposure sets exposure time (up to max_exposure_s, default the frame
    period) and then analogue gain (up to max_gain) so that the mean linear level is ae_target;
    grey-world white balance; 10-bit ADC; sRGB gamma. infra_full_well_e and infra_gain set the
    infrared imager (a diffuse white surface 0.5 m in front of the projector reads infra_gain).
    """

    saturation_nit_s: float = 4.0
    full_well_e: float = 9000.0
    read_noise_e: float = 2.5
    max_gain: float = 16.0
    max_exposure_s: float | None = None
    min_exposure_s: float = 2.0e-5
    ae_target: float = 0.18
    awb: bool = True
    infra_full_well_e: float = 12000.0
    infra_read_noise_e: float = 3.0
    infra_gain: float = 1.6

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SensorSpec:
        w = "sensor"
        keys = {
            "saturation_nit_s",
            "full_well_e",
            "read_noise_e",
            "max_gain",
            "max_exposure_s",
            "min_exposure_s",
            "ae_target",
            "awb",
            "infra_full_well_e",
            "infra_read_noise_e",
            "infra_gain",
        }
        _check_keys(d, keys, w)
        max_exp = d.get("max_exposure_s")
        return cls(
            saturation_nit_s=_num(d, "saturation_nit_s", cls.saturation_nit_s, w, lo=1e-3, hi=1e4),
            full_well_e=_num(d, "full_well_e", cls.full_well_e, w, lo=100.0, hi=1e6),
            read_noise_e=_num(d, "read_noise_e", cls.read_noise_e, w, lo=0.0, hi=100.0),
            max_gain=_num(d, "max_gain", cls.max_gain, w, lo=1.0, hi=256.0),
            max_exposure_s=None if max_exp is None else _num(d, "max_exposure_s", 0.0, w, lo=1e-5, hi=1.0),
            min_exposure_s=_num(d, "min_exposure_s", cls.min_exposure_s, w, lo=1e-7, hi=0.1),
            ae_target=_num(d, "ae_target", cls.ae_target, w, lo=0.01, hi=0.9),
            awb=_bool(d, "awb", cls.awb, w),
            infra_full_well_e=_num(d, "infra_full_well_e", cls.infra_full_well_e, w, lo=100.0, hi=1e6),
            infra_read_noise_e=_num(d, "infra_read_noise_e", cls.infra_read_noise_e, w, lo=0.0, hi=100.0),
            infra_gain=_num(d, "infra_gain", cls.infra_gain, w, lo=0.01, hi=100.0),
        )


@dataclass(frozen=True)
class NoiseSpec:
    """Stereo depth physics.

    sigma_d_px: sub-pixel disparity noise (px), so depth sigma is z^2 sigma_d / (f B);
    disparity_corr_px: the noise is correlated over the stereo matching window (Gaussian of
    this sigma, renormalised so each pixel keeps sigma_d exactly; 0 = white);
    disparity_subpixel: disparity quantisation steps per pixel (D4xx: 32; 0 = none);
    stereo_window_px: matching window width; saturated infrared (retroreflectors) leaves no
    depth where the whole window is saturated;
    flying_pixel_prob: chance that a pixel whose window straddles a depth edge reads a mixed depth;
    shadows: the left-camera occlusion shadow (background hidden from the right imager) reads 0;
    depth_dropout: fraction of random pixels with no depth reading;
    disparity_offset_px: calibration error, a constant disparity offset, which biases depth by
    -z^2 offset / (f B) (the D455's 2 % absolute accuracy at 4 m allows 0.2 px at 848x480).
    """

    sigma_d_px: float = 0.08
    disparity_corr_px: float = 1.0
    disparity_subpixel: int = 32
    stereo_window_px: int = 7
    flying_pixel_prob: float = 0.5
    shadows: bool = True
    depth_dropout: float = 0.002
    disparity_offset_px: float = 0.0

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> NoiseSpec:
        w = "noise"
        keys = {
            "sigma_d_px",
            "disparity_corr_px",
            "disparity_subpixel",
            "stereo_window_px",
            "flying_pixel_prob",
            "shadows",
            "depth_dropout",
            "disparity_offset_px",
            "lux",
        }
        _check_keys(d, keys, w)
        return cls(
            sigma_d_px=_num(d, "sigma_d_px", cls.sigma_d_px, w, lo=0.0, hi=10.0),
            disparity_corr_px=_num(d, "disparity_corr_px", cls.disparity_corr_px, w, lo=0.0, hi=10.0),
            disparity_subpixel=_int(d, "disparity_subpixel", cls.disparity_subpixel, w, lo=0, hi=1024),
            stereo_window_px=_int(d, "stereo_window_px", cls.stereo_window_px, w, lo=1, hi=31),
            flying_pixel_prob=_num(d, "flying_pixel_prob", cls.flying_pixel_prob, w, lo=0.0, hi=1.0),
            shadows=_bool(d, "shadows", cls.shadows, w),
            depth_dropout=_num(d, "depth_dropout", cls.depth_dropout, w, lo=0.0, hi=1.0),
            disparity_offset_px=_num(d, "disparity_offset_px", cls.disparity_offset_px, w, lo=-2.0, hi=2.0),
        )


@dataclass(frozen=True)
class MaterialSpec:
    """Retroreflectors: coefficient of retroreflection (cd/(lx m^2)) of the balls and safety strips."""

    ball_retro: float = 150.0
    ball_albedo: float = 0.7
    strip_retro: float = 250.0

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MaterialSpec:
        w = "materials"
        _check_keys(d, {"ball_retro", "ball_albedo", "strip_retro"}, w)
        return cls(
            ball_retro=_num(d, "ball_retro", cls.ball_retro, w, lo=0.0, hi=5000.0),
            ball_albedo=_num(d, "ball_albedo", cls.ball_albedo, w, lo=0.0, hi=1.0),
            strip_retro=_num(d, "strip_retro", cls.strip_retro, w, lo=0.0, hi=5000.0),
        )


# ---------------------------------------------------------------------------------------------
# Distractors


@dataclass(frozen=True)
class LampSpec:
    """Light fixtures every spacing_m from offset_m along the tunnel.

    mount "roof" (on the centre line), "walls" (alternating sides, just below the springing) or
    "both"; shape "bulkhead" (a glowing dome of radius) or "tube" (a tube of length along x).
    luminance_nits: their surface luminance; light: their spectrum (colour; LED has little infrared).
    """

    spacing_m: float = 8.0
    offset_m: float = 3.0
    mount: str = "roof"
    shape: str = "bulkhead"
    radius: float = 0.08
    length: float = 1.2
    luminance_nits: float = 20000.0
    light: str = "led"

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LampSpec:
        w = "distractors.lamps"
        keys = {"spacing_m", "offset_m", "mount", "shape", "radius", "length", "luminance_nits", "light"}
        _check_keys(d, keys, w)
        return cls(
            spacing_m=_num(d, "spacing_m", cls.spacing_m, w, lo=0.5),
            offset_m=_num(d, "offset_m", cls.offset_m, w, lo=0.0),
            mount=_choice(d, "mount", cls.mount, w, ("roof", "walls", "both")),
            shape=_choice(d, "shape", cls.shape, w, ("bulkhead", "tube")),
            radius=_num(d, "radius", cls.radius, w, lo=0.01, hi=0.5),
            length=_num(d, "length", cls.length, w, lo=0.1, hi=5.0),
            luminance_nits=_num(d, "luminance_nits", cls.luminance_nits, w, lo=0.0, hi=1e7),
            light=_choice(d, "light", cls.light, w, LIGHT_NAMES),
        )


@dataclass(frozen=True)
class PipeSpec:
    """A straight pipe or cable along the tunnel at lateral y and height z (axis), radius r.

    rgb: albedo; specular: strength of the mirror-like highlight (0 = matt) and shininess its
    sharpness (Blinn-Phong exponent); x0, x1: extent along x (default the whole tunnel).
    """

    y: float
    z: float
    radius: float = 0.1
    rgb: tuple[float, float, float] = (0.45, 0.45, 0.47)
    specular: float = 0.5
    shininess: float = 300.0
    x0: float | None = None
    x1: float | None = None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str, cable: bool) -> PipeSpec:
        _check_keys(d, {"y", "z", "radius", "rgb", "specular", "shininess", "x0", "x1"}, where)
        for key in ("y", "z"):
            if key not in d:
                raise ScenarioError(f"{where}.{key} is required")
        radius0, rgb0, spec0 = (0.012, (0.06, 0.06, 0.06), 0.25) if cable else (cls.radius, cls.rgb, cls.specular)
        return cls(
            y=_num(d, "y", 0.0, where),
            z=_num(d, "z", 0.0, where),
            radius=_num(d, "radius", radius0, where, lo=0.002, hi=0.5),
            rgb=_vec(d, "rgb", rgb0, where, 3, lo=0.0, hi=1.0),
            specular=_num(d, "specular", spec0, where, lo=0.0, hi=1.0),
            shininess=_num(d, "shininess", cls.shininess, where, lo=1.0, hi=1e5),
            x0=None if d.get("x0") is None else _num(d, "x0", 0.0, where),
            x1=None if d.get("x1") is None else _num(d, "x1", 0.0, where),
        )


@dataclass(frozen=True)
class WetSpec:
    """count puddles on the floor (ellipses size_m[0]..size_m[1] across, placed from the seed).

    They are darker, mirror the lamps (Fresnel reflectance of water) and give no depth with
    probability depth_loss (the projector's dots glance off).
    """

    count: int = 0
    size_m: tuple[float, float] = (0.4, 1.5)
    depth_loss: float = 0.6

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> WetSpec:
        w = "distractors.wet_patches"
        _check_keys(d, {"count", "size_m", "depth_loss"}, w)
        size = _vec(d, "size_m", cls.size_m, w, 2, lo=0.05, hi=10.0)
        if size[1] < size[0]:
            raise ScenarioError(f"{w}.size_m must be [min, max], got {list(size)}")
        return cls(
            count=_int(d, "count", cls.count, w, lo=0, hi=500),
            size_m=size,
            depth_loss=_num(d, "depth_loss", cls.depth_loss, w, lo=0.0, hi=1.0),
        )


@dataclass(frozen=True)
class DustSpec:
    """Airborne dust: haze of extinction_per_m (1/m), and `particles` motes per frame within
    0.3..max_range_m of the lens, lit by the robot's lamp (small bright speckles)."""

    extinction_per_m: float = 0.0
    particles: int = 0
    max_range_m: float = 3.0
    particle_radius_m: float = 0.0015

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DustSpec:
        w = "distractors.dust"
        _check_keys(d, {"extinction_per_m", "particles", "max_range_m", "particle_radius_m"}, w)
        return cls(
            extinction_per_m=_num(d, "extinction_per_m", cls.extinction_per_m, w, lo=0.0, hi=2.0),
            particles=_int(d, "particles", cls.particles, w, lo=0, hi=20000),
            max_range_m=_num(d, "max_range_m", cls.max_range_m, w, lo=0.4, hi=20.0),
            particle_radius_m=_num(d, "particle_radius_m", cls.particle_radius_m, w, lo=1e-4, hi=0.02),
        )


@dataclass(frozen=True)
class DistractorSpec:
    """Things a bright-blob detector takes for nodes; all off by default."""

    lamps: LampSpec | None = None
    workers: tuple[TargetSpec, ...] = ()
    wet_patches: WetSpec = field(default_factory=WetSpec)
    pipes: tuple[PipeSpec, ...] = ()
    cables: tuple[PipeSpec, ...] = ()
    dust: DustSpec = field(default_factory=DustSpec)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DistractorSpec:
        w = "distractors"
        _check_keys(d, {"lamps", "workers", "wet_patches", "pipes", "cables", "dust"}, w)
        lamps = d.get("lamps")
        workers = tuple(
            TargetSpec.from_dict(x, i, "distractors.workers", need_id=False)
            for i, x in enumerate(_list(d, "workers", w))
        )
        return cls(
            lamps=None if lamps is None or lamps is False else LampSpec.from_dict(lamps),
            workers=workers,
            wet_patches=WetSpec.from_dict(_section(d, "wet_patches")),
            pipes=tuple(
                PipeSpec.from_dict(p, f"{w}.pipes[{i}]", cable=False) for i, p in enumerate(_list(d, "pipes", w))
            ),
            cables=tuple(
                PipeSpec.from_dict(p, f"{w}.cables[{i}]", cable=True) for i, p in enumerate(_list(d, "cables", w))
            ),
            dust=DustSpec.from_dict(_section(d, "dust")),
        )


# ---------------------------------------------------------------------------------------------
# What the robot records besides the camera: wheel odometry and the camera's IMU (core/sim/odometry).


@dataclass(frozen=True)
class OdometrySpec:
    """Planar wheel odometry (nav_msgs/Odometry on /odom and odom->base_link on /tf) at rate_hz.

    Its errors are what real ones are: the travelled distance off by scale_error (a fraction; the
    sign is drawn from the seed, the magnitude is this), a constant yaw-rate bias of
    yaw_rate_bias_deg_s (sign from the seed; a gyro-aided odometry drifts standing still too),
    white speed noise of speed_noise (a fraction of the speed) and yaw-rate noise of
    yaw_rate_noise_deg_s per sample. Its reported covariance propagates exactly those (so it is
    honest): ``covariance_scale`` multiplies it, 1 for an honest report.
    """

    rate_hz: float = 50.0
    scale_error: float = 0.03
    yaw_rate_bias_deg_s: float = 0.5
    speed_noise: float = 0.02
    yaw_rate_noise_deg_s: float = 0.3
    covariance_scale: float = 1.0

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> OdometrySpec:
        w = "odometry"
        keys = {"rate_hz", "scale_error", "yaw_rate_bias_deg_s", "speed_noise", "yaw_rate_noise_deg_s"}
        _check_keys(d, {*keys, "covariance_scale"}, w)
        return cls(
            rate_hz=_num(d, "rate_hz", cls.rate_hz, w, lo=1.0, hi=1000.0),
            scale_error=_num(d, "scale_error", cls.scale_error, w, lo=0.0, hi=0.5),
            yaw_rate_bias_deg_s=_num(d, "yaw_rate_bias_deg_s", cls.yaw_rate_bias_deg_s, w, lo=0.0, hi=20.0),
            speed_noise=_num(d, "speed_noise", cls.speed_noise, w, lo=0.0, hi=1.0),
            yaw_rate_noise_deg_s=_num(d, "yaw_rate_noise_deg_s", cls.yaw_rate_noise_deg_s, w, lo=0.0, hi=50.0),
            covariance_scale=_num(d, "covariance_scale", cls.covariance_scale, w, lo=0.0, lo_open=True, hi=1e4),
        )


@dataclass(frozen=True)
class ImuSpec:
    """The camera's IMU (BMI055 in a D455) as realsense-ros publishes it united (sensor_msgs/Imu).

    rate_hz samples of angular velocity and specific force in camera_imu_optical_frame, each axis
    with a constant bias drawn from the seed (normal, std gyro_bias_deg_s and accel_bias) and white
    noise of gyro_noise_deg_s and accel_noise per sample. No orientation (covariance[0] = -1).
    """

    rate_hz: float = 200.0
    gyro_bias_deg_s: float = 0.2
    gyro_noise_deg_s: float = 0.15
    accel_bias: float = 0.05
    accel_noise: float = 0.02

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ImuSpec:
        w = "imu"
        _check_keys(d, {"rate_hz", "gyro_bias_deg_s", "gyro_noise_deg_s", "accel_bias", "accel_noise"}, w)
        return cls(
            rate_hz=_num(d, "rate_hz", cls.rate_hz, w, lo=1.0, hi=2000.0),
            gyro_bias_deg_s=_num(d, "gyro_bias_deg_s", cls.gyro_bias_deg_s, w, lo=0.0, hi=10.0),
            gyro_noise_deg_s=_num(d, "gyro_noise_deg_s", cls.gyro_noise_deg_s, w, lo=0.0, hi=10.0),
            accel_bias=_num(d, "accel_bias", cls.accel_bias, w, lo=0.0, hi=2.0),
            accel_noise=_num(d, "accel_noise", cls.accel_noise, w, lo=0.0, hi=2.0),
        )


def _optional(d: Mapping[str, Any], key: str, parse):
    """A section that is off when absent, null or false, on with defaults for true or {}."""
    value = d.get(key)
    if value is None or value is False:
        return None
    return parse({} if value is True else value)


# ---------------------------------------------------------------------------------------------


_TOP_KEYS = {
    "name",
    "seed",
    "rate_hz",
    "duration_s",
    "width",
    "height",
    "hfov_deg",
    "distortion",
    "infra",
    "anchor_map",
    "tunnel",
    "ball_radius",
    "robot",
    "camera_in_base",
    "targets",
    "lighting",
    "sensor",
    "noise",
    "materials",
    "distractors",
    "odometry",
    "imu",
    "held_out",
}

BALL_RADIUS_RANGE = (0.02, 0.05)


@dataclass(frozen=True)
class Scenario:
    """Everything the simulator needs except the anchor map (which comes from the caller).

    anchor_map names the params/ file holding the anchor map the scene was laid out for
    (informational: the simulator takes whatever map it is given). odometry and imu: what the
    robot records besides the camera (None: the scenario has none; ``minebl sim-bag`` writes them
    when present). held_out: the scenario is kept out of tuning (benchmarks report it apart).
    """

    name: str = "default"
    seed: int = 0
    rate_hz: float = 30.0
    duration_s: float = 20.0
    width: int = 848
    height: int = 480
    hfov_deg: float = 90.0
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    infra: bool = True
    anchor_map: str = "anchors.yaml"
    tunnel: TunnelSpec = field(default_factory=TunnelSpec)
    ball_radius: float = 0.035
    robot: RobotTrajectory = field(default_factory=RobotTrajectory)
    camera_in_base: tuple[float, ...] = field(default_factory=_default_camera_in_base)
    targets: tuple[TargetSpec, ...] = ()
    lighting: LightingSpec = field(default_factory=LightingSpec)
    sensor: SensorSpec = field(default_factory=SensorSpec)
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    materials: MaterialSpec = field(default_factory=MaterialSpec)
    distractors: DistractorSpec = field(default_factory=DistractorSpec)
    odometry: OdometrySpec | None = None
    imu: ImuSpec | None = None
    held_out: bool = False

    @property
    def num_frames(self) -> int:
        return max(1, int(round(self.duration_s * self.rate_hz)))

    @property
    def max_exposure_s(self) -> float:
        cap = self.sensor.max_exposure_s
        return 0.95 / self.rate_hz if cap is None else min(cap, 1.0 / self.rate_hz)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Scenario:
        """Build and validate; raises ScenarioError naming the bad key or value."""
        _check_keys(d, _TOP_KEYS, "")
        name = d.get("name", cls.name)
        if not isinstance(name, str) or not name:
            raise ScenarioError(f"name must be a non-empty string, got {name!r}")
        anchor_map = d.get("anchor_map", cls.anchor_map)
        if not isinstance(anchor_map, str) or not anchor_map:
            raise ScenarioError(f"anchor_map must be a file name, got {anchor_map!r}")
        cam = d.get("camera_in_base", None)
        if cam is None:
            cam_t = _default_camera_in_base()
        else:
            if isinstance(cam, (str, bytes, Mapping)) or not hasattr(cam, "__len__") or len(cam) != 7:
                raise ScenarioError(f"camera_in_base must be 7 numbers [x, y, z, qx, qy, qz, qw], got {cam!r}")
            vals = [_check_num(v, f"camera_in_base[{i}]") for i, v in enumerate(cam)]
            if math.sqrt(sum(v * v for v in vals[3:])) < 1e-9:
                raise ScenarioError(f"camera_in_base quaternion has zero norm: {vals[3:]}")
            cam_t = tuple(vals)
        targets = tuple(TargetSpec.from_dict(t, i) for i, t in enumerate(_list(d, "targets", "")))
        ids = [t.id for t in targets]
        if len(set(ids)) != len(ids):
            raise ScenarioError(f"targets: duplicate id(s) in {ids}")
        noise_d = _section(d, "noise")
        legacy_lux = None
        if isinstance(noise_d, Mapping) and "lux" in noise_d:
            legacy_lux = _num(noise_d, "lux", 0.0, "noise", lo=0.0, hi=1.2e5)
        sc = cls(
            name=name,
            seed=_int(d, "seed", cls.seed, "", lo=0),
            rate_hz=_num(d, "rate_hz", cls.rate_hz, "", lo=0.0, lo_open=True, hi=1000.0),
            duration_s=_num(d, "duration_s", cls.duration_s, "", lo=0.0, lo_open=True),
            width=_int(d, "width", cls.width, "", lo=16, hi=8192),
            height=_int(d, "height", cls.height, "", lo=16, hi=8192),
            hfov_deg=_num(d, "hfov_deg", cls.hfov_deg, "", lo=10.0, hi=150.0),
            distortion=_vec(d, "distortion", cls.distortion, "", 5, lo=-2.0, hi=2.0),
            infra=_bool(d, "infra", cls.infra, ""),
            anchor_map=anchor_map,
            tunnel=TunnelSpec.from_dict(_section(d, "tunnel")),
            ball_radius=_num(d, "ball_radius", cls.ball_radius, "", lo=BALL_RADIUS_RANGE[0], hi=BALL_RADIUS_RANGE[1]),
            robot=RobotTrajectory.from_dict(_section(d, "robot")),
            camera_in_base=cam_t,
            targets=targets,
            lighting=LightingSpec.from_dict(_section(d, "lighting"), legacy_lux),
            sensor=SensorSpec.from_dict(_section(d, "sensor")),
            noise=NoiseSpec.from_dict(noise_d),
            materials=MaterialSpec.from_dict(_section(d, "materials")),
            distractors=DistractorSpec.from_dict(_section(d, "distractors")),
            odometry=_optional(d, "odometry", OdometrySpec.from_dict),
            imu=_optional(d, "imu", ImuSpec.from_dict),
            held_out=_bool(d, "held_out", cls.held_out, ""),
        )
        sc._check_geometry()
        return sc

    def _check_geometry(self) -> None:
        """The robot's camera, every target and every pipe must stay inside the tunnel."""
        tun = self.tunnel
        cam_xyz = np.array(self.camera_in_base[:3])
        times = [0.0, self.duration_s]
        times += [tn.at_s + tn.turn_s + 0.5 * tn.hold_s for tn in self.robot.turns if tn.at_s < self.duration_s]
        for t in times:
            x, y, yaw = self.robot.pose_at(t)
            cam = np.array([x, y, 0.0]) + yaw_to_rotation(yaw) @ cam_xyz
            if not tun.contains(cam, 0.05) or cam[2] >= tun.springing:
                raise ScenarioError(
                    f"robot: camera at t={t:.2f}s is at {np.round(cam, 3).tolist()}, outside the tunnel"
                    f" (length {tun.length}, width {tun.width}, height {tun.height});"
                    " check robot.start_x/speed"
                )
        amp = self.robot.speed * math.tan(math.radians(self.robot.yaw_amplitude_deg))
        amp /= 2.0 * math.pi / self.robot.yaw_period_s
        if abs(self.robot.start_y) + amp > tun.width / 2.0 - 0.1:
            raise ScenarioError(f"robot: weaving reaches |y| = {abs(self.robot.start_y) + amp:.2f} m, off the floor")
        for where, group in (("targets", self.targets), ("distractors.workers", self.distractors.workers)):
            for i, tg in enumerate(group):
                lo, hi = tg.walk_bounds(tun)
                if not (0.0 <= lo <= tun.length and 0.0 <= hi <= tun.length):
                    raise ScenarioError(f"{where}[{i}]: walk bounds [{lo}, {hi}] leave [0, {tun.length}]")
                if not 0.0 <= tg.start_x <= tun.length:
                    raise ScenarioError(f"{where}[{i}].start_x = {tg.start_x} is outside [0, {tun.length}]")
                half = tg.body_radius if tg.kind == "person" else tg.body_radius
                if abs(tg.start_y) + tg.sway_amplitude + half > tun.width / 2.0:
                    raise ScenarioError(f"{where}[{i}].start_y = {tg.start_y} puts the {tg.kind} into a wall")
                top = np.array([0.5 * (lo + hi), tg.start_y, tg.height + self.ball_radius + tg.bob_amplitude])
                if not tun.contains(top) or not tun.contains(top + [0.0, np.sign(tg.start_y) * tg.sway_amplitude, 0]):
                    raise ScenarioError(f"{where}[{i}].height = {tg.height} puts the ball through the roof")
        for where, group in (
            ("distractors.pipes", self.distractors.pipes),
            ("distractors.cables", self.distractors.cables),
        ):
            for i, p in enumerate(group):
                if not tun.contains(np.array([tun.length / 2.0, p.y, p.z]), p.radius):
                    raise ScenarioError(
                        f"{where}[{i}] at y={p.y}, z={p.z} (radius {p.radius}) is not inside the tunnel"
                    )
