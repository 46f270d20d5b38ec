"""Anchor identification without IDs: tracked and global paths on simulated frames, symmetric maps, prediction.

Rendered frames are shared with test_tracking and test_localizer through :func:`rendered_run`
(cached per process). Labels are compared with the simulator's truth: a measured ball is the
ball whose image it lies in (SimFrame.visible first, then every ball projected with the true
camera pose, for balls cut by the image border or beyond the simulator's visibility range).
"""

from __future__ import annotations

import time
from functools import cache
from typing import NamedTuple

import numpy as np
import pytest

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.association import AnchorIdentifier, identify_tracked
from minebl_ros.core.camera_model import CameraIntrinsics, project
from minebl_ros.core.global_search import MapIndex, identify_global
from minebl_ros.core.identification import IdentifierConfig, ViewModel
from minebl_ros.core.transforms import OPTICAL_IN_BODY, Transform, yaw_to_rotation
from minebl_ros.core.types import NodeMeasurement, PosePrior

ANCHORS = AnchorMap.from_flat(
    ["A1", "A2", "A3", "A4", "A5"],
    [3, 2, 1, 5, -2, 2, 7, 2, 2.5, 9, -2, 0.8, 4, 0, 2.9],
)
GATE = IdentifierConfig().gate


# ----------------------------------------------------------------------------------------------
# Rendered frames with truth


class Truth(NamedTuple):
    kind: str  # "anchor", "target" or "none"
    id: str | None
    nees: float  # squared Mahalanobis error of the measurement against the true centre


class Shot(NamedTuple):
    index: int
    stamp: float
    measurements: list[NodeMeasurement]
    truth: list[Truth]
    camera_in_map: Transform
    targets: dict[str, np.ndarray]


class Run(NamedTuple):
    anchors: AnchorMap
    camera_in_base: Transform
    intrinsics: CameraIntrinsics
    start: Transform
    shots: list[Shot]


def _truth(measurements, frame, anchors: AnchorMap, intr: CameraIntrinsics, radius: float) -> list[Truth]:
    kinds = ["anchor"] * len(anchors) + ["target"] * len(frame.targets)
    ids = [str(a) for a in anchors.ids] + [str(t.id) for t in frame.targets]
    centres = np.vstack([anchors.positions, *(t.position[None] for t in frame.targets)])
    pc = frame.camera_in_map.inverse().apply(centres)
    uv = np.full((len(pc), 2), np.inf)
    front = pc[:, 2] > 0.1
    uv[front] = project(pc[front], intr)
    r_px = intr.fx * radius / np.maximum(pc[:, 2], 0.1)
    visible = {(v.kind, str(v.id)): (v.u, v.v) for v in frame.visible}
    out = []
    for m in measurements:
        best = None
        for (kind, nid), (u, v) in visible.items():
            j = ids.index(nid) if kind == "anchor" else len(anchors) + ids[len(anchors) :].index(nid)
            if np.hypot(u - m.u, v - m.v) <= max(3.0, r_px[j]) and (best is None or pc[j, 2] < pc[best, 2]):
                best = j
        if best is None:  # cut by the border or beyond the simulator's visible range: project every ball
            d = np.hypot(uv[:, 0] - m.u, uv[:, 1] - m.v)
            near = np.flatnonzero(d <= np.maximum(3.0, r_px))
            best = int(near[np.argmin(pc[near, 2])]) if near.size else None
        if best is None:
            out.append(Truth("none", None, float("inf")))
            continue
        e = m.position - pc[best]
        out.append(Truth(kinds[best], ids[best], float(e @ np.linalg.solve(m.covariance, e))))
    return out


@cache
def rendered_run(scenario: str, frames: tuple[int, ...]) -> Run:
    """Detected and ranged balls of a scenario's frames, with truth.

    Every scenario used here is bundled: one that cannot be set up is a failure, never a skip."""
    from minebl_ros.bag.simbag import sim_setup
    from minebl_ros.core.detection.classical import ClassicalParams, detect_nodes
    from minebl_ros.core.ranging import RangingParams, measure_nodes
    from minebl_ros.offline import depth_mm_to_m

    setup = sim_setup(scenario, (max(frames) + 1) / 30.0)
    sim, amap = setup.simulator, setup.anchors
    ranging = RangingParams(ball_radius=amap.radius)
    shots = []
    for k in frames:
        f = sim.frame(k)
        dets = detect_nodes(f.color, ClassicalParams())
        ms = measure_nodes([(d.u, d.v, d.radius) for d in dets], depth_mm_to_m(f.depth_mm), sim.intrinsics, ranging)
        ms = [m for m in ms if m is not None]
        truth = _truth(ms, f, amap, sim.intrinsics, amap.radius)
        targets = {str(t.id): t.position for t in f.targets}
        shots.append(Shot(k, f.stamp, ms, truth, f.camera_in_map, targets))
    return Run(amap, sim.camera_in_base, sim.intrinsics, sim.base_pose(0.0), shots)


