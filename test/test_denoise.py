"""Disparity-domain denoising: spatial (both methods), fill, temporal, full-frame chain and per-node windows."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minebl_ros.core import denoise as denoise_module
from minebl_ros.core.denoise import (
    DenoiseChain,
    DenoiseError,
    DenoiseParams,
    NodeDenoiser,
    TemporalFilter,
    depth_to_disparity,
    disparity_to_depth,
    fill_holes,
    spatial_filter,
)

FB = 40.0


def _exact_rows(x: np.ndarray, alpha: float, delta: float) -> np.ndarray:
    """librealsense-style recursion, left to right, by plain loops (the reference)."""
    y = x.astype(float).copy()
    for r in range(x.shape[0]):
        for n in range(1, x.shape[1]):
            if x[r, n] > 0 and x[r, n - 1] > 0 and abs(x[r, n] - x[r, n - 1]) <= delta:
                y[r, n] = alpha * x[r, n] + (1 - alpha) * y[r, n - 1]
    return y


def test_disparity_round_trip_and_holes() -> None:
    z = np.array([[1.0, 2.0, 0.0, np.nan, np.inf]], np.float32)
    d = depth_to_disparity(z, FB)
    assert d[0, 0] == pytest.approx(40.0) and d[0, 1] == pytest.approx(20.0)
    assert (d[0, 2:] == 0).all()
    back = disparity_to_depth(d, FB)
    np.testing.assert_allclose(back[0, :2], [1.0, 2.0], rtol=1e-6)
    assert (back[0, 2:] == 0).all()


def test_recursive_scan_matches_the_sequential_recursion() -> None:
    rng = np.random.default_rng(0)
    x = (10 + rng.normal(0, 0.2, (6, 80))).astype(np.float32)
    x[:, 40:] += 5.0  # an edge
    x[2, 10:13] = 0.0  # a hole
    p = DenoiseParams(spatial_method="recursive", spatial_passes=1)
    from minebl_ros.core.denoise import _recursive_rows, _scan_steps

    got = _recursive_rows(np.ascontiguousarray(x), p.spatial_alpha, p.spatial_delta_px, _scan_steps(p.spatial_alpha))
    want = _exact_rows(x, p.spatial_alpha, p.spatial_delta_px)
    np.testing.assert_allclose(got, want, atol=1e-3)


@pytest.mark.parametrize("method", ["bilateral", "recursive"])
def test_spatial_smooths_flat_regions_and_keeps_edges_and_holes(method: str) -> None:
    rng = np.random.default_rng(1)
    truth = np.full((60, 80), 10.0, np.float32)
    truth[:, 40:] = 14.0
    x = truth + rng.normal(0, 0.08, truth.shape).astype(np.float32)
    x[30, 20] = 0.0
    y = spatial_filter(x, DenoiseParams(spatial_method=method))
    assert y[30, 20] == 0.0
    flat = np.zeros(truth.shape, bool)
    flat[5:55, 5:35] = True
    flat[30, 20] = False
    assert np.std(y[flat] - truth[flat]) < 0.5 * np.std(x[flat] - truth[flat])
    # the edge stays a step: the columns next to it keep their own side's level
    assert abs(float(np.mean(y[:, 39])) - 10.0) < 0.05 and abs(float(np.mean(y[:, 40])) - 14.0) < 0.05


def test_fill_takes_the_farthest_neighbour_and_leaves_wide_holes() -> None:
    d = np.full((20, 20), 10.0, np.float32)
    d[5, 5] = 0.0
    d[5, 6] = 8.0  # farther (smaller disparity) neighbour
    d[10:20, 10:20] = 0.0  # a region with no depth at all, wider than the fill reach
    out, filled = fill_holes(d, iterations=2)
    assert out[5, 5] == pytest.approx(8.0) and filled[5, 5]
    assert (out[15:20, 15:20] == 0).all()
    assert not filled[d > 0].any()
    empty, f2 = fill_holes(np.zeros((8, 8), np.float32))
    assert (empty == 0).all() and not f2.any()


def test_temporal_average_restart_and_persistence() -> None:
    tf = TemporalFilter(DenoiseParams(temporal_alpha=0.5, temporal_delta_px=0.5, persistence=2))
    a = np.array([[10.0, 10.0, 10.0]], np.float32)
    tf.update(a)
    out = tf.update(np.array([[10.2, 12.0, 10.0]], np.float32))
    assert out[0, 0] == pytest.approx(10.1)  # Eq. 2 blend
    assert out[0, 1] == pytest.approx(12.0)  # an edge in time restarts
    assert tf.variance_factor[0, 0] == pytest.approx(0.5) and tf.variance_factor[0, 1] == 1.0
    missing = np.array([[0.0, 12.0, 0.0]], np.float32)
    for _ in range(6):  # valid in 2 of the last 8 frames: held
        assert tf.update(missing)[0, 0] == pytest.approx(10.1)
    assert tf.update(missing)[0, 0] == 0.0  # only 1 of the last 8: dropped


def test_chain_reduces_noise_without_inventing_depth() -> None:
    rng = np.random.default_rng(2)
    z = np.full((48, 64), 4.0, np.float32)
    z[:, :8] = 0.0  # a strip with no depth
    chain = DenoiseChain(FB)
    errs = []
    for _ in range(6):
        noisy = z + (z**2 * 0.08 / FB * rng.normal(size=z.shape)).astype(np.float32) * (z > 0)
        out = chain.process(noisy)
        errs.append(np.std(out.depth_m[:, 16:] - 4.0))
    assert (out.depth_m[:, :6] == 0).all()
    assert errs[-1] < 0.5 * np.std(noisy[:, 16:] - 4.0)


def test_node_windows_keep_state_per_node_while_they_move() -> None:
    rng = np.random.default_rng(3)
    nd = NodeDenoiser(FB)
    tracks = []
    for k in range(5):
        z = np.full((60, 80), 5.0, np.float32) + rng.normal(0, 0.05, (60, 80)).astype(np.float32)
        wins = nd.process([(20.0 + k, 30.0, 3.0), (60.0, 15.0 + 0.4 * k, 2.0)], z)
        tracks.append([w.track for w in wins])
        assert all(w.disparity.shape == wins[0].disparity.shape for w in wins[:1])
    assert all(t == tracks[0] for t in tracks)
    assert wins[0].variance_factor.mean() < 0.6  # averaged over frames
    # a detection far from every window starts a new track
    other = nd.process([(5.0, 5.0, 2.0)], np.full((60, 80), 5.0, np.float32))
    assert other[0].track not in tracks[0]
    assert nd.process([(500.0, 5.0, 2.0)], np.full((60, 80), 5.0, np.float32)) == [None]


def test_a_node_without_readings_keeps_its_state_for_the_next_reading() -> None:
    """A frame with no depth at all in a node's window (saturated, out of range) passes unfiltered,
    and the node's temporal average resumes afterwards instead of starting again."""
    rng = np.random.default_rng(4)
    nd = NodeDenoiser(FB)

    def frame(empty: bool = False) -> np.ndarray:
        z = np.full((60, 80), 5.0, np.float32) + rng.normal(0, 0.05, (60, 80)).astype(np.float32)
        if empty:
            z[20:40, 10:30] = np.nan
        return z

    for _ in range(3):
        (first,) = nd.process([(20.0, 30.0, 3.0)], frame())
    (gap,) = nd.process([(20.3, 30.0, 3.0)], frame(empty=True))
    assert not gap.valid_raw.any() and (gap.variance_factor == 1.0).all()
    (after,) = nd.process([(20.0, 30.0, 3.0)], frame())
    assert after.track == first.track
    assert after.variance_factor.mean() < first.variance_factor.mean()  # four frames averaged now, not one


