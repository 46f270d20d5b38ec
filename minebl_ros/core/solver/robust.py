"""The "robust" method: weighted nonlinear least squares on the range equations (MineBL Eq. 8),
chi-square gating of wrong ranges, a Huber loss on the inliers, the mirror solution of
(near-)coplanar anchors resolved. See :func:`_solve_robust`."""

from __future__ import annotations

from math import sqrt

import numpy as np

from minebl_ros.core.solver.linalg import (
    _ONES3,
    _SUM,
    MIN_RANGE_VARIANCE,
    RANK_RCOND,
    _box_distance,
    _information_covariance,
    _inv_sym3,
    _median,
    _oriented_normal,
    _plane,
    _solve_sym3,
    _solve_sym3_floats,
)

HUBER_K = 2.0
"""Huber threshold on normalised residuals of "robust": 99 % efficient on Gaussian ranges."""

GATE = 3.5
"""A range whose standardised residual (leverage-corrected) exceeds this is rejected (two-sided
p = 4.7e-4 per range under Gaussian noise)."""

MIN_INLIERS = 4
""""robust" never rejects below this many ranges (with 4 the residuals cannot tell which is wrong)."""

# fmt: off
T_GATE = (
    1368, 46.34, 16.73, 10.5, 8.099, 6.879, 6.155, 5.68, 5.345, 5.098, 4.909, 4.759, 4.637, 4.537, 4.453,
    4.381, 4.319, 4.266, 4.219, 4.177, 4.14, 4.106, 4.076, 4.049, 4.024, 4.002, 3.981, 3.962, 3.944, 3.928,
)
# fmt: on
"""Student's t quantiles, 1 to 30 degrees of freedom, at the two-sided p of GATE under a normal
(4.65e-4): the gate of a deletion residual when the variances are estimated (GATE beyond 30)."""

PRE_GATE = 1.5
"""Without variances, deletion residuals are computed only when a residual over the robust
scale exceeds this."""

LOO_CANDIDATES = 3
"""Ranges with the largest standardised residuals tried for removal when the gate trips."""

MIRROR_CHECK_THICKNESS = 0.15
"""Anchors whose thickness (smallest / largest spread) is below this have their mirror side checked."""

FLAT_START_THICKNESS = 0.1
"""Anchors thinner than this get the linear start solved in their plane and lifted off it."""

MIN_LIFT = 0.1
"""Least offset from thin anchors' plane, as a fraction of the median range, of the start lifted
off it: the plane is a critical surface of the cost (no gradient along its normal), so a start in
it would stay there, while along the normal the cost has one minimum on each side."""

MIRROR_PROBE_ITERATIONS = 3
"""Newton steps from the reflection of a solution before its cost is compared with the solution's."""

MIRROR_COST_GAP = 4.0
"""Two mirror candidates whose chi-square costs differ by less than this (a likelihood ratio below
e^2, about 7) are told apart by the workspace and the side convention, not by the ranges: near-
coplanar anchors give such differences from noise alone, while a larger gap makes the convention
override real evidence (BENCHMARKS.md, design notes)."""

GN_ITERATIONS = 12
GN_TOLERANCE = 1e-4
"""The nonlinear solve stops when a step is shorter than this (m) or than GN_RELATIVE_TOLERANCE
times the smallest range sigma, whichever is larger. Its steps converge quadratically near the
solution (error left about step^2 / range), and at least linearly at a rate of about
residual / range (~1e-2) when it falls back to Gauss-Newton: either way what is left is a small
fraction of the step, far below the solution's own uncertainty."""

GN_RELATIVE_TOLERANCE = 1e-2

MIN_SIGMA = 1e-3
"""Floor (m) on a range standard deviation estimated from residuals."""


# ---------------------------------------------------------------------------------------------
# robust: weighted nonlinear least squares, Huber loss, chi-square gating, mirror resolved