DEFAULT_FRAMES = tuple(range(0, 600, 6))
"""The default scenario at 5 Hz (every sixth frame), shared by the identification, tracking and localizer tests."""


def default_run() -> Run:
    return rendered_run("default", DEFAULT_FRAMES)


def assess(labels: list[str | None], truth: list[Truth]) -> str:
    """'correct', 'wrong' (a ball given an anchor id it is not, or a usable anchor left out) or 'refused'."""
    if all(lab is None for lab in labels):
        return "refused"
    for lab, t in zip(labels, truth, strict=True):
        if lab is not None and not (t.kind == "anchor" and t.id == lab):
            return "wrong"
        if lab is None and t.kind == "anchor" and t.nees <= GATE:
            return "wrong"
    return "correct"


def usable_anchors(truth: list[Truth]) -> int:
    return sum(t.kind == "anchor" and t.nees <= GATE for t in truth)


def _score(run: Run, identify) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {"correct": [], "wrong": [], "refused": []}
    for s in run.shots:
        labels = identify(s)
        if usable_anchors(s.truth) >= 4:
            out[assess(labels, s.truth)].append(s.index)
    return out


# ----------------------------------------------------------------------------------------------
# Simulated scenarios


def test_tracked_identification_on_the_default_run() -> None:
    run = default_run()
    ident = AnchorIdentifier(run.anchors, run.camera_in_base, initial_pose=run.start)
    methods = []

    def identify(s: Shot) -> list[str | None]:
        r = ident.identify(s.measurements, s.stamp, view=ViewModel(run.intrinsics))
        methods.append(r.method)
        return r.labels

    res = _score(run, identify)
    n = sum(len(v) for v in res.values())
    assert n >= 90
    assert not res["wrong"] and not res["refused"], res
    # Global once at start-up (no pose yet), then tracked.
    assert methods[0] == "global" and methods.count("tracked") >= 0.95 * len(methods)


def test_global_identification_on_every_frame_of_the_default_run() -> None:
    """Without a prior, every frame with five anchors or more is labelled correctly and frames with
    four are refused, never guessed (``global_min_anchors``); with a start-up-sized prior (1 m,
    0.35 rad) four suffice."""
    run = default_run()
    index = MapIndex(run.anchors)
    res = _score(run, lambda s: identify_global(s.measurements, run.anchors, index=index).labels)
    n = sum(len(v) for v in res.values())
    assert n >= 90
    assert not res["wrong"], res["wrong"]
    four = {s.index for s in run.shots if usable_anchors(s.truth) == 4}
    assert set(res["refused"]) <= four and len(res["correct"]) >= 0.999 * (n - len(four)), res
    cov = np.diag([1.0] * 3 + [0.35**2] * 3)

    def prior(s: Shot) -> PosePrior:  # half a metre off, as a dock's position might be
        return PosePrior(Transform(s.camera_in_map.rotation, s.camera_in_map.translation + [0.5, -0.3, 0.2]), cov)

    with_prior = _score(run, lambda s: identify_global(s.measurements, run.anchors, prior=prior(s), index=index).labels)
    assert not with_prior["wrong"] and len(with_prior["correct"]) >= 0.999 * n, with_prior


@pytest.mark.parametrize("scenario", ["tunnel", "corridor", "clutter"])
def test_identification_on_other_scenarios(scenario: str) -> None:
    run = rendered_run(scenario, tuple(range(0, 600, 40)))
    ident = AnchorIdentifier(run.anchors, run.camera_in_base, initial_pose=run.start)
    view = ViewModel(run.intrinsics)
    tracked = _score(run, lambda s: ident.identify(s.measurements, s.stamp, view=view).labels)
    index = MapIndex(run.anchors)
    glob = _score(run, lambda s: identify_global(s.measurements, run.anchors, index=index, view=view).labels)
    for res in (tracked, glob):
        assert sum(len(v) for v in res.values()) >= 10
        assert not res["wrong"], res["wrong"]
    # Near-congruent anchor sets exist in real maps: the global path may refuse, never guess; and
    # without a prior it refuses four anchors (global_min_anchors).
    four = {s.index for s in run.shots if usable_anchors(s.truth) == 4}
    assert not tracked["refused"] and len(set(glob["refused"]) - four) <= 1, (tracked, glob)


