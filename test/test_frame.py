"""The ranging node's per-frame step (core.frame.RangingStep) on simulated default-scenario frames."""

from __future__ import annotations

from functools import cache

import numpy as np
from simdata import bundled_anchors, default_simulator

from minebl_ros.core.detection.classical import ClassicalParams, detect_nodes
from minebl_ros.core.frame import FUTURE_TRACK_S, RangingStep
from minebl_ros.core.identification import IdentifierConfig
from minebl_ros.core.ranging import RangingParams
from minebl_ros.core.tracking import TrackerConfig
from minebl_ros.offline import depth_mm_to_m

FRAMES = range(30, 36)


@cache
def _frames() -> tuple:
    sim = default_simulator()
    out = []
    for k in FRAMES:
        f = sim.frame(k)
        dets = [(d.u, d.v, d.radius) for d in detect_nodes(f.color, ClassicalParams())]
        out.append((f, dets, depth_mm_to_m(f.depth_mm)))
    return tuple(out)


def _step(denoise_mode: str = "guarded") -> RangingStep:
    sim = default_simulator()
    first = _frames()[0][0]
    return RangingStep(
        bundled_anchors(),
        sim.camera_in_base,
        RangingParams(denoise_mode=denoise_mode),
        IdentifierConfig(),
        TrackerConfig(),
        first.base_in_map,
    )


def test_step_is_measure_then_label_and_ranges_every_identified_anchor() -> None:
    sim = default_simulator()
    a, b = _step(), _step()
    for f, dets, depth in _frames():
        res = a.step(dets, depth, sim.intrinsics, f.stamp, a.view(sim.intrinsics))
        measured = b.measure(dets, depth, sim.intrinsics, f.stamp)
        labels, ranges, _ = b.label(measured, f.stamp, b.view(sim.intrinsics))
        assert res.identification.ok and res.detections == len(dets)
        assert [n.id for n in res.labels.nodes] == [n.id for n in labels.nodes]
        assert [r[:2] for r in res.ranges] == [r[:2] for r in ranges]
        assert np.allclose([r.range for r in res.ranges], [r.range for r in ranges], rtol=0, atol=0)
        anchors = {n.id for n in res.labels.nodes} & set(bundled_anchors().ids)
        assert {r.anchor_id for r in res.ranges if r.target_id == "camera"} == anchors
        assert res.denoised_depth is None and res.reset == ""
    assert a.ranger.offset.value == b.ranger.offset.value


def test_denoised_depth_on_request_in_every_mode() -> None:
    sim = default_simulator()
    for mode in ("guarded", "full_frame"):
        step = _step(mode)
        for f, dets, depth in _frames()[:2]:
            res = step.step(dets, depth, sim.intrinsics, f.stamp, denoised=True)
        assert res.denoised_depth is not None and res.denoised_depth.shape == depth.shape
        ok = np.isfinite(depth) & np.isfinite(res.denoised_depth) & (res.denoised_depth > 0)
        assert np.median(np.abs(res.denoised_depth[ok] - depth[ok])) < 0.05


def test_a_pose_track_from_the_future_resets_the_step() -> None:
    sim = default_simulator()
    step = _step()
    (f0, d0, z0), (f1, d1, z1) = _frames()[:2]
    step.step(d0, z0, sim.intrinsics, f0.stamp)
    step.identifier.update_pose(f1.base_in_map, None, f1.stamp + FUTURE_TRACK_S + 5.0)
    res = step.step(d1, z1, sim.intrinsics, f1.stamp)
    assert "ahead of the frame" in res.reset
    assert res.identification.ok and res.identification.method == "global"


def test_the_step_gives_the_tracker_each_targets_implied_size_and_anchors_stay_labelled() -> None:
    """With the detector's bias set far off, every true target looks the wrong size and none is
    published; the anchors are labelled as before. With the measured bias the targets are published."""
    sim = default_simulator()
    first = _frames()[0][0]
    published = {}
    for name, bias in (("measured", TrackerConfig().size_log_bias), ("off", 3.0)):
        cfg = TrackerConfig(
            require_evidence=False, confirm_hits=2, confirm_window=3, size_gate=True, size_log_bias=bias
        )
        step = RangingStep(
            bundled_anchors(), sim.camera_in_base, RangingParams(), IdentifierConfig(), cfg, first.base_in_map
        )
        targets, anchors = set(), 0
        for f, dets, depth in _frames():
            res = step.step(dets, depth, sim.intrinsics, f.stamp, step.view(sim.intrinsics))
            targets |= {n.id for n in res.labels.nodes if n.id.startswith("target_")}
            anchors += sum(n.id in bundled_anchors().ids for n in res.labels.nodes)
        published[name] = (targets, anchors)
    assert published["measured"][0] and not published["off"][0]
    assert published["measured"][1] == published["off"][1] > 0