def _linear_start(
    a: np.ndarray, rho: np.ndarray, w: np.ndarray, vec: np.ndarray, rank: int, reference: np.ndarray
) -> np.ndarray:
    """A start for the nonlinear solve from the ranges, linear in (x, s = |x|^2).

    |x - a_i|^2 = rho_i^2 gives y_i = rho_i^2 - |a_i|^2 = s - 2 a_i.x, linear in (x, s), with no
    reference anchor whose error every row would share. Rows are weighted by
    1 / Var(rho_i^2) ~ 1 / (4 rho_i^2 var_i); s is eliminated by subtracting the weighted means,
    leaving 4 sum_i w_i b_i b_i^T x = -2 sum_i w_i b_i (y_i - y_mean), b_i = a_i - a_mean, and
    s = y_mean + 2 a_mean.x. Only the ``rank`` observed axes ``vec[:, 3-rank:]`` of the anchors are
    solved for; the offset h along the others follows from the ranges, as the median over the
    anchors of h^2 = rho_i^2 - |x - a_i|^2 (one wrong range does not flatten it), at least
    MIN_LIFT times the median range, and goes to the reference side.
    """
    r2 = rho * rho
    wr = w / (r2 + 1e-12)  # 1 / Var(rho^2) up to a factor that cancels
    wr = wr * (1.0 / float(_SUM(wr)))
    y = r2 - ((a * a) @ _ONES3)
    a_mean = wr @ a
    y_mean = float(wr @ y)
    b = a - a_mean
    bwt = b.T * wr
    M = bwt @ b  # the normal equations 4 M x = -2 rhs
    rhs = bwt @ (y - y_mean)
    if rank == 3:
        sol = _solve_sym3(M, rhs)
        if sol is not None:
            return np.array(sol) * -0.5
        return np.linalg.lstsq(M, rhs, rcond=RANK_RCOND)[0] * -0.5
    obs = vec[:, 3 - rank :]
    Mo = obs.T @ M @ obs
    ro = obs.T @ rhs
    if rank == 2 and Mo[0, 0] * Mo[1, 1] - Mo[0, 1] * Mo[1, 0] > 1e-12 * (Mo[0, 0] + Mo[1, 1]) ** 2:
        (m00, m01), (m10, m11) = Mo.tolist()
        r0, r1 = ro.tolist()
        det = m00 * m11 - m01 * m10
        xo = np.array([(m11 * r0 - m01 * r1) / det, (m00 * r1 - m10 * r0) / det]) * -0.5
    else:
        xo = np.linalg.lstsq(Mo, ro, rcond=RANK_RCOND)[0] * -0.5
    x = obs @ xo
    d = x - a
    h2 = _median(r2 - ((d * d) @ _ONES3))
    h = max(sqrt(max(h2, 0.0)), MIN_LIFT * (_median(rho)))
    null = vec[:, : 3 - rank]
    direction = null.T @ reference
    norm = sqrt(float(direction @ direction))
    if norm > 1e-9:
        return x + h * (null @ (direction / norm))
    return x + h * _oriented_normal(null[:, 0], reference)