def test_global_identification_runtime_on_the_41_anchor_map() -> None:
    run = default_run()
    assert len(run.anchors) == 41
    index = MapIndex(run.anchors)
    times = []
    for s in run.shots[::4]:
        t0 = time.perf_counter()
        identify_global(s.measurements, run.anchors, index=index)
        times.append(time.perf_counter() - t0)
    # Typically 10-20 ms on one core; generous for loaded CI machines.
    assert np.median(times) < 0.1, np.round(times, 3)


# ----------------------------------------------------------------------------------------------
# Synthetic measurements: symmetric maps


INTR = CameraIntrinsics.d455()


def camera(x: float, y: float, z: float, yaw: float, pitch: float = 0.0) -> Transform:
    return Transform(yaw_to_rotation(yaw, pitch) @ OPTICAL_IN_BODY, np.array([x, y, z], dtype=float))


def point_cov(pc: np.ndarray) -> np.ndarray:
    """A D455-like centre covariance: a few mm across the ray, depth noise growing with z^2 along it."""
    z = pc[2]
    u = pc / np.linalg.norm(pc)
    lat = (0.35 * z / INTR.fx) ** 2 + 0.002**2
    dep = (0.004 + 0.0015 * z * z) ** 2
    return lat * np.eye(3) + (dep - lat) * np.outer(u, u)


def synth(anchors: AnchorMap, cam: Transform, rng, extra=(), max_depth: float = 9.0):
    """Measurements of the anchors in view (and of extra map points: targets) with their truth labels."""
    pc = cam.inverse().apply(anchors.positions)
    out, truth = [], []
    for j, p in enumerate(pc):
        if not 0.5 < p[2] < max_depth:
            continue
        u, v = INTR.fx * p[0] / p[2] + INTR.cx, INTR.fy * p[1] / p[2] + INTR.cy
        if not (5 < u < INTR.width - 5 and 5 < v < INTR.height - 5):
            continue
        C = point_cov(p)
        out.append(NodeMeasurement(u, v, rng.multivariate_normal(p, C), C, 20))
        truth.append(anchors.ids[j])
    for q in extra:
        p = cam.inverse().apply(np.asarray(q, dtype=float))
        C = point_cov(p)
        out.append(NodeMeasurement(0.0, 0.0, rng.multivariate_normal(p, C), C, 20))
        truth.append(None)
    return out, truth


def grid_map(period: float = 2.0, n: int = 15) -> AnchorMap:
    """Translational symmetry: the same three anchors every ``period`` metres along the tunnel."""
    pts, ids = [], []
    for k in range(n):
        x = 1.0 + period * k
        for name, off, y, z in (("L", 0.0, 2.4, 1.2), ("R", 0.7, -2.4, 1.8), ("C", 1.3, 0.0, 2.9)):
            pts.append([x + off, y, z])
            ids.append(f"{name}{k:02d}")
    return AnchorMap(tuple(ids), np.array(pts))


def c2_room() -> AnchorMap:
    """Symmetric under a half turn about the vertical axis through (5, 0)."""
    half = np.array([[1.0, 2.0, 1.0], [2.5, -1.8, 2.2], [3.5, 1.5, 2.8], [4.2, -0.8, 0.6]])
    other = np.column_stack([10.0 - half[:, 0], -half[:, 1], half[:, 2]])
    return AnchorMap(tuple(f"S{i}" for i in range(8)), np.vstack([half, other]))


def mirror_roof() -> AnchorMap:
    """Coplanar roof anchors mirror-symmetric about y = 0: the mirror is a half turn about the x axis."""
    xs = [2.0, 3.1, 4.5, 6.2, 7.0, 8.4]
    ys = [0.8, 1.7, 0.5, 1.2, 1.9, 0.4]
    pts = [[x, y, 3.0] for x, y in zip(xs, ys, strict=True)] + [[x, -y, 3.0] for x, y in zip(xs, ys, strict=True)]
    return AnchorMap(tuple(f"M{i:02d}" for i in range(len(pts))), np.array(pts))


def outcome(ident, truth) -> str:
    if ident.ambiguous:
        return "ambiguous"
    if not ident.ok:
        return "refused"
    return "correct" if ident.labels == truth else "wrong"


