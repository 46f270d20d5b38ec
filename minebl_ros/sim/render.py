"""Vectorised ray-casting renderer of a mine tunnel seen by a D455 on a moving robot.

Per frame: rotate the precomputed per-pixel rays (lens distortion already removed) into the map,
cast them at the tunnel shell (box corridor or arched roadway) and z-buffer the solids in it
(lamps, pipes, cables, people with heads and safety strips, equipment) inside each one's
projected box. Shade in physical units: luminance (nits) from ambient light and the robot's
lamp, emitters, retroreflection, specular highlights and wet-floor mirror images, plus the
infrared radiance lit by the projector. Colour is shaded straight into the sensor's RGGB
mosaic (each pixel in the one colour it measures). Composite the retroreflective balls
(anti-aliased, far to near), add dust, then run the sensors: stereo depth physics
(noise.stereo_depth_mm), motion blur over the exposure, the colour sensor with auto exposure
and white balance, the infrared imager. Ground truth comes from the same geometry. All
randomness of frame k comes from ``np.random.default_rng([seed, k, stream])``, so any frame
renders independently and the same seed gives identical arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np

from minebl_ros.core.camera_model import (
    CameraIntrinsics,
    distortion_jacobian,
    normalized_to_pixels,
    pixel_rays,
)
from minebl_ros.core.errors import MineblError
from minebl_ros.core.transforms import Transform, yaw_to_rotation
from minebl_ros.sim import geometry as geo
from minebl_ros.sim.geometry import (
    MAT_BALL,
    MAT_CLOTH,
    MAT_EQUIPMENT,
    MAT_FLOOR,
    MAT_HELMET,
    MAT_LAMP,
    MAT_PIPE0,
    MAT_SKIN,
    MAT_STRIP,
    AxialCylinder,
    Box,
    PixelGrid,
    Solid,
    Sphere,
    VerticalCylinder,
    ellipse_of_sphere,
)
from minebl_ros.sim.noise import (
    D455_MAX_DEPTH_M,
    D455_MIN_DEPTH_M,
    DepthDiagnostics,
    DepthNoiseModel,
    Exposure,
    auto_exposure_mosaic,
    color_sensor_raw,
    infra_sensor,
    motion_blur_mosaic,
    stereo_depth_mm,
)
from minebl_ros.sim.scenario import LIGHT_SOURCES, Scenario, TargetSpec


class SimulatorError(MineblError, ValueError):
    """Bad simulator input: anchor ids/positions or a frame index."""


EDGE_SOFTNESS_PX = 1.0  # width of the ball's anti-aliased edge ramp
TEXEL_M = 0.02  # procedural texture resolution (m per texel); the 512x512 tile repeats every 10.24 m
TEXTURE_SIZE = 512
WET_CELL_M = 0.05  # resolution of the floor's wetness map
MAT_WET = 13
BALL_OBJ0 = 40000  # G-buffer object ids of the balls: BALL_OBJ0 + index (anchors, then targets)
WATER_F0 = 0.02  # Fresnel reflectance of water at normal incidence
SPECKLE_SIGMA_PX = 0.7  # optics blur of sub-pixel dust motes
DUST_ALBEDO = 0.6
MAST_RADIUS_M = 0.012  # the pole that holds a ball above a machine's roof
SMALL_BALL_BOX_PX = 12  # balls whose screen box is at most this wide are drawn in one batch
DUST_BACKSCATTER_SR = 0.05  # dust phase function towards the lamp beside the lens (1/sr)
LUMA = np.array([0.2126, 0.7152, 0.0722])
BAND_PIXELS = 40_000  # per-pixel stages run in row bands of about this many pixels (L2-cache sized)

# Streams of frame randomness: default_rng([seed, k, stream]).
_RNG_DEPTH, _RNG_COLOR, _RNG_INFRA, _RNG_DUST, _RNG_WET = range(1, 6)


@dataclass(frozen=True)
class SceneVariation:
    """What a scene family varies beyond a :class:`Scenario`'s keys (opt-in: None renders as before).

    depth_noise: another depth noise domain or kernel (:class:`DepthNoiseModel`); core_fraction:
    each ball's saturated core, a disc of this fraction of its image radius, reads no depth (the
    infrared overexposed there), for balls nearer than ``core_max_range_m``; lamp_depth: False
    makes the lamps read no depth (an emitter that floods the matcher).
    """

    depth_noise: DepthNoiseModel | None = None
    core_fraction: float = 0.0
    core_max_range_m: float = 0.0
    lamp_depth: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.core_fraction) and 0.0 <= self.core_fraction <= 1.0):
            raise SimulatorError(f"core_fraction must be in [0, 1], got {self.core_fraction}")
        if not (math.isfinite(self.core_max_range_m) and self.core_max_range_m >= 0.0):
            raise SimulatorError(f"core_max_range_m must be >= 0, got {self.core_max_range_m}")


class NodeTruth(NamedTuple):
    """Ground truth of one ball in view whose centre ray is not occluded.

    u, v: projection of the ball centre (px, through the lens distortion); radius_px: equal-area
    radius of its image ellipse; range_m: distance camera-to-centre; position_cam: centre in the
    optical frame (3,); visible_fraction: share of the ball's image pixels not hidden by
    something nearer (a ball half behind a person still counts as visible by its centre ray).
    """

    kind: str  # "anchor" or "target"
    id: int | str
    u: float
    v: float
    radius_px: float
    range_m: float
    position_cam: np.ndarray
    visible_fraction: float = 1.0


class TargetTruth(NamedTuple):
    """True ball position (3,) in map of one target."""

    id: int | str
    position: np.ndarray


class DistractorTruth(NamedTuple):
    """A distractor in view: kind ("lamp", "strip", "lamp_reflection", "dust"), mean pixel, pixel count,
    and the ellipse of the same second moments as its pixels: semi-axes (px) and the major axis's
    angle from +u (rad), so that a long strip or tube lamp is not taken for a disc.

    For "dust" u, v and the ellipse are NaN and pixels is the number of motes in front of the scene.
    """

    kind: str
    u: float
    v: float
    pixels: int
    major: float = float("nan")
    minor: float = float("nan")
    angle: float = float("nan")


@dataclass(frozen=True)
class SimFrame:
    """One rendered frame: RGB and aligned depth (uint16 mm, 0 = no reading) plus ground truth.

    infra_image: the left infrared imager (H, W) uint8 aligned to colour, or None when the
    scenario has ``infra: false`` (also readable as ``frame.infra``). exposure: the colour auto
    exposure (time, gain, white balance). distractors: lamps, strips, lamp reflections and dust
    motes in view. depth_masks: which pixels the depth model shadowed, mixed or lost to saturation.
    """

    index: int
    stamp: float
    color: np.ndarray
    depth_mm: np.ndarray
    base_in_map: Transform
    camera_in_map: Transform
    targets: tuple[TargetTruth, ...]
    visible: tuple[NodeTruth, ...]
    infra_image: np.ndarray | None = None
    exposure: Exposure | None = None
    distractors: tuple[DistractorTruth, ...] = ()
    depth_masks: DepthDiagnostics | None = None

    @property
    def infra(self) -> np.ndarray | None:
        return self.infra_image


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


def projector_pattern(seed: int, shape: tuple[int, int], pitch_px: float) -> np.ndarray:
    """The projector's pseudo-random dots as seen by the left imager: float32, mean 1 (0.35 floor)."""
    rng = np.random.default_rng([seed, 0xD075])
    h, w = shape
    n = int(h * w / (pitch_px * pitch_px))
    img = np.zeros(shape, np.float32)
    img.reshape(-1)[rng.integers(0, h * w, n)] = 1.0
    img = cv2.GaussianBlur(img, (0, 0), 0.6)
    img /= max(float(img.mean()), 1e-9)
    return (np.float32(0.35) + np.float32(0.65) * img).astype(np.float32)


