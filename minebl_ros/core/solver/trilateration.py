"""Closed-form trilateration (VLC 2019, Sec. 4, Eq. 16 to 21) over anchor triples, the mirror root
of each removed by the workspace and by the other anchors' ranges."""

from __future__ import annotations

import numpy as np

from minebl_ros.core.solver.linalg import (
    DEFAULT_RANGE_VARIANCE,
    MIN_RANGE_VARIANCE,
    RANK_RCOND,
    UNOBSERVABLE_VARIANCE,
    _box_distance,
)
from minebl_ros.core.solver.linear import _sample, _scatter_columns, _solve_ls

TRIPLE_MIN_SINE = 0.05
"""A triple whose third anchor lies within this sine of the line of the first two (about 3 degrees)
is too close to collinear for trilateration and skipped."""


# ---------------------------------------------------------------------------------------------
# trilateration: VLC 2019, Sec. 4


def _triples(n: int) -> np.ndarray:
    """Anchor triples of "trilateration": all C(N, 3), or a fixed-seed sample of MAX_SUBSETS."""
    return _sample(n, 3)


def _sphere_intersections(p: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Both roots of three-sphere intersections, for M triples at once.

    p (M, 3, 3) holds the centres, r (M, 3) the radii. In each triple's frame the first centre is
    the origin, the second lies on the x axis at (d, 0, 0) and the third in the xy plane at
    (i, j, 0) (the paper's Eq. 16); then x = (r1^2 - r2^2 + d^2) / (2 d) (Eq. 17),
    y = (r1^2 - r3^2 + i^2 + j^2) / (2 j) - x i / j (Eq. 20, from subtracting sphere 3 from sphere 1)
    and z = +-sqrt(r1^2 - x^2 - y^2) (Eq. 21). When the spheres miss each other (noise) z^2 < 0 is
    clipped to 0, the tangent case of the paper. Returns the roots (M, 2, 3) on the +z and -z
    sides, the unit normal ez (M, 3), whether the triple is usable (M,) and z (M,).
    """
    p1 = p[:, 0]
    v2 = p[:, 1] - p1
    v3 = p[:, 2] - p1
    d = np.sqrt(np.einsum("mi,mi->m", v2, v2))
    ex = v2 / np.maximum(d, 1e-300)[:, None]
    i = np.einsum("mi,mi->m", ex, v3)
    w = v3 - i[:, None] * ex
    j = np.sqrt(np.einsum("mi,mi->m", w, w))
    usable = (d > 0.0) & (j > TRIPLE_MIN_SINE * np.maximum(np.sqrt(np.einsum("mi,mi->m", v3, v3)), d))
    jj = np.where(usable, j, 1.0)
    ey = w / jj[:, None]
    ez = np.c_[
        ex[:, 1] * ey[:, 2] - ex[:, 2] * ey[:, 1],
        ex[:, 2] * ey[:, 0] - ex[:, 0] * ey[:, 2],
        ex[:, 0] * ey[:, 1] - ex[:, 1] * ey[:, 0],
    ]
    r1s, r2s, r3s = r[:, 0] ** 2, r[:, 1] ** 2, r[:, 2] ** 2
    x = (r1s - r2s + d**2) / (2.0 * np.where(usable, d, 1.0))
    y = (r1s - r3s + i**2 + j**2) / (2.0 * jj) - x * i / jj
    z = np.sqrt(np.maximum(r1s - x**2 - y**2, 0.0))
    base = p1 + x[:, None] * ex + y[:, None] * ey
    roots = np.stack([base + z[:, None] * ez, base - z[:, None] * ez], axis=1)
    return roots, ez, usable, z


def _solve_trilateration(
    a: np.ndarray, rho: np.ndarray, var: np.ndarray | None, reference: np.ndarray, box: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, int]:
    """Closed-form trilateration over the anchor triples, mirror roots removed, chosen roots averaged.

    Per triple the root is chosen, in order: (1) the one nearer the workspace when they are not
    equally near (both inside: equally); (2) with more than three anchors, the one whose distances
    to the other anchors fit their ranges better (the paper's 4th anchor), unless the costs tie
    (the other anchors lie in the triple's plane); (3) the one on the reference side of the
    triple's plane (module docstring). The result is the plain mean of the chosen roots of the usable
    (not near-collinear) triples, as the paper averages its combinations. The covariance is
    first-order: each root moves by U_t^-1 d rho_t, U_t the unit vectors from the triple's anchors.
    With no usable triple (collinear anchors) the "ls" result is returned.
    """
    n = len(rho)
    idx = _triples(n)
    roots, ez, usable, _ = _sphere_intersections(a[idx], rho[idx])
    if not np.any(usable):
        return _solve_ls(a, rho, var)
    idx, roots, ez = idx[usable], roots[usable], ez[usable]
    m = len(idx)
    choice = np.zeros(m, dtype=int)
    decided = np.zeros(m, dtype=bool)
    if box is not None:
        out = _box_distance(roots, box)
        differ = np.abs(out[:, 0] - out[:, 1]) > 1e-9
        choice = np.where(differ, np.argmin(out, axis=1), choice)
        decided |= differ
    if n > 3:
        w = 1.0 / (var if var is not None else np.full(n, DEFAULT_RANGE_VARIANCE))
        diff = roots[:, :, None, :] - a[None, None, :, :]
        dist = np.sqrt(np.einsum("mkni,mkni->mkn", diff, diff))
        other = np.ones((m, n), dtype=bool)
        np.put_along_axis(other, idx, False, axis=1)
        cost = np.einsum("mkn,n,mn->mk", (dist - rho) ** 2, w, other.astype(float))
        tie = 1e-9 * (1.0 + cost.sum(axis=1))  # the other anchors in the triple's plane: no evidence
        differ = ~decided & (np.abs(cost[:, 0] - cost[:, 1]) > tie)
        choice = np.where(differ, np.argmin(cost, axis=1), choice)
        decided |= differ
    if not np.all(decided):
        # the +ez root when the reference lies on its side of the triple's plane; a reference in
        # the plane: the side of negative z (then y, then x), as _oriented_normal
        side = np.einsum("mi,mi->m", reference - a[idx[:, 0]], ez)
        tol = 1e-9 * (1.0 + float(np.linalg.norm(reference)))
        key = np.where(np.abs(ez[:, 2]) > 1e-9, ez[:, 2], np.where(np.abs(ez[:, 1]) > 1e-9, ez[:, 1], ez[:, 0]))
        plus = np.where(np.abs(side) > tol, side > 0.0, key < 0.0)
        choice = np.where(decided, choice, np.where(plus, 0, 1))
    chosen = roots[np.arange(m), choice]
    x = chosen.mean(axis=0)
    d = chosen[:, None, :] - a[idx]
    U = d / np.maximum(np.sqrt(np.einsum("mki,mki->mk", d, d)), 1e-300)[:, :, None]
    # d root = U^-1 d rho_triple (U: unit vectors from the triple's anchors); a root in its triple's
    # plane (the spheres only touch) has a singular U: (U^T U + eps I)^-1 U^T is its pseudo-inverse
    # to O(eps) (U^T d rho has no component along the null direction)
    Ut = np.transpose(U, (0, 2, 1))
    Uinv = np.linalg.solve(Ut @ U + 1e-12 * np.eye(3), Ut)
    G = _scatter_columns(Uinv / m, idx, n)
    if var is None:
        r = np.linalg.norm(x - a, axis=1) - rho
        sigma2 = max(float(r @ r) / (n - 3), MIN_RANGE_VARIANCE) if n > 3 else DEFAULT_RANGE_VARIANCE
        var = np.full(n, sigma2)
    F_inv = (G * var) @ G.T
    w_, v_ = np.linalg.eigh(F_inv)
    small = w_ <= (RANK_RCOND**2) * max(w_[2], 0.0)
    rank = 3 - int(np.count_nonzero(small))
    if rank < 3:
        null = v_[:, small]
        F_inv = F_inv + UNOBSERVABLE_VARIANCE * (null @ null.T)
    return x, F_inv, rank
