"""Locate one point from its ranges to anchors at known positions.

One entry point, :func:`locate`, and five methods (``METHODS``):

- ``"robust"`` (default): weighted nonlinear least squares on the range equations (MineBL Eq. 8)
  with the range variances, Newton steps from the best linear start, chi-square gating of wrong
  ranges with a re-solve without them, a Huber loss on the inliers' normalised residuals, the
  mirror solution of (near-)coplanar anchors resolved; the covariance is the inverse Fisher
  information of the inliers. See :func:`_solve_robust`.
- ``"ls"``: the paper's linear multilateration (Eq. 10, 11), last anchor as reference.
- ``"weighted_centroid"``: the paper's weighted centroid (Eq. 12 to 14) of the Eq. 11 solutions
  of groups of anchors, weighted by 1 / norm(A_i x_i - b_i). See :func:`_groups` for the groups.
- ``"centroid"``: the paper's traditional centroid (Sec. 3.3.2), the plain mean of the same groups'
  solutions.
- ``"trilateration"``: the closed-form intersection of three spheres (VLC 2019, Sec. 4, Eq. 16 to
  21) for every triple of anchors, the mirror root of each removed by the workspace and by the
  other anchors' ranges, the chosen roots averaged.

Aliases (``ALIASES``), kept for callers of the earlier API: ``"wls"`` is ``"robust"`` (the
variance-weighted Gauss-Newton it named is what ``robust`` does on clean ranges, where no range is
gated, and callers asking for it want the best weighted estimate, not one that a single wrong
range can drag off), ``"wcentroid"`` is
``"weighted_centroid"``. ``"wls" in METHODS`` holds, so existing parameter checks keep accepting it;
iterating METHODS gives the canonical names only. :func:`resolve_method` maps a name to its
canonical form.

:func:`crb` is the Cramer-Rao bound of range-only localization under Gaussian range noise.

Internally the anchors are centred on their centroid; this changes nothing for well-spread anchors
and keeps the arithmetic well scaled for anchors tens of metres from the map origin.

Mirror side convention (coplanar anchors, where ranges alone cannot tell the two sides of the
anchors' plane apart): the side holding the workspace centre when a workspace is given, else the
side holding the map origin; if that reference point lies in the plane, the side the plane normal
with negative z points to (for a vertical plane: negative y, then negative x), i.e. below a roof.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from math import comb, isfinite, sqrt

import numpy as np

from minebl_ros.core.errors import MineblError

_ONES3 = np.ones(3)  # row sums of (N, 3) arrays as a product: cheaper than einsum or sum(axis=1)


class _MethodNames(tuple):
    """The canonical method names; ``in`` also accepts the aliases of ALIASES."""

    def __contains__(self, name: object) -> bool:
        return tuple.__contains__(self, name) or name in ALIASES


METHODS = _MethodNames(("robust", "ls", "weighted_centroid", "centroid", "trilateration"))
ALIASES = {"wls": "robust", "wcentroid": "weighted_centroid"}
DEFAULT_METHOD = "robust"

MIN_ANCHORS = 4
"""Fewest anchors for every method but "trilateration"."""

MIN_ANCHORS_BY_METHOD = {"robust": 4, "ls": 4, "weighted_centroid": 4, "centroid": 4, "trilateration": 3}

DEFAULT_RANGE_VARIANCE = 0.03**2
"""Range variance (m^2) assumed when ``variances`` is None and the residuals have no degree of
freedom (4 anchors with "ls", 3 with "trilateration"): about a D455 range error at a few metres."""

MIN_RANGE_VARIANCE = 1e-3**2
"""Floor (m^2) for a range variance estimated from residuals, so exact data do not give a zero covariance."""

UNOBSERVABLE_VARIANCE = 1e6
"""Variance (m^2) reported along a direction the anchors cannot observe (e.g. normal to coplanar anchors)."""

RANK_RCOND = 1e-6
"""Singular values below this fraction of the largest count as zero when deciding observability."""

WORKSPACE_MARGIN = 0.5
"""A result more than this (m) outside the workspace box has ``in_workspace`` False. Mirror
candidates are compared by their distance to the box itself (no margin): a true root just outside
through noise is still much nearer than its mirror across the anchors' plane."""

