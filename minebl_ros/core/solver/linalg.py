"""The small linear algebra of the solvers and the constants the methods share.

3x3 symmetric systems and inverses by their adjugate in Python floats (numpy's per-call overhead
dominates at this size), pseudo-inverse with its null space, whitening, information matrix to
covariance with UNOBSERVABLE_VARIANCE along unobserved directions, and the principal axes of the
anchors (their plane and thickness).
"""

from __future__ import annotations

from math import sqrt

import numpy as np

_ONES3 = np.ones(3)  # row sums of (N, 3) arrays as a product: cheaper than einsum or sum(axis=1)
_SUM = np.add.reduce  # ndarray.sum without its Python wrapper, for the per-iteration sums

DEFAULT_RANGE_VARIANCE = 0.03**2
"""Range variance (m^2) assumed when ``variances`` is None and the residuals have no degree of
freedom (4 anchors with "ls", 3 with "trilateration"): about a D455 range error at a few metres."""

MIN_RANGE_VARIANCE = 1e-3**2
"""Floor (m^2) for a range variance estimated from residuals, so exact data do not give a zero covariance."""

UNOBSERVABLE_VARIANCE = 1e6
"""Variance (m^2) reported along a direction the anchors cannot observe (e.g. normal to coplanar anchors)."""

RANK_RCOND = 1e-6
"""Singular values below this fraction of the largest count as zero when deciding observability."""


def _pseudo_inverse(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Pseudo-inverse of M (m, 3), an orthonormal basis (3, k) of its null space, and its rank."""
    u, s, vt = np.linalg.svd(M, full_matrices=False)
    rank = int(np.count_nonzero(s > RANK_RCOND * s[0])) if s[0] > 0.0 else 0
    pinv = (vt[:rank].T / s[:rank]) @ u[:, :rank].T
    return pinv, vt[rank:].T, rank


def _whitener(C: np.ndarray) -> np.ndarray:
    """W with W^T W = C^-1 for a symmetric positive semi-definite C (tiny eigenvalues clipped)."""
    w, v = np.linalg.eigh(C)
    w = np.maximum(w, 1e-12 * max(w[-1], 1e-300))
    return (v / np.sqrt(w)).T


def _information_covariance(F: np.ndarray) -> tuple[np.ndarray, int]:
    """Inverse of a 3x3 information matrix, with UNOBSERVABLE_VARIANCE along its null directions."""
    w, v = np.linalg.eigh(F)
    ok = w > RANK_RCOND * max(w[-1], 0.0)
    inv = np.where(ok, 1.0 / np.where(ok, w, 1.0), UNOBSERVABLE_VARIANCE)
    cov = (v * inv) @ v.T
    return 0.5 * (cov + cov.T), int(np.count_nonzero(ok))


def _solve_sym3(H: np.ndarray, g: np.ndarray, shift: float = 0.0) -> tuple[float, float, float] | None:
    """(H + shift I)^-1 g for a symmetric 3x3 H by its adjugate in Python floats (faster than
    numpy's solve at this size); None unless H + shift I is clearly positive definite."""
    (h00, h01, h02), (_, h11, h12), (_, _, h22) = H.tolist()
    g0, g1, g2 = g.tolist()
    return _solve_sym3_floats(h00, h01, h02, h11, h12, h22, g0, g1, g2, shift)


def _solve_sym3_floats(
    h00: float,
    h01: float,
    h02: float,
    h11: float,
    h12: float,
    h22: float,
    g0: float,
    g1: float,
    g2: float,
    shift: float,
) -> tuple[float, float, float] | None:
    """:func:`_solve_sym3` on the upper triangle and g as floats."""
    h00 += shift
    h11 += shift
    h22 += shift
    c00 = h11 * h22 - h12 * h12
    c01 = h02 * h12 - h01 * h22
    c02 = h01 * h12 - h02 * h11
    c22 = h00 * h11 - h01 * h01
    det = h00 * c00 + h01 * c01 + h02 * c02
    scale = h00 + h11 + h22
    if not (h00 > 0.0 and c22 > 0.0 and det > 1e-13 * scale * scale * scale):
        return None
    c11 = h00 * h22 - h02 * h02
    c12 = h01 * h02 - h00 * h12
    return (
        (c00 * g0 + c01 * g1 + c02 * g2) / det,
        (c01 * g0 + c11 * g1 + c12 * g2) / det,
        (c02 * g0 + c12 * g1 + c22 * g2) / det,
    )


def _inv_sym3(F: np.ndarray) -> np.ndarray | None:
    """Inverse of a symmetric 3x3 F by its adjugate, or None unless det(F) > RANK_RCOND trace(F)^3.

    That test guarantees the smallest eigenvalue exceeds RANK_RCOND times the largest (it is at
    least det / largest^2), so a returned inverse is of a full-rank F as _information_covariance
    would judge it; ill-conditioned cases go there instead.
    """
    (h00, h01, h02), (_, h11, h12), (_, _, h22) = F.tolist()
    c00 = h11 * h22 - h12 * h12
    c01 = h02 * h12 - h01 * h22
    c02 = h01 * h12 - h02 * h11
    det = h00 * c00 + h01 * c01 + h02 * c02
    tr = h00 + h11 + h22
    if not det > RANK_RCOND * tr * tr * tr:
        return None
    c11 = h00 * h22 - h02 * h02
    c12 = h01 * h02 - h00 * h12
    c22 = h00 * h11 - h01 * h01
    return np.array([[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]]) / det


def _median(v: np.ndarray) -> float:
    """Median of a short 1-D array (a few microseconds less than np.median at this size)."""
    s = sorted(v.tolist())
    m = len(s) // 2
    return s[m] if len(s) % 2 else 0.5 * (s[m - 1] + s[m])


def _box_distance(p: np.ndarray, box: np.ndarray | None) -> np.ndarray:
    """Distance (...) of points p (..., 3) outside the workspace box (0 inside)."""
    if box is None:
        return np.zeros(p.shape[:-1])
    out = np.maximum(box[0] - p, 0.0) + np.maximum(p - box[1], 0.0)
    return np.sqrt((out * out) @ _ONES3)


def _plane(ac: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Principal axes of centred anchors: eigenvalues ascending (3,), axes as columns (3, 3), thickness.

    Thickness is sqrt(smallest / largest eigenvalue) of the scatter: 0 for coplanar anchors.
    """
    lam, vec = np.linalg.eigh(ac.T @ ac)
    thickness = sqrt(max(lam[0], 0.0) / lam[2]) if lam[2] > 0.0 else 0.0
    return lam, vec, thickness


def _oriented_normal(n: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The normal n (3,) of a plane through the origin, flipped to point to the reference side."""
    s = float(n @ reference)
    if abs(s) > 1e-9 * (1.0 + float(np.linalg.norm(reference))):
        return n if s > 0.0 else -n
    for k in (2, 1, 0):  # reference in the plane: the side below (negative z, then y, then x)
        if abs(n[k]) > 1e-9:
            return n if n[k] < 0.0 else -n
    return n
