"""The shipped BallNet ONNX model: held-out simulated frames, pre/post-processing, errors, speed."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from minebl_ros.core.detection import Detection
from minebl_ros.core.detection.onnx_detector import (
    DEFAULT_MODEL,
    OnnxDetector,
    OnnxDetectorError,
    OnnxParams,
    decode,
)
from minebl_ros.sim.dataset import LUX_LEVELS
from minebl_tools.benchmarks.detection import evaluate, heldout_samples


@pytest.fixture(scope="module")
def detector() -> OnnxDetector:
    return OnnxDetector()


@pytest.fixture(scope="module")
def heldout():
    # Held-out scenes 70, 78, .., 174: two per light level, mixed bases, past the 70 the benchmark uses.
    from minebl_ros.sim.dataset import render_scene

    return [s for i in range(70, 182, 8) for s in render_scene("heldout", i, 1)]


def test_shipped_model_is_small_and_calibrated(detector: OnnxDetector) -> None:
    assert DEFAULT_MODEL.is_file()
    assert DEFAULT_MODEL.stat().st_size <= 10 * 1024 * 1024
    assert 0.1 <= detector.score_threshold <= 0.9
    assert "config" in detector.metadata


def test_shipped_model_on_heldout_frames(detector: OnnxDetector, heldout) -> None:
    res = evaluate(detector.detect, heldout, "color")
    assert {float(k) for k in res["by_lux"]} == set(LUX_LEVELS)
    near = sum(v["0-5"]["truth"] for v in res["by_lux"].values())
    far = sum(v["5-10"]["truth"] for v in res["by_lux"].values())
    assert near >= 80 and far >= 80, (near, far)
    found_near = sum(v["0-5"]["recall"] * v["0-5"]["truth"] for v in res["by_lux"].values() if v["0-5"]["truth"])
    found_far = sum(v["5-10"]["recall"] * v["5-10"]["truth"] for v in res["by_lux"].values() if v["5-10"]["truth"])
    # Shipped model (width 24, hard-negative weight 4, 14000 iterations) on these frames: 99.0 % / 89.3 % recall,
    # 97.8 % precision (the 10000-iteration one before it: 100.0 / 90.2 / 96.1; classical: 96.2 / 81.2 / 87.6).
    assert found_near / near >= 0.98, res["by_lux"]
    assert found_far / far >= 0.85, res["by_lux"]
    assert res["overall"]["precision"] >= 0.94, res["overall"]
    assert sum(res["false_detections_on"].values()) == res["overall"]["false"]
    mb = res["missed_beside"]
    assert sum(v["balls"] for v in mb.values()) == res["overall"]["truth"]
    missed = res["overall"]["truth"] - round(res["overall"]["recall"] * res["overall"]["truth"])
    assert sum(v["missed"] for v in mb.values()) == missed
    # The infrared stream goes through the same model.
    ir = evaluate(detector.detect, heldout, "infra1")
    assert ir["frames"] >= 5
    assert ir["overall"]["recall"] >= 0.94 and ir["overall"]["precision"] >= 0.92, ir["overall"]  # 95.3, 96.7


def test_centres_and_radii_are_subpixel_on_simulated_frames(detector: OnnxDetector, heldout) -> None:
    errs, rad = [], []
    for s in heldout:
        dets = detector.detect(s.grey)
        if not dets:
            continue
        du = np.array([[d.u, d.v, d.radius] for d in dets])
        for u, v, r, rng in s.positives:
            if rng > 8.0:
                continue
            k = int(np.argmin(np.hypot(du[:, 0] - u, du[:, 1] - v)))
            e = float(np.hypot(du[k, 0] - u, du[k, 1] - v))
            if e <= max(3.0, r):
                errs.append(e)
                rad.append(du[k, 2] / r)
    assert len(errs) >= 100
    assert np.median(errs) < 0.6, np.median(errs)
    assert 0.8 < np.median(rad) < 1.25, np.median(rad)


def test_rgb_grey_and_padding_agree(detector: OnnxDetector, heldout) -> None:
    s = heldout[3]
    rgb = np.repeat(s.grey[..., None], 3, axis=2)
    a, b = detector.detect(s.grey), detector.detect(rgb)
    assert a == b and a
    assert all(isinstance(d, Detection) for d in a)
    # A crop whose size is no multiple of 16 is padded, not resized: the same balls at the same place. The
    # stride-4 grid shifts against the balls by the crop offset, so a ball's centre moves by a fraction of a pixel
    # (a resize to 848 x 480 would move them by 2 % of their distance from the centre, several px), and a
    # detection near the score threshold may come and go: counted over the balls of all frames, not one frame's.
    shifts = []
    for f in heldout:
        full, part = detector.detect(f.grey), detector.detect(f.grey[5:467, 9:839])
        for d in full:
            if not (30 < d.u - 9 < 800 and 30 < d.v - 5 < 430) or not len(f.positives):
                continue
            gap = np.hypot(f.positives[:, 0] - d.u, f.positives[:, 1] - d.v)
            if gap.min() > max(3.0, f.positives[int(np.argmin(gap)), 2]):
                continue  # on no ball
            shift = min((np.hypot(e.u + 9 - d.u, e.v + 5 - d.v) for e in part), default=np.inf)
            shifts.append((shift, d.radius, d.score))
    shift, radius, score = np.array(shifts).T
    # Shipped model: 198 balls, median 0.25 px, 92 % within 1 px; 3 not found again within 3 px, each scored
    # within 0.08 of the threshold, and a near ball of 43 px radius moved by 3.6 px.
    assert len(shift) >= 150, len(shift)
    assert np.median(shift) < 0.35, np.median(shift)
    assert np.mean(shift <= 1.0) >= 0.9, np.sort(shift)[-20:]
    lost = shift > np.maximum(3.0, 0.1 * radius)
    assert np.all(score[lost] < detector.score_threshold + 0.1), np.c_[shift, radius, score][lost]
    assert np.mean(lost) <= 0.03, np.c_[shift, radius, score][lost]


def test_decode_peaks_offsets_and_nms() -> None:
    maps = np.zeros((4, 12, 16), np.float32)
    maps[0] = -8.0
    maps[0, 3, 5] = 4.0  # one ball: cell (5, 3), offset (+0.25, -0.25), radius 2
    maps[1, 3, 5], maps[2, 3, 5], maps[3, 3, 5] = 0.25, -0.25, np.log(2.0)
    maps[0, 3, 6] = 3.0  # its neighbour, regressing to a centre 1 px away: the same ball
    maps[1, 3, 6], maps[2, 3, 6] = -0.5, -0.25
    maps[0, 8, 10] = 2.0  # a large ball lighting two cells 4 px apart ...
    maps[0, 8, 12] = 1.5
    maps[3, 8, 10] = maps[3, 8, 12] = np.log(9.0)  # ... radius 9: NMS keeps the better one
    maps[0, 10, 2] = -1.0  # below threshold
    dets = decode(maps, 0.0, (48, 64), OnnxParams())
    assert len(dets) == 2
    d = dets[0]
    assert d.u == pytest.approx(4 * 5.25 + 1.5) and d.v == pytest.approx(4 * 2.75 + 1.5)
    assert d.radius == pytest.approx(2.0, rel=1e-5) and d.score == pytest.approx(1 / (1 + np.exp(-4.0)), rel=1e-5)
    assert dets[1].u == pytest.approx(41.5) and dets[1].radius == pytest.approx(9.0, rel=1e-5)

    # Two far balls 5 px apart, their centres in neighbouring cells: a 3x3 peak rule would keep one.
    maps[0, 5, 1], maps[0, 5, 2] = 2.5, 2.4
    maps[1, 5, 1], maps[1, 5, 2] = 0.5, 0.75
    maps[3, 5, 1] = maps[3, 5, 2] = np.log(1.6)
    pair = [d for d in decode(maps, 0.0, (48, 64), OnnxParams()) if d.v == pytest.approx(21.5)]
    assert sorted(d.u for d in pair) == pytest.approx([7.5, 12.5])
    assert len(decode(maps, 0.0, (48, 64), OnnxParams(nms_min_px=6.0))) == 3  # the pair is one ball


def test_blank_frames_give_nothing(detector: OnnxDetector) -> None:
    assert detector.detect(np.zeros((480, 848), np.uint8)) == []
    assert detector.detect(np.full((480, 848), 128, np.uint8)) == []


def test_bad_inputs_are_named(tmp_path) -> None:
    with pytest.raises(OnnxDetectorError, match="nowhere.onnx"):
        OnnxDetector(tmp_path / "nowhere.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(OnnxDetectorError, match="junk.onnx"):
        OnnxDetector(junk)
    with pytest.raises(OnnxDetectorError, match="num_threads"):
        OnnxParams(num_threads=0)
    with pytest.raises(OnnxDetectorError, match="1.5"):
        OnnxParams(score_threshold=1.5)
    det = OnnxDetector()
    with pytest.raises(OnnxDetectorError, match="float32"):
        det.detect(np.zeros((480, 848), np.float32))


def test_latency_on_one_thread(detector: OnnxDetector, heldout) -> None:
    img = heldout[0].grey
    detector.detect(img)
    ts = []
    for _ in range(15):
        t0 = time.perf_counter()
        detector.detect(img)
        ts.append(time.perf_counter() - t0)
    # The target is 10 ms (make bench measures it); CI machines are shared, so only gross regressions fail.
    assert np.median(ts) < 0.03, np.median(ts)


def test_false_detections_are_told_apart_by_what_they_lie_on() -> None:
    from minebl_tools.benchmarks.detection import false_kind

    seen = (("lamp", 100.0, 50.0, 4.0), ("strip", 300.0, 200.0, 6.0), ("dust", 500.0, 50.0, 1.0))
    assert false_kind(Detection(101.0, 52.0, 3.0, 0.9), seen) == "lamp"
    assert false_kind(Detection(100.0, 56.9, 2.0, 0.9), seen) == "lamp"  # within 4 + 3 px
    assert false_kind(Detection(100.0, 57.1, 2.0, 0.9), seen) == "other"
    assert false_kind(Detection(305.0, 203.0, 2.0, 0.9), seen) == "strip"
    assert false_kind(Detection(500.0, 50.0, 2.0, 0.9), seen) == "other"  # not a kind that is counted
    assert false_kind(Detection(10.0, 10.0, 2.0, 0.9), ()) == "other"


def test_missed_balls_are_told_apart_by_what_they_lie_beside() -> None:
    from minebl_tools.benchmarks.detection import missed_kind

    pos = np.array([[100.0, 100.0, 3.0, 4.0], [107.0, 100.0, 2.0, 5.0], [300.0, 100.0, 2.0, 9.0], [500, 90, 2, 3]])
    frac = np.array([1.0, 1.0, 1.0, 0.6])
    lamps = (("lamp", 300.0, 108.0, 4.0), ("dust", 500.0, 95.0, 3.0))
    # Discs 2 px apart (7 - 3 - 2) merge; one more pixel and they would not.
    assert missed_kind(0, pos, frac, np.zeros((0, 3)), lamps) == "ball"
    assert missed_kind(1, pos, frac, np.zeros((0, 3)), lamps) == "ball"
    far = pos.copy()
    far[1, 0] = 107.1
    assert missed_kind(0, far, frac, np.zeros((0, 3)), ()) == "isolated"
    assert missed_kind(0, far, frac, np.array([[96.0, 100.0, 1.0]]), ()) == "ball"  # a hidden ball counts too
    assert missed_kind(2, pos, frac, np.zeros((0, 3)), lamps) == "distractor"  # 8 <= 4 + 2 + 3
    assert missed_kind(2, pos, frac, np.zeros((0, 3)), (("lamp", 300.0, 109.1, 4.0),)) == "isolated"
    assert missed_kind(3, pos, frac, np.zeros((0, 3)), lamps) == "partly_hidden"  # dust is not a distractor kind


def test_heldout_set_is_balanced_over_light_levels() -> None:
    samples = heldout_samples(7, 1)
    assert sorted(s.lux for s in samples) == sorted(LUX_LEVELS)


def test_emitter_off_dimming_counts_balls_and_lamps() -> None:
    from minebl_ros.sim.dataset import Sample
    from minebl_tools.benchmarks.detection import emitter_off_dimming

    on = np.zeros((60, 80), np.uint8)
    on[10, 10] = on[30, 30] = on[50, 70] = 255
    off = on.copy()
    off[10, 10] = 120  # a ball 1.5 m away that dims to under half
    pos = np.array([[10.0, 10.0, 2.0, 1.5], [30.0, 30.0, 2.0, 6.0]])
    s = Sample(on, on, pos, np.array([1.0, 1.0]), np.zeros((0, 3)), 1.0, "x", 1, (("lamp", 70.0, 50.0, 1.0),), off)
    res = emitter_off_dimming([s, Sample(on, None, pos, np.ones(2), np.zeros((0, 3)), 1.0, "x", 1)])
    assert res["0-2"] == {"count": 1, "dims": 1.0, "saturated_off": 0.0}
    assert res["5-8"] == {"count": 1, "dims": 0.0, "saturated_off": 1.0}
    assert res["lamp"] == {"count": 1, "dims": 0.0, "saturated_off": 1.0}
    assert res["2-5"]["count"] == 0


def test_operating_points_equal_decoding_at_each_threshold(detector: OnnxDetector, heldout) -> None:
    from minebl_tools.benchmarks.detection import BenchmarkError, operating_points

    ops = operating_points(heldout, thresholds=(0.6, 0.3))
    assert [o["threshold"] for o in ops] == [0.3, 0.6]
    for o in ops:
        direct = evaluate(OnnxDetector(params=OnnxParams(score_threshold=o["threshold"])).detect, heldout)["overall"]
        assert (o["recall"], o["precision"]) == (direct["recall"], direct["precision"])
    assert ops[0]["recall"] > ops[1]["recall"]
    assert ops[0]["precision"] < ops[1]["precision"]
    for bad in ((), (0.0, 0.5), (0.5, 1.0)):
        with pytest.raises(BenchmarkError, match="thresholds"):
            operating_points(heldout, thresholds=bad)


def test_lamp_cues_measure_brightness_and_implied_size() -> None:
    from minebl_ros.core.camera_model import CameraIntrinsics
    from minebl_ros.sim.dataset import Sample
    from minebl_tools.benchmarks.detection import lamp_cues

    intr = CameraIntrinsics(848, 480, 424.0, 424.0, 423.5, 239.5)
    grey = np.zeros((480, 848), np.uint8)
    infra = np.zeros_like(grey)
    depth = np.full(grey.shape, 9000, np.uint16)  # the wall behind
    yy, xx = np.mgrid[:480, :848]
    # A 35 mm ball 3 m away (4.9 px), and a 80 mm lamp dome 4 m away (8.5 px) whose front is its depth.
    r_ball, r_lamp = 424.0 * 0.035 / 3.0, 424.0 * 0.08 / 4.0
    ball = (xx - 300) ** 2 + (yy - 200) ** 2 <= r_ball**2
    lamp = (xx - 600) ** 2 + (yy - 200) ** 2 <= r_lamp**2
    grey[ball], infra[ball], depth[ball] = 255, 255, 3000 - 35
    grey[lamp], infra[lamp], depth[lamp] = 240, 90, 4000 - 80
    pos = np.array([[300.0, 200.0, r_ball, 3.0]])
    lamps = (("lamp", 600.0, 200.0, r_lamp),)
    s = Sample(grey, infra, pos, np.ones(1), np.zeros((0, 3)), 1.0, "x", 1, lamps, None, depth, intr)
    dets = [Detection(300.0, 200.0, r_ball, 0.9), Detection(600.0, 200.0, r_lamp, 0.5)]
    res = lamp_cues(lambda img: dets, [s, Sample(grey, infra, pos, np.ones(1), np.zeros((0, 3)), 1.0, "x", 1)])
    assert res["count"] == {"ball": 1, "lamp": 1}
    cues = res["cues"]
    assert cues["colour_mean"]["ball"]["p50"] == 255.0 and cues["colour_mean"]["lamp"]["p50"] == 240.0
    assert cues["infra_mean"]["lamp"]["p50"] == 90.0
    # Image radius x range / fx over 35 mm: about 1 for the ball, at least 80 / 35 for the lamp (the
    # ranging takes its flat face for a 35 mm ball's front, so it reads the lamp a little farther).
    assert cues["implied_radius_ratio"]["ball"]["p50"] == pytest.approx(1.0, abs=0.05)
    assert 0.08 / 0.035 <= cues["implied_radius_ratio"]["lamp"]["p50"] <= 1.15 * 0.08 / 0.035
    assert cues["implied_radius_ratio"]["lamps_inside"] == 0 and res["lamps_inside_every_cue"] == 0


def test_distractor_gap_follows_a_long_strip() -> None:
    from minebl_tools.benchmarks.detection import distractor_gap, false_kind, missed_kind

    # A strip 60 px long and 4 px high along u (semi-axes 30 and 2), centred at (200, 100).
    strip = ("strip", 200.0, 100.0, math.sqrt(60 * 4 / math.pi), 30.0, 2.0, 0.0)
    assert distractor_gap(235.0, 100.0, strip) == pytest.approx(5.0)  # beyond its end
    assert distractor_gap(200.0, 105.0, strip) == pytest.approx(3.0)  # beside it
    assert distractor_gap(210.0, 100.0, strip) < 0  # on it
    turned = strip[:6] + (math.pi / 2,)  # the same strip along v
    assert distractor_gap(200.0, 135.0, turned) == pytest.approx(5.0)
    assert distractor_gap(235.0, 100.0, strip[:4]) == pytest.approx(35.0 - strip[3])  # a disc when no ellipse
    # A detection at the strip's end lies on it; the equal-area disc (8.7 px) would have called it other.
    assert false_kind(Detection(232.5, 100.0, 2.0, 0.9), (strip,)) == "strip"
    assert false_kind(Detection(232.5, 100.0, 2.0, 0.9), (strip[:4],)) == "other"
    pos = np.array([[236.0, 100.0, 3.0, 4.0]])
    assert missed_kind(0, pos, np.ones(1), np.zeros((0, 3)), (strip,)) == "distractor"


def test_simulated_distractors_carry_their_ellipse() -> None:
    from minebl_ros.sim.dataset import render_scene

    s = render_scene("heldout", 7, 1)[0]  # corridor: tube lamps along the roof
    lamps = [d for d in s.distractors if d[0] == "lamp"]
    assert lamps
    for _, _, _, r, a, b, _ in lamps:
        assert a >= b > 0
        assert a * b == pytest.approx(r * r, rel=0.35)  # the ellipse's area is about the pixels'
    assert max(a / b for *_, a, b, _ in lamps) > 3.0  # a tube seen from below is long


def test_benchmark_run_gives_every_table_on_a_small_heldout_set() -> None:
    from minebl_tools.benchmarks.detection import markdown, run

    res = run(scenes=7, frames=1)
    assert res["heldout"]["frames"] == 7
    assert [o["threshold"] for o in res["operating_points"]] == sorted(o["threshold"] for o in res["operating_points"])
    assert res["lamp_cues"]["count"]["ball"] > 50
    md = "\n".join(markdown(res))
    for heading in ("| threshold |", "| cue | balls | lamps |", "| in the image | count |", "| detector | lamp |"):
        assert heading in md
    for k, o in enumerate(res["operating_points"]):
        o["met"] = k == 0
    assert f"thresholds {res['operating_points'][0]['threshold']:.2f} meet every" in "\n".join(markdown(res))
    res["operating_points"][0]["met"] = False
    assert "no threshold meets every" in "\n".join(markdown(res))


def test_ablation_sets_the_effect_against_the_seeds_spread() -> None:
    from minebl_tools.benchmarks.detection import ABLATION_SEEDS, BenchmarkError, ablation_model, ablation_summary

    def res(r_far: float, p_far: float) -> dict:
        bins = {b: {"recall": 0.9, "precision": 0.9} for b in ("0-2", "2-5", "5-8")}
        return {"by_distance": {**bins, "8-10": {"recall": r_far, "precision": p_far}}, "overall": bins["0-2"]}

    s = ablation_summary({"with": [res(0.86, 0.9), res(0.82, 0.9)], "without": [res(0.84, 0.9), res(0.85, 0.9)]})
    assert s["by_distance"]["8-10"]["with"]["recall"] == [0.86, 0.82]
    assert s["effect_recall_8_10"] == pytest.approx(-0.005)
    assert s["seed_spread_recall_8_10"] == pytest.approx(0.04)
    res_md = {"ablation": s}
    from minebl_tools.benchmarks import detection

    section = detection.markdown_ablation(res_md)
    assert "| 8-10 | 86.0 / 82.0 | 84.0 / 85.0 |" in "\n".join(section)
    assert "inside the seeds' spread" in "\n".join(section)
    s = ablation_summary({"with": [res(0.90, 0.9), res(0.89, 0.9)], "without": [res(0.84, 0.9), res(0.85, 0.9)]})
    assert "larger than the seeds' spread" in "\n".join(detection.markdown_ablation({"ablation": s}))
    assert ablation_model("with", ABLATION_SEEDS[0]).name == "ballnet_ablation_reorg.onnx"
    assert ablation_model("without", 8).name == "ballnet_ablation_no_reorg_seed8.onnx"
    with pytest.raises(BenchmarkError, match="'both'"):
        ablation_model("both", 7)