@pytest.mark.parametrize(
    "kwargs",
    [{"spatial_alpha": 0.0}, {"temporal_delta_px": -1.0}, {"spatial_passes": 11}, {"spatial_method": "median"}],
)
def test_bad_parameters_name_the_fault(kwargs: dict) -> None:
    with pytest.raises(DenoiseError, match=next(iter(kwargs))):
        DenoiseParams(**kwargs)


def test_bad_images_raise_denoise_error() -> None:
    with pytest.raises(DenoiseError):
        spatial_filter(np.zeros((2, 2, 2), np.float32))
    with pytest.raises(DenoiseError):
        DenoiseChain(0.0)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    box=st.tuples(st.integers(0, 30), st.integers(0, 40), st.integers(7, 18), st.integers(7, 24)),
    iterations=st.integers(0, 3),
    frames=st.integers(1, 3),
)
def test_denoising_never_creates_depth_inside_an_empty_region(seed, box, iterations, frames) -> None:
    """Fill reaches `iterations` px into a hole, spatial and temporal none: deeper inside stays empty."""
    rng = np.random.default_rng(seed)
    y0, x0, hh, ww = box
    chain = DenoiseChain(FB, DenoiseParams(fill_iterations=iterations))
    for _ in range(frames):
        z = rng.uniform(0.5, 10.0, (48, 64)).astype(np.float32)
        z[rng.random(z.shape) < 0.1] = 0.0
        z[y0 : y0 + hh, x0 : x0 + ww] = 0.0
        out = chain.process(z)
    k = iterations
    inner = out.depth_m[y0 + k : y0 + hh - k, x0 + k : x0 + ww - k]
    assert (inner == 0).all()
    assert np.isfinite(out.depth_m).all() and (out.depth_m >= 0).all()