def _refine(
    x: np.ndarray,
    a: np.ndarray,
    rho: np.ndarray,
    inv_var: np.ndarray | None,
    huber: bool,
    iterations: int = GN_ITERATIONS,
) -> np.ndarray:
    """Minimise sum_i w_i (|x - a_i| - rho_i)^2 (``huber`` False) or sum_i huber(e_i / sigma_i) from x.

    Iteratively reweighted Newton steps: with the weights w_i of the current residuals (1 / var_i,
    times huber'(z_i) / z_i for the Huber loss), the step solves
    [sum w_i (rho_i / d_i) u_i u_i^T + (sum w_i e_i / d_i) I] dx = sum w_i e_i u_i: the Gauss-Newton
    matrix plus the curvature of the range equations, which makes convergence quadratic where plain
    Gauss-Newton is linear (slow for one-sided anchors and noisy ranges). When that matrix is not
    positive definite the Gauss-Newton step sum w_i u_i u_i^T is taken. A step that raises the cost
    is halved (up to 4 times). At most ``iterations`` steps. ``inv_var`` None: equal weights; for the
    Huber loss one sigma, re-estimated every iteration from the residuals' median absolute deviation
    (corrected for the 3 fitted unknowns, floored at MIN_SIGMA).
    """
    n = len(rho)
    tol = GN_TOLERANCE if inv_var is None else max(GN_TOLERANCE, GN_RELATIVE_TOLERANCE / sqrt(float(inv_var.max())))
    if not huber and n <= FLOAT_REFINE_MAX_ANCHORS:
        return _refine_floats(x, a, rho, inv_var, iterations, tol)
    w = np.ones(n) if inv_var is None else inv_var
    wr = w * rho
    sq = None if inv_var is None else np.sqrt(inv_var)
    prev_cost = np.inf
    prev_x = x
    step = (0.0, 0.0, 0.0)
    halvings = 0
    tol2 = tol * tol
    for _ in range(iterations):
        d = x - a
        dist = np.maximum(np.sqrt((d * d) @ _ONES3), 1e-12)
        e = dist - rho
        if not huber:
            we = w * e
            cost = float(we @ e)
        else:
            if sq is None:
                sigma = max(1.4826 * (_median(np.abs(e))) * sqrt(n / max(n - 3, 1)), MIN_SIGMA)
                z = e * (1.0 / sigma)
                hub = HUBER_K / np.maximum(np.abs(z), HUBER_K)
                w = hub * (1.0 / (sigma * sigma))
            else:
                z = e * sq
                hub = HUBER_K / np.maximum(np.abs(z), HUBER_K)
                w = hub * inv_var
            hz = hub * z
            cost = float(hz @ (z - 0.5 * hz))  # huber(z) = hub z^2 (1 - hub / 2)
            we = w * e
            wr = w * rho
        if cost > prev_cost * (1.0 + 1e-12) and halvings < 4:
            halvings += 1
            step = (0.5 * step[0], 0.5 * step[1], 0.5 * step[2])
            x = prev_x - step
            continue
        halvings = 0
        qe = we / dist
        dt = d.T
        g = dt @ qe
        s = _solve_sym3((dt * (wr / (dist * dist * dist))) @ d, g, float(_SUM(qe)))
        if s is None:
            H = (dt * (w / (dist * dist))) @ d
            s = _solve_sym3(H, g)
            if s is None:
                s = tuple(np.linalg.lstsq(H, g, rcond=RANK_RCOND)[0].tolist())
        prev_x, prev_cost, step = x, cost, s
        x = x - s
        if s[0] * s[0] + s[1] * s[1] + s[2] * s[2] < tol2:
            break
    return x


FLOAT_REFINE_MAX_ANCHORS = 12
"""Up to this many ranges the weighted least-squares steps of :func:`_refine` run on Python floats:
for a handful of anchors numpy's per-call overhead costs more than the arithmetic."""


