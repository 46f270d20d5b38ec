"""Target tracks: persistent ids, M-of-N confirmation, timeout, and the default run's targets."""

from __future__ import annotations

import numpy as np
import pytest
from test_association import default_run

from minebl_ros.core.tracking import TargetTracker, TrackerConfig, TrackingError
from minebl_ros.offline import OfflineConfig, OfflinePipeline

COV = np.eye(3) * 0.02**2


def walk(tr: TargetTracker, starts, velocities, stamps, rng, sigma=0.02):
    """Feed noisy positions of constant-velocity targets; returns the ids given to each target per frame."""
    out = []
    for t in stamps:
        pos = np.array([s + v * t for s, v in zip(starts, velocities, strict=True)])
        pos = pos + rng.normal(scale=sigma, size=pos.shape)
        states = tr.update(pos, t, np.broadcast_to(COV, (len(pos), 3, 3)))
        out.append([(s.id, s.confirmed) for s in states])
    return out


def test_ids_persist_through_a_crossing_and_confirm_after_m_of_n() -> None:
    tr = TargetTracker(TrackerConfig(confirm_hits=3, confirm_window=5, require_evidence=False))
    rng = np.random.default_rng(0)
    # Two people passing each other 0.6 m apart at 0.5 m/s each, 10 Hz.
    stamps = np.arange(0, 8, 0.1)
    ids = walk(
        tr,
        [np.array([0.0, 0.3, 1.4]), np.array([4.0, -0.3, 1.5])],
        [np.array([0.5, 0, 0]), np.array([-0.5, 0, 0])],
        stamps,
        rng,
    )
    assert [c for _, c in ids[0]] == [False, False] and [c for _, c in ids[2]] == [True, True]
    first = [i for i, _ in ids[0]]
    assert all([i for i, _ in frame] == first for frame in ids), "an id switched"
    assert len(tr.tracks) == 2


def test_single_frame_clutter_is_never_confirmed_and_is_dropped() -> None:
    tr = TargetTracker(TrackerConfig(confirm_hits=3, confirm_window=5, timeout_s=1.0, require_evidence=False))
    rng = np.random.default_rng(1)
    for k in range(30):
        t = 0.1 * k
        person = np.array([1.0 + 0.05 * k, 0.0, 1.4])
        clutter = rng.uniform([0, -2, 0], [10, 2, 3])  # a new glint somewhere every frame
        states = tr.update(np.vstack([person, clutter]), t, np.broadcast_to(COV, (2, 3, 3)))
        assert not states[1].confirmed
    confirmed = tr.confirmed
    assert len(confirmed) == 1 and confirmed[0].id == "target_1"
    # Tentative tracks that cannot reach 3 hits within their first 5 updates are gone.
    assert len(tr.tracks) <= 1 + 3


def test_a_target_seen_twice_in_five_frames_stays_tentative() -> None:
    tr = TargetTracker(TrackerConfig(confirm_hits=3, confirm_window=5))
    p = np.array([[2.0, 0.0, 1.4]])
    seen = [True, False, False, True, False, False, False]
    for k, s in enumerate(seen):
        states = tr.update(p if s else np.zeros((0, 3)), 0.1 * k, COV[None] if s else None)
        assert all(not st.confirmed for st in states)
    assert tr.confirmed == []


def test_a_lost_target_times_out_and_returns_with_a_new_id() -> None:
    tr = TargetTracker(TrackerConfig(confirm_hits=2, confirm_window=3, timeout_s=0.5, require_evidence=False))
    p = np.array([[2.0, 0.0, 1.4]])
    for k in range(5):
        (s,) = tr.update(p, 0.1 * k, COV[None])
    assert s.confirmed and s.id == "target_1"
    tr.update(np.zeros((0, 3)), 0.8)  # not seen: coasting, still there
    assert [t.id for t in tr.tracks] == ["target_1"]
    tr.update(np.zeros((0, 3)), 1.0)  # 0.6 s unseen > timeout
    assert tr.tracks == []
    (s,) = tr.update(p, 1.1, COV[None])
    assert s.id == "target_2" and not s.confirmed


def test_the_gate_follows_the_covariance() -> None:
    tr = TargetTracker(TrackerConfig(confirm_hits=1, confirm_window=1, accel_sigma=0.0, initial_speed_sigma=0.01))
    (a,) = tr.update(np.array([[0.0, 0, 1]]), 0.0, COV[None])
    # 0.3 m away: far outside a 2 cm point's gate, inside a 20 cm one's.
    (b,) = tr.update(np.array([[0.3, 0, 1]]), 0.1, COV[None])
    assert b.id != a.id
    tr2 = TargetTracker(TrackerConfig(confirm_hits=1, confirm_window=1, accel_sigma=0.0, initial_speed_sigma=0.01))
    (a,) = tr2.update(np.array([[0.0, 0, 1]]), 0.0, (np.eye(3) * 0.2**2)[None])
    (b,) = tr2.update(np.array([[0.3, 0, 1]]), 0.1, (np.eye(3) * 0.2**2)[None])
    assert b.id == a.id


