"""Labelled frames for the ball detector, rendered by the simulator from randomised scenes.

Each scene starts from one of the six bundled scenarios (their tunnels, lamps, workers with strips,
pipes, puddles and dust), moves the robot and everything in it along the tunnel, sets the ambient
light to one of the paper's seven levels, and scatters anchor balls in the camera's view with
ranges spread over 0.4 to 13 m so that every distance bin is populated. Labels come from the
simulator's ground truth: ``positives`` are the balls it reports visible (centre ray unoccluded,
0.4 to 10 m depth) and ``others`` every other ball centre in front of the camera (occluded, past
10 m, cut by the border), which training ignores and evaluation does not count as false.

Seeds: scene i of a split draws everything from ``np.random.default_rng([SPLIT_SEED[split], i])``;
the training and held-out splits use different streams and disjoint scenario seed ranges, so the
held-out frames contain no scene, texture or noise draw that training saw.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from minebl_ros.core.camera_model import CameraIntrinsics, project
from minebl_ros.core.errors import MineblError
from minebl_ros.sim.render import SimFrame, TunnelSimulator
from minebl_ros.sim.scenario import Scenario, ScenarioError

PARAMS = Path(__file__).resolve().parents[2] / "params" / "scenarios"
BASES = ("default", "corridor", "tunnel", "far", "dark", "clutter")
LUX_LEVELS = (1.0, 50.0, 250.0, 1250.0, 2500.0, 3750.0, 5000.0)  # the paper's seven light levels
SPLIT_SEED = {"train": 20221, "heldout": 77_4242}
SCENARIO_SEED_RANGE = {"train": (1_000, 1_000_000), "heldout": (2_000_000, 3_000_000)}
RANGE_BANDS = ((0.4, 2.0, 3), (2.0, 5.0, 4), (5.0, 8.0, 4), (8.0, 10.3, 5), (10.3, 13.0, 1))  # lo, hi, count


class DatasetError(MineblError, ValueError):
    """A bad split name, count or stream."""


@dataclass
class Sample:
    """One labelled frame. positives (K, 4): u, v, radius_px, range_m of the visible balls;
    visible_fraction (K,); others (M, 3): u, v, radius_px of every other ball in front;
    distractors: (kind, u, v, equal-area radius, major and minor semi-axis px, major axis angle rad)
    of the lamps, strips and lamp reflections in view (``DistractorTruth``)
    (for telling what false detections lie on; not kept in the training cache); infra_off: the
    infrared image of the same instant with the projector off, when asked for (emitter_off);
    depth_mm and intrinsics: the aligned depth (uint16 mm, 0 = no reading) and the camera, when
    asked for (depth)."""

    grey: np.ndarray  # (H, W) uint8, from the colour image
    infra: np.ndarray | None  # (H, W) uint8 left infrared, aligned to colour
    positives: np.ndarray
    visible_fraction: np.ndarray
    others: np.ndarray
    lux: float
    base: str
    scene_seed: int
    distractors: tuple[tuple[str | float, ...], ...] = ()
    infra_off: np.ndarray | None = None
    depth_mm: np.ndarray | None = None
    intrinsics: CameraIntrinsics | None = None


@cache
def _load_base(name: str) -> dict[str, Any]:
    """The base scenario's dict (callers deep-copy it)."""
    return yaml.safe_load((PARAMS / f"{name}.yaml").read_text())


def _shift_scene(d: dict[str, Any], dx: float) -> None:
    """Move the robot, targets and workers dx metres along the tunnel (in place)."""
    d.setdefault("robot", {})["start_x"] = d.get("robot", {}).get("start_x", 1.0) + dx
    groups = [d.get("targets", [])] + [d.get("distractors", {}).get("workers", [])]
    for group in groups:
        for t in group:
            for key in ("start_x", "walk_min_x", "walk_max_x"):
                if key in t:
                    t[key] = t[key] + dx