class _WindowByWindow(NodeDenoiser):
    """The per-node chain as it was before the pixel-wise steps ran over all windows at once (the reference)."""

    def process(self, dets, depth_m, state_shift=None):
        h, w = depth_m.shape
        p = self.params
        match = self._associate(dets)
        tracks: dict = {}
        out: list = []
        for (u, v, r), tid in zip(dets, match, strict=True):
            if not (np.isfinite(u) and np.isfinite(v) and np.isfinite(r)) or not (0 <= u < w and 0 <= v < h):
                out.append(None)
                continue
            half = int(np.ceil(max(1.0, r))) + self.margin_px
            uc, vc = int(round(u)), int(round(v))
            u0, v0 = max(0, uc - half), max(0, vc - half)
            u1, v1 = min(w, uc + half + 1), min(h, vc + half + 1)
            raw = depth_to_disparity(depth_m[v0:v1, u0:u1], self.focal_baseline)
            valid = raw > 0
            prev = self._tracks.get(tid) if tid is not None else None
            if not valid.any():
                if tid is None or tid in tracks:
                    tid = self._next
                    self._next += 1
                if prev is not None:
                    tracks[tid] = denoise_module.replace(prev, u=u, v=v)
                out.append(
                    denoise_module.NodeWindow(
                        u0, v0, raw, valid, np.zeros(raw.shape, bool), np.ones(raw.shape, np.float32), tid
                    )
                )
                continue
            d = spatial_filter(raw, p) if p.spatial else raw
            filled = np.zeros(d.shape, bool)
            if p.fill:
                d, filled = fill_holes(d, p.fill_iterations)
            factor = np.ones(d.shape, np.float32)
            if p.temporal:
                temporal = denoise_module._carried_temporal(prev, d.shape, u0, v0, tid, state_shift, p)
                d = temporal.update(d)
                factor = temporal.variance_factor.copy()
            else:
                temporal = TemporalFilter(p)
            if tid is None or tid in tracks:
                tid = self._next
                self._next += 1
            tracks[tid] = denoise_module._Track(u, v, u0, v0, d.shape, temporal, (prev.seen + 1) if prev else 1)
            out.append(denoise_module.NodeWindow(u0, v0, d, valid, filled, factor, tid))
        self._tracks = tracks
        return out