def _tint(light: str) -> np.ndarray:
    """Camera-raw RGB of a light source normalised to unit luminance."""
    rgb = np.array(LIGHT_SOURCES[light][0], dtype=np.float64)
    return (rgb / (rgb @ LUMA)).astype(np.float32)


def _lut(values: np.ndarray) -> np.ndarray:
    lut = np.zeros((256, 1), dtype=np.float32)
    lut[: len(values), 0] = values
    return lut


@dataclass
class _GBuffer:
    """Per-pixel nearest surface: optical depth, material, object id, texture coords, |n . d|."""

    depth: np.ndarray
    mat: np.ndarray
    obj: np.ndarray
    tex_u: np.ndarray
    tex_v: np.ndarray
    ndotd: np.ndarray
    boxes: dict = field(default_factory=dict)  # solid obj id -> pixel boxes where it is frontmost somewhere
    inv_z2: np.ndarray | None = None

    def write(self, box, t, mat, obj, tu, tv, nd) -> bool:
        sub = self.depth[box]
        nearer = t < sub
        if not nearer.any():
            return False
        np.copyto(sub, t, where=nearer)
        np.copyto(self.mat[box], mat, where=nearer, casting="unsafe")
        np.copyto(self.obj[box], np.uint16(obj), where=nearer)
        np.copyto(self.tex_u[box], tu, where=nearer)
        np.copyto(self.tex_v[box], tv, where=nearer)
        np.copyto(self.ndotd[box], nd, where=nearer)
        return True