def scene_dict(split: str, i: int) -> tuple[dict[str, Any], np.random.Generator]:
    """The randomised scenario dict of scene i of split, and the generator that continues its draws."""
    if split not in SPLIT_SEED:
        raise DatasetError(f"split must be one of {sorted(SPLIT_SEED)}, got {split!r}")
    rng = np.random.default_rng([SPLIT_SEED[split], i])
    # Held-out scenes cycle through light levels and bases so that every level is equally covered.
    base = BASES[int(rng.integers(len(BASES)))] if split == "train" else BASES[(i // len(LUX_LEVELS)) % len(BASES)]
    d = copy.deepcopy(_load_base(base))
    lo, hi = SCENARIO_SEED_RANGE[split]
    d["seed"] = int(rng.integers(lo, hi))
    d["name"] = f"{split}_{i}_{base}"
    lux = LUX_LEVELS[int(rng.integers(len(LUX_LEVELS)))] if split == "train" else LUX_LEVELS[i % len(LUX_LEVELS)]
    if split == "train":
        lux *= float(rng.uniform(0.7, 1.4))
        d["ball_radius"] = float(rng.uniform(0.028, 0.042))
    d.setdefault("lighting", {})["lux"] = lux
    robot = d.setdefault("robot", {})
    robot["dwell_s"] = 0.0
    robot["speed"] = float(rng.uniform(0.0, 0.6))
    robot["start_y"] = float(rng.uniform(-0.6, 0.6))
    robot["yaw_amplitude_deg"] = float(rng.uniform(0.0, 10.0))
    d["duration_s"] = 2.0
    for _ in range(20):
        trial = copy.deepcopy(d)
        _shift_scene(trial, float(rng.uniform(0.0, 20.0)))
        try:
            Scenario.from_dict(trial)
        except ScenarioError:
            continue
        return trial, rng
    robot["start_y"] = 0.0
    robot["yaw_amplitude_deg"] = 0.0
    return d, rng


def scatter_balls(sc: Scenario, cam, rng: np.random.Generator, hfov_deg: float) -> np.ndarray:
    """Ball centres (N, 3) in map inside the tunnel and in the camera's view, ranges per RANGE_BANDS."""
    half_h = math.radians(hfov_deg / 2.0) * 0.95
    half_v = math.atan(math.tan(half_h) * sc.height / sc.width)
    out: list[np.ndarray] = []
    for lo, hi, n in RANGE_BANDS:
        placed, tries = 0, 0
        while placed < n and tries < 60 * n:
            tries += 1
            r = rng.uniform(lo, hi)
            a, b = rng.uniform(-half_h, half_h), rng.uniform(-half_v, half_v)
            dirn = np.array([math.tan(a), math.tan(b), 1.0])
            p = cam.apply((r * dirn / np.linalg.norm(dirn))[None])[0]
            if not sc.tunnel.contains(p, sc.ball_radius + 0.02):
                continue
            if any(np.linalg.norm(p - q) < 4.0 * sc.ball_radius for q in out):
                continue
            out.append(p)
            placed += 1
    return np.array(out).reshape(-1, 3)


def labels_of(frame: SimFrame, sim: TunnelSimulator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """positives (K, 4), visible_fraction (K,), others (M, 3) of one rendered frame."""
    rad = sim.scenario.ball_radius
    pos = np.array([[n.u, n.v, n.radius_px, n.range_m] for n in frame.visible]).reshape(-1, 4)
    frac = np.array([n.visible_fraction for n in frame.visible], dtype=float)
    world = np.vstack([sim.anchor_positions, *(t.position[None] for t in frame.targets)]).reshape(-1, 3)
    pc = frame.camera_in_map.inverse().apply(world) if len(world) else np.zeros((0, 3))
    pc = pc[pc[:, 2] > 0.15]
    intr = sim.intrinsics
    uv = project(pc, intr) if len(pc) else np.zeros((0, 2))
    r_px = intr.fx * rad / np.sqrt(np.maximum(np.sum(pc**2, axis=1) - rad * rad, 1e-6)) if len(pc) else np.zeros(0)
    allb = np.c_[uv, r_px].reshape(-1, 3)
    inside = (allb[:, 0] > -allb[:, 2]) & (allb[:, 0] < intr.width + allb[:, 2])
    inside &= (allb[:, 1] > -allb[:, 2]) & (allb[:, 1] < intr.height + allb[:, 2])
    allb = allb[inside]
    if len(pos) and len(allb):
        d = np.hypot(allb[:, None, 0] - pos[None, :, 0], allb[:, None, 1] - pos[None, :, 1])
        allb = allb[d.min(axis=1) > 0.75]
    return pos, frac, allb


def render_scene(split: str, i: int, frames: int = 2, emitter_off: bool = False, depth: bool = False) -> list[Sample]:
    """Render `frames` frames of scene i of split (times spread over its 2 s); emitter_off also
    renders each infrared image with the projector off (``Sample.infra_off``), depth keeps the
    aligned depth and the intrinsics."""
    d, rng = scene_dict(split, i)
    sc = Scenario.from_dict(d)
    probe = TunnelSimulator(sc, [], np.zeros((0, 3)))
    t_mid = 0.5 * sc.duration_s
    cam = probe.base_pose(t_mid) @ probe.camera_in_base
    balls = scatter_balls(sc, cam, rng, sc.hfov_deg)
    sim = TunnelSimulator(sc, list(range(1, len(balls) + 1)), balls)
    ks = np.linspace(0, sim.num_frames - 1, frames + 2)[1:-1].astype(int) if frames > 1 else [sim.num_frames // 2]
    out = []
    for k in ks:
        f = sim.frame(int(k))
        pos, frac, others = labels_of(f, sim)
        grey = cv2.cvtColor(f.color, cv2.COLOR_RGB2GRAY)
        seen = tuple(
            (x.kind, x.u, x.v, math.sqrt(x.pixels / math.pi), x.major, x.minor, x.angle)
            for x in f.distractors
            if math.isfinite(x.u)
        )
        base = d["name"].split("_")[-1]
        off = sim.frame(int(k), projector=False).infra if emitter_off and f.infra is not None else None
        z, intr = (f.depth_mm, sim.intrinsics) if depth else (None, None)
        out.append(Sample(grey, f.infra, pos, frac, others, float(sc.lighting.lux), base, sc.seed, seen, off, z, intr))
    return out


def render_split(
    split: str, scenes: range, frames: int = 2, emitter_off: bool = False, depth: bool = False
) -> list[Sample]:
    """All samples of scenes of split, in order."""
    if len(scenes) == 0:
        raise DatasetError(f"need at least one scene, got {scenes}")
    out: list[Sample] = []
    for i in scenes:
        out.extend(render_scene(split, i, frames, emitter_off, depth))
    return out
