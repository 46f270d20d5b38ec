"""The paper's linear methods: "ls" (Eq. 10 and 11), "centroid" and "weighted_centroid"
(Sec. 3.3.2, Eq. 12 to 14) over groups of anchors."""

from __future__ import annotations

from itertools import combinations
from math import comb

import numpy as np

from minebl_ros.core.solver.linalg import (
    DEFAULT_RANGE_VARIANCE,
    MIN_RANGE_VARIANCE,
    UNOBSERVABLE_VARIANCE,
    _pseudo_inverse,
    _whitener,
)

MAX_SUBSETS = 200
"""Most anchor groups (weighted_centroid, centroid) or triples (trilateration) solved; beyond
that a fixed-seed sample of distinct ones."""

GROUP_SIZE = 5
"""Smallest over-determined group of weighted_centroid and centroid: with more anchors than this
the groups leave one out, with this many or fewer there is one group of all (see _groups)."""

SUBSET_RCOND = 1e-3
"""A group whose A_i has singular values spread wider than this is too flat to use."""


SUBSET_SEED = 20220
MIN_SUBSET_RESIDUAL = 1e-9
"""Floor (m^2) on norm(A_i x_i - b_i) in Eq. 13, so an exact group gets a large but finite weight."""


# ---------------------------------------------------------------------------------------------
# ls: Eq. 10 and 11