def test_two_tracks_on_one_ball_merge_into_the_older() -> None:
    tr = TargetTracker(TrackerConfig(confirm_hits=1, confirm_window=1))
    tr.update(np.array([[0.0, 0, 1.4], [0.12, 0, 1.3]]), 0.0, np.broadcast_to(COV, (2, 3, 3)))
    assert len(tr.tracks) == 2  # two balls 16 cm apart are two targets
    # A second detection 4 cm from a tracked ball: balls cannot overlap, so it is the same ball.
    tr.update(np.array([[0.0, 0, 1.4], [0.04, 0, 1.4], [0.12, 0, 1.3]]), 0.1, np.broadcast_to(COV, (3, 3, 3)))
    assert [t.id for t in tr.tracks] == ["target_1", "target_2"]


def test_time_going_back_resets_and_bad_input_is_refused() -> None:
    tr = TargetTracker()
    tr.update(np.array([[0.0, 0, 1]]), 5.0)
    tr.update(np.array([[0.0, 0, 1]]), 1.0)
    assert len(tr.tracks) == 1 and tr.tracks[0].id == "target_2"
    with pytest.raises(TrackingError):
        tr.update(np.array([[np.nan, 0, 1]]), 2.0)
    with pytest.raises(TrackingError):
        TrackerConfig(confirm_hits=4, confirm_window=3)


def test_default_run_keeps_each_target_under_one_id() -> None:
    """The pipeline's tracks on the default scenario at 5 Hz: no id switches, confirmation within the window."""
    run = default_run()
    cfg = OfflineConfig()
    pipe = OfflinePipeline(run.anchors, run.camera_in_base, run.start, cfg, run.intrinsics)
    seq: dict[str, list[str]] = {}
    first_seen: dict[str, int] = {}
    first_confirmed: dict[str, int] = {}
    spurious = set()
    for n, s in enumerate(run.shots):
        step = pipe.process(s.stamp, s.measurements)
        for i, tr in zip(step.labels.target_indices, step.labels.tracks, strict=True):
            t = s.truth[i]
            if t.kind == "target":
                first_seen.setdefault(t.id, n)
                if tr.confirmed:
                    seq.setdefault(t.id, []).append(tr.id)
                    first_confirmed.setdefault(t.id, n)
            elif tr.confirmed:
                spurious.add(tr.id)
        # Only confirmed tracks are published as target nodes.
        published = {nd.id for nd in step.labels.nodes if nd.id.startswith("target_")}
        assert published == {tr.id for tr in step.labels.tracks if tr.confirmed}
    switches = {k: sum(a != b for a, b in zip(v, v[1:], strict=False)) for k, v in seq.items()}
    assert set(seq) == {"101", "102"} and switches == {"101": 0, "102": 0}, switches
    assert not spurious
    for k in seq:
        assert first_confirmed[k] - first_seen[k] <= cfg.tracker.confirm_window - 1


def _static_views(point, bias, frames=90, rate=30.0, sigma=0.01, seed=3):
    """A camera driving along x at 0.5 m/s past ``point``; ``bias(d)``: the measured centre's shift for
    the unit line of sight d (zero for a ball). Yields (stamp, measured position, camera position)."""
    rng = np.random.default_rng(seed)
    for k in range(frames):
        t = k / rate
        cam = np.array([0.5 * t, 0.0, 0.5])
        d = (point - cam) / np.linalg.norm(point - cam)
        yield t, point + bias(d) + rng.normal(scale=sigma, size=3), cam


def test_a_static_ball_is_confirmed_once_seen_from_lines_of_sight_apart() -> None:
    cfg = TrackerConfig(evidence_view_deg=5.0)
    tr = TargetTracker(cfg)
    ball = np.array([6.0, 2.0, 1.5])
    confirmed_at = None
    for t, z, cam in _static_views(ball, lambda d: np.zeros(3)):
        (s,) = tr.update(z[None], t, (0.01**2 * np.eye(3))[None], viewpoints=cam)
        if s.confirmed and confirmed_at is None:
            confirmed_at = t
    # 5 degrees of view from 6 m away at 0.5 m/s take about a second; M of N alone would take 0.1 s.
    assert confirmed_at is not None and 0.3 < confirmed_at < 2.5


