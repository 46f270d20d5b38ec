"""Global identification: which anchors the measured balls are, from the geometry alone (RANSAC over triples).

Hypotheses from triples of measured points whose three side lengths match an anchor triple within
their uncertainty (the map's pairwise distances are indexed in a sorted array), each aligned
rigidly, all anchors predicted and inliers counted with the chi-square gate; the best hypotheses
are refined by re-association and Gauss-Newton alignment. The best has the most inliers, then the
smallest chi-square (plus the prior's Mahalanobis term when a prior is given). When another
assignment of as many anchors is not less likely by the factor ``ambiguity_ratio``, the frame is
**ambiguous**: no labels are returned, with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.arrays import skew
from minebl_ros.core.identification import (
    _DENSE_MAX,
    GLOBAL,
    Identification,
    IdentifierConfig,
    ViewModel,
    _failure,
    _Hypothesis,
    _measurement_arrays,
    _refine,
    _result,
)
from minebl_ros.core.pose import rotvec_to_matrix
from minebl_ros.core.stats import chi2_ppf
from minebl_ros.core.types import NodeMeasurement, PosePrior

_NEAREST = 4
"""Anchors (nearest in metres) scored per mapped point when screening global hypotheses."""

# ----------------------------------------------------------------------------------------------
# Global identification


class MapIndex:
    """The anchor map's pairwise distances, sorted, for looking up anchor pairs by a measured distance.

    With ``max_distance`` only the pairs closer than that (from the k-d tree): O(N) pairs for a long
    mine instead of N^2/2 (10,000 anchors: 50 million pairs; BENCHMARKS.md, Notes).
    """

    def __init__(self, anchors: AnchorMap, max_distance: float | None = None) -> None:
        A = anchors.positions
        self.anchors = anchors
        self.size = len(A)
        self.max_distance = max_distance
        self.tree = cKDTree(A)
        if max_distance is None:
            i, j = np.triu_indices(self.size, 1)
        else:
            pairs = self.tree.query_pairs(max_distance, output_type="ndarray").reshape(-1, 2)
            i, j = pairs.min(axis=1), pairs.max(axis=1)
        d = np.linalg.norm(A[i] - A[j], axis=1)
        order = np.argsort(d)
        self.distance = d[order]
        self.first = i[order]
        self.second = j[order]

    def pairs(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Anchor pairs with lo[q] <= distance <= hi[q] per query q: (query index, anchor a, anchor b), a < b."""
        s0 = np.searchsorted(self.distance, lo, "left")
        s1 = np.searchsorted(self.distance, hi, "right")
        cnt = s1 - s0
        q = np.repeat(np.arange(len(lo)), cnt)
        k = np.repeat(s0, cnt) + _ranks(cnt)
        return q, self.first[k], self.second[k]


def _ranks(cnt: np.ndarray) -> np.ndarray:
    """0..c-1 for each count c, concatenated."""
    total = int(cnt.sum())
    return np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)


