"""Cached chi-square and F quantiles (core.stats) against scipy.stats."""

from __future__ import annotations

import pytest
from scipy import stats

from minebl_ros.core.stats import chi2_isf, chi2_ppf, f_isf


@pytest.mark.parametrize("dof", [1, 3, 6, 9, 30])
def test_quantiles_match_scipy_stats(dof: int) -> None:
    for p in (1e-9, 1e-4, 0.05, 0.5):
        assert chi2_isf(p, dof) == pytest.approx(stats.chi2.isf(p, dof), rel=1e-10)
        assert chi2_ppf(1.0 - p, dof) == pytest.approx(stats.chi2.ppf(1.0 - p, dof), rel=1e-8)
        assert f_isf(p, dof) == pytest.approx(stats.f.isf(p, 3, dof), rel=1e-8)
