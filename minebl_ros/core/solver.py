"""Locate one point from its ranges to anchors at known positions (the paper's Sec. 3.3, Eq. 8 to 14).

Three methods share one entry point, :func:`locate`:

- ``"ls"``: the paper's linear multilateration (Eq. 10, 11), last anchor as reference.
- ``"wls"``: the same linear system weighted by the propagated range variances, refined by
  Gauss-Newton on the range equations (Eq. 8); the covariance is the inverse Fisher information.
- ``"wcentroid"``: the paper's weighted centroid (Eq. 12 to 14) of 4-anchor subset solutions.

Internally the anchors are centred on their centroid before forming Eq. 10; this changes nothing
for well-spread anchors and keeps the arithmetic well scaled for anchors tens of metres from the
map origin.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from math import comb

import numpy as np

METHODS = ("ls", "wls", "wcentroid")
MIN_ANCHORS = 4

DEFAULT_RANGE_VARIANCE = 0.03**2
"""Range variance (m^2) assumed when ``variances`` is None and the residuals have no degree of
freedom (4 anchors with "ls"): about a D455 range error at a few metres."""

MIN_RANGE_VARIANCE = 1e-3**2
"""Floor (m^2) for a range variance estimated from residuals, so exact data do not give a zero covariance."""

UNOBSERVABLE_VARIANCE = 1e6
"""Variance (m^2) reported along a direction the anchors cannot observe (e.g. normal to coplanar anchors)."""

RANK_RCOND = 1e-6
"""Singular values below this fraction of the largest count as zero when deciding observability."""

WORKSPACE_MARGIN = 0.5
"""A result more than this (m) outside the workspace box has ``in_workspace`` False."""

MAX_SUBSETS = 200
"""Most 4-anchor subsets "wcentroid" solves; beyond that a fixed-seed sample of distinct subsets."""

SUBSET_RCOND = 1e-3
"""A 4-anchor subset whose A_i has singular values spread wider than this is too flat to use."""

SUBSET_SEED = 20220
GN_MAX_ITERATIONS = 50
GN_TOLERANCE = 1e-10
MIN_SUBSET_RESIDUAL = 1e-6
"""Floor (m) on a subset residual in Eq. 13, so an exact subset gets a large but finite weight."""


class SolverError(ValueError):
    """Inputs to :func:`locate` that cannot be solved: bad shapes or values, or an unknown method."""


@dataclass(frozen=True, eq=False)
class LocateResult:
    """A located point in the anchors' frame.

    ``covariance`` (3, 3) is in m^2; along directions the anchors cannot observe it holds
    ``UNOBSERVABLE_VARIANCE``. ``residual`` is the RMS of |x - a_i| - rho_i over the anchors (m).
    ``in_workspace`` is False when a workspace was given and the position lies more than
    ``WORKSPACE_MARGIN`` outside it. ``rank`` is the number of position directions the method
    observed: 3 for well-spread anchors; less when the anchors are coplanar or collinear and the
    method cannot resolve the offset from their plane or line ("ls", "wcentroid"; "wls" resolves the
    offset from the ranges, up to the mirror side it picks).
    """

    position: np.ndarray
    covariance: np.ndarray
    inliers: np.ndarray
    residual: float
    method: str
    num_anchors: int
    in_workspace: bool = True
    rank: int = 3


def locate(
    anchors: np.ndarray,
    ranges: np.ndarray,
    variances: np.ndarray | None = None,
    method: str = "ls",
    workspace: tuple[np.ndarray, np.ndarray] | None = None,
) -> LocateResult:
    """Position (3,) of a point from ranges (N,) to anchors (N, 3); raises SolverError on bad input.

    ``variances`` (N,) are the range variances (m^2); when None a common variance is estimated from
    the residuals. ``workspace`` is an optional (lo, hi) box in which the point is expected; it only
    sets ``in_workspace`` on the result and, for "wls" with coplanar anchors, picks the side of their
    plane (without it, the side containing the map origin is chosen).
    """
    a, rho, var = _validate(anchors, ranges, variances, method)
    box = _validate_workspace(workspace)
    centroid = a.mean(axis=0)
    ac = a - centroid
    if method == "ls":
        x, cov, rank = _solve_ls(ac, rho, var)
    elif method == "wls":
        reference = (box.mean(axis=0) if box is not None else np.zeros(3)) - centroid
        x, cov, rank = _solve_wls(ac, rho, var, reference)
    else:
        x, cov, rank = _solve_wcentroid(ac, rho, var)
    position = x + centroid
    in_ws = True
    if box is not None:
        in_ws = bool(np.all(position >= box[0] - WORKSPACE_MARGIN) and np.all(position <= box[1] + WORKSPACE_MARGIN))
    residual = float(np.sqrt(np.mean(_range_residuals(x, ac, rho) ** 2)))
    return LocateResult(
        position=position,
        covariance=0.5 * (cov + cov.T),
        inliers=np.ones(len(rho), dtype=bool),
        residual=residual,
        method=method,
        num_anchors=len(rho),
        in_workspace=in_ws,
        rank=rank,
    )


def _validate(
    anchors: np.ndarray, ranges: np.ndarray, variances: np.ndarray | None, method: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    if method not in METHODS:
        valid = ", ".join(repr(m) for m in METHODS)
        raise SolverError(f"unknown method {method!r}; valid methods are {valid}")
    a = _as_float("anchors", anchors)
    rho = _as_float("ranges", ranges)
    if a.ndim != 2 or a.shape[1] != 3:
        raise SolverError(f"anchors must have shape (N, 3), got {a.shape}")
    n = a.shape[0]
    if rho.shape != (n,):
        raise SolverError(f"ranges must have shape ({n},) to match {n} anchors, got {rho.shape}")
    if n < MIN_ANCHORS:
        raise SolverError(f"method {method!r} needs at least {MIN_ANCHORS} anchors, got {n}")
    bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
    if bad.size:
        raise SolverError(f"anchors[{bad[0]}] = {a[bad[0]].tolist()} is not finite")
    _check_finite("ranges", rho)
    neg = np.flatnonzero(rho < 0.0)
    if neg.size:
        raise SolverError(f"ranges[{neg[0]}] = {float(rho[neg[0]])} is negative")
    if variances is None:
        return a, rho, None
    var = _as_float("variances", variances)
    if var.shape != (n,):
        raise SolverError(f"variances must have shape ({n},) to match {n} anchors, got {var.shape}")
    _check_finite("variances", var)
    nonpos = np.flatnonzero(var <= 0.0)
    if nonpos.size:
        raise SolverError(f"variances[{nonpos[0]}] = {float(var[nonpos[0]])} is not positive")
    return a, rho, var


def _as_float(name: str, value: object) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SolverError(f"{name} must be numeric: {exc}") from None


def _check_finite(name: str, v: np.ndarray) -> None:
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        raise SolverError(f"{name}[{bad[0]}] = {float(v[bad[0]])} is not finite")


def _validate_workspace(workspace: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray | None:
    if workspace is None:
        return None
    box = _as_float("workspace", workspace)
    if box.shape != (2, 3):
        raise SolverError(f"workspace must be (lo, hi), two 3-vectors, got shape {box.shape}")
    if not np.all(np.isfinite(box)):
        raise SolverError(f"workspace must be finite, got lo={box[0].tolist()} hi={box[1].tolist()}")
    if not np.all(box[0] < box[1]):
        raise SolverError(f"workspace lo must be below hi on every axis, got lo={box[0].tolist()} hi={box[1].tolist()}")
    return box


def _linear_system(a: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 10 with the last anchor as reference: A (N-1, 3), L (N-1,) and dL/drho (N-1, N)."""
    ref, rest = a[-1], a[:-1]
    A = 2.0 * (rest - ref)
    L = rho[-1] ** 2 - rho[:-1] ** 2 + np.sum(rest**2, axis=1) - ref @ ref
    D = np.zeros((len(rho) - 1, len(rho)))
    D[:, :-1] = np.diag(-2.0 * rho[:-1])
    D[:, -1] = 2.0 * rho[-1]
    return A, L, D


