"""Chi-square and F quantiles for the gates: scipy's special functions, cached per (probability, dof)."""

from __future__ import annotations

import functools

# scipy.stats.chi2.isf / .ppf evaluate these same special functions, but cost
# tens of microseconds a call (and scipy.stats half a second to import); the gates are per-config
# constants, so they are computed once per (probability, dof).


@functools.lru_cache(maxsize=256)
def chi2_isf(p: float, dof: int) -> float:
    """x with P(chi-square_dof > x) = p (scipy.stats.chi2.isf), cached."""
    from scipy.special import chdtri

    return float(chdtri(dof, p))


@functools.lru_cache(maxsize=256)
def chi2_ppf(q: float, dof: int) -> float:
    """x with P(chi-square_dof <= x) = q (scipy.stats.chi2.ppf), cached."""
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(dof / 2, q))


@functools.lru_cache(maxsize=256)
def f_isf(p: float, dof: int) -> float:
    """x with P(F(3, dof) > x) = p (scipy.stats.f.isf with 3 numerator dof), cached."""
    from scipy.special import fdtri

    return float(fdtri(3, dof, 1.0 - p))