def _linear_system(a: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 10 with the last anchor as reference: A (N-1, 3), L (N-1,) and dL/drho (N-1, N)."""
    ref, rest = a[-1], a[:-1]
    A = 2.0 * (rest - ref)
    L = rho[-1] ** 2 - rho[:-1] ** 2 + np.sum(rest**2, axis=1) - ref @ ref
    D = np.zeros((len(rho) - 1, len(rho)))
    D[:, :-1] = np.diag(-2.0 * rho[:-1])
    D[:, -1] = 2.0 * rho[-1]
    return A, L, D


def _ls_sigma2(A: np.ndarray, L: np.ndarray, D: np.ndarray, x: np.ndarray, rank: int) -> float:
    """Common range variance from the linear residuals, whitened by L's covariance shape D D^T."""
    dof = len(L) - rank
    if dof < 1:
        return DEFAULT_RANGE_VARIANCE
    e = _whitener(D @ D.T) @ (A @ x - L)
    return max(float(e @ e) / dof, MIN_RANGE_VARIANCE)


def _solve_ls(a: np.ndarray, rho: np.ndarray, var: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, int]:
    """Eq. 11 by least squares, with first-order covariance through L's dependence on rho^2.

    When A is rank deficient the minimum-norm solution is returned (its unobservable component is
    that of the anchor centroid) and the covariance gets UNOBSERVABLE_VARIANCE along the null space.
    Without variances, a common range variance comes from the linear residuals with
    (N - 1 - rank) degrees of freedom, or DEFAULT_RANGE_VARIANCE when there are none.
    """
    A, L, D = _linear_system(a, rho)
    pinv, null, rank = _pseudo_inverse(A)
    x = pinv @ L
    CL = _ls_sigma2(A, L, D, x, rank) * (D @ D.T) if var is None else (D * var) @ D.T
    cov = pinv @ CL @ pinv.T + UNOBSERVABLE_VARIANCE * (null @ null.T)
    return x, cov, rank


# ---------------------------------------------------------------------------------------------
# centroid and weighted_centroid: Sec. 3.3.2, Eq. 12 to 14


def _sample(n: int, k: int) -> np.ndarray:
    """Index rows (M, k) of k-anchor subsets: all of them in lexicographic order, or a fixed-seed
    sample of MAX_SUBSETS distinct ones."""
    if comb(n, k) <= MAX_SUBSETS:
        return np.array(list(combinations(range(n), k)), dtype=int)
    rng = np.random.default_rng(SUBSET_SEED)
    draws = np.sort(np.argsort(rng.random((4 * MAX_SUBSETS, n)), axis=1)[:, :k], axis=1)
    _, first = np.unique(draws, axis=0, return_index=True)
    return draws[np.sort(first)[:MAX_SUBSETS]]


def _groups(n: int) -> np.ndarray:
    """The groups of data of the centroid methods: the N leave-one-out subsets of N - 1 anchors
    when N >= 6; for N <= 5 a single group of all anchors (then both centroids equal "ls").

    The paper leaves the groups open. Each group must be over-determined for Eq. 13 to mean
    anything: a 4-anchor group gives Eq. 10 three rows in three unknowns, A_i x_i = b_i holds
    exactly and the weight is infinite; five anchors give one degree of freedom, N - 1 anchors give
    N - 5. Leave-one-out groups have the most degrees of freedom per group, so the weights are
    stable (with 1-dof groups the weight 1 / |A_i x_i - b_i| is as wild as 1 / |N(0, 1)| and the
    weighted centroid follows one arbitrary group: BENCHMARKS.md, design notes); and a
    single wrong range is missing from exactly one group, whose residual then stands out, so the
    weight acts as a soft outlier rejection. N groups also keep the cost linear in N. With N <= 5
    no proper subset is over-determined: the paper, too, finds the two centroids alike with few
    anchors (Fig. 10).
    """
    k = n - 1 if n > GROUP_SIZE else n
    return _sample(n, k)


def _scatter_columns(blocks: np.ndarray, idx: np.ndarray, n: int) -> np.ndarray:
    """G (3, n) = sum over m of blocks[m] (3, k) added into the columns idx[m] (k,) (np.add.at, by a
    one-hot product: several times faster)."""
    m, k = idx.shape
    onehot = np.zeros((m * k, n))
    onehot[np.arange(m * k), idx.ravel()] = 1.0
    return np.transpose(blocks, (1, 0, 2)).reshape(3, m * k) @ onehot


def _solve_centroid(
    a: np.ndarray, rho: np.ndarray, var: np.ndarray | None, weighted: bool
) -> tuple[np.ndarray, np.ndarray, int]:
    """Traditional (plain mean) or weighted (Eq. 12 to 14) centroid of the groups' Eq. 11 solutions.

    Each group is solved as in "ls" (Eq. 10, its last anchor as reference), by pseudo-inverse, so
    coplanar anchors give every group the same in-plane solution space; groups of lower rank than
    the whole map are skipped. The weight of group i is 1 / norm(A_i x_i - b_i) (floored at
    MIN_SUBSET_RESIDUAL) or 1. The covariance is the first-order propagation of the range noise
    through the combination with the weights held fixed, plus (weighted) the weighted scatter of
    the group solutions, which accounts for the weights' own dependence on the noise; with no
    usable group the "ls" result is returned.
    """
    n = len(rho)
    idx = _groups(n)
    ga, gr = a[idx], rho[idx]
    ref = ga[:, -1:, :]
    A = 2.0 * (ga[:, :-1] - ref)
    b = gr[:, -1:] ** 2 - gr[:, :-1] ** 2 + np.sum(ga[:, :-1] ** 2, axis=2) - np.sum(ref**2, axis=2)
    u, s, vt = np.linalg.svd(A, full_matrices=False)
    ranks = np.count_nonzero(s > SUBSET_RCOND * s[:, :1], axis=1)
    # the map's rank is the groups' largest: leaving one of five or more anchors out never lowers
    # the rank of all of them (some anchor is not needed to span the others' affine hull)
    map_rank = int(ranks.max())
    ok = ranks == map_rank
    if map_rank == 0 or not np.any(ok):
        return _solve_ls(a, rho, var)
    u, s, vt, A, b, idx, gr = u[ok], s[ok], vt[ok], A[ok], b[ok], idx[ok], gr[ok]
    s_inv = np.where(np.arange(3) < map_rank, 1.0 / np.maximum(s, 1e-300), 0.0)
    pinv = np.einsum("mji,mj,mkj->mik", vt, s_inv, u)  # (M, 3, k-1)
    xs = np.einsum("mik,mk->mi", pinv, b)
    if weighted:
        res = np.linalg.norm(np.einsum("mki,mi->mk", A, xs) - b, axis=1)
        wts = 1.0 / np.maximum(res, MIN_SUBSET_RESIDUAL)
    else:
        wts = np.ones(len(xs))
    wts = wts / wts.sum()
    x = wts @ xs
    # d b_i / d rho: -2 rho_j on the group's first k-1 anchors, +2 rho_ref on its reference, per row
    wp = pinv * wts[:, None, None]
    G = _scatter_columns(wp * (-2.0 * gr[:, None, :-1]), idx[:, :-1], n)
    G = G + _scatter_columns((wp.sum(axis=2) * (2.0 * gr[:, -1:]))[:, :, None], idx[:, -1:], n)
    if var is None:
        A_all, L_all, D_all = _linear_system(a, rho)
        pinv_all, _, rank_all = _pseudo_inverse(A_all)
        Crho = _ls_sigma2(A_all, L_all, D_all, pinv_all @ L_all, rank_all) * np.eye(n)
        cov = G @ Crho @ G.T
    else:
        cov = (G * var) @ G.T
    if weighted:
        dev = xs - x
        cov = cov + (dev * wts[:, None]).T @ dev
    if map_rank < 3:
        null = vt[0, map_rank:].T
        cov = cov + UNOBSERVABLE_VARIANCE * (null @ null.T)
    return x, cov, map_rank