def _range_residuals(x: np.ndarray, a: np.ndarray, rho: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x - a, axis=1) - rho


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
    return (v * inv) @ v.T, int(np.count_nonzero(ok))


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
    if var is None:
        dof = len(L) - rank
        if dof >= 1:
            e = _whitener(D @ D.T) @ (A @ x - L)
            sigma2 = max(float(e @ e) / dof, MIN_RANGE_VARIANCE)
        else:
            sigma2 = DEFAULT_RANGE_VARIANCE
        CL = sigma2 * (D @ D.T)
    else:
        CL = (D * var) @ D.T
    cov = pinv @ CL @ pinv.T + UNOBSERVABLE_VARIANCE * (null @ null.T)
    return x, cov, rank


def _solve_wls(
    a: np.ndarray, rho: np.ndarray, var: np.ndarray | None, reference: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    """Generalised least squares on Eq. 10, then Gauss-Newton on Eq. 8 weighted by 1/variance.

    The covariance of L includes the correlation every row shares through the reference anchor's
    range. If the anchors do not span 3D, the linear start is lifted off their plane (or line) by
    the distance the ranges imply, towards ``reference``, before the nonlinear refinement.
    """
    w = np.ones(len(rho)) if var is None else 1.0 / var
    A, L, D = _linear_system(a, rho)
    Wh = _whitener((D / w) @ D.T)
    _, null, rank = _pseudo_inverse(A)
    x = np.linalg.lstsq(Wh @ A, Wh @ L, rcond=RANK_RCOND)[0]
    if rank < 3:
        x = _lift(x, a, rho, w, null, reference)
    x = _gauss_newton(x, a, rho, w)
    d = x - a
    J = d / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    F = (J * w[:, None]).T @ J
    if var is None:
        r = _range_residuals(x, a, rho)
        F /= max(float(r @ r) / (len(rho) - 3), MIN_RANGE_VARIANCE)
    cov, rank = _information_covariance(F)
    return x, cov, rank


def _lift(
    x: np.ndarray, a: np.ndarray, rho: np.ndarray, w: np.ndarray, null: np.ndarray, reference: np.ndarray
) -> np.ndarray:
    """Move x off the anchors' plane or line along ``null`` by the offset the ranges imply."""
    in_span = x - null @ (null.T @ x)
    h2 = np.sum(w * (rho**2 - np.sum((in_span - a) ** 2, axis=1))) / np.sum(w)
    direction = null.T @ reference
    norm = np.linalg.norm(direction)
    u = direction / norm if norm > 1e-9 else np.eye(null.shape[1])[0]
    return in_span + np.sqrt(max(h2, 0.0)) * (null @ u)


def _gauss_newton(x: np.ndarray, a: np.ndarray, rho: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Minimise sum w_i (|x - a_i| - rho_i)^2 from x: damped Gauss-Newton with curvature correction.

    The Gauss-Newton matrix J^T W J gets the residual curvature term sum w_i e_i (I - u_i u_i^T) / d_i
    whenever the sum stays positive definite; without it convergence is only linear (and slow) when
    the ranges are noisy and the anchors lie to one side. Levenberg damping grows only when a step
    would raise the cost.
    """
    eye = np.eye(3)

    def evaluate(p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        d = p - a
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        u = d / dist[:, None]
        e = dist - rho
        H = (u * w[:, None]).T @ u
        curved = H + np.einsum("n,nij->ij", w * e / dist, eye - u[:, :, None] * u[:, None, :])
        if np.all(np.linalg.eigvalsh(curved) > 0.0):
            H = curved
        return float(w @ e**2), H, u.T @ (w * e)

    cost, H, g = evaluate(x)
    lam = 1e-9
    for _ in range(GN_MAX_ITERATIONS):
        scale = np.maximum(np.diag(H), 1e-12 * max(np.trace(H), 1e-300))
        while True:
            step = -np.linalg.solve(H + lam * np.diag(scale), g)
            trial = x + step
            c_t, H_t, g_t = evaluate(trial)
            if c_t <= cost or lam > 1e12:
                break
            lam *= 10.0
        if c_t > cost:
            break
        x, cost, H, g = trial, c_t, H_t, g_t
        lam = max(lam / 10.0, 1e-12)
        if np.linalg.norm(step) < GN_TOLERANCE * (1.0 + np.linalg.norm(x)):
            break
    return x


def _subsets(n: int) -> np.ndarray:
    """Index rows (M, 4) of the 4-anchor subsets to solve: all of them, or a fixed-seed sample."""
    if comb(n, 4) <= MAX_SUBSETS:
        return np.array(list(combinations(range(n), 4)), dtype=int)
    rng = np.random.default_rng(SUBSET_SEED)
    draws = np.sort(np.argsort(rng.random((4 * MAX_SUBSETS, n)), axis=1)[:, :4], axis=1)
    _, first = np.unique(draws, axis=0, return_index=True)
    return draws[np.sort(first)[:MAX_SUBSETS]]


def _solve_wcentroid(a: np.ndarray, rho: np.ndarray, var: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, int]:
    """Weighted centroid (Eq. 12 to 14) of the Eq. 11 solutions of 4-anchor subsets.

    A 4-anchor subset gives 3 linear equations in 3 unknowns, so its own A_i x_i - b_i is zero; the
    weight therefore uses the subset's range residuals |x_i - a_j| - rho_j (Eq. 8), which carry the
    inconsistency the differencing removed. Subsets with near-coplanar anchors are skipped. The
    covariance is the weighted scatter of the subset solutions plus the all-anchor "ls" covariance;
    with no usable subset the all-anchor "ls" result is returned.
    """
    x_ls, cov_ls, rank = _solve_ls(a, rho, var)
    idx = _subsets(len(rho))
    sa, sr = a[idx], rho[idx]
    ref = sa[:, -1:, :]
    A = 2.0 * (sa[:, :-1] - ref)
    L = sr[:, -1:] ** 2 - sr[:, :-1] ** 2 + np.sum(sa[:, :-1] ** 2, axis=2) - np.sum(ref**2, axis=2)
    s = np.linalg.svd(A, compute_uv=False)
    ok = s[:, 2] > SUBSET_RCOND * s[:, 0]
    if not np.any(ok):
        return x_ls, cov_ls, rank
    xs = np.linalg.solve(A[ok], L[ok][..., None])[..., 0]
    res = np.linalg.norm(np.linalg.norm(xs[:, None, :] - sa[ok], axis=2) - sr[ok], axis=1)
    wts = 1.0 / np.maximum(res, MIN_SUBSET_RESIDUAL)
    x = wts @ xs / wts.sum()
    dev = xs - x
    scatter = (dev * wts[:, None]).T @ dev / wts.sum()
    return x, scatter + cov_ls, rank