def test_a_lamp_that_never_ranges_consistently_is_never_confirmed() -> None:
    """A saturated disc: its measured centre scatters four times beyond the covariance the ranging gives it."""
    tr = TargetTracker(TrackerConfig())
    lamp = np.array([6.0, 2.0, 2.7])
    for t, z, cam in _static_views(lamp, lambda d: -0.05 * d, frames=150, sigma=0.04):
        (s,) = tr.update(z[None], t, (0.01**2 * np.eye(3))[None], viewpoints=cam)
        assert not s.confirmed, f"lamp confirmed at {t:.2f} s"


def test_a_walking_target_is_confirmed_by_its_motion_without_viewpoints() -> None:
    tr = TargetTracker(TrackerConfig())
    rng = np.random.default_rng(4)
    confirmed_at = None
    for k in range(60):
        t = k / 30.0
        z = np.array([2.0 + 0.5 * t, 0.5, 1.4]) + rng.normal(scale=0.02, size=3)
        (s,) = tr.update(z[None], t, COV[None])
        if s.confirmed and confirmed_at is None:
            confirmed_at = t
    assert confirmed_at is not None and confirmed_at < 1.0


def test_evidence_parameters_are_validated() -> None:
    with pytest.raises(TrackingError, match="evidence_p"):
        TrackerConfig(evidence_p=0.0)
    with pytest.raises(TrackingError, match="evidence_view_deg"):
        TrackerConfig(evidence_view_deg=180.0)
    with pytest.raises(TrackingError, match="viewpoints"):
        TargetTracker(TrackerConfig()).update(np.zeros((1, 3)), 0.0, COV[None], viewpoints=np.full(3, np.nan))


def test_a_static_ball_of_a_lamps_size_is_never_confirmed() -> None:
    """Ranges as one ball from lines of sight apart, but its image is three times a ball's."""
    cfg = TrackerConfig(evidence_view_deg=5.0, size_gate=True)
    ball, lamp = TargetTracker(cfg), TargetTracker(cfg)
    rng = np.random.default_rng(11)
    point = np.array([6.0, 2.0, 1.5])
    ball_confirmed = False
    for t, z, cam in _static_views(point, lambda d: np.zeros(3)):
        size = cfg.size_log_bias + rng.normal(scale=cfg.size_frame_sigma)
        (b,) = ball.update(z[None], t, (0.01**2 * np.eye(3))[None], viewpoints=cam, sizes=[size])
        (s,) = lamp.update(z[None], t, (0.01**2 * np.eye(3))[None], viewpoints=cam, sizes=[np.log(3.0) + size])
        ball_confirmed |= b.confirmed
        assert not s.confirmed, f"lamp-sized ball confirmed at {t:.2f} s"
    assert ball_confirmed
    # A glint smaller than a ball is refused too; unknown sizes (NaN) or the gate off (the default) do not refuse.
    small = TargetTracker(TrackerConfig(require_evidence=False, confirm_hits=1, confirm_window=1, size_gate=True))
    assert not small.update(point[None], 0.0, COV[None], sizes=[np.log(0.5)])[0].confirmed
    unknown = TargetTracker(TrackerConfig(require_evidence=False, confirm_hits=1, confirm_window=1, size_gate=True))
    assert unknown.update(point[None], 0.0, COV[None], sizes=[np.nan])[0].confirmed
    off = TargetTracker(TrackerConfig(require_evidence=False, confirm_hits=1, confirm_window=1, size_gate=False))
    assert off.update(point[None], 0.0, COV[None], sizes=[np.log(0.5)])[0].confirmed


def test_the_size_defaults_are_the_classical_detectors() -> None:
    from minebl_ros.core.labelling import SIZE_MODELS

    cfg = TrackerConfig()
    assert (cfg.size_log_bias, cfg.size_log_sigma, cfg.size_frame_sigma) == tuple(SIZE_MODELS["classical"])


def test_size_parameters_are_validated() -> None:
    with pytest.raises(TrackingError, match="size_p"):
        TrackerConfig(size_p=1.0)
    with pytest.raises(TrackingError, match="size_log_sigma"):
        TrackerConfig(size_log_sigma=0.0)
    with pytest.raises(TrackingError, match="size_frame_sigma"):
        TrackerConfig(size_frame_sigma=-1.0)
    with pytest.raises(TrackingError, match="sizes"):
        TargetTracker(TrackerConfig()).update(np.zeros((1, 3)), 0.0, COV[None], sizes=[0.0, 0.0])
