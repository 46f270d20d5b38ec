"""Vectorised ray-casting renderer of a rectangular mine tunnel seen by a D455 on a moving robot.

Per frame: rotate the precomputed per-pixel rays into the map, intersect them with the tunnel box
(floor, roof, side walls, end walls), then with each person (vertical cylinder) inside its
projected bounding box, shade with ambient light plus the robot's lamp, and finally composite
the retroreflective balls (sphere intersections only inside each ball's projected ellipse box).
Depth is the optical-frame z of the nearest hit plus stereo noise. All randomness of frame k
comes from ``np.random.default_rng([seed, k])``, so any frame renders independently.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from minebl_ros.core.camera_model import CameraIntrinsics, pixel_rays
from minebl_ros.core.sim.noise import (
    D455_MAX_DEPTH_M,
    D455_MIN_DEPTH_M,
    color_noise_sigma,
    noisy_color,
    noisy_depth_mm,
)
from minebl_ros.core.sim.scenario import Scenario, TargetSpec
from minebl_ros.core.transforms import Transform, yaw_to_rotation


class SimulatorError(ValueError):
    """Bad simulator input: anchor ids/positions or a frame index."""


# Look constants (linear radiance, 1.0 = white level). A later issue moves these into the scenario.
AMBIENT_AT_250_LUX = 0.5  # ambient radiance factor at 250 lux; scales as sqrt(lux / 250)
LAMP_POWER = 0.8  # robot lamp: radiance factor albedo * LAMP_POWER * cos / r^2 on the beam axis
RETRO_GAIN = 60.0  # retroreflector return: LAMP-lit ball radiance RETRO_GAIN / r^2 (saturates)
BALL_RGB = np.array([1.0, 0.98, 0.94], dtype=np.float32)
EDGE_SOFTNESS_PX = 1.0  # width of the ball's anti-aliased edge ramp
TEXEL_M = 0.02  # procedural texture resolution (m per texel); the 512x512 tile repeats every 10.24 m
TEXTURE_SIZE = 512

# Surface ids: 2 * axis + (ray direction positive), then people.
FACE_NEAR_END, FACE_FAR_END, FACE_RIGHT_WALL, FACE_LEFT_WALL, FACE_FLOOR, FACE_ROOF, FACE_PERSON = range(7)
_FACE_RGB = np.array(
    [
        [0.50, 0.47, 0.42],  # near end wall (rock face)
        [0.50, 0.47, 0.42],  # far end wall
        [0.62, 0.60, 0.56],  # right wall (shotcrete)
        [0.62, 0.60, 0.56],  # left wall
        [0.42, 0.38, 0.33],  # floor (muddy)
        [0.58, 0.58, 0.56],  # roof
        [0.10, 0.11, 0.14],  # people: dark clothing
    ],
    dtype=np.float32,
)
_FACE_TEX_OFFSET_M = np.array(
    [[0.0, 0.0], [3.1, 1.7], [1.3, 5.9], [7.7, 2.3], [4.4, 8.8], [9.1, 6.2], [2.2, 0.5]], dtype=np.float32
)


def _face_lut(values: np.ndarray) -> np.ndarray:
    """256-entry cv2.LUT table mapping a uint8 surface id to a float32 value."""
    lut = np.zeros((256, 1), dtype=np.float32)
    lut[: len(values), 0] = values
    return lut


_FACE_LUT_RGB = [_face_lut(_FACE_RGB[:, c]) for c in range(3)]
_FACE_LUT_OFF_U = _face_lut(_FACE_TEX_OFFSET_M[:, 0])
_FACE_LUT_OFF_V = _face_lut(_FACE_TEX_OFFSET_M[:, 1])


class NodeTruth(NamedTuple):
    """Ground truth of one ball in view and not occluded.

    u, v: projection of the ball centre (px); radius_px: equal-area radius of its image ellipse;
    range_m: distance camera-to-centre; position_cam: centre in the optical frame (3,).
    """

    kind: str  # "anchor" or "target"
    id: int | str
    u: float
    v: float
    radius_px: float
    range_m: float
    position_cam: np.ndarray


class TargetTruth(NamedTuple):
    """True ball position (3,) in map of one target."""

    id: int | str
    position: np.ndarray


@dataclass(frozen=True)
class SimFrame:
    """One rendered frame: RGB and aligned depth (uint16 mm, 0 = no reading) plus ground truth."""

    index: int
    stamp: float
    color: np.ndarray
    depth_mm: np.ndarray
    base_in_map: Transform
    camera_in_map: Transform
    targets: tuple[TargetTruth, ...]
    visible: tuple[NodeTruth, ...]


def make_texture(seed: int, size: int = TEXTURE_SIZE) -> np.ndarray:
    """Tileable 1/f-noise albedo multiplier (size, size) float32 with mean 1 (rock/shotcrete look)."""
    rng = np.random.default_rng([seed, 0x7E47])
    white = rng.standard_normal((size, size))
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(size), np.fft.fftfreq(size), indexing="ij"))
    f[0, 0] = 1.0
    spec = np.fft.fft2(white) / f**0.9
    spec[0, 0] = 0.0
    tex = np.real(np.fft.ifft2(spec))
    tex = (tex - tex.mean()) / tex.std()
    # Sharpen the look: a few dark cracks where the noise crosses zero in a narrow band.
    cracks = np.exp(-((tex * 6.0) ** 2))
    out = 1.0 + 0.22 * np.tanh(tex) - 0.25 * cracks
    return np.clip(out, 0.3, 1.6).astype(np.float32)


def _ellipse_of_sphere(c: np.ndarray, radius: float) -> tuple[np.ndarray, float] | None:
    """Image ellipse of a sphere at optical centre c, in normalised coords (x/z, y/z).

    Returns ((x0, x1, y0, y1) bounding box, area) or None when the sphere is not fully in front.
    """
    if c[2] <= radius * 1.02:
        return None
    d2 = float(c @ c)
    q = (d2 - radius * radius) * np.eye(3) - np.outer(c, c)
    m_det = q[0, 0] * q[1, 1] - q[0, 1] ** 2
    if m_det <= 0.0:
        return None
    area = math.pi * (-np.linalg.det(q)) / m_det**1.5
    qi = np.linalg.inv(q)
    # Tangent lines x = k satisfy (1, 0, -k) qi (1, 0, -k)^T = 0, likewise for y.
    bx = math.sqrt(max(qi[0, 2] ** 2 - qi[0, 0] * qi[2, 2], 0.0))
    by = math.sqrt(max(qi[1, 2] ** 2 - qi[1, 1] * qi[2, 2], 0.0))
    xs = sorted(((qi[0, 2] - bx) / qi[2, 2], (qi[0, 2] + bx) / qi[2, 2]))
    ys = sorted(((qi[1, 2] - by) / qi[2, 2], (qi[1, 2] + by) / qi[2, 2]))
    return np.array([xs[0], xs[1], ys[0], ys[1]]), float(area)


class TunnelSimulator:
    """Render frames of `scenario` with anchors `anchor_ids` at `anchor_positions` (N, 3) in map."""

    def __init__(
        self,
        scenario: Scenario,
        anchor_ids: Sequence[int | str],
        anchor_positions: np.ndarray,
    ) -> None:
        pos = np.asarray(anchor_positions, dtype=float)
        if pos.size == 0:
            pos = pos.reshape(0, 3)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise SimulatorError(f"anchor_positions must have shape (N, 3), got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise SimulatorError("anchor_positions contain NaN or inf")
        ids = tuple(anchor_ids)
        if len(ids) != len(pos):
            raise SimulatorError(f"got {len(ids)} anchor_ids for {len(pos)} anchor_positions")
        if len(set(ids)) != len(ids):
            raise SimulatorError(f"anchor_ids are not unique: {list(ids)}")
        for aid, p in zip(ids, pos, strict=True):
            if not scenario.tunnel.contains(p, scenario.ball_radius * 0.5):
                raise SimulatorError(f"anchor {aid!r} at {p.tolist()} is not inside the tunnel")

        self.scenario = scenario
        self.anchor_ids = ids
        self.anchor_positions = pos
        self._intr = CameraIntrinsics.d455(scenario.width, scenario.height, scenario.hfov_deg)
        self.camera_in_base = Transform.from_xyzquat(scenario.camera_in_base)

        rays = pixel_rays(self._intr).astype(np.float32)
        self._rx = np.ascontiguousarray(rays[..., 0])
        self._ry = np.ascontiguousarray(rays[..., 1])
        self._dn = np.sqrt(self._rx**2 + self._ry**2 + 1.0).astype(np.float32)  # |ray| (unit-z rays)
        # Lamp beam falls off off-axis as cos^2; the lamp sits at the camera.
        self._lamp = (LAMP_POWER / self._dn**2).astype(np.float32)
        self._texture = make_texture(scenario.seed)

    # ------------------------------------------------------------------------------------------
    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intr

    @property
    def num_frames(self) -> int:
        return self.scenario.num_frames

    def base_pose(self, t: float) -> Transform:
        """base_link in map at time t (s)."""
        x, y, yaw = self.scenario.robot.pose_at(t)
        return Transform(yaw_to_rotation(yaw), np.array([x, y, 0.0]))

    def target_positions(self, t: float) -> list[TargetTruth]:
        return [TargetTruth(tg.id, tg.position_at(t, self.scenario.tunnel)) for tg in self.scenario.targets]

    # ------------------------------------------------------------------------------------------
    def frame(self, k: int) -> SimFrame:
        """Render frame k (0 <= k < num_frames); deterministic in (scenario.seed, k)."""
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < self.num_frames:
            raise SimulatorError(f"frame index must be an int in [0, {self.num_frames}), got {k!r}")
        k = int(k)
        sc = self.scenario
        t = k / sc.rate_hz
        base = self.base_pose(t)
        cam = base @ self.camera_in_base
        targets = self.target_positions(t)
        rng = np.random.default_rng([sc.seed, k])

        kinds = ["anchor"] * len(self.anchor_ids) + ["target"] * len(targets)
        ids = list(self.anchor_ids) + [tt.id for tt in targets]
        centres_map = np.vstack([self.anchor_positions, *(tt.position[None] for tt in targets)])
        centres_cam = cam.inverse().apply(centres_map) if len(centres_map) else np.zeros((0, 3))
        hole_draw = rng.random(len(ids))

        depth, face, tex_u, tex_v, cos_inc = self._cast_scene(cam, targets)
        radiance = self._shade(depth, face, tex_u, tex_v, cos_inc)
        holes = np.zeros(depth.shape, dtype=bool)
        order = np.argsort(-centres_cam[:, 2]) if len(ids) else []
        for i in order:  # far to near, so nearer balls paint over farther ones
            self._draw_ball(centres_cam[i], hole_draw[i] < sc.noise.ball_hole_prob, depth, radiance, holes)

        depth_mm = noisy_depth_mm(
            depth, self._intr.fx, sc.noise.sigma_d_px, rng, dropout=sc.noise.depth_dropout, holes=holes
        )
        color = noisy_color(radiance, color_noise_sigma(sc.noise.color_sigma, sc.noise.lux), rng)
        visible = self._visible(kinds, ids, centres_map, centres_cam, cam, targets)
        return SimFrame(k, t, color, depth_mm, base, cam, tuple(targets), visible)

    # ------------------------------------------------------------------------------------------
    def _cast_scene(
        self, cam: Transform, targets: list[TargetTruth]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of every pixel ray with the tunnel box and the people.

        Returns optical depth z, surface id, texture coords (m) and cos of incidence, all (H, W).
        """
        tun = self.scenario.tunnel
        r = cam.rotation.astype(np.float32)
        o = cam.translation.astype(np.float32)
        rx, ry = self._rx, self._ry
        d = [r[i, 0] * rx + r[i, 1] * ry + r[i, 2] for i in range(3)]  # map-frame ray, optical z = 1
        lo, hi = tun.lo.astype(np.float32), tun.hi.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            ts = [np.where(d[i] > 0, hi[i] - o[i], o[i] - lo[i]) / np.abs(d[i]) for i in range(3)]
        axis = np.where((ts[0] <= ts[1]) & (ts[0] <= ts[2]), 0, np.where(ts[1] <= ts[2], 1, 2)).astype(
            np.uint8
        )
        depth = np.minimum(np.minimum(ts[0], ts[1]), ts[2])
        d_axis = np.where(axis == 0, d[0], np.where(axis == 1, d[1], d[2]))
        face = 2 * axis + (d_axis > 0).view(np.uint8)
        cos_inc = np.abs(d_axis) / self._dn
        hx, hy, hz = (o[i] + depth * d[i] for i in range(3))
        tex_u = np.where(axis == 0, hy, hx)
        tex_v = np.where(axis == 2, hy, hz)
        for tt, spec in zip(targets, self.scenario.targets, strict=True):
            self._cast_person(tt.position, spec, cam, d, o, depth, face, tex_u, tex_v, cos_inc)
        return depth, face, tex_u, tex_v, cos_inc

    def _person_box(self, pos: np.ndarray, spec: TargetSpec, cam: Transform) -> tuple[slice, slice] | None:
        """Image rows/cols that can see the person's cylinder, or None if it is out of view."""
        rp, top = spec.body_radius, spec.body_top
        corners = np.array(
            [[pos[0] + sx * rp, pos[1] + sy * rp, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, top)]
        )
        pc = cam.inverse().apply(corners)
        h, w = self._intr.height, self._intr.width
        if np.all(pc[:, 2] <= 1e-3):
            return None
        if np.any(pc[:, 2] <= 1e-3):
            return slice(0, h), slice(0, w)
        u = self._intr.fx * pc[:, 0] / pc[:, 2] + self._intr.cx
        v = self._intr.fy * pc[:, 1] / pc[:, 2] + self._intr.cy
        u0, u1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, w)
        v0, v1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 2, h)
        if u0 >= u1 or v0 >= v1:
            return None
        return slice(v0, v1), slice(u0, u1)

    def _cast_person(
        self,
        pos: np.ndarray,
        spec: TargetSpec,
        cam: Transform,
        d: list[np.ndarray],
        o: np.ndarray,
        depth: np.ndarray,
        face: np.ndarray,
        tex_u: np.ndarray,
        tex_v: np.ndarray,
        cos_inc: np.ndarray,
    ) -> None:
        """Z-buffer a vertical cylinder (side and top cap) into the scene arrays, in place."""
        rp, top = spec.body_radius, spec.body_top
        if rp <= 0.0 or top <= 0.0:
            return
        ox, oy, oz = float(o[0] - pos[0]), float(o[1] - pos[1]), float(o[2])
        if ox * ox + oy * oy <= rp * rp and 0.0 <= oz <= top:
            return  # camera inside the person: ignore rather than black out the frame
        box = self._person_box(pos, spec, cam)
        if box is None:
            return
        dx, dy, dz = (di[box] for di in d)
        a = dx * dx + dy * dy
        b = ox * dx + oy * dy
        c = ox * ox + oy * oy - rp * rp
        disc = b * b - a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            s = (-b - np.sqrt(disc)) / a
        hz = oz + s * dz
        side = (disc >= 0) & (s > 0) & (hz >= 0.0) & (hz <= top)
        s = np.where(side, s, np.inf)
        if oz > top:  # top cap visible from above
            with np.errstate(divide="ignore", invalid="ignore"):
                s_cap = (top - oz) / dz
            cx_, cy_ = ox + s_cap * dx, oy + s_cap * dy
            cap = (dz < 0) & (cx_ * cx_ + cy_ * cy_ <= rp * rp) & (s_cap < s)
            s = np.where(cap, s_cap, s)
        else:
            cap = np.zeros_like(side)
        sub_depth = depth[box]
        nearer = s < sub_depth
        if not np.any(nearer):
            return
        hx, hy = ox + s * dx, oy + s * dy
        dn = self._dn[box]
        cos_side = np.abs(hx * dx + hy * dy) / (rp * dn)
        cos_cap = np.abs(dz) / dn
        sub_depth[nearer] = s[nearer]
        face[box][nearer] = FACE_PERSON
        tex_u[box][nearer] = (np.arctan2(hy, hx) * rp)[nearer]
        tex_v[box][nearer] = (oz + s * dz)[nearer]
        cos_inc[box][nearer] = np.where(cap, cos_cap, cos_side)[nearer]

    def _shade(
        self, depth: np.ndarray, face: np.ndarray, tex_u: np.ndarray, tex_v: np.ndarray, cos_inc: np.ndarray
    ) -> np.ndarray:
        """Linear radiance (H, W, 3): textured albedo lit by ambient light and the robot's lamp."""
        scale = np.float32(1.0 / TEXEL_M)
        map_x = (tex_u + cv2.LUT(face, _FACE_LUT_OFF_U)) * scale
        map_y = (tex_v + cv2.LUT(face, _FACE_LUT_OFF_V)) * scale
        tex = cv2.remap(self._texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        rng_m = np.maximum(depth * self._dn, np.float32(0.3))
        ambient = AMBIENT_AT_250_LUX * math.sqrt(self.scenario.noise.lux / 250.0)
        light = tex * (np.float32(ambient) + self._lamp * cos_inc / (rng_m * rng_m))
        return cv2.merge([cv2.multiply(cv2.LUT(face, lut), light) for lut in _FACE_LUT_RGB])

    def _draw_ball(
        self, c: np.ndarray, hole: bool, depth: np.ndarray, radiance: np.ndarray, holes: np.ndarray
    ) -> None:
        """Composite one retroreflective sphere at optical centre c into the buffers, in place."""
        intr, rad = self._intr, self.scenario.ball_radius
        ell = _ellipse_of_sphere(c, rad)
        if ell is None:
            return
        (x0, x1, y0, y1), _ = ell
        pad = 1.0 + EDGE_SOFTNESS_PX
        u0 = max(int(np.floor(intr.fx * x0 + intr.cx - pad)), 0)
        u1 = min(int(np.ceil(intr.fx * x1 + intr.cx + pad)) + 1, intr.width)
        v0 = max(int(np.floor(intr.fy * y0 + intr.cy - pad)), 0)
        v1 = min(int(np.ceil(intr.fy * y1 + intr.cy + pad)) + 1, intr.height)
        if u0 >= u1 or v0 >= v1:
            return
        box = (slice(v0, v1), slice(u0, u1))
        rx, ry, dn = self._rx[box], self._ry[box], self._dn[box]
        dist = float(np.linalg.norm(c))
        b = rx * np.float32(c[0]) + ry * np.float32(c[1]) + np.float32(c[2])  # ray . centre
        a = dn * dn
        disc = b * b - a * np.float32(dist * dist - rad * rad)
        hit = disc >= 0
        sq = np.sqrt(np.maximum(disc, 0.0))
        s_hit = (b - sq) / a
        beta = np.arccos(np.clip(b / (dn * np.float32(dist)), -1.0, 1.0))  # angle ray-to-centre
        alpha = math.asin(rad / dist)
        pix_angle = 1.0 / (intr.fx * dn)
        cov = np.clip((alpha - beta) / (pix_angle * EDGE_SOFTNESS_PX) + 0.5, 0.0, 1.0)
        z_test = np.where(hit, s_hit, np.float32(c[2])) < depth[box]
        cov = np.where(z_test, cov, 0.0).astype(np.float32)
        if not np.any(cov > 0):
            return
        ambient = AMBIENT_AT_250_LUX * math.sqrt(self.scenario.noise.lux / 250.0)
        base_level = RETRO_GAIN / (dist * dist) + 0.8 * ambient
        cos_n = sq / (np.float32(rad) * dn)  # cos between surface normal and the viewing ray
        level = np.clip(base_level * (0.65 + 0.35 * cos_n), 0.0, 1.0)
        sub = radiance[box]
        w = cov[..., None]
        sub *= 1.0 - w
        sub += w * (level[..., None] * BALL_RGB)
        front = hit & z_test
        depth[box][front] = s_hit[front]
        if hole:
            holes[box] |= front & (beta < self.scenario.noise.ball_hole_frac * alpha)

    # ------------------------------------------------------------------------------------------
    def _visible(
        self,
        kinds: list[str],
        ids: list[int | str],
        centres_map: np.ndarray,
        centres_cam: np.ndarray,
        cam: Transform,
        targets: list[TargetTruth],
    ) -> tuple[NodeTruth, ...]:
        """Balls whose centre projects into the image at 0.4..10 m depth with an unoccluded centre ray."""
        intr, rad = self._intr, self.scenario.ball_radius
        origin = cam.translation
        out = []
        for kind, nid, p_map, pc in zip(kinds, ids, centres_map, centres_cam, strict=True):
            z = pc[2]
            if not D455_MIN_DEPTH_M <= z <= D455_MAX_DEPTH_M:
                continue
            u = intr.fx * pc[0] / z + intr.cx
            v = intr.fy * pc[1] / z + intr.cy
            if not (-0.5 <= u < intr.width - 0.5 and -0.5 <= v < intr.height - 0.5):
                continue
            if self._segment_blocked(origin, p_map, targets):
                continue
            ell = _ellipse_of_sphere(pc, rad)
            r_px = math.sqrt(ell[1] * intr.fx * intr.fy / math.pi) if ell else float("nan")
            out.append(NodeTruth(kind, nid, float(u), float(v), r_px, float(np.linalg.norm(pc)), pc.copy()))
        return tuple(out)

    def _segment_blocked(self, a: np.ndarray, b: np.ndarray, targets: list[TargetTruth]) -> bool:
        """True if the segment camera a -> ball centre b (shortened by the ball radius) hits a person."""
        if not self.scenario.tunnel.contains(b):
            return True
        seg = b - a
        length = float(np.linalg.norm(seg))
        lam_max = max(0.0, 1.0 - self.scenario.ball_radius / length)
        for tt, spec in zip(targets, self.scenario.targets, strict=True):
            rp, top = spec.body_radius, spec.body_top
            if rp <= 0.0 or top <= 0.0:
                continue
            ox, oy = a[0] - tt.position[0], a[1] - tt.position[1]
            dx, dy, dz = seg
            # Sample the cylinder test at the entry and exit of the infinite cylinder.
            qa, qb, qc = dx * dx + dy * dy, 2.0 * (ox * dx + oy * dy), ox * ox + oy * oy - rp * rp
            if qa < 1e-12:
                inside = qc <= 0.0
                lo_l, hi_l = (0.0, 1.0) if inside else (1.0, 0.0)
            else:
                disc = qb * qb - 4.0 * qa * qc
                if disc < 0.0:
                    continue
                sq = math.sqrt(disc)
                lo_l, hi_l = (-qb - sq) / (2.0 * qa), (-qb + sq) / (2.0 * qa)
            lo_l, hi_l = max(lo_l, 0.0), min(hi_l, lam_max)
            if lo_l > hi_l:
                continue
            # Heights along the segment inside the cylinder span [z(lo), z(hi)]; blocked if it meets [0, top].
            z_lo, z_hi = sorted((a[2] + lo_l * dz, a[2] + hi_l * dz))
            if z_lo <= top and z_hi >= 0.0:
                return True
        return False