def test_translational_symmetry_is_ambiguous_unless_a_prior_resolves_it() -> None:
    amap = grid_map()
    index = MapIndex(amap)
    rng = np.random.default_rng(1)
    tight = np.diag([0.3**2] * 3 + [0.1**2] * 3)
    loose = np.diag([1.0**2] * 3 + [0.3**2] * 3)
    for _ in range(8):
        x = rng.uniform(4.0, 14.0)
        cam = camera(x, rng.uniform(-0.5, 0.5), 0.6, rng.uniform(-0.2, 0.2))
        meas, truth = synth(amap, cam, rng, extra=[[x + 3.0, 0.5, 1.4]])
        none = identify_global(meas, amap, index=index)
        assert outcome(none, truth) == "ambiguous" and "ambiguous" in none.reason
        assert all(lab is None for lab in none.labels)
        # A 1 m prior cannot tell a 2 m shift apart with confidence (likelihood ratio e^2): still ambiguous.
        assert outcome(identify_global(meas, amap, prior=PosePrior(cam, loose), index=index), truth) == "ambiguous"
        assert outcome(identify_global(meas, amap, prior=PosePrior(cam, tight), index=index), truth) == "correct"


def test_half_turn_symmetry_is_ambiguous_and_an_initial_pose_resolves_it() -> None:
    amap = c2_room()
    rng = np.random.default_rng(2)
    prior_cov = np.diag([1.0**2] * 3 + [0.35**2] * 3)
    for _ in range(8):
        cam = camera(rng.uniform(-3, -1), rng.uniform(-0.3, 0.3), 1.0, rng.uniform(-0.2, 0.2))
        meas, truth = synth(amap, cam, rng, max_depth=14.0)
        assert outcome(identify_global(meas, amap), truth) == "ambiguous"
        assert outcome(identify_global(meas, amap, prior=PosePrior(cam, prior_cov)), truth) == "correct"


def test_mirror_symmetric_coplanar_map_is_resolved_by_the_workspace() -> None:
    amap = mirror_roof()
    rng = np.random.default_rng(3)
    ws = IdentifierConfig(workspace=(np.array([-5.0, -3.0, 0.0]), np.array([15.0, 3.0, 3.0])))
    for _ in range(8):
        cam = camera(rng.uniform(-1.5, 0.0), rng.uniform(-0.3, 0.3), 0.8, rng.uniform(-0.1, 0.1), -0.35)
        meas, truth = synth(amap, cam, rng, max_depth=14.0)
        assert outcome(identify_global(meas, amap), truth) == "ambiguous"
        # The mirrored camera would hang above the roof, outside the workspace.
        assert outcome(identify_global(meas, amap, ws), truth) == "correct"


def test_no_wrong_assignment_on_symmetric_maps_over_many_draws() -> None:
    rng = np.random.default_rng(4)
    counts = {"correct": 0, "ambiguous": 0, "refused": 0, "wrong": 0}
    for amap, make, depth in (
        (grid_map(), lambda: camera(rng.uniform(2, 18), rng.uniform(-1, 1), 0.6, rng.uniform(-0.4, 0.4)), 9.0),
        (c2_room(), lambda: camera(rng.uniform(-3, 1), rng.uniform(-1, 1), 1.0, rng.uniform(-0.4, 0.4)), 14.0),
        (
            mirror_roof(),
            lambda: camera(rng.uniform(-2, 1), rng.uniform(-1, 1), 0.8, rng.uniform(-0.3, 0.3), -0.35),
            14.0,
        ),
    ):
        index = MapIndex(amap)
        for _ in range(12):
            cam = make()
            meas, truth = synth(amap, cam, rng, extra=[cam.apply(np.array([0.3, 0.2, 3.0]))], max_depth=depth)
            counts[outcome(identify_global(meas, amap, index=index), truth)] += 1
    assert counts["wrong"] == 0, counts
    assert counts["ambiguous"] >= 24, counts


def test_tracking_follows_a_symmetric_map_and_a_stale_prediction_turns_ambiguous() -> None:
    amap = grid_map()
    rng = np.random.default_rng(5)
    cam0 = camera(5.0, 0.0, 0.6, 0.05)
    ident = AnchorIdentifier(amap, Transform.identity(), IdentifierConfig(initial_position_sigma=0.3))
    ident.initial_pose = cam0
    for k in range(10):  # 0.5 m/s along x at 10 Hz
        cam = camera(5.0 + 0.05 * k, 0.0, 0.6, 0.05)
        meas, truth = synth(amap, cam, rng, extra=[[9.0, 0.4, 1.4]])
        r = ident.identify(meas, 0.1 * k)
        assert outcome(r, truth) == "correct", r.reason
        assert r.method == ("global" if k == 0 else "tracked")
    # 1.9 s without a frame: the prediction's gates span several grid periods and no prior decides.
    cam = camera(5.45 + 0.95, 0.0, 0.6, 0.05)
    meas, truth = synth(amap, cam, rng)
    r = ident.identify(meas, 0.9 + 1.9)
    assert outcome(r, truth) in ("ambiguous", "correct"), r.reason
    assert r.method == "global" and "tracked" in r.notes