MAX_SUBSETS = 200
"""Most anchor groups (weighted_centroid, centroid) or triples (trilateration) solved; beyond
that a fixed-seed sample of distinct ones."""

GROUP_SIZE = 5
"""Smallest over-determined group of weighted_centroid and centroid: with more anchors than this
the groups leave one out, with this many or fewer there is one group of all (see _groups)."""

SUBSET_RCOND = 1e-3
"""A group whose A_i has singular values spread wider than this is too flat to use."""

TRIPLE_MIN_SINE = 0.05
"""A triple whose third anchor lies within this sine of the line of the first two (about 3 degrees)
is too close to collinear for trilateration and skipped."""

SUBSET_SEED = 20220
MIN_SUBSET_RESIDUAL = 1e-9
"""Floor (m^2) on norm(A_i x_i - b_i) in Eq. 13, so an exact group gets a large but finite weight."""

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
coplanar anchors give such differences from noise alone. (With 9, random thin geometries with
decimetre noise took the conventional side against 2-sigma evidence: RMS 1.06 times the bound.)"""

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


class SolverError(MineblError, ValueError):
    """Inputs to :func:`locate` that cannot be solved: bad shapes or values, or an unknown method."""


@dataclass(frozen=True, eq=False)
class LocateResult:
    """A located point in the anchors' frame.

    ``covariance`` (3, 3) is in m^2; along directions the anchors cannot observe it holds
    ``UNOBSERVABLE_VARIANCE``. ``inliers`` (N,) marks the ranges used ("robust" rejects wrong ones;
    the other methods use all). ``residual`` is the RMS of |x - a_i| - rho_i over the inliers (m).
    ``method`` is the canonical method name. ``in_workspace`` is False when a workspace was given
    and the position lies more than ``WORKSPACE_MARGIN`` outside it. ``rank`` is the number of
    position directions observed: 3 for well-spread anchors; less when the anchors are coplanar or
    collinear and the method cannot resolve the offset from their plane or line ("ls", "centroid",
    "weighted_centroid"; "robust" and "trilateration" resolve the offset from the ranges, on the
    side the workspace or the side convention picks), or the point lies on their line.
    """

    position: np.ndarray
    covariance: np.ndarray
    inliers: np.ndarray
    residual: float
    method: str
    num_anchors: int
    in_workspace: bool = True
    rank: int = 3


def resolve_method(method: str) -> str:
    """The canonical name of ``method`` (an alias resolved); SolverError if unknown."""
    if isinstance(method, str):
        if tuple.__contains__(METHODS, method):
            return method
        if method in ALIASES:
            return ALIASES[method]
    valid = ", ".join(repr(m) for m in METHODS)
    aliases = ", ".join(f"{k!r} (= {v!r})" for k, v in ALIASES.items())
    raise SolverError(f"unknown method {method!r}; valid methods are {valid}; aliases {aliases}")


def locate(
    anchors: np.ndarray,
    ranges: np.ndarray,
    variances: np.ndarray | None = None,
    method: str = DEFAULT_METHOD,
    workspace: tuple[np.ndarray, np.ndarray] | None = None,
) -> LocateResult:
    """Position (3,) of a point from ranges (N,) to anchors (N, 3); raises SolverError on bad input.

    ``variances`` (N,) are the range variances (m^2); when None a common variance is estimated from
    the residuals. ``workspace`` is an optional (lo, hi) box in which the point is expected: it sets
    ``in_workspace`` on the result and, for "robust" and "trilateration", discards mirror roots
    farther from it than their twin and decides the side of coplanar anchors.
    """
    name = resolve_method(method)
    a, rho, var = _validate(anchors, ranges, variances, name, "" if name == method else f"{method!r} (= {name!r})")
    box = _validate_workspace(workspace)
    return _locate(_Geometry.cached(a, box, name), rho, var, name, box)


def locate_batch(
    anchors: np.ndarray,
    ranges: np.ndarray,
    variances: np.ndarray | None = None,
    method: str = DEFAULT_METHOD,
    workspace: tuple[np.ndarray, np.ndarray] | None = None,
) -> list[LocateResult]:
    """:func:`locate` for each row of ``ranges`` (K, N), all against the same anchors, variances and workspace.

    The same results as K calls of :func:`locate` (the same arithmetic), with the anchors, variances
    and workspace checked once and the anchors' geometry (centroid, principal axes) computed once:
    for re-solving with perturbed ranges (finite differences). Raises SolverError as :func:`locate`
    would, for the first row that fails.
    """
    name = resolve_method(method)
    rows = _as_float("ranges", ranges)
    if rows.ndim != 2 or len(rows) == 0:
        raise SolverError(f"ranges must have shape (K, N) with K >= 1, got {rows.shape}")
    shown = "" if name == method else f"{method!r} (= {name!r})"
    a, rho, var = _validate(anchors, rows[0], variances, name, shown)
    box = _validate_workspace(workspace)
    geo = _Geometry.cached(a, box, name)
    out = [_locate(geo, rho, var, name, box)]
    n = len(a)
    for rho in rows[1:]:
        if rho.shape != (n,):
            raise SolverError(f"ranges must have shape ({n},) to match {n} anchors, got {rho.shape}")
        if not isfinite(float(rho.sum())):
            _check_finite("ranges", rho)
        if rho.min() < 0.0:
            neg = int(np.flatnonzero(rho < 0.0)[0])
            raise SolverError(f"ranges[{neg}] = {float(rho[neg])} is negative")
        out.append(_locate(geo, rho, var, name, box))
    return out


@dataclass(frozen=True, eq=False)
class _Geometry:
    """What :func:`locate` derives from the anchors and workspace alone, before the ranges."""

    centroid: np.ndarray
    ac: np.ndarray  # anchors minus their centroid
    reference: np.ndarray
    cbox: np.ndarray | None
    plane: tuple[np.ndarray, np.ndarray, float] | None  # _plane(ac), for "robust"

    @classmethod
    def of(cls, a: np.ndarray, box: np.ndarray | None, name: str) -> _Geometry:
        centroid = a.sum(axis=0) * (1.0 / len(a))
        ac = a - centroid
        if not ac.any():
            raise SolverError(f"all {len(a)} anchors coincide at {a[0].tolist()}; they give no direction")
        reference = 0.5 * (box[0] + box[1]) - centroid if box is not None else -centroid
        cbox = None if box is None else box - centroid
        geo = cls(centroid, ac, reference, cbox, _plane(ac) if name == "robust" else None)
        for v in (centroid, ac, reference, cbox, *(geo.plane or ())):
            if isinstance(v, np.ndarray):
                v.flags.writeable = False
        return geo

    @classmethod
    def cached(cls, a: np.ndarray, box: np.ndarray | None, name: str) -> _Geometry:
        """:meth:`of`, remembered for the last GEOMETRY_CACHE_SIZE anchor sets: a tracker solves the
        same anchors frame after frame (and every target of a frame against them)."""
        key = (a.tobytes(), a.shape, None if box is None else box.tobytes(), name == "robust")
        geo = _GEOMETRY_CACHE.get(key)
        if geo is None:
            geo = cls.of(a, box, name)
            if len(_GEOMETRY_CACHE) >= GEOMETRY_CACHE_SIZE:
                del _GEOMETRY_CACHE[next(iter(_GEOMETRY_CACHE))]
            _GEOMETRY_CACHE[key] = geo
        return geo


GEOMETRY_CACHE_SIZE = 64
_SUM = np.add.reduce  # ndarray.sum without its Python wrapper, for the per-iteration sums
_GEOMETRY_CACHE: dict[tuple, _Geometry] = {}


def _locate(geo: _Geometry, rho: np.ndarray, var: np.ndarray | None, name: str, box: np.ndarray | None) -> LocateResult:
    try:
        return _solve(geo, rho, var, name, box)
    except np.linalg.LinAlgError as exc:  # values so large that the linear algebra overflows
        raise SolverError(f"anchors and ranges cannot be solved in floating point: {exc}") from None


def _solve(geo: _Geometry, rho: np.ndarray, var: np.ndarray | None, name: str, box: np.ndarray | None) -> LocateResult:
    centroid, ac, reference, cbox = geo.centroid, geo.ac, geo.reference, geo.cbox
    if name == "robust":
        x, cov, rank, inliers, residual = _solve_robust(ac, rho, var, reference, cbox, geo.plane)
        return _result(x + centroid, cov, inliers, residual, name, box, rank)
    if name == "ls":
        x, cov, rank = _solve_ls(ac, rho, var)
    elif name == "trilateration":
        x, cov, rank = _solve_trilateration(ac, rho, var, reference, cbox)
    else:
        x, cov, rank = _solve_centroid(ac, rho, var, weighted=name == "weighted_centroid")
    d = x - ac
    e = np.sqrt((d * d) @ _ONES3) - rho
    inliers = np.ones(len(rho), dtype=bool)
    return _result(x + centroid, 0.5 * (cov + cov.T), inliers, sqrt(float(e @ e) / len(e)), name, box, rank)


def _result(
    position: np.ndarray,
    cov: np.ndarray,
    inliers: np.ndarray,
    residual: float,
    method: str,
    box: np.ndarray | None,
    rank: int,
) -> LocateResult:
    in_ws = True
    if box is not None:
        in_ws = float(_box_distance(position, box - np.array([[WORKSPACE_MARGIN], [-WORKSPACE_MARGIN]]))) == 0.0
    return LocateResult(
        position=position,
        covariance=cov,
        inliers=inliers,
        residual=residual,
        method=method,
        num_anchors=len(inliers),
        in_workspace=in_ws,
        rank=rank,
    )


def range_sensitivity(
    anchors: np.ndarray, ranges: np.ndarray, variances: np.ndarray, result: LocateResult
) -> np.ndarray | None:
    """d position / d range (3, N) of a "robust" ``result`` of these inputs, by implicit differentiation.

    At the solution the Huber-weighted normal equations sum_i psi(z_i) / sigma_i u_i = 0 hold over the
    inliers (z_i = (|x - a_i| - rho_i) / sigma_i, u_i the unit vector from a_i to x); differentiating
    them gives dx / d rho_i = H^-1 psi'(z_i) u_i / sigma_i^2 with H = sum_i [psi'(z_i) / sigma_i^2 u_i u_i^T
    + psi(z_i) / sigma_i (I - u_i u_i^T) / d_i]. psi' is 1 inside HUBER_K and 0 beyond it (a range
    the Huber loss already caps moves nothing), and rejected ranges have no influence. Equal to
    finite differences through :func:`locate` wherever its discrete choices (mirror side, rejected
    ranges) stay put. None for other methods or when H is singular.
    """
    if result.method != "robust":
        return None
    a, rho, var = _validate(anchors, ranges, variances, "robust")
    if var is None:
        return None
    d = np.asarray(result.position, dtype=float) - a
    dist = np.maximum(np.sqrt((d * d) @ _ONES3), 1e-12)
    u = d / dist[:, None]
    inv_sig = 1.0 / np.sqrt(var)
    z = (dist - rho) * inv_sig
    inside = (np.abs(z) <= HUBER_K) & np.asarray(result.inliers, dtype=bool)
    psi = np.where(inside, z, np.sign(z) * HUBER_K) * np.asarray(result.inliers, dtype=float)
    gain = inside * inv_sig * inv_sig
    curv = psi * inv_sig / dist
    H = (u.T * (gain - curv)) @ u + float(curv.sum()) * np.eye(3)
    try:
        return np.linalg.solve(H, u.T * gain)
    except np.linalg.LinAlgError:
        return None


def crb(anchors: np.ndarray, position: np.ndarray, variances: np.ndarray | float) -> np.ndarray:
    """Cramer-Rao bound (3, 3) on the position error from ranges with independent Gaussian noise.

    The Fisher information of ranges rho_i = |x - a_i| + n_i, n_i ~ N(0, variances_i), is
    sum_i u_i u_i^T / variances_i with u_i the unit vector from a_i to x; the bound is its inverse,
    with UNOBSERVABLE_VARIANCE along directions it does not constrain (as :func:`locate` reports).
    ``variances`` is (N,) or one value for all. RMS error bound: sqrt(trace(crb(...))).
    """
    a = _as_float("anchors", anchors)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1:
        raise SolverError(f"anchors must have shape (N, 3), got {a.shape}")
    x = _as_float("position", position)
    if x.shape != (3,):
        raise SolverError(f"position must have shape (3,), got {x.shape}")
    var = np.broadcast_to(_as_float("variances", variances), (len(a),)) if np.ndim(variances) == 0 else None
    if var is None:
        var = _as_float("variances", variances)
        if var.shape != (len(a),):
            raise SolverError(f"variances must have shape ({len(a)},) to match {len(a)} anchors, got {var.shape}")
    if not isfinite(float(a.sum() + x.sum() + var.sum())):
        _check_finite_rows("anchors", a)
        _check_finite("position", x)
        _check_finite("variances", var)
    if var.min() <= 0.0:
        nonpos = int(np.flatnonzero(var <= 0.0)[0])
        raise SolverError(f"variances[{nonpos}] = {float(var[nonpos])} is not positive")
    d = x - a
    dist = np.sqrt((d * d) @ _ONES3)
    if dist.min() <= 0.0:
        raise SolverError(f"position coincides with anchors[{int(np.argmin(dist))}]; the bound is undefined there")
    u = d / dist[:, None]
    cov, _ = _information_covariance((u / var[:, None]).T @ u)
    return cov


# ---------------------------------------------------------------------------------------------
# input checks


def _validate(
    anchors: np.ndarray, ranges: np.ndarray, variances: np.ndarray | None, method: str, shown: str = ""
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Arrays as float; the common all-good path costs a handful of numpy calls."""
    a = _as_float("anchors", anchors)
    rho = _as_float("ranges", ranges)
    if a.ndim != 2 or a.shape[1] != 3:
        raise SolverError(f"anchors must have shape (N, 3), got {a.shape}")
    n = a.shape[0]
    if rho.shape != (n,):
        raise SolverError(f"ranges must have shape ({n},) to match {n} anchors, got {rho.shape}")
    need = MIN_ANCHORS_BY_METHOD[method]
    if n < need:
        raise SolverError(f"method {shown or repr(method)} needs at least {need} anchors, got {n}")
    var = None
    if variances is not None:
        var = _as_float("variances", variances)
        if var.shape != (n,):
            raise SolverError(f"variances must have shape ({n},) to match {n} anchors, got {var.shape}")
    total = float(_SUM(a, axis=None) + _SUM(rho) + (0.0 if var is None else _SUM(var)))
    if not isfinite(total):
        _check_finite_rows("anchors", a)
        _check_finite("ranges", rho)
        if var is not None:
            _check_finite("variances", var)
    if rho.min() < 0.0:
        neg = int(np.flatnonzero(rho < 0.0)[0])
        raise SolverError(f"ranges[{neg}] = {float(rho[neg])} is negative")
    if var is not None and var.min() <= 0.0:
        nonpos = int(np.flatnonzero(var <= 0.0)[0])
        raise SolverError(f"variances[{nonpos}] = {float(var[nonpos])} is not positive")
    return a, rho, var


def _as_float(name: str, value: object) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SolverError(f"{name} must be numeric: {exc}") from None


def _check_finite_rows(name: str, a: np.ndarray) -> None:
    bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
    if bad.size:
        raise SolverError(f"{name}[{bad[0]}] = {a[bad[0]].tolist()} is not finite")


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


# ---------------------------------------------------------------------------------------------
# shared linear algebra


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
    weighted centroid follows one arbitrary group: 2.4 times the Cramer-Rao bound against 1.5 on
    8 random anchors with 3 cm noise, where the plain centroid of either is 1.5 to 1.7); and a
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
for a handful of anchors numpy's per-call overhead costs more than the arithmetic (measured 40 %
faster with 6 anchors)."""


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
    if span < 3:
        pass
    elif thickness < FLAT_START_THICKNESS:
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