def _refine_floats(
    x: np.ndarray, a: np.ndarray, rho: np.ndarray, inv_var: np.ndarray | None, iterations: int, tol: float
) -> np.ndarray:
    """:func:`_refine` without the Huber loss, the same steps in Python floats (few anchors)."""
    ax, ay, az = a.T.tolist()
    r = rho.tolist()
    w = [1.0] * len(r) if inv_var is None else inv_var.tolist()
    terms = list(zip(ax, ay, az, r, w, strict=True))
    x0, x1, x2 = x.tolist()
    p0, p1, p2 = x0, x1, x2
    prev_cost = float("inf")
    s0 = s1 = s2 = 0.0
    halvings = 0
    tol2 = tol * tol
    for _ in range(iterations):
        # cost, gradient and Hessian in one pass (the last two wasted on the rare rejected step)
        cost = g0 = g1 = g2 = shift = 0.0
        h00 = h01 = h02 = h11 = h12 = h22 = 0.0
        for bx, by, bz, ri, wi in terms:
            d0, d1, d2 = x0 - bx, x1 - by, x2 - bz
            dd = d0 * d0 + d1 * d1 + d2 * d2
            dist = sqrt(dd) if dd > 1e-24 else 1e-12
            we = wi * (dist - ri)
            cost += we * (dist - ri)
            qe = we / dist
            g0 += d0 * qe
            g1 += d1 * qe
            g2 += d2 * qe
            shift += qe
            c = wi * ri / (dist * dist * dist)
            c0, c1 = c * d0, c * d1
            h00 += c0 * d0
            h01 += c0 * d1
            h02 += c0 * d2
            h11 += c1 * d1
            h12 += c1 * d2
            h22 += c * d2 * d2
        if cost > prev_cost * (1.0 + 1e-12) and halvings < 4:
            halvings += 1
            s0, s1, s2 = 0.5 * s0, 0.5 * s1, 0.5 * s2
            x0, x1, x2 = p0 - s0, p1 - s1, p2 - s2
            continue
        halvings = 0
        s = _solve_sym3_floats(h00, h01, h02, h11, h12, h22, g0, g1, g2, shift)
        if s is None:
            h00 = h01 = h02 = h11 = h12 = h22 = 0.0
            for bx, by, bz, _, wi in terms:
                d0, d1, d2 = x0 - bx, x1 - by, x2 - bz
                dd = d0 * d0 + d1 * d1 + d2 * d2
                c = wi / max(dd, 1e-24)
                c0, c1 = c * d0, c * d1
                h00 += c0 * d0
                h01 += c0 * d1
                h02 += c0 * d2
                h11 += c1 * d1
                h12 += c1 * d2
                h22 += c * d2 * d2
            s = _solve_sym3_floats(h00, h01, h02, h11, h12, h22, g0, g1, g2, 0.0)
            if s is None:
                H = np.array([[h00, h01, h02], [h01, h11, h12], [h02, h12, h22]])
                s = tuple(np.linalg.lstsq(H, np.array([g0, g1, g2]), rcond=RANK_RCOND)[0].tolist())
        p0, p1, p2, prev_cost = x0, x1, x2, cost
        s0, s1, s2 = s
        x0, x1, x2 = x0 - s0, x1 - s1, x2 - s2
        if s0 * s0 + s1 * s1 + s2 * s2 < tol2:
            break
    return np.array([x0, x1, x2])


def _scale(e: np.ndarray, n: int) -> float:
    """Robust common range sigma from residuals e: 1.4826 MAD, corrected for 3 unknowns, floored."""
    return max(1.4826 * (_median(np.abs(e))) * sqrt(n / max(n - 3, 1)), MIN_SIGMA)


def _huber2(e: np.ndarray, inv_sig: np.ndarray) -> float:
    """2 sum_i huber(e_i / sigma_i): the chi-square of the ranges, with gross errors counted linearly."""
    z = np.abs(e) * inv_sig
    m = np.minimum(z, HUBER_K)
    return float(m @ (2.0 * z - m))


def _robust_cost(x: np.ndarray, a: np.ndarray, rho: np.ndarray, inv_sig: np.ndarray) -> float:
    """:func:`_huber2` of the residuals at x."""
    d = x - a
    return _huber2(np.sqrt((d * d) @ _ONES3) - rho, inv_sig)