class TunnelSimulator:
    """Render frames of `scenario` with anchors `anchor_ids` at `anchor_positions` (N, 3) in map."""

    def __init__(
        self,
        scenario: Scenario,
        anchor_ids: Sequence[int | str],
        anchor_positions: np.ndarray,
        variation: SceneVariation | None = None,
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
        self.variation = variation
        self.anchor_ids = ids
        self.anchor_positions = pos
        sc = scenario
        h, w = sc.height, sc.width
        self._intr = CameraIntrinsics.d455(w, h, sc.hfov_deg, sc.distortion)
        self.camera_in_base = Transform.from_xyzquat(sc.camera_in_base)

        rays = pixel_rays(self._intr).astype(np.float32)
        self._rx = np.ascontiguousarray(rays[..., 0])
        self._ry = np.ascontiguousarray(rays[..., 1])
        self._dn = np.sqrt(self._rx**2 + self._ry**2 + 1.0).astype(np.float32)  # |ray| (unit-z rays)
        self._grid = PixelGrid(self._rx, self._ry)
        light = sc.lighting
        theta = np.arccos(1.0 / self._dn)
        half_angle = math.radians(light.lamp_half_angle_deg)
        self._beam = np.exp(-math.log(2.0) * (theta / half_angle) ** 2).astype(np.float32)
        dn3 = self._dn**3
        # Illuminance on a surface at optical depth z with |n.d| = nd: k * nd / z^2 (lux, W/m^2).
        self._k_lamp = (light.lamp_cd * self._beam / dn3).astype(np.float32)
        self._k_proj = (light.projector_w_sr / dn3).astype(np.float32)
        self._texture = make_texture(sc.seed)
        self._dots = projector_pattern(sc.seed, (h, w), 3.0 * w / 848.0)

        # Colour is rendered straight into the sensor's RGGB mosaic: each pixel only in the colour
        # it measures (0 R, 1 G, 2 B), lit by the sources' tints (camera raw, unit luminance).
        ch = np.ones((h, w), np.uint8)
        ch[0::2, 0::2] = 0
        ch[1::2, 1::2] = 2
        self._ch = ch
        self._amb_tint = _tint(light.ambient)
        self._lamp_tint = _tint(light.lamp)
        self._amb_m = self._amb_tint[ch]
        self._lamp_m = self._lamp_tint[ch]
        self._lamp_m_pi = (self._lamp_m / np.float32(math.pi)).astype(np.float32)
        self._amb_m_lux = (self._amb_m * np.float32(light.lux / math.pi)).astype(np.float32)
        lamps = sc.distractors.lamps
        self._emit = None if lamps is None else _tint(lamps.light) * np.float32(lamps.luminance_nits)
        self._emit_ir = 0.0 if lamps is None else lamps.luminance_nits * LIGHT_SOURCES[lamps.light][1]

        self._ir_amb = light.lux * LIGHT_SOURCES[light.ambient][1]
        self._ir_lamp = LIGHT_SOURCES[light.lamp][1]
        # Infrared level per W/m^2/sr: a white diffuse surface 1 m in front reads sensor.infra_gain,
        # turned down (the D455's auto exposure) when ambient infrared alone would fill the well.
        white_1m = light.projector_w_sr / math.pi
        gain = sc.sensor.infra_gain / max(white_1m, 1e-12)
        amb_white = gain * (self._ir_amb + light.lamp_cd * self._ir_lamp) / math.pi
        self._ir_gain = np.float32(gain * min(1.0, 0.5 / max(amb_white, 1e-12)))
        self._build_materials()
        self._static = self._build_static()
        self._wet_map = self._build_wet_map()
        rows = max(8, (BAND_PIXELS // w) & ~1)  # even, so the Bayer phase is the same in every band
        self._bands = [slice(r0, min(r0 + rows, h)) for r0 in range(0, h, rows)]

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
        roll, pitch = self.scenario.robot.attitude_at(t)
        return Transform(yaw_to_rotation(yaw, pitch, roll), np.array([x, y, 0.0]))

    def target_positions(self, t: float) -> list[TargetTruth]:
        return [TargetTruth(tg.id, tg.position_at(t, self.scenario.tunnel)) for tg in self.scenario.targets]

    # ------------------------------------------------------------------------------------------
    # Scene set-up

    def _build_materials(self) -> None:
        sc = self.scenario
        tun = sc.tunnel
        pipes = (*sc.distractors.pipes, *sc.distractors.cables)
        n = MAT_PIPE0 + len(pipes)
        rgb = np.zeros((n, 3), np.float32)
        contrast = np.zeros(n, np.float32)
        rgb[0:2] = tun.end_rgb
        rgb[2:4] = tun.wall_rgb
        rgb[MAT_FLOOR] = tun.floor_rgb
        rgb[5] = tun.roof_rgb
        contrast[:6] = tun.texture_contrast
        rgb[MAT_CLOTH], contrast[MAT_CLOTH] = (0.10, 0.11, 0.14), 0.3
        rgb[MAT_SKIN], contrast[MAT_SKIN] = (0.45, 0.33, 0.27), 0.1
        rgb[MAT_HELMET], contrast[MAT_HELMET] = (0.85, 0.70, 0.10), 0.05
        rgb[MAT_STRIP], contrast[MAT_STRIP] = (0.70, 0.80, 0.20), 0.05
        rgb[MAT_EQUIPMENT], contrast[MAT_EQUIPMENT] = (0.65, 0.50, 0.08), 0.4
        rgb[MAT_LAMP], contrast[MAT_LAMP] = (0.80, 0.80, 0.80), 0.0
        rgb[MAT_WET], contrast[MAT_WET] = 0.45 * np.array(tun.floor_rgb), 0.5 * tun.texture_contrast
        for i, p in enumerate(pipes):
            rgb[MAT_PIPE0 + i], contrast[MAT_PIPE0 + i] = p.rgb, 0.2
        ir = rgb.mean(axis=1)  # near-infrared albedo ~ visible grey level ...
        ir[MAT_CLOTH] = 0.3  # ... except dyed fabric, brighter in the infrared
        key = np.zeros(256, np.float32)  # albedo keyed by material * 4 + Bayer channel
        for c in range(3):
            key[np.arange(n) * 4 + c] = rgb[:, c]
        self._lut_alb = key.reshape(256, 1)
        self._lut_contrast = _lut(contrast)
        self._lut_ir = _lut(ir / np.float32(math.pi))
        off = np.random.default_rng([sc.seed, 0x0FF5]).uniform(0.0, TEXEL_M * TEXTURE_SIZE, (n, 2))
        self._lut_off_u = _lut((off[:, 0] / TEXEL_M).astype(np.float32))
        self._lut_off_v = _lut((off[:, 1] / TEXEL_M).astype(np.float32))
        self._pipe_specs = pipes

    def _build_static(self) -> list[Solid]:
        """Lamps, pipes and cables: fixed for the whole run."""
        sc = self.scenario
        tun = sc.tunnel
        solids: list[Solid] = []
        lamps = sc.distractors.lamps
        if lamps is not None:
            xs = np.arange(lamps.offset_m, tun.length - 0.2, lamps.spacing_m)
            for i, x in enumerate(xs):
                spots = []
                if lamps.mount in ("roof", "both"):
                    spots.append((0.0, tun.roof_z(0.0)))
                if lamps.mount in ("walls", "both"):
                    side = 1.0 if i % 2 == 0 else -1.0
                    spots.append((side * tun.width / 2.0, tun.springing - 0.3))
                for y, z in spots:
                    if lamps.shape == "bulkhead":  # a dome: a sphere centred on the rock surface
                        solids.append(Sphere(np.array([x, y, z]), lamps.radius, MAT_LAMP, kind="lamp"))
                        continue
                    inset = lamps.radius + 0.03  # a tube just off the roof or the wall
                    yy = y - math.copysign(inset, y) if y != 0.0 else 0.0
                    zz = z - inset if y == 0.0 else z
                    x0, x1 = x - lamps.length / 2, x + lamps.length / 2
                    solids.append(AxialCylinder(yy, zz, lamps.radius, x0, x1, MAT_LAMP, kind="lamp"))
        for i, p in enumerate(self._pipe_specs):
            x0 = 0.0 if p.x0 is None else p.x0
            x1 = tun.length if p.x1 is None else p.x1
            kind = "pipe" if i < len(sc.distractors.pipes) else "cable"
            solids.append(AxialCylinder(p.y, p.z, p.radius, x0, x1, MAT_PIPE0 + i, kind=kind))
        for j, s in enumerate(solids):
            s.obj = 1 + j
        return solids

    def _build_wet_map(self) -> np.ndarray | None:
        """Floor wetness (rows along y, columns along x) from the scenario seed, or None."""
        sc = self.scenario
        wet = sc.distractors.wet_patches
        if wet.count == 0:
            return None
        tun = sc.tunnel
        rng = np.random.default_rng([sc.seed, 0x3E7])
        cols, rows = int(math.ceil(tun.length / WET_CELL_M)), int(math.ceil(tun.width / WET_CELL_M))
        img = np.zeros((rows, cols), np.uint8)
        for _ in range(wet.count):
            cx = rng.uniform(0.0, tun.length) / WET_CELL_M
            cy = rng.uniform(0.0, tun.width) / WET_CELL_M
            a = rng.uniform(*wet.size_m) / 2.0 / WET_CELL_M
            b = a * rng.uniform(0.3, 0.8)
            ang = rng.uniform(0.0, 180.0)
            cv2.ellipse(img, (int(cx), int(cy)), (max(1, int(a)), max(1, int(b))), ang, 0, 360, 255, -1)
        rough = cv2.GaussianBlur(rng.standard_normal(img.shape).astype(np.float32), (0, 0), 2.0)
        img = ((img > 0) & (rough > -0.15)).astype(np.float32)
        return cv2.GaussianBlur(img, (0, 0), 0.7)

    def _dynamic(self, t: float, targets: list[TargetTruth]) -> list[Solid]:
        """People (body, head) and equipment at time t, with ids after the static solids."""
        sc = self.scenario
        out: list[Solid] = []
        specs = list(zip(sc.targets, (tt.position for tt in targets), strict=True))
        specs += [(w, w.position_at(t, sc.tunnel)) for w in sc.distractors.workers]
        for spec, ball in specs:
            out.extend(self._body_of(spec, ball))
        for j, s in enumerate(out):
            s.obj = 1 + len(self._static) + j
        return out

    def _body_of(self, spec: TargetSpec, ball: np.ndarray) -> list[Solid]:
        rb = self.scenario.ball_radius
        if spec.kind == "equipment":  # a box, the ball on a mast head_gap above its roof
            top = ball[2] - spec.head_gap
            out: list[Solid] = []
            if top > 0.0:
                lo = np.array([ball[0] - spec.body_length / 2, ball[1] - spec.body_radius, 0.0])
                hi = np.array([ball[0] + spec.body_length / 2, ball[1] + spec.body_radius, top])
                bands = ((0.55 * top, 0.55 * top + 0.08),) if spec.strips else ()
                out.append(Box(lo, hi, MAT_EQUIPMENT, bands=bands, kind="equipment"))
            if ball[2] - rb > top:
                out.append(
                    VerticalCylinder(
                        ball[0], ball[1], MAST_RADIUS_M, max(top, 0.0), ball[2] - rb, MAT_CLOTH, kind="mast"
                    )
                )
            return out
        solids: list[Solid] = []
        top = ball[2] - spec.head_gap
        if spec.body_radius > 0.0 and top > 0.0:
            bands = ((0.50 * top, 0.50 * top + 0.05), (0.82 * top, 0.82 * top + 0.05)) if spec.strips else ()
            solids.append(VerticalCylinder(ball[0], ball[1], spec.body_radius, 0.0, top, MAT_CLOTH, bands=bands))
        if spec.head_radius > 0.0:
            c = np.array([ball[0], ball[1], ball[2] - rb - spec.head_radius])
            solids.append(Sphere(c, spec.head_radius, MAT_SKIN, kind="head", helmet_mat=MAT_HELMET))
        return solids

    # ------------------------------------------------------------------------------------------
    def frame(self, k: int, projector: bool = True) -> SimFrame:
        """Render frame k (0 <= k < num_frames); deterministic in (scenario.seed, k).

        projector False renders the infrared image of an emitter-off frame (the D455's
        ``emitter_on_off`` mode alternates them): no dots, no projector light returned by the
        retroreflectors, only ambient, lamps and the robot's lamp. Depth is still modelled as
        with the projector on.
        """
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < self.num_frames:
            raise SimulatorError(f"frame index must be an int in [0, {self.num_frames}), got {k!r}")
        k = int(k)
        sc = self.scenario
        seed = sc.seed
        t = k / sc.rate_hz
        base = self.base_pose(t)
        cam = base @ self.camera_in_base
        cam_inv = cam.inverse()
        targets = self.target_positions(t)

        kinds = ["anchor"] * len(self.anchor_ids) + ["target"] * len(targets)
        ids = list(self.anchor_ids) + [tt.id for tt in targets]
        centres_map = np.vstack([self.anchor_positions, *(tt.position[None] for tt in targets)]).reshape(-1, 3)
        centres_cam = cam_inv.apply(centres_map) if len(centres_map) else np.zeros((0, 3))

        solids = self._static + self._dynamic(t, targets)
        o = cam.translation
        gb, d = self._cast(o, cam.rotation, solids, cam_inv)
        wet = self._wet(gb)
        if wet is not None:
            gb.mat[wet] = MAT_WET
        raw, ir_a, ir_b = self._shade(gb)
        dist: list[DistractorTruth] = []
        self._sparse(gb, solids, raw, ir_a, ir_b, dist)
        if wet is not None:
            self._wet_reflections(gb, wet, o, d, solids, raw, dist, cam_inv)
        ball_px = self._draw_balls(centres_cam, gb, raw, ir_a, ir_b)
        dust_cov = self._dust(gb, raw, ir_a, ir_b, np.random.default_rng([seed, k, _RNG_DUST]), dist)

        # Depth: saturated infrared (retroreflectors) leaves the matcher no texture.
        saturated = (ir_a + ir_b) >= np.float32(1.0 / self._ir_gain)
        invalid = None
        if wet is not None and sc.distractors.wet_patches.depth_loss > 0:
            idx = np.flatnonzero(wet)
            r_wet = np.random.default_rng([seed, k, _RNG_WET])
            invalid = np.zeros(wet.shape, bool)
            invalid.reshape(-1)[idx[r_wet.random(idx.size) < sc.distractors.wet_patches.depth_loss]] = True
        if dust_cov is not None:
            lost = dust_cov > np.float32(0.25)
            invalid = lost if invalid is None else invalid | lost
        var = self.variation
        if var is not None:
            lost = self._variation_invalid(var, gb, centres_cam)
            if lost is not None:
                invalid = lost if invalid is None else invalid | lost
        depth_mm, masks = stereo_depth_mm(
            gb.depth,
            self._rx,
            self._intr.fx,
            sc.noise,
            np.random.default_rng([seed, k, _RNG_DEPTH]),
            saturated=saturated,
            invalid=invalid,
            model=None if var is None else var.depth_noise,
        )
        infra = None
        if sc.infra:
            if projector:  # its dots modulate what it lights
                ir_a *= self._dots
                ir_a += ir_b
            else:
                ir_a = ir_b
            ir_a *= self._ir_gain
            infra = infra_sensor(ir_a, sc.sensor, np.random.default_rng([seed, k, _RNG_INFRA]))

        exposure = auto_exposure_mosaic(raw, sc.sensor, sc.max_exposure_s)
        raw = self._blur(raw, gb.depth, t, cam, exposure.time_s)
        color = color_sensor_raw(raw, exposure, sc.sensor, np.random.default_rng([seed, k, _RNG_COLOR]))
        visible = self._visible(kinds, ids, centres_map, centres_cam, cam, solids, ball_px)
        return SimFrame(k, t, color, depth_mm, base, cam, tuple(targets), visible, infra, exposure, tuple(dist), masks)

    def _variation_invalid(self, var: SceneVariation, gb: _GBuffer, centres_cam: np.ndarray) -> np.ndarray | None:
        """Pixels a :class:`SceneVariation` leaves without depth: saturated ball cores, lamps."""
        lost = None
        if not var.lamp_depth:
            lost = gb.mat == MAT_LAMP
        if var.core_fraction > 0.0 and len(centres_cam):
            h, w = gb.depth.shape
            rad = self.scenario.ball_radius
            for i in self._in_view(centres_cam):
                c = centres_cam[i]
                dist = float(np.linalg.norm(c))
                if dist > var.core_max_range_m or c[2] <= rad:
                    continue
                u, v = normalized_to_pixels(np.array(c[0] / c[2]), np.array(c[1] / c[2]), self._intr)
                u, v = float(u), float(v)
                rc = var.core_fraction * self._intr.fx * rad / c[2]
                if rc < 0.5:
                    continue
                r0, r1 = max(0, int(v - rc)), min(h, int(math.ceil(v + rc)) + 1)
                c0, c1 = max(0, int(u - rc)), min(w, int(math.ceil(u + rc)) + 1)
                if r0 >= r1 or c0 >= c1:
                    continue
                yy, xx = np.mgrid[r0:r1, c0:c1]
                core = ((xx - u) ** 2 + (yy - v) ** 2 <= rc * rc) & (gb.obj[r0:r1, c0:c1] == BALL_OBJ0 + i)
                if core.any():
                    if lost is None:
                        lost = np.zeros((h, w), bool)
                    lost[r0:r1, c0:c1] |= core
        return lost

    # ------------------------------------------------------------------------------------------
    # Geometry

    def _cast(self, o: np.ndarray, rot: np.ndarray, solids: list[Solid], cam_inv: Transform):
        """G-buffer of the shell and the solids, and the map-frame rays (optical z = 1)."""
        h, w = self._rx.shape
        r = rot.astype(np.float32)
        d = [np.empty((h, w), np.float32) for _ in range(3)]
        gb = _GBuffer(
            *(np.empty((h, w), dt) for dt in (np.float32, np.uint8, np.uint16, np.float32, np.float32, np.float32))
        )
        gb.obj[:] = 0
        out = (gb.depth, gb.mat, gb.tex_u, gb.tex_v, gb.ndotd)
        for sl in self._bands:  # in row bands that stay in the L2 cache: the work is memory-bound
            rx, ry = self._rx[sl], self._ry[sl]
            for i in range(3):
                di = d[i][sl]
                np.multiply(rx, r[i, 0], out=di)
                di += r[i, 1] * ry
                di += r[i, 2]
            for dst, src in zip(
                out, geo.cast_shell(self.scenario.tunnel, o, d[0][sl], d[1][sl], d[2][sl]), strict=True
            ):
                dst[sl] = src
        ri, ti = cam_inv.rotation, cam_inv.translation
        for s in self._cull(solids, ri, ti):
            for piece in s.pieces(o):
                box = self._grid.aabb_box(piece.lo, piece.hi, ri, ti)
                if box is None:
                    continue
                res = piece.trace(o, d[0][box], d[1][box], d[2][box])
                if gb.write(box, res[0], res[1], s.obj, res[2], res[3], res[4]):
                    gb.boxes.setdefault(s.obj, []).append(box)
        return gb, d

    def _cull(self, solids: list[Solid], ri: np.ndarray, ti: np.ndarray) -> list[Solid]:
        """The solids whose bounding sphere can be in front of the camera and inside its field of view."""
        if len(solids) < 8:
            return solids
        lo = np.array([s.lo for s in solids])
        hi = np.array([s.hi for s in solids])
        c = 0.5 * (lo + hi) @ ri.T + ti
        rad = 0.5 * np.linalg.norm(hi - lo, axis=1)
        g = self._grid
        x_lim = max(abs(g.col_lo[0]), abs(g.col_hi[-1]))
        y_lim = max(abs(g.row_lo[0]), abs(g.row_hi[-1]))
        zp = np.maximum(c[:, 2], 0.0)
        slack = rad * np.sqrt(1.0 + max(x_lim, y_lim) ** 2)  # a sphere reaches this far past the frustum
        ok = (c[:, 2] + rad > 0.02) & (np.abs(c[:, 0]) - x_lim * zp <= slack) & (np.abs(c[:, 1]) - y_lim * zp <= slack)
        return [s for s, keep in zip(solids, ok, strict=True) if keep]

    def _wet(self, gb: _GBuffer) -> np.ndarray | None:
        if self._wet_map is None:
            return None
        floor = gb.mat == MAT_FLOOR
        rows = np.flatnonzero(floor.any(axis=1))
        if rows.size == 0:
            return None
        sl = slice(int(rows[0]), int(rows[-1]) + 1)  # the floor's rows only
        half = self.scenario.tunnel.width / 2.0
        mx = gb.tex_u[sl] * np.float32(1.0 / WET_CELL_M)
        my = (gb.tex_v[sl] + np.float32(half)) * np.float32(1.0 / WET_CELL_M)
        val = cv2.remap(self._wet_map, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        wet = np.zeros(floor.shape, bool)
        wet[sl] = floor[sl] & (val > np.float32(0.5))
        return wet if wet.any() else None

    # ------------------------------------------------------------------------------------------
    # Shading: colour as luminance (nits) on the RGGB mosaic; infrared radiance (W/m^2/sr) split
    # into the projector-lit part ir_a, which its dots modulate, and the rest ir_b.

    def _shade(self, gb: _GBuffer) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h, w = gb.depth.shape
        raw, ir_a, ir_b, inv_z2 = (np.empty((h, w), np.float32) for _ in range(4))
        gb.inv_z2 = inv_z2
        f32 = np.float32
        for sl in self._bands:
            mat = gb.mat[sl]
            map_x = gb.tex_u[sl] * f32(1.0 / TEXEL_M)
            map_x += cv2.LUT(mat, self._lut_off_u)
            map_y = gb.tex_v[sl] * f32(1.0 / TEXEL_M)
            map_y += cv2.LUT(mat, self._lut_off_v)
            tex = cv2.remap(self._texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            tex -= f32(1.0)
            tex *= cv2.LUT(mat, self._lut_contrast)
            tex += f32(1.0)
            iz = inv_z2[sl]
            np.multiply(gb.depth[sl], gb.depth[sl], out=iz)
            np.reciprocal(iz, out=iz)
            nd = gb.ndotd[sl]
            e_lamp = self._k_lamp[sl] * nd
            e_lamp *= iz
            key = np.left_shift(mat, 2)
            key += self._ch[sl]
            c = raw[sl]
            np.multiply(e_lamp, self._lamp_m_pi[sl], out=c)
            c += self._amb_m_lux[sl]
            c *= tex
            c *= cv2.LUT(key, self._lut_alb)
            ir_base = cv2.LUT(mat, self._lut_ir)
            ir_base *= tex
            a = ir_a[sl]
            np.multiply(self._k_proj[sl], nd, out=a)
            a *= iz
            a *= ir_base
            b = ir_b[sl]
            np.multiply(e_lamp, f32(self._ir_lamp), out=b)
            b += f32(self._ir_amb)
            b *= ir_base
        return raw, ir_a, ir_b

    def _perp(self, gb: _GBuffer, box, k: np.ndarray) -> np.ndarray:
        """Illuminance perpendicular to the beam (k * |d| / z^2) inside box."""
        return k[box] * self._dn[box] * gb.inv_z2[box]

    def _sparse(self, gb: _GBuffer, solids, raw, ir_a, ir_b, dist: list) -> None:
        """Emitters, retroreflective strips and specular pipes, inside each solid's own boxes."""
        sc = self.scenario
        for s in solids:
            for box in gb.boxes.get(s.obj, ()):
                mine = gb.obj[box] == s.obj
                if s.kind == "lamp":
                    raw[box][mine] += self._emit[self._ch[box][mine]]
                    ir_b[box][mine] += np.float32(self._emit_ir)
                    self._note(dist, "lamp", mine, box)
                elif s.kind in ("body", "equipment"):
                    strip = mine & (gb.mat[box] == MAT_STRIP)
                    if not strip.any():
                        continue
                    cos_i = gb.ndotd[box][strip] / self._dn[box][strip]
                    ra = np.float32(sc.materials.strip_retro) * cos_i  # retroreflection falls with incidence
                    e = self._perp(gb, box, self._k_lamp)[strip] * ra
                    raw[box][strip] += e * self._lamp_m[box][strip]
                    ir_a[box][strip] += self._perp(gb, box, self._k_proj)[strip] * ra
                    ir_b[box][strip] += e * np.float32(self._ir_lamp)
                    self._note(dist, "strip", strip, box)
                elif s.kind in ("pipe", "cable"):
                    spec = self._pipe_specs[s.mat - MAT_PIPE0]
                    if spec.specular <= 0.0:
                        continue
                    cos_i = np.clip(gb.ndotd[box] / self._dn[box], 0.0, 1.0)
                    # Blinn-Phong lobe with the lamp at the lens (half vector = view); only where it
                    # is above 1e-4 of its peak, pow being costly.
                    hl = mine & (cos_i > np.float32(1e-4 ** (1.0 / (spec.shininess + 1.0))))
                    if not hl.any():
                        continue
                    lobe = np.float32(spec.specular * (spec.shininess + 8.0) / (8.0 * math.pi))
                    lobe = lobe * cos_i[hl] ** np.float32(spec.shininess + 1.0)
                    raw[box][hl] += self._perp(gb, box, self._k_lamp)[hl] * lobe * self._lamp_m[box][hl]
                    ir_a[box][hl] += self._perp(gb, box, self._k_proj)[hl] * lobe

    @staticmethod
    def _note(dist: list, kind: str, mask: np.ndarray, box) -> None:
        n = int(np.count_nonzero(mask))
        if n:
            vv, uu = np.nonzero(mask)
            mu, mv = float(uu.mean()), float(vv.mean())
            du, dv = uu - mu, vv - mv
            suu, svv, suv = float(np.dot(du, du)) / n, float(np.dot(dv, dv)) / n, float(np.dot(du, dv)) / n
            # Eigenvalues of the 2x2 covariance; a uniform ellipse of semi-axis a has variance a^2 / 4
            # along it, and each pixel adds its own 1/12.
            half, root = 0.5 * (suu + svv), math.hypot(0.5 * (suu - svv), suv)
            a, b = (2.0 * math.sqrt(max(x, 0.0) + 1.0 / 12.0) for x in (half + root, half - root))
            ang = 0.5 * math.atan2(2.0 * suv, suu - svv)
            dist.append(DistractorTruth(kind, mu + box[1].start, mv + box[0].start, n, a, b, ang))

    def _wet_reflections(self, gb: _GBuffer, wet, o, d, solids, raw, dist: list, cam_inv: Transform) -> None:
        """Puddles mirror the lamps (Fresnel reflectance of water) and, dimly, the ambient-lit roof.

        The floor is a plane mirror: a lamp's reflection is the camera's view of the lamp mirrored
        below the floor (z -> -z), traced only where that mirror image can fall.
        """
        sc = self.scenario
        f32 = np.float32
        dz = d[2]
        env = np.array(sc.tunnel.roof_rgb, np.float32) * self._amb_tint * f32(sc.lighting.lux / math.pi)
        env_m = env[self._ch]
        ri, ti = cam_inv.rotation, cam_inv.translation
        hit_mask = np.zeros(wet.shape, bool)
        for s in solids:
            if s.kind != "lamp":
                continue
            m = _mirrored(s)
            box = self._grid.aabb_box(m.lo, m.hi, ri, ti)
            if box is None:
                continue
            w = wet[box]
            if not w.any():
                continue
            t = m.trace(o, d[0][box], d[1][box], dz[box])[0]
            hit = w & np.isfinite(t)
            if hit.any():
                hit_mask[box] |= hit
        vv, uu = np.nonzero(wet)
        dxw, dyw, dzw = d[0][vv, uu], d[1][vv, uu], dz[vv, uu]
        cos_i = np.abs(dzw) / np.sqrt(dxw * dxw + dyw * dyw + dzw * dzw)
        fres = f32(WATER_F0) + f32(1.0 - WATER_F0) * (1.0 - cos_i) ** 5
        add = fres * env_m[vv, uu]
        lit = hit_mask[vv, uu]
        if lit.any():
            add[lit] += fres[lit] * self._emit[self._ch[vv[lit], uu[lit]]]
            self._note(dist, "lamp_reflection", hit_mask, (slice(0, None), slice(0, None)))
        raw[vv, uu] += add

    # ------------------------------------------------------------------------------------------
    # Balls

    def _in_view(self, centres_cam: np.ndarray) -> np.ndarray:
        """Indices of balls that can touch the image, far to near."""
        if not len(centres_cam):
            return np.zeros(0, int)
        rad = self.scenario.ball_radius
        z = centres_cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = centres_cam[:, 0] / z, centres_cam[:, 1] / z
            m = 1.5 * rad / z + 3.0 * self._grid.pix
        g = self._grid
        ok = (z > rad * 1.02) & (x + m >= g.col_lo[0]) & (x - m <= g.col_hi[-1])
        ok &= (y + m >= g.row_lo[0]) & (y - m <= g.row_hi[-1])
        idx = np.flatnonzero(ok)
        return idx[np.argsort(-z[idx], kind="stable")]

    def _draw_balls(self, centres_cam: np.ndarray, gb: _GBuffer, raw, ir_a, ir_b) -> list[tuple[int, int]]:
        """Composite every ball far to near (nearer balls and solids hide farther ones).

        Small balls whose boxes overlap no other ball's are drawn together in one vectorised pass
        (they are the far ones, so first); the others one by one, far to near.
        Returns per ball (pixels its sphere covers, pixels of it still frontmost at the end).
        """
        out: list[tuple[int, int]] = [(0, 0)] * len(centres_cam)
        radius = self.scenario.ball_radius
        order, boxes = [], []
        for i in self._in_view(centres_cam):
            box = self._grid.sphere_box(centres_cam[i], radius, pad_px=1.0 + EDGE_SOFTNESS_PX)
            if box is not None:
                order.append(int(i))
                boxes.append(box)
        if not order:
            return out
        b = np.array([(bx[0].start, bx[0].stop, bx[1].start, bx[1].stop) for bx in boxes])
        over = (b[:, None, 0] < b[None, :, 1]) & (b[None, :, 0] < b[:, None, 1])
        over &= (b[:, None, 2] < b[None, :, 3]) & (b[None, :, 2] < b[:, None, 3])
        np.fill_diagonal(over, False)
        size = np.maximum(b[:, 1] - b[:, 0], b[:, 3] - b[:, 2])
        batch = (size <= SMALL_BALL_BOX_PX) & ~over.any(axis=1)
        groups = [[k for k in range(len(order)) if batch[k]]] + [[k] for k in range(len(order)) if not batch[k]]
        for g in groups:
            if g:
                totals = self._draw_ball_set(
                    [order[k] for k in g], [boxes[k] for k in g], centres_cam, gb, raw, ir_a, ir_b
                )
                for k, total in zip(g, totals, strict=True):
                    out[order[k]] = (total, 0)
        for k, i in enumerate(order):
            out[i] = (out[i][0], int(np.count_nonzero(gb.obj[boxes[k]] == BALL_OBJ0 + i)))
        return out

    def _draw_ball_set(self, idx: list[int], boxes: list, centres_cam: np.ndarray, gb: _GBuffer, raw, ir_a, ir_b):
        """Composite the retroreflective spheres idx (boxes not overlapping each other) in place.

        Works on (n, S, S) patches gathered round the balls. Returns per ball the number of pixels
        whose ray hits its sphere.
        """
        sc = self.scenario
        intr, radius = self._intr, sc.ball_radius
        h, w = self._rx.shape
        f32 = np.float32
        c = centres_cam[idx].astype(np.float64)
        r0 = np.array([bx[0].start for bx in boxes])
        c0 = np.array([bx[1].start for bx in boxes])
        hh = np.array([bx[0].stop - bx[0].start for bx in boxes])
        ww = np.array([bx[1].stop - bx[1].start for bx in boxes])
        size = int(max(hh.max(), ww.max()))
        ar = np.arange(size)
        valid = (ar[None, :, None] < hh[:, None, None]) & (ar[None, None, :] < ww[:, None, None])
        rows = np.minimum(r0[:, None] + ar[None, :], h - 1)
        cols = np.minimum(c0[:, None] + ar[None, :], w - 1)
        flat = rows[:, :, None] * w + cols[:, None, :]  # (n, S, S) pixel indices

        def take(a: np.ndarray) -> np.ndarray:
            return a.reshape(-1)[flat]

        rx, ry, dn, depth = take(self._rx), take(self._ry), take(self._dn), take(gb.depth)
        dist = np.linalg.norm(c, axis=1)
        cx, cy, cz, dd = (f32(1.0) * v.astype(np.float32)[:, None, None] for v in (c[:, 0], c[:, 1], c[:, 2], dist))
        bb = rx * cx + ry * cy + cz  # ray . centre
        a = dn * dn
        disc = bb * bb - a * (dd * dd - f32(radius * radius))
        hit = (disc >= 0) & valid
        sq = np.sqrt(np.maximum(disc, f32(0.0)))
        s_hit = (bb - sq) / a
        # Coverage from the angle beta between ray and centre (cos beta = b / (|d| |c|)), against the
        # sphere's angular radius alpha, over a pixel's angle.
        cos_beta = np.clip(bb / (dn * dd), -1.0, 1.0)
        beta = np.sqrt(np.maximum(f32(2.0) * (f32(1.0) - cos_beta), f32(0.0)))  # arccos near 1, to 1e-4 rad
        alpha = np.arcsin(radius / dist).astype(np.float32)[:, None, None]
        pix_angle = f32(1.0) / (f32(intr.fx) * dn)
        cov = np.clip((alpha - beta) / (pix_angle * f32(EDGE_SOFTNESS_PX)) + f32(0.5), 0.0, 1.0)
        z_test = np.where(hit, s_hit, cz) < depth
        cov = np.where(z_test & valid, cov, f32(0.0)).astype(np.float32)
        front = hit & z_test
        totals = [int(v) for v in hit.sum(axis=(1, 2))]
        light, mats = sc.lighting, sc.materials
        # Illuminance perpendicular to the beam at each ball, from the lamp and the projector.
        u, v = normalized_to_pixels(c[:, 0] / c[:, 2], c[:, 1] / c[:, 2], intr)
        iu = np.clip(np.rint(u).astype(int), 0, w - 1)
        iv = np.clip(np.rint(v).astype(int), 0, h - 1)
        e_lamp = (self._k_lamp[iv, iu] * self._dn[iv, iu] ** 3 / (dist * dist)).astype(np.float32)[:, None, None]
        e_proj = (light.projector_w_sr / (dist * dist)).astype(np.float32)[:, None, None]
        cos_n = np.clip(sq / (f32(radius) * dn), 0.0, 1.0)  # cos between normal and viewing ray
        eta = f32(0.3) + f32(0.7) * cos_n  # retroreflection falls off with entrance angle
        retro = f32(mats.ball_retro) * e_lamp * eta
        diffuse = f32(mats.ball_albedo / math.pi)
        keep = f32(1.0) - cov
        lamp_lit = retro + diffuse * e_lamp * cos_n
        new_raw = take(raw) * keep + cov * (
            lamp_lit * take(self._lamp_m) + f32(diffuse * light.lux) * take(self._amb_m)
        )
        new_a = take(ir_a) * keep + cov * (f32(mats.ball_retro) * e_proj * eta)
        new_b = take(ir_b) * keep + cov * (retro * f32(self._ir_lamp) + diffuse * f32(self._ir_amb))
        fv = flat[valid]
        raw.reshape(-1)[fv] = new_raw[valid]
        ir_a.reshape(-1)[fv] = new_a[valid]
        ir_b.reshape(-1)[fv] = new_b[valid]
        ff = flat[front]
        gb.depth.reshape(-1)[ff] = s_hit[front]
        gb.obj.reshape(-1)[ff] = (BALL_OBJ0 + np.array(idx))[:, None, None].repeat(size, 1).repeat(size, 2)[front]
        gb.mat.reshape(-1)[ff] = MAT_BALL
        gb.ndotd.reshape(-1)[ff] = (sq / f32(radius))[front]
        return totals

    # ------------------------------------------------------------------------------------------
    # Dust

    def _dust(self, gb: _GBuffer, raw, ir_a, ir_b, rng: np.random.Generator, dist: list) -> np.ndarray | None:
        """Haze (extinction, airlight, lamp backscatter) and lamp-lit motes; returns mote coverage or None."""
        dust = self.scenario.distractors.dust
        light = self.scenario.lighting
        f32 = np.float32
        if dust.extinction_per_m > 0.0:
            air = f32(DUST_ALBEDO * light.lux / math.pi)
            k_back = f32(DUST_ALBEDO * DUST_BACKSCATTER_SR * dust.extinction_per_m * light.lamp_cd)
            for sl in self._bands:
                rng_m = gb.depth[sl] * self._dn[sl]
                trans = cv2.exp(rng_m * f32(-dust.extinction_per_m))
                back = np.maximum(rng_m, f32(0.2))
                np.reciprocal(back, out=back)
                np.subtract(f32(1.0 / 0.2), back, out=back)  # lamp light scattered back from 0.2 m to the surface
                back *= self._beam[sl]
                back *= k_back
                back *= self._lamp_m[sl]
                haze = f32(1.0) - trans
                haze *= air
                haze *= self._amb_m[sl]
                haze += back
                c = raw[sl]
                c *= trans
                c += haze
                ir_b[sl] *= trans
                trans *= trans  # the projector's light goes there and back
                ir_a[sl] *= trans
        if dust.particles == 0:
            return None
        h, w = gb.depth.shape
        n = dust.particles
        u = rng.uniform(-0.5, w - 0.5, n)
        v = rng.uniform(-0.5, h - 0.5, n)
        z0, z1 = 0.3, dust.max_range_m
        z = (z0**3 + rng.random(n) * (z1**3 - z0**3)) ** (1.0 / 3.0)  # uniform in the view volume
        iu = np.clip(np.rint(u).astype(int), 0, w - 1)
        iv = np.clip(np.rint(v).astype(int), 0, h - 1)
        keep = z < gb.depth[iv, iu]
        u, v, z, iu, iv = u[keep], v[keep], z[keep], iu[keep], iv[keep]
        area = np.minimum(math.pi * (self._intr.fx * dust.particle_radius_m / z) ** 2, 12.0)  # px^2 of the mote
        perp = self._dn[iv, iu] / (z * z)
        lum = DUST_ALBEDO / math.pi * self._k_lamp[iv, iu] * perp  # the lamp lights it
        proj = DUST_ALBEDO / math.pi * self._k_proj[iv, iu] * perp
        # Each mote: a Gaussian spot (the optics blur) over the 5 x 5 pixels round it, its flux conserved.
        off = np.arange(-2, 3)
        pu = np.clip(iu[:, None, None] + off[None, None, :], 0, w - 1)
        pv = np.clip(iv[:, None, None] + off[None, :, None], 0, h - 1)
        g = np.exp(-((pu - u[:, None, None]) ** 2 + (pv - v[:, None, None]) ** 2) / (2.0 * SPECKLE_SIGMA_PX**2))
        g /= g.sum(axis=(1, 2), keepdims=True)
        flat = (pv * w + pu).reshape(-1)
        pix, inv = np.unique(flat, return_inverse=True)
        wts = (g * area[:, None, None]).reshape(-1)
        cov = np.minimum(np.bincount(inv, wts), 1.0).astype(np.float32)
        col = np.bincount(inv, wts * np.repeat(lum, 25)).astype(np.float32)
        irr = np.bincount(inv, wts * np.repeat(proj, 25)).astype(np.float32)
        keep_frac = np.float32(1.0) - cov
        rf, af, bf = raw.reshape(-1), ir_a.reshape(-1), ir_b.reshape(-1)
        rf[pix] = rf[pix] * keep_frac + col * self._lamp_m.reshape(-1)[pix]
        af[pix] = af[pix] * keep_frac + irr
        bf[pix] *= keep_frac
        dist.append(DistractorTruth("dust", float("nan"), float("nan"), int(len(z))))
        cover = np.zeros((h, w), np.float32)
        cover.reshape(-1)[pix] = cov
        return cover

    # ------------------------------------------------------------------------------------------
    # Motion blur

    def _blur(self, raw: np.ndarray, depth: np.ndarray, t: float, cam: Transform, exposure_s: float) -> np.ndarray:
        """Blur the Bayer mosaic by the camera's motion over the exposure (centred on the frame time)."""
        half = 0.5 * exposure_s
        later = self.base_pose(t + half) @ self.camera_in_base
        rel = later.inverse() @ cam
        if np.allclose(rel.rotation, np.eye(3), atol=1e-7) and np.allclose(rel.translation, 0.0, atol=1e-7):
            return raw
        s = 4  # the flow is smooth: compute it on a 1/4 grid
        z = depth[::s, ::s].astype(np.float64)
        x, y = self._rx[::s, ::s] * z, self._ry[::s, ::s] * z
        r, tr = rel.rotation, rel.translation
        p = [r[i, 0] * x + r[i, 1] * y + r[i, 2] * z + tr[i] for i in range(3)]
        with np.errstate(divide="ignore", invalid="ignore"):
            fu = self._intr.fx * (p[0] / p[2] - x / z)
            fv = self._intr.fy * (p[1] / p[2] - y / z)
        flow = np.nan_to_num(np.stack([fu, fv], -1).astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        np.clip(flow, -20.0, 20.0, out=flow)
        h, w = depth.shape
        flow = cv2.resize(flow, (w // 2, h // 2), interpolation=cv2.INTER_LINEAR)
        return motion_blur_mosaic(raw, flow, max_samples=5)

    # ------------------------------------------------------------------------------------------
    # Ground truth

    def _visible(self, kinds, ids, centres_map, centres_cam, cam, solids, ball_px) -> tuple[NodeTruth, ...]:
        """Balls whose centre projects into the image at 0.4..10 m depth with an unoccluded centre ray."""
        intr, rad = self._intr, self.scenario.ball_radius
        origin = cam.translation
        out = []
        for i in sorted(int(j) for j in self._in_view(centres_cam)):
            kind, nid, p_map, pc = kinds[i], ids[i], centres_map[i], centres_cam[i]
            z = pc[2]
            if not D455_MIN_DEPTH_M <= z <= D455_MAX_DEPTH_M:
                continue
            u, v = (float(a) for a in normalized_to_pixels(pc[0] / z, pc[1] / z, intr))
            if not (-0.5 <= u < intr.width - 0.5 and -0.5 <= v < intr.height - 0.5):
                continue
            if not self.scenario.tunnel.contains(p_map):
                continue
            if geo.segment_blocked(solids, origin, p_map, rad):
                continue
            if geo.segment_hits_spheres(origin, p_map, rad, centres_map, rad, skip=i):
                continue
            ell = ellipse_of_sphere(pc, rad)
            r_px = float("nan")
            if ell:
                scale = intr.fx * intr.fy
                if intr.has_distortion:
                    jac = distortion_jacobian(pc[0] / z, pc[1] / z, intr.distortion)
                    scale *= abs(float(np.linalg.det(jac)))
                r_px = math.sqrt(ell[1] * scale / math.pi)
            total, seen = ball_px[i]
            frac = min(seen / total, 1.0) if total else 1.0
            out.append(NodeTruth(kind, nid, u, v, r_px, float(np.linalg.norm(pc)), pc.copy(), float(frac)))
        return tuple(out)


def _mirrored(s: Solid) -> Solid:
    """The solid mirrored in the floor plane z = 0."""
    if isinstance(s, Sphere):
        return Sphere(s.centre * np.array([1.0, 1.0, -1.0]), s.radius, s.mat, kind=s.kind)
    if isinstance(s, AxialCylinder):
        return AxialCylinder(s.y, -s.z, s.radius, s.x0, s.x1, s.mat, kind=s.kind)
    raise TypeError(f"cannot mirror {type(s).__name__}")


__all__ = [
    "DistractorTruth",
    "NodeTruth",
    "SimFrame",
    "SimulatorError",
    "TargetTruth",
    "TunnelSimulator",
]
