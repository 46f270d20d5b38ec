"""Input checks of :func:`~minebl_ros.core.solver.locate`: the method name, shapes, finite values,
signs and the workspace box. The common all-good path costs a handful of numpy calls."""

from __future__ import annotations

from math import isfinite

import numpy as np

from minebl_ros.core.errors import MineblError
from minebl_ros.core.solver.linalg import _SUM

METHODS = ("robust", "ls", "weighted_centroid", "centroid", "trilateration")
"""The methods of :func:`~minebl_ros.core.solver.locate`, one name each."""

DEFAULT_METHOD = "robust"

MIN_ANCHORS = 4
"""Fewest anchors for every method but "trilateration"."""

MIN_ANCHORS_BY_METHOD = {"robust": 4, "ls": 4, "weighted_centroid": 4, "centroid": 4, "trilateration": 3}


class SolverError(MineblError, ValueError):
    """Inputs to :func:`locate` that cannot be solved: bad shapes or values, or an unknown method."""


def check_method(method: object) -> str:
    """``method`` if it names a method of METHODS; else SolverError naming the valid ones."""
    if isinstance(method, str) and method in METHODS:
        return method
    valid = ", ".join(repr(m) for m in METHODS)
    raise SolverError(f"unknown method {method!r}; valid methods are {valid}")


def _validate(
    anchors: np.ndarray, ranges: np.ndarray, variances: np.ndarray | None, method: str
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
        raise SolverError(f"method {method!r} needs at least {need} anchors, got {n}")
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
