"""Locate one point from its ranges to anchors at known positions.

One entry point, :func:`locate`, and five methods (``METHODS``):

- ``"robust"`` (default): weighted nonlinear least squares on the range equations (MineBL Eq. 8)
  with the range variances, Newton steps from the best linear start, chi-square gating of wrong
  ranges with a re-solve without them, a Huber loss on the inliers' normalised residuals, the
  mirror solution of (near-)coplanar anchors resolved; the covariance is the inverse Fisher
  information of the inliers. See :func:`.robust._solve_robust`.
- ``"ls"``: the paper's linear multilateration (Eq. 10, 11), last anchor as reference.
- ``"weighted_centroid"``: the paper's weighted centroid (Eq. 12 to 14) of the Eq. 11 solutions
  of groups of anchors, weighted by 1 / norm(A_i x_i - b_i). See :func:`.linear._groups` for the groups.
- ``"centroid"``: the paper's traditional centroid (Sec. 3.3.2), the plain mean of the same groups'
  solutions.
- ``"trilateration"``: the closed-form intersection of three spheres (VLC 2019, Sec. 4, Eq. 16 to
  21) for every triple of anchors, the mirror root of each removed by the workspace and by the
  other anchors' ranges, the chosen roots averaged.

:func:`crb` is the Cramer-Rao bound of range-only localization under Gaussian range noise.

Internally the anchors are centred on their centroid; this changes nothing for well-spread anchors
and keeps the arithmetic well scaled for anchors tens of metres from the map origin.

Mirror side convention (coplanar anchors, where ranges alone cannot tell the two sides of the
anchors' plane apart): the side holding the workspace centre when a workspace is given, else the
side holding the map origin; if that reference point lies in the plane, the side the plane normal
with negative z points to (for a vertical plane: negative y, then negative x), i.e. below a roof.

Modules: :mod:`.checks` (method names and input checks), :mod:`.linalg` (the small linear algebra
and shared constants), :mod:`.linear` ("ls", "centroid", "weighted_centroid"),
:mod:`.trilateration`, :mod:`.robust`; each method's constants sit beside it.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import isfinite, sqrt

import numpy as np

from minebl_ros.core.solver.checks import (
    DEFAULT_METHOD,
    METHODS,
    MIN_ANCHORS,
    MIN_ANCHORS_BY_METHOD,
    SolverError,
    _as_float,
    _check_finite,
    _check_finite_rows,
    _validate,
    _validate_workspace,
    check_method,
)
from minebl_ros.core.solver.linalg import (
    _ONES3,
    DEFAULT_RANGE_VARIANCE,
    UNOBSERVABLE_VARIANCE,
    _box_distance,
    _information_covariance,
    _plane,
)
from minebl_ros.core.solver.linear import _solve_centroid, _solve_ls
from minebl_ros.core.solver.robust import HUBER_K, _solve_robust
from minebl_ros.core.solver.trilateration import _solve_trilateration

__all__ = [
    "DEFAULT_METHOD",
    "DEFAULT_RANGE_VARIANCE",
    "METHODS",
    "MIN_ANCHORS",
    "MIN_ANCHORS_BY_METHOD",
    "UNOBSERVABLE_VARIANCE",
    "WORKSPACE_MARGIN",
    "LocateResult",
    "SolverError",
    "crb",
    "locate",
    "locate_batch",
    "range_sensitivity",
]

WORKSPACE_MARGIN = 0.5
"""A result more than this (m) outside the workspace box has ``in_workspace`` False. Mirror
candidates are compared by their distance to the box itself (no margin): a true root just outside
through noise is still much nearer than its mirror across the anchors' plane."""


@dataclass(frozen=True, eq=False)
class LocateResult:
    """A located point in the anchors' frame.

    ``covariance`` (3, 3) is in m^2; along directions the anchors cannot observe it holds
    ``UNOBSERVABLE_VARIANCE``. ``inliers`` (N,) marks the ranges used ("robust" rejects wrong ones;
    the other methods use all). ``residual`` is the RMS of |x - a_i| - rho_i over the inliers (m).
    ``method`` is the method's name. ``in_workspace`` is False when a workspace was given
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
    name = check_method(method)
    a, rho, var = _validate(anchors, ranges, variances, name)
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
    name = check_method(method)
    rows = _as_float("ranges", ranges)
    if rows.ndim != 2 or len(rows) == 0:
        raise SolverError(f"ranges must have shape (K, N) with K >= 1, got {rows.shape}")
    a, rho, var = _validate(anchors, rows[0], variances, name)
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