def _resolve_mirror(
    x: np.ndarray,
    e: np.ndarray,
    a: np.ndarray,
    rho: np.ndarray,
    inv_var: np.ndarray | None,
    vec: np.ndarray,
    reference: np.ndarray,
    box: np.ndarray | None,
    restart: bool,
) -> np.ndarray:
    """x, or a solution on the other side of the anchors' plane (through the origin, normal
    ``vec[:, 0]``) when :func:`_pick_side` prefers it. ``e`` are the residuals at x.

    The reflection of x in the plane, after MIRROR_PROBE_ITERATIONS Newton steps (its cost is then
    within a fraction of a chi-square unit of its converged one), is compared with x and refined to
    convergence only if chosen. ``restart`` (thin anchors, after a
    range was rejected): the plane is a critical surface of the cost (the gradient along its normal
    vanishes there), so a re-solve from a start near it may have stayed; the side is then solved
    afresh from the lifted linear start of these ranges, and x kept only if clearly cheaper.
    Returns x itself when it stays.
    """
    normal = vec[:, 0]
    n = len(rho)
    sig_x = None if inv_var is not None else _scale(e, n)
    inv_sig = np.sqrt(inv_var) if inv_var is not None else np.full(n, 1.0 / sig_x)
    cost_x = _huber2(e, inv_sig)
    one, cost_one = x, cost_x
    if restart:
        start = _linear_start(a, rho, np.ones(n) if inv_var is None else inv_var, vec, 2, reference)
        one = _refine(start, a, rho, inv_var, False)
        cost_one = _robust_cost(one, a, rho, inv_sig)
    other = _refine(one - (2.0 * float(normal @ one)) * normal, a, rho, inv_var, False, MIRROR_PROBE_ITERATIONS)
    if inv_var is None:  # the candidates judged at one scale, the best fit's
        scales = [sig_x]
        for c in (one, other):
            d = c - a
            scales.append(_scale(np.sqrt((d * d) @ _ONES3) - rho, n))
        inv_sig = np.full(n, 1.0 / min(scales))
        cost_x = _huber2(e, inv_sig)
        cost_one = cost_x if one is x else _robust_cost(one, a, rho, inv_sig)
    best = _pick_side(one, other, cost_one, _robust_cost(other, a, rho, inv_sig), normal, reference, box)
    if best is other:
        best = _refine(other, a, rho, inv_var, False)
    if restart and cost_x < _robust_cost(best, a, rho, inv_sig) - MIRROR_COST_GAP:
        return x
    return best