def _triple_candidates(
    p: np.ndarray, C: np.ndarray, sel: np.ndarray, index: MapIndex, cfg: IdentifierConfig, need: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured triples (T, 3) of point indices, their anchor triples (T, 3) with consistent side lengths,
    and each one's support: the number of further balls whose distances to the triple fit some anchor.

    With ``need`` > 0 only hypotheses with at least that support are kept. The support needs a bit
    set per (measured pair, anchor): maps above _DENSE_MAX anchors skip it (support = all balls).
    """
    M = index.size
    ns = len(sel)
    li, lj = np.triu_indices(ns, 1)
    gi, gj = sel[li], sel[lj]
    diff = p[gj] - p[gi]
    d = np.linalg.norm(diff, axis=1)
    u = diff / np.maximum(d, 1e-9)[:, None]
    var = np.einsum("ni,nij,nj->n", u, C[gi] + C[gj], u)
    k = math.sqrt(chi2_ppf(cfg.pair_probability, 1))
    half = k * np.sqrt(var)
    q, a_pairs, b_pairs = index.pairs(d - half, d + half)
    M2 = M * M
    keys = np.sort(np.concatenate([q * M2 + a_pairs * M + b_pairs, q * M2 + b_pairs * M + a_pairs]))
    pair_id = np.full((ns, ns), -1)
    pair_id[li, lj] = np.arange(len(li))
    pair_id[lj, li] = pair_id[li, lj]
    # Measured triples i < j < k, skipping near-collinear ones (their alignment is ill-determined).
    ti, tj, tk = (x.ravel() for x in np.meshgrid(np.arange(ns), np.arange(ns), np.arange(ns), indexing="ij"))
    keep = (ti < tj) & (tj < tk)
    ti, tj, tk = ti[keep], tj[keep], tk[keep]
    P0, P1, P2 = p[sel[ti]], p[sel[tj]], p[sel[tk]]
    area2 = np.linalg.norm(np.cross(P1 - P0, P2 - P0), axis=1)
    longest = np.max(np.stack([d[pair_id[ti, tj]], d[pair_id[tj, tk]], d[pair_id[ti, tk]]]), axis=0)
    good = area2 / np.maximum(longest, 1e-9) >= cfg.min_triangle_height
    ti, tj, tk = ti[good], tj[good], tk[good]
    pij, pjk, pik = pair_id[ti, tj], pair_id[tj, tk], pair_id[ti, tk]
    # (a, b) for side ij ...
    s0 = np.searchsorted(keys, pij * M2)
    s1 = np.searchsorted(keys, (pij + 1) * M2)
    cnt = s1 - s0
    t = np.repeat(np.arange(len(ti)), cnt)
    kab = keys[np.repeat(s0, cnt) + _ranks(cnt)] - pij[t] * M2
    a, b = kab // M, kab % M
    # ... then c with (b, c) matching side jk ...
    base = pjk[t] * M2 + b * M
    s0 = np.searchsorted(keys, base)
    s1 = np.searchsorted(keys, base + M)
    cnt = s1 - s0
    r = np.repeat(np.arange(len(t)), cnt)
    c = keys[np.repeat(s0, cnt) + _ranks(cnt)] % M
    t, a, b = t[r], a[r], b[r]
    # ... and (a, c) matching side ik.
    k3 = pik[t] * M2 + a * M + c
    pos = np.minimum(np.searchsorted(keys, k3), len(keys) - 1) if len(keys) else np.zeros(len(k3), int)
    ok = (c != a) & (keys[pos] == k3) if len(keys) else np.zeros(len(k3), bool)
    t, a, b, c = t[ok], a[ok], b[ok], c[ok]
    ti, tj, tk = ti[t], tj[t], tk[t]
    if need > 0 and M <= _DENSE_MAX and len(t):
        # Pose-free support: a fourth ball l backs the hypothesis when some anchor d matches its three
        # distances to the triple (bit sets of anchors per (measured pair, anchor), ANDed).
        B = np.zeros((len(li), M, M), bool)
        B[q, a_pairs, b_pairs] = True
        B[q, b_pairs, a_pairs] = True
        Bp = np.packbits(B, axis=2)
        sup = np.zeros(len(t), int)
        for f in range(ns):
            hit = Bp[pair_id[ti, f], a] & Bp[pair_id[tj, f], b] & Bp[pair_id[tk, f], c]
            sup += np.any(hit != 0, axis=1) & (ti != f) & (tj != f) & (tk != f)
        keep = sup >= need
        ti, tj, tk, a, b, c, sup = ti[keep], tj[keep], tk[keep], a[keep], b[keep], c[keep], sup[keep]
    else:
        sup = np.full(len(ti), len(sel) - 3)
    pts = np.stack([sel[ti], sel[tj], sel[tk]], axis=1)
    return pts, np.stack([a, b, c], axis=1), sup


def _batch_align(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted Kabsch for stacks of point sets (H, K, 3) -> R (H, 3, 3), t (H, 3)."""
    ws = w / w.sum(axis=1, keepdims=True)
    cs = np.einsum("hk,hki->hi", ws, src)
    cd = np.einsum("hk,hki->hi", ws, dst)
    Hm = np.einsum("hk,hki,hkj->hij", ws, src - cs[:, None], dst - cd[:, None])
    U, _, Vt = np.linalg.svd(Hm)
    det = np.linalg.det(np.einsum("hji,hkj->hik", Vt, U))
    D = np.broadcast_to(np.eye(3), Hm.shape).copy()
    D[:, 2, 2] = np.sign(det)
    R = np.einsum("hji,hjk,hlk->hil", Vt, D, U)
    t = cd - np.einsum("hij,hj->hi", R, cs)
    return R, t


def _batch_refine(
    R: np.ndarray, t: np.ndarray, P: np.ndarray, Q: np.ndarray, Cinv: np.ndarray, iterations: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton on the Mahalanobis residuals R p + t - a for stacks (H, K, 3) of point sets.

    The weighted Kabsch start ignores how anisotropic the depth noise is, which for distant balls
    leaves the pose well outside its own covariance; a few steps reach the maximum-likelihood pose.
    Returns R, t and the covariance (J^T W J)^-1 (H, 6, 6) at the result.
    """
    eye = np.broadcast_to(np.eye(3), P.shape[:2] + (3, 3))
    for it in range(iterations + 1):
        q = np.matmul(P, R.transpose(0, 2, 1))
        J = np.concatenate([eye, -skew(q)], axis=3)
        Rk = R[:, None]
        W = np.matmul(np.matmul(Rk, Cinv), Rk.transpose(0, 1, 3, 2))
        JtW = np.matmul(J.transpose(0, 1, 3, 2), W)
        info = np.matmul(JtW, J).sum(axis=1) + 1e-12 * np.eye(6)
        if it == iterations:
            break
        e = q + t[:, None, :] - Q
        g = np.matmul(JtW, e[..., None])[..., 0].sum(axis=1)
        delta = -np.linalg.solve(info, g[..., None])[..., 0]
        R = np.matmul(rotvec_to_matrix(delta[:, 3:]), R)
        t = t + delta[:, :3]
    return R, t, np.linalg.inv(info)


def _screen(
    p: np.ndarray,
    C: np.ndarray,
    index: MapIndex,
    pts: np.ndarray,
    anc: np.ndarray,
    cfg: IdentifierConfig,
    prior: PosePrior | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Align each triple hypothesis and count the balls it explains: (signature (H, N), d2 (H, N), count (H,)).

    The signature holds, per ball, the anchor inside its chi-square gate (the closest of the
    _NEAREST nearest in metres) or -1; count is the number of distinct anchors in it. Hypotheses
    outside the prior or workspace get count 0.
    """
    A = index.anchors.positions
    n, nh = len(p), len(pts)
    gate = cfg.gate
    sig = np.full((nh, n), -1)
    best_d2 = np.full((nh, n), np.inf)
    count = np.zeros(nh, int)
    if nh == 0:
        return sig, best_d2, count
    R, t = _batch_align(p[pts], A[anc], 1.0 / np.trace(C[pts], axis1=2, axis2=3))
    R, t, Ph = _batch_refine(R, t, p[pts], A[anc], np.linalg.inv(C)[pts])
    alive = np.ones(nh, bool)
    if prior is not None:
        # Cheap pre-screen on the camera position alone (3 dof of the prior's 6-dof gate).
        dt = t - prior.camera_in_map.translation
        St = Ph[:, :3, :3] + prior.covariance[:3, :3]
        d2t = np.einsum("hi,hi->h", dt, np.linalg.solve(St, dt[..., None])[..., 0])
        alive &= d2t <= chi2_ppf(cfg.prior_probability, 6)
    if cfg.workspace is not None:
        lo, hi = cfg.workspace
        alive &= np.all((t >= lo - cfg.workspace_margin) & (t <= hi + cfg.workspace_margin), axis=1)
    q = np.einsum("hij,nj->hni", R, p)
    m = q + t[:, None, :]
    # Pre-screen in metres: a point can only be an inlier if its nearest anchor lies within
    # sqrt(gate * trace(S)), with trace(S) bounded by the point's and the pose's uncertainty.
    dist, _ = index.tree.query(m.reshape(-1, 3), k=1)
    tr_t = np.trace(Ph[:, :3, :3], axis1=1, axis2=2)
    tr_r = np.trace(Ph[:, 3:, 3:], axis1=1, axis2=2)
    lever = np.linalg.norm(q, axis=2)
    bound = gate * (
        np.trace(C, axis1=1, axis2=2)[None, :] + (np.sqrt(tr_t)[:, None] + lever * np.sqrt(tr_r)[:, None]) ** 2
    )
    alive &= np.count_nonzero(dist.reshape(nh, n) ** 2 <= bound, axis=1) >= cfg.min_anchors
    live = np.flatnonzero(alive)
    if live.size == 0:
        return sig, best_d2, count
    R, t, Ph, q, m = R[live], t[live], Ph[live], q[live], m[live]
    J = np.concatenate([np.broadcast_to(np.eye(3), q.shape[:2] + (3, 3)), -skew(q)], axis=3)
    RC = np.matmul(R[:, None], C[None])
    S = np.matmul(RC, R[:, None].transpose(0, 1, 3, 2)) + np.matmul(np.matmul(J, Ph[:, None]), J.transpose(0, 1, 3, 2))
    Si = np.linalg.inv(S)
    kq = min(_NEAREST, index.size)
    _, nearest = index.tree.query(m.reshape(-1, 3), k=kq)
    nearest = nearest.reshape(len(live), n, kq)
    e = m[:, :, None, :] - A[nearest]
    d2 = np.sum(np.matmul(e, Si) * e, axis=3)
    best_k = np.argmin(d2, axis=2)
    bd2 = np.take_along_axis(d2, best_k[..., None], axis=2)[..., 0]
    sg = np.where(bd2 <= gate, np.take_along_axis(nearest, best_k[..., None], axis=2)[..., 0], -1)
    srt = np.sort(sg, axis=1)
    distinct = (srt >= 0) & np.concatenate([np.ones((len(live), 1), bool), srt[:, 1:] != srt[:, :-1]], axis=1)
    sig[live], best_d2[live], count[live] = sg, bd2, distinct.sum(axis=1)
    return sig, best_d2, count


def identify_global(
    measurements: Sequence[NodeMeasurement],
    anchors: AnchorMap,
    config: IdentifierConfig | None = None,
    prior: PosePrior | None = None,
    index: MapIndex | None = None,
    view: ViewModel | None = None,
) -> Identification:
    """Labels from the geometry alone (RANSAC over triples, chi-square verification, ambiguity check).

    ``prior`` (optional) discards hypotheses outside its probability region and adds its
    Mahalanobis term to their scores, which breaks symmetries it can resolve. ``view`` (optional)
    adds the cost of anchors a hypothesis expects in view that no ball matched. ``index`` caches
    the map's pairwise distances (built when None).

    Hypotheses are screened in order of their pose-free support (further balls whose distances to
    the triple fit some anchor): a hypothesis explaining c balls has support of at least c - 3, so
    once the best explains c, only those with support >= c - 4 can rival it. Without ``prior``,
    ``config.global_min_anchors`` anchors are needed (at least ``min_anchors``).
    """
    config = IdentifierConfig() if config is None else config
    if prior is not None and len(anchors) > _DENSE_MAX:
        anchors, index = _near_prior(anchors, index, config, prior, view)
    if prior is None and config.global_min_anchors > config.min_anchors:
        strict = replace(config, min_anchors=config.global_min_anchors)
        out = _identify_global(measurements, anchors, strict, index, view)
        return out if out.ok else replace(out, reason=f"{out.reason} (no pose prior)")
    return _identify_global(measurements, anchors, config, index, view, prior)


def _near_prior(
    anchors: AnchorMap, index: MapIndex | None, cfg: IdentifierConfig, prior: PosePrior, view: ViewModel | None
) -> tuple[AnchorMap, MapIndex | None]:
    """The part of a large map the camera can see from anywhere in the prior's region (and its index).

    The camera lies within sqrt(chi2_6 * trace) of the prior's position; it sees no ball beyond the
    view's max depth (or half the max pair distance). Labels are ids, so the result needs no mapping back.
    """
    reach = view.max_depth if view is not None else (cfg.max_pair_distance or math.inf) / 2.0
    spread = math.sqrt(chi2_ppf(cfg.prior_probability, 6) * float(np.trace(prior.covariance[:3, :3])))
    if not math.isfinite(reach + spread):
        return anchors, index
    tree = index.tree if index is not None and index.anchors is anchors else cKDTree(anchors.positions)
    near = np.sort(np.asarray(tree.query_ball_point(prior.camera_in_map.translation, reach + spread), dtype=int))
    if len(near) >= len(anchors):
        return anchors, index
    if len(near) < cfg.min_anchors:
        near = np.arange(min(len(anchors), max(4, cfg.min_anchors)))  # too few to identify: fails with its reason
    sub = AnchorMap(tuple(anchors.ids[i] for i in near), anchors.positions[near], anchors.radius)
    return sub, MapIndex(sub, cfg.max_pair_distance)


def _identify_global(
    measurements: Sequence[NodeMeasurement],
    anchors: AnchorMap,
    config: IdentifierConfig,
    index: MapIndex | None,
    view: ViewModel | None,
    prior: PosePrior | None = None,
) -> Identification:
    cfg = config
    p, C = _measurement_arrays(measurements, cfg.anchor_sigma)
    n = len(p)
    if n < cfg.min_anchors:
        return _failure(n, GLOBAL, f"{n} balls measured, {cfg.min_anchors} anchors needed")
    index = index if index is not None and index.anchors is anchors else MapIndex(anchors, cfg.max_pair_distance)
    A = anchors.positions
    sel = np.argsort(np.trace(C, axis1=1, axis2=2))[: cfg.max_triple_points]
    pts, anc, sup = _triple_candidates(p, C, np.sort(sel), index, cfg, need=cfg.min_anchors - 3)
    nh = len(pts)
    if nh == 0:
        return _failure(n, GLOBAL, "no three measured balls match the side lengths of any anchor triangle")
    sig = np.full((nh, n), -1)
    best_d2 = np.full((nh, n), np.inf)
    count = np.zeros(nh, int)
    done = np.zeros(nh, bool)
    level = int(sup.max())
    while True:
        todo = np.flatnonzero(~done & (sup >= level))
        if todo.size:
            sig[todo], best_d2[todo], count[todo] = _screen(p, C, index, pts[todo], anc[todo], cfg, prior)
            done[todo] = True
        top = int(count.max())
        need = max(cfg.min_anchors, top - 1) - 3
        if level <= need or done.all():
            break
        level = max(need, level - 2)
    if top < cfg.min_anchors:
        # (hypotheses with too little pose-free support to reach min_anchors are not screened: top 0)
        best = f"best hypothesis explains {top} balls as anchors" if top else "no hypothesis explains enough balls"
        return _failure(n, GLOBAL, f"{best}, {cfg.min_anchors} needed", nhyp=nh)
    # Representatives: the best-scoring hypothesis of each group of mutually compatible signatures.
    cost = np.where(sig >= 0, best_d2, 0.0).sum(axis=1)
    cand = np.flatnonzero(count >= max(cfg.min_anchors, top - 1))
    cand = cand[np.lexsort((cost[cand], -count[cand]))]
    sigs = _unique_rows(sig[cand], best_d2[cand])
    _, first = np.unique(sigs, axis=0, return_index=True)
    sigs = sigs[np.sort(first)]  # distinct signatures, best first
    reps: list[np.ndarray] = []
    for s in sigs:
        if not reps or not _compatible_any(s, np.array(reps)):
            reps.append(s)
            if len(reps) >= cfg.max_refined:
                break
    hyps: list[_Hypothesis] = []
    reasons: list[str] = []
    for s in reps:
        hyp, why = _refine(p, C, A, s, cfg, prior, index.tree)
        if hyp is None:
            reasons.append(why)
        elif not any(np.array_equal(hyp.labels, h.labels) for h in hyps):
            if view is not None:
                seen = np.zeros(len(A), bool)
                seen[hyp.labels[hyp.labels >= 0]] = True
                if len(A) > _DENSE_MAX:  # only anchors within the depth range can be expected
                    near = np.asarray(index.tree.query_ball_point(hyp.pose.translation, view.max_depth), dtype=int)
                    hyp.missed = int(np.count_nonzero(view.expected(hyp.pose, A[near]) & ~seen[near]))
                else:
                    hyp.missed = int(np.count_nonzero(view.expected(hyp.pose, A) & ~seen))
                hyp.miss_cost = view.miss_cost
            hyps.append(hyp)
    if not hyps:
        return _failure(n, GLOBAL, f"no hypothesis verified ({reasons[0] if reasons else 'none'})", nhyp=nh)
    return _decide(hyps, anchors.ids, cfg, n, nh)


def _unique_rows(sig: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Signatures (H, N) with each anchor kept only on its closest point in each row."""
    h, n = sig.shape
    out = sig.copy()
    key = np.where(sig >= 0, np.arange(h)[:, None] * (int(sig.max(initial=0)) + 1) + sig, -1).ravel()
    order = np.lexsort((d2.ravel(), key))
    k = key[order]
    dup = np.zeros(k.size, bool)
    dup[1:] = (k[1:] == k[:-1]) & (k[1:] >= 0)
    out.ravel()[order[dup]] = -1
    return out


def _compatible_any(s: np.ndarray, reps: np.ndarray) -> bool:
    """Whether signature s agrees with some representative wherever both label a ball, on at least three balls."""
    both = (s >= 0)[None, :] & (reps >= 0)
    agree = np.all(~both | (reps == s[None, :]), axis=1)
    return bool(np.any(agree & (both.sum(axis=1) >= 3)))


def _decide(hyps: list[_Hypothesis], ids: Sequence[str], cfg: IdentifierConfig, n: int, nh: int) -> Identification:
    hyps.sort(key=lambda h: (-h.n, h.score))
    best = hyps[0]
    rivals = [h for h in hyps[1:] if h.n == best.n]
    margin = min((h.score - best.score for h in rivals), default=float("inf"))
    threshold = 2.0 * math.log(cfg.ambiguity_ratio)
    if margin < threshold:
        close = sum(h.score - best.score < threshold for h in rivals)
        rival = rivals[0]
        diff = [i for i in range(n) if best.labels[i] != rival.labels[i]]

        def names(h: _Hypothesis) -> str:
            return ",".join(ids[h.labels[i]] if h.labels[i] >= 0 else "-" for i in diff)

        ratio = math.exp(min(0.5 * margin, 700.0))
        reason = (
            f"ambiguous: {close + 1} assignments of {best.n} anchors fit comparably "
            f"(-2 log likelihood {best.score:.1f} vs {rival.score:.1f}, ratio {ratio:.3g} < {cfg.ambiguity_ratio:g}); "
            f"balls {diff} are {names(best)} or {names(rival)}"
        )
        return _failure(n, GLOBAL, reason, ambiguous=True, nhyp=nh)
    return _result(best, ids, GLOBAL, margin, nh, "")
