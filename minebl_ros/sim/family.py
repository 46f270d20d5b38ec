"""Scene and sensor families: a seed draws one condition from documented ranges.

A :class:`SceneFamily` holds the ranges; ``family.condition(seed)`` draws a :class:`Condition`
(a validated :class:`Scenario`, an anchor map laid out for it and the :class:`SceneVariation`
the scenario has no keys for) deterministically from the seed. Conditions exist so that no
figure depends on the one configuration the code was tuned against: tune on
:data:`TUNING_SEEDS`, report on :data:`HELD_OUT_SEEDS`.

Ranges (the defaults of :class:`SceneFamily`, from the D4xx datasheets' spread and the roadways
of the papers): disparity noise sigma 0.05-0.15 px, or, in the depth domain, a constant 5-30 mm;
white or spatially correlated noise (Gaussian of sigma 1-6 px or a 1-6 px box); a disparity
offset of up to +-0.1 px; flying pixels at depth edges with probability 0-1; saturated ball
cores (no depth) of 0-70 % of the radius out to 2-10 m; ball radius 3-5 cm mounted 2-15 cm off
the rock; 6, 15 or 30 Hz; robot speed 0-1.5 m/s weaving up to 10 degrees; ambient 5-500 lx;
roof lamps (emissive domes, with or without depth), people with reflective strips, wet floors;
anchor layouts dense (about one per metre) or sparse (one per 1.9 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from minebl_ros.core.errors import MineblError
from minebl_ros.sim.noise import DepthNoiseModel
from minebl_ros.sim.render import SceneVariation, TunnelSimulator
from minebl_ros.sim.scenario import Scenario

TUNING_SEEDS: tuple[int, ...] = tuple(range(0, 12))
"""Seeds that may be looked at while tuning (parameters, defaults, thresholds)."""

HELD_OUT_SEEDS: tuple[int, ...] = tuple(range(9001, 9025))
"""Held-out seeds: reported, never looked at while tuning. Fixed at their first commit: never change
them (or the family's ranges they are drawn from) to make a figure look better."""

LAYOUTS = ("dense", "sparse")
LAYOUT_SPACING_M = {"dense": 0.95, "sparse": 1.9}
RATES_HZ = (6.0, 15.0, 30.0)


class FamilyError(MineblError, ValueError):
    """A family range or a seed the family cannot use."""


def _check_range(name: str, lo: float, hi: float, low: float = -math.inf, high: float = math.inf) -> None:
    if not (math.isfinite(lo) and math.isfinite(hi) and low <= lo <= hi <= high):
        raise FamilyError(f"{name} must be a range [lo, hi] inside [{low}, {high}], got [{lo}, {hi}]")


@dataclass(frozen=True)
class SceneFamily:
    """Ranges a condition is drawn from (uniform unless said); see the module docstring."""

    name: str = "roadway"
    sigma_d_px: tuple[float, float] = (0.05, 0.15)
    depth_domain_prob: float = 0.25
    depth_sigma_m: tuple[float, float] = (0.005, 0.03)
    kernels: tuple[str, ...] = ("white", "gaussian", "block")
    kernel_px: tuple[float, float] = (1.0, 6.0)
    disparity_offset_px: float = 0.1
    flying_pixel_prob: tuple[float, float] = (0.0, 1.0)
    core_prob: float = 0.7
    core_fraction: tuple[float, float] = (0.0, 0.7)
    core_max_range_m: tuple[float, float] = (2.0, 10.0)
    ball_radius_m: tuple[float, float] = (0.03, 0.05)
    gap_m: tuple[float, float] = (0.02, 0.15)
    rates_hz: tuple[float, ...] = RATES_HZ
    speed_mps: tuple[float, float] = (0.0, 1.5)
    yaw_amplitude_deg: tuple[float, float] = (0.0, 10.0)
    lux: tuple[float, float] = (5.0, 500.0)
    lamp_prob: float = 0.5
    lamp_depth_prob: float = 0.5
    strip_prob: float = 0.5
    wet_prob: float = 0.4
    layouts: tuple[str, ...] = LAYOUTS
    duration_s: float = 12.0
    tunnel_length_m: float = 40.0
    width: int = 848
    height: int = 480

    def __post_init__(self) -> None:
        _check_range("sigma_d_px", *self.sigma_d_px, 0.0, 2.0)
        _check_range("depth_sigma_m", *self.depth_sigma_m, 0.0, 1.0)
        _check_range("kernel_px", *self.kernel_px, 0.0, 20.0)
        _check_range("flying_pixel_prob", *self.flying_pixel_prob, 0.0, 1.0)
        _check_range("core_fraction", *self.core_fraction, 0.0, 1.0)
        _check_range("core_max_range_m", *self.core_max_range_m, 0.0, 100.0)
        _check_range("ball_radius_m", *self.ball_radius_m, 0.02, 0.05)
        _check_range("gap_m", *self.gap_m, 0.0, 1.0)
        _check_range("speed_mps", *self.speed_mps, 0.0, 2.0)
        _check_range("yaw_amplitude_deg", *self.yaw_amplitude_deg, 0.0, 20.0)
        _check_range("lux", *self.lux, 0.0, 1.2e5)
        for name in ("depth_domain_prob", "core_prob", "lamp_prob", "lamp_depth_prob", "strip_prob", "wet_prob"):
            _check_range(name, getattr(self, name), getattr(self, name), 0.0, 1.0)
        if not 0.0 <= self.disparity_offset_px <= 1.0:
            raise FamilyError(f"disparity_offset_px must be in [0, 1], got {self.disparity_offset_px}")
        bad = [k for k in self.kernels if k not in ("white", "gaussian", "block")]
        if not self.kernels or bad:
            raise FamilyError(f"kernels must be a non-empty subset of white, gaussian, block, got {self.kernels}")
        if not self.layouts or any(x not in LAYOUTS for x in self.layouts):
            raise FamilyError(f"layouts must be a non-empty subset of {LAYOUTS}, got {self.layouts}")
        if not self.rates_hz or any(not (0 < r <= 1000) for r in self.rates_hz):
            raise FamilyError(f"rates_hz must be frame rates in (0, 1000], got {self.rates_hz}")

    def condition(self, seed: int) -> Condition:
        """The condition of this seed (the same seed gives the same condition)."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise FamilyError(f"seed must be a non-negative integer, got {seed!r}")
        rng = np.random.default_rng([int(seed), 0x5CE7E])

        def uni(r: tuple[float, float]) -> float:
            return float(rng.uniform(r[0], r[1]))

        radius = uni(self.ball_radius_m)
        gap = uni(self.gap_m)
        rate = float(self.rates_hz[int(rng.integers(len(self.rates_hz)))])
        speed = uni(self.speed_mps)
        yaw_amp = uni(self.yaw_amplitude_deg)
        yaw_period = float(rng.uniform(5.0, 12.0))
        layout = self.layouts[int(rng.integers(len(self.layouts)))]
        tunnel_w = float(rng.uniform(4.5, 6.0))
        tunnel_h = float(rng.uniform(3.0, 4.0))
        sigma_d = uni(self.sigma_d_px)
        domain = "depth" if rng.random() < self.depth_domain_prob else "disparity"
        depth_sigma = uni(self.depth_sigma_m)
        kernel = self.kernels[int(rng.integers(len(self.kernels)))]
        kernel_px = uni(self.kernel_px)
        offset = float(rng.uniform(-self.disparity_offset_px, self.disparity_offset_px))
        flying = uni(self.flying_pixel_prob)
        has_core = rng.random() < self.core_prob
        core_fraction = uni(self.core_fraction) if has_core else 0.0
        core_range = uni(self.core_max_range_m)
        lux = float(np.exp(rng.uniform(math.log(max(self.lux[0], 1e-3)), math.log(max(self.lux[1], 1e-3)))))
        lamps = rng.random() < self.lamp_prob
        lamp_depth = rng.random() < self.lamp_depth_prob
        strips = rng.random() < self.strip_prob
        wet = int(rng.integers(2, 8)) if rng.random() < self.wet_prob else 0
        start_y = float(rng.uniform(-0.4, 0.4))
        target_x = float(rng.uniform(4.0, 9.0))

        length = self.tunnel_length_m
        duration = self.duration_s
        if speed * duration > length - 12.0:
            speed = (length - 12.0) / duration
        amp_m = speed * math.tan(math.radians(yaw_amp)) / (2.0 * math.pi / yaw_period)
        if abs(start_y) + amp_m > tunnel_w / 2.0 - 0.6:
            room = max(tunnel_w / 2.0 - 0.6 - abs(start_y), 0.0)
            yaw_amp = math.degrees(math.atan(room * 2.0 * math.pi / yaw_period / max(speed, 1e-6)))
        d = {
            "name": f"{self.name}-{int(seed)}",
            "seed": int(seed),
            "rate_hz": rate,
            "duration_s": duration,
            "width": self.width,
            "height": self.height,
            "infra": False,
            "tunnel": {"length": length, "width": tunnel_w, "height": tunnel_h},
            "ball_radius": radius,
            "robot": {
                "start_x": 1.0,
                "start_y": start_y,
                "speed": speed,
                "yaw_amplitude_deg": yaw_amp,
                "yaw_period_s": yaw_period,
                "bump_deg": float(rng.uniform(0.0, 1.5)),
            },
            "targets": [
                {"id": 101, "start_x": target_x, "start_y": 0.9, "height": 1.45, "speed": 0.45, "strips": strips}
            ],
            "lighting": {"lux": lux},
            "noise": {
                "sigma_d_px": sigma_d,
                "disparity_corr_px": kernel_px if kernel == "gaussian" else 0.0,
                "disparity_offset_px": offset,
                "flying_pixel_prob": flying,
                "depth_dropout": float(rng.uniform(0.0005, 0.01)),
            },
            "distractors": {
                "lamps": {"spacing_m": float(rng.uniform(5.0, 10.0)), "offset_m": 3.0} if lamps else None,
                "wet_patches": {"count": wet},
            },
        }
        scenario = Scenario.from_dict(d)
        ids, positions = anchor_layout(layout, length, tunnel_w, tunnel_h, radius, gap, rng)
        variation = SceneVariation(
            depth_noise=DepthNoiseModel(domain, depth_sigma, kernel, kernel_px),
            core_fraction=core_fraction,
            core_max_range_m=core_range,
            lamp_depth=lamp_depth,
        )
        info = {
            "noise_domain": domain,
            "sigma_d_px": sigma_d,
            "depth_sigma_m": depth_sigma if domain == "depth" else 0.0,
            "kernel": kernel,
            "kernel_px": kernel_px if kernel != "white" else 0.0,
            "disparity_offset_px": offset,
            "flying_pixel_prob": flying,
            "core_fraction": core_fraction,
            "core_max_range_m": core_range,
            "ball_radius_m": radius,
            "gap_m": gap,
            "rate_hz": rate,
            "speed_mps": speed,
            "yaw_amplitude_deg": yaw_amp,
            "lux": lux,
            "lamps": lamps,
            "lamp_depth": lamp_depth,
            "strips": strips,
            "wet_patches": wet,
            "layout": layout,
        }
        return Condition(int(seed), scenario, ids, positions, variation, info)


def anchor_layout(
    layout: str,
    length: float,
    width: float,
    height: float,
    radius: float,
    gap: float,
    rng: np.random.Generator,
) -> tuple[tuple[str, ...], np.ndarray]:
    """Anchors along a box tunnel in the order left, right, left, right, roof, ``gap`` off the rock.

    Spacing LAYOUT_SPACING_M[layout] along x (jittered by up to 15 %), wall heights 0.8-2.6 m (below
    the roof), roof anchors within 1 m of the centre line.
    """
    if layout not in LAYOUT_SPACING_M:
        raise FamilyError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    step = LAYOUT_SPACING_M[layout]
    off = radius + gap
    pos = []
    x = 1.0
    k = 0
    while x < length - 1.0:
        side = k % 5
        if side == 4:
            p = (x, float(rng.uniform(-1.0, 1.0)), height - off)
        else:
            y = (width / 2.0 - off) * (1.0 if side % 2 == 0 else -1.0)
            p = (x, y, float(rng.uniform(0.8, min(2.6, height - 0.4))))
        pos.append(p)
        k += 1
        x += step * float(rng.uniform(0.85, 1.15))
    ids = tuple(f"F{i + 1:02d}" for i in range(len(pos)))
    return ids, np.array(pos, float)


@dataclass(frozen=True)
class Condition:
    """One drawn condition: its scenario, anchor map, the variation beyond the scenario, and what was
    drawn (``info``, plain values, for tables)."""

    seed: int
    scenario: Scenario
    anchor_ids: tuple[str, ...]
    anchor_positions: np.ndarray
    variation: SceneVariation
    info: dict = field(default_factory=dict)

    def simulator(self) -> TunnelSimulator:
        return TunnelSimulator(self.scenario, list(self.anchor_ids), self.anchor_positions, self.variation)


def conditions(seeds: tuple[int, ...], family: SceneFamily | None = None) -> list[Condition]:
    """The conditions of these seeds (e.g. :data:`HELD_OUT_SEEDS`)."""
    fam = SceneFamily() if family is None else family
    return [fam.condition(s) for s in seeds]