def _solve_robust(
    a: np.ndarray,
    rho: np.ndarray,
    var: np.ndarray | None,
    reference: np.ndarray,
    box: np.ndarray | None,
    plane: tuple[np.ndarray, np.ndarray, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, float]:
    """Robust weighted nonlinear least squares on the ranges (Eq. 8) with their variances.

    1. Start: the weighted linear solution in (x, |x|^2) (:func:`_linear_start`); for anchors
       thinner than FLAT_START_THICKNESS whose start does not fit the ranges (chi-square above
       N + 4 sqrt(2N)), also the one solved in their plane and lifted to the reference side, the
       one that fits better taken; coplanar anchors: only the lifted one.
    2. Weighted least squares sum_i (|x - a_i| - rho_i)^2 / var_i by Newton steps (:func:`_refine`).
    3. Mirror: for anchors thinner than MIRROR_CHECK_THICKNESS, the solution reflected in their
       plane is probed with a few Newton steps and, unless clearly costlier, refined; the
       workspace (a candidate nearer it), else a clear cost gap, else the side convention of the
       module docstring decides (:func:`_resolve_mirror`, :func:`_pick_side`).
    4. Gating (chi-square, 1 dof per range): the standardised residual e_i / (sigma_i sqrt(1 - h_i)),
       h_i = u_i^T F^-1 u_i / var_i the leverage, is standard normal for a correct range. While the
       largest exceeds GATE and more than MIN_INLIERS ranges remain, one range is rejected: of the
       LOO_CANDIDATES largest, the one whose removal leaves the smallest chi-square after a re-solve
       (step 2, from the current solution); step 3 is repeated after each rejection. This
       deletion test is the likelihood-ratio test for one wrong range; a Huber fit before it was
       measured to mask wrong ranges of high leverage (it fits them and gives up a good range).
       Without variances sigma is the residuals' robust scale (1.4826 times the median).
    5. Robust loss: if an inlier's normalised residual still exceeds HUBER_K, the inliers are
       re-solved with the Huber loss (bounded influence for residuals between HUBER_K and GATE).
    6. Covariance: the inverse Fisher information sum u_i u_i^T / var_i over the inliers; without
       variances, var = sum e_i^2 / (n_in - 3) of the inliers (floored at MIN_RANGE_VARIANCE).

    Returns the position, covariance, rank, inlier mask and RMS inlier residual. ``plane``: _plane(a)
    when already known.
    """
    n = len(rho)
    lam, vec, thickness = plane if plane is not None else _plane(a)
    span = int(np.count_nonzero(lam > (RANK_RCOND**2) * lam[2])) if lam[2] > 0.0 else 0
    inv_var = None if var is None else 1.0 / var
    w = np.ones(n) if inv_var is None else inv_var
    x = _linear_start(a, rho, w, vec, max(min(span, 2), 1) if span < 3 else 3, reference)
    if span == 3 and thickness < FLAT_START_THICKNESS:
        # thin anchors: the 3D linear solve is ill-conditioned off their plane; unless it already
        # fits the ranges, the start solved in the plane and lifted off it is tried too, and the
        # one fitting better taken
        cost = _chi2(x, a, rho, w) if inv_var is not None else np.inf
        if cost > n + 4.0 * sqrt(2.0 * n):
            lifted = _linear_start(a, rho, w, vec, 2, reference)
            if _chi2(lifted, a, rho, w) < _chi2(x, a, rho, w):
                x = lifted
    x = _refine(x, a, rho, inv_var, False)
    check_mirror = thickness < MIRROR_CHECK_THICKNESS and span >= 2
    thin = thickness < FLAT_START_THICKNESS

    mask = np.ones(n, dtype=bool)
    ai, ri, ivi = a, rho, inv_var
    u, e, iv, F = _fisher(x, ai, ri, ivi)
    if check_mirror:
        x_m = _resolve_mirror(x, e, ai, ri, ivi, vec, reference, box, False)
        if x_m is not x:
            x = x_m
            u, e, iv, F = _fisher(x, ai, ri, ivi)
    while len(ri) > MIN_INLIERS:
        Finv = _inv_sym3(F)
        if Finv is None:
            Finv = np.linalg.pinv(F, rcond=RANK_RCOND, hermitian=True)
        t2 = e * e / np.maximum(1.0 - (((u @ Finv) * u) @ _ONES3) * iv, 1e-6)
        if ivi is None:
            t2 = t2 * (1.0 / max(1.4826**2 * (_median(t2)), MIN_SIGMA**2))
            rejected = _deletion_test(x, t2, ai, ri)
        else:
            rejected = _deletion_choice(x, t2 * iv, ai, ri, ivi, iv)
        if rejected is None:
            break
        j, x = rejected
        mask[np.flatnonzero(mask)[j]] = False
        ai, ri = a[mask], rho[mask]
        ivi = None if inv_var is None else inv_var[mask]
        u, e, iv, F = _fisher(x, ai, ri, ivi)
        if check_mirror:
            x_m = _resolve_mirror(x, e, ai, ri, ivi, vec, reference, box, thin)
            if x_m is not x:
                x = x_m
                u, e, iv, F = _fisher(x, ai, ri, ivi)

    if float(np.max(e * e * iv)) > HUBER_K * HUBER_K:
        # inliers with residuals between HUBER_K and GATE sigma: bounded influence for them
        x = _refine(x, ai, ri, ivi, True)
        u, e, iv, F = _fisher(x, ai, ri, ivi)
    residual = sqrt(float(e @ e) / len(e))
    cov = _inv_sym3(F)
    if cov is not None:
        return x, cov, 3, mask, residual
    cov, rank = _information_covariance(F)
    return x, cov, rank, mask, residual


def _deletion_choice(
    x: np.ndarray, t2: np.ndarray, a: np.ndarray, rho: np.ndarray, inv_var: np.ndarray, iv: np.ndarray
) -> tuple[int, np.ndarray] | None:
    """Known variances: None if every squared standardised residual ``t2`` is within GATE^2; else,
    of the LOO_CANDIDATES largest, the range whose removal leaves the smallest chi-square after a
    re-solve from x, and that re-solved position."""
    worst = int(np.argmax(t2))
    if t2[worst] <= GATE * GATE:
        return None
    best = None
    for j in np.argsort(-t2)[:LOO_CANDIDATES]:
        if best is not None and t2[j] <= GATE * GATE:
            break
        keep = np.ones(len(rho), dtype=bool)
        keep[j] = False
        xj = _refine(x, a[keep], rho[keep], inv_var[keep], False)
        dj = xj - a[keep]
        ej = np.sqrt((dj * dj) @ _ONES3) - rho[keep]
        cost = float(ej * ej @ iv[keep])
        if best is None or cost < best[0]:
            best = (cost, int(j), xj)
    return best[1], best[2]


def _deletion_test(x: np.ndarray, t2: np.ndarray, a: np.ndarray, rho: np.ndarray) -> tuple[int, np.ndarray] | None:
    """Unknown variances: the externally studentised (deletion) residual of the LOO_CANDIDATES
    ranges with the largest ``t2`` (residuals over their robust scale), each range predicted by a
    re-solve without it and judged against the others' residual scale; the largest is rejected if
    it exceeds Student's t quantile T_GATE for their degrees of freedom. Internal residuals over a
    common scale mask a wrong range (the fit spreads it over all); the deletion residual does not.
    Candidates are only tried when some t2 exceeds PRE_GATE^2."""
    n = len(rho)
    dof = n - 1 - 3
    if dof < 1 or float(np.max(t2)) <= PRE_GATE * PRE_GATE:
        return None
    best = None
    for j in np.argsort(-t2)[:LOO_CANDIDATES]:
        keep = np.ones(n, dtype=bool)
        keep[j] = False
        xj = _refine(x, a[keep], rho[keep], None, False)
        dj = xj - a[keep]
        dist = np.maximum(np.sqrt((dj * dj) @ _ONES3), 1e-12)
        ej = dist - rho[keep]
        uj = dj / dist[:, None]
        s2 = max(float(ej @ ej) / dof, MIN_RANGE_VARIANCE)
        d = xj - a[j]
        dd = max(float(np.sqrt(d @ d)), 1e-12)
        u = d / dd
        Hinv = _inv_sym3(uj.T @ uj)
        lev = float(u @ Hinv @ u) if Hinv is not None else 0.0
        t = abs(dd - rho[j]) / sqrt(s2 * (1.0 + lev))
        if best is None or t > best[0]:
            best = (t, int(j), xj)
    limit = T_GATE[dof - 1] if dof <= len(T_GATE) else GATE
    return (best[1], best[2]) if best[0] > limit else None


def _chi2(x: np.ndarray, a: np.ndarray, rho: np.ndarray, w: np.ndarray) -> float:
    d = x - a
    e = np.sqrt((d * d) @ _ONES3) - rho
    return float((w * e) @ e)


def _fisher(
    x: np.ndarray, a: np.ndarray, rho: np.ndarray, inv_var: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors u (N, 3), residuals e (N,), inverse variances (N,) and Fisher information (3, 3)
    at x; without variances one from the residuals, sum e^2 / (N - 3), floored."""
    d = x - a
    dist = np.maximum(np.sqrt((d * d) @ _ONES3), 1e-12)
    u = d / dist[:, None]
    e = dist - rho
    if inv_var is None:
        inv_var = np.full(len(rho), 1.0 / max(float(e @ e) / (len(rho) - 3), MIN_RANGE_VARIANCE))
    return u, e, inv_var, (u * inv_var[:, None]).T @ u


def _pick_side(
    x: np.ndarray,
    mirror: np.ndarray,
    cost_x: float,
    cost_m: float,
    normal: np.ndarray,
    reference: np.ndarray,
    box: np.ndarray | None,
) -> np.ndarray:
    """Of two refined mirror candidates: the one nearer the workspace (when not equally near; both
    inside are), else the clearly cheaper (by MIRROR_COST_GAP), else the one on the reference side
    of the anchors' plane."""
    if box is not None:
        out_x, out_m = float(_box_distance(x, box)), float(_box_distance(mirror, box))
        if abs(out_x - out_m) > 1e-9:
            return x if out_x < out_m else mirror
    if abs(cost_x - cost_m) > MIRROR_COST_GAP:
        return x if cost_x < cost_m else mirror
    n = _oriented_normal(normal, reference)
    return x if float(n @ x) >= float(n @ mirror) else mirror