@pytest.mark.parametrize(
    "params",
    [
        DenoiseParams(),
        DenoiseParams(persistence=0, fill_iterations=1),
        DenoiseParams(spatial=False),
        DenoiseParams(fill=False),
        DenoiseParams(temporal=False),
        DenoiseParams(spatial_method="recursive"),
    ],
)
def test_windows_filtered_together_equal_window_by_window(params: DenoiseParams) -> None:
    """All windows of a frame filtered at once give bit for bit the windows filtered one by one, over
    moving, appearing, vanishing, overlapping, border-cut and empty windows and shifted temporal states."""
    rng = np.random.default_rng(8)
    fast, ref = NodeDenoiser(FB, params), _WindowByWindow(FB, params)
    h, w = 90, 140
    centres = rng.uniform([0, 0], [w, h], (9, 2))
    radii = rng.uniform(1.0, 9.0, 9)
    for k in range(40):
        z = (4.0 + 0.02 * np.arange(w)[None, :] + rng.normal(0, 0.03, (h, w))).astype(np.float32)
        z[rng.random((h, w)) < 0.15] = np.nan  # scattered holes
        z[30:50, 60:85] = np.nan  # a region without depth
        for (cu, cv), r in zip(centres, radii, strict=True):
            yy, xx = np.ogrid[:h, :w]
            z[(xx - cu) ** 2 + (yy - cv) ** 2 <= r * r] = 2.5 + 0.001 * k
        centres += rng.normal(0, 0.8, centres.shape)  # drifting nodes
        dets = [(float(cu), float(cv), float(r)) for (cu, cv), r in zip(centres, radii, strict=True)]
        dets = [d for d, keep in zip(dets, rng.random(len(dets)) > 0.15, strict=True) if keep]
        dets.append((float(w) + 3.0, 5.0, 2.0))  # off the image
        dets.append((70.0, 40.0, 4.0))  # inside the region without depth
        if k % 7 == 3:
            dets.append((0.2, h - 0.7, 6.0))  # cut by the image corner

        def shift(track: int) -> float:
            return 0.01 * (track % 4) - 0.015

        got, want = fast.process(dets, z, shift), ref.process(dets, z, shift)
        assert len(got) == len(want)
        for a, b in zip(got, want, strict=True):
            assert (a is None) == (b is None)
            if a is None:
                continue
            assert (a.u0, a.v0, a.track) == (b.u0, b.v0, b.track)
            for field in ("disparity", "valid_raw", "filled", "variance_factor"):
                x, y = getattr(a, field), getattr(b, field)
                assert x.dtype == y.dtype and x.shape == y.shape, field
                assert np.array_equal(x, y), (k, field)


def test_silhouette_keeps_the_wall_out_of_the_ball() -> None:
    """Ball and wall 0.2 px of disparity apart (below the 0.625 px edge threshold): the spatial filter
    smooths them together, unless it is limited to the detection's disc."""
    z = np.full((40, 40), FB / 8.0, np.float32)  # wall: disparity 8.0
    yy, xx = np.mgrid[0:40, 0:40]
    ball = (xx - 20.0) ** 2 + (yy - 20.0) ** 2 <= 4.0**2
    z[ball] = FB / 8.2  # ball: disparity 8.2
    p = DenoiseParams(temporal=False, fill=False)
    mixed = NodeDenoiser(FB, p).process([(20.0, 20.0, 4.0)], z)[0]
    clean = NodeDenoiser(FB, p, silhouette=True).process([(20.0, 20.0, 4.0)], z)[0]
    inner = ball[clean.v0 : clean.v0 + clean.disparity.shape[0], clean.u0 : clean.u0 + clean.disparity.shape[1]]
    assert np.mean(mixed.disparity[inner]) < 8.17  # pulled towards the wall
    assert np.allclose(clean.disparity[inner], 8.2, atol=1e-4)
    assert not clean.valid_raw[~inner].any()  # outside the disc reads as a hole


def test_unknown_shift_restarts_the_nodes_average() -> None:
    nd = NodeDenoiser(FB, DenoiseParams(spatial=False, fill=False))
    z1, z2 = np.full((30, 30), 5.0, np.float32), np.full((30, 30), 5.01, np.float32)
    nd.process([(15.0, 15.0, 3.0)], z1)
    (w,) = nd.process([(15.0, 15.0, 3.0)], z2, lambda track: None)
    assert np.allclose(w.disparity[w.valid_raw], FB / 5.01, atol=1e-5)  # this frame alone
    assert np.all(w.variance_factor == 1.0)