# ----------------------------------------------------------------------------------------------
# Paths, verification and the predictor


def test_tracked_path_labels_targets_none_and_verifies_the_alignment() -> None:
    rng = np.random.default_rng(6)
    cam = camera(-1.0, 0.0, 1.0, 0.0)
    meas, truth = synth(ANCHORS, cam, rng, extra=[[6.0, 0.3, 1.4], [4.0, -1.0, 0.5]])
    pred = PosePrior(
        Transform(cam.rotation, cam.translation + [0.1, -0.05, 0.02]), np.diag([0.1**2] * 3 + [0.02**2] * 3)
    )
    r, decisive = identify_tracked(meas, ANCHORS, pred)
    assert decisive and r.ok and r.method == "tracked"
    assert r.labels == truth and r.target_indices == [len(truth) - 2, len(truth) - 1]
    assert r.dof == 3 * r.num_anchors - 6 and np.linalg.norm(r.camera_in_map.translation - cam.translation) < 0.05
    # A prediction 0.5 m off with a 5 cm claimed uncertainty: the fit contradicts the prediction.
    bad = PosePrior(Transform(cam.rotation, cam.translation + [0.5, 0, 0]), np.diag([0.05**2] * 3 + [0.01**2] * 3))
    r, _ = identify_tracked(meas, ANCHORS, bad)
    assert not r.ok


def test_a_wrong_measurement_is_left_out_not_matched() -> None:
    rng = np.random.default_rng(7)
    cam = camera(-1.0, 0.0, 1.0, 0.0)
    meas, truth = synth(ANCHORS, cam, rng, max_depth=12.0)
    m = meas[2]
    meas[2] = m._replace(position=m.position + np.array([0.0, 0.0, 0.4]))  # depth from the wall behind
    truth[2] = None
    r = identify_global(meas, ANCHORS, IdentifierConfig(global_min_anchors=4))
    assert r.ok and r.labels == truth
    # Without a prior the four left are one short of global_min_anchors: refused, saying why.
    r = identify_global(meas, ANCHORS)
    assert not r.ok and r.labels == [None] * len(meas) and "no pose prior" in r.reason


def test_too_few_balls_are_refused_with_a_reason() -> None:
    rng = np.random.default_rng(8)
    meas, _ = synth(ANCHORS, camera(-1.0, 0.0, 1.0, 0.0), rng)
    r = identify_global(meas[:3], ANCHORS)
    assert not r.ok and not r.ambiguous and "3 balls measured" in r.reason and r.labels == [None] * 3


def test_identifier_starts_globally_tracks_and_resets_when_time_goes_back() -> None:
    rng = np.random.default_rng(9)
    ident = AnchorIdentifier(ANCHORS, Transform.identity(), initial_pose=camera(-0.5, 0.3, 1.2, 0.1))
    methods = []
    for k in range(5):
        cam = camera(-1.0 + 0.03 * k, 0.0, 1.0, 0.0)
        meas, truth = synth(ANCHORS, cam, rng)
        r = ident.identify(meas, 10.0 + 0.1 * k)
        assert r.labels == truth
        methods.append(r.method)
    assert methods == ["global"] + ["tracked"] * 4
    # A pose from the pose solver for a frame already taken in is ignored; a newer one is used.
    assert not ident.update_pose(camera(-1.0, 0.0, 1.0, 0.0), np.eye(6) * 1e-4, 10.4)
    assert ident.update_pose(camera(-0.85, 0.0, 1.0, 0.0), np.eye(6) * 1e-4, 10.5)
    meas, truth = synth(ANCHORS, camera(-1.0, 0.0, 1.0, 0.0), rng)
    r = ident.identify(meas, 5.0)  # a bag looping
    assert r.method == "global" and "time went back" in r.notes and r.labels == truth


def test_config_rejects_meaningless_values() -> None:
    with pytest.raises(ValueError):
        IdentifierConfig(gate_probability=1.0)
    with pytest.raises(ValueError):
        IdentifierConfig(ambiguity_ratio=0.5)
    with pytest.raises(ValueError):
        IdentifierConfig(workspace=(np.array([1.0, 0, 0]), np.array([0.0, 1, 1])))
