"""Confidence intervals of ensemble statistics (Gaussian data): the 95 % bands of every result
file and figure."""

from __future__ import annotations

import numpy as np

from .distributions import chi2_ppf, student_ppf

__all__ = ["mean_interval", "variance_interval"]


def mean_interval(mean, var, n, level=0.95):
    """Student-t interval of the mean: ``mean -+ t_{(1+level)/2, n-1} sqrt(var / n)``."""
    if n < 2:
        nan = np.full_like(mean, np.nan)
        return nan, nan
    half = student_ppf(0.5 + level / 2, n - 1) * np.sqrt(var / n)
    return mean - half, mean + half


def variance_interval(var, n, level=0.95):
    """Chi-square interval of the variance of Gaussian data: ``(n-1) s^2 / chi2_{(1 +- level)/2, n-1}``."""
    if n < 2:
        nan = np.full_like(var, np.nan)
        return nan, nan
    lo = (n - 1) * var / chi2_ppf(0.5 + level / 2, n - 1)
    hi = (n - 1) * var / chi2_ppf(0.5 - level / 2, n - 1)
    return lo, hi
