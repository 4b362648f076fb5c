"""The few distribution functions the statistics need, straight from ``scipy.special``.

``import scipy.stats`` costs 2.3-2.7 s on the project's machine, a tenth of the README's main job
and of every command, for eight one-line functions. Each function here is the expression
``scipy.stats`` evaluates for the standard distribution (``loc = 0``, ``scale = 1``, whose
``* scale + loc`` is exact), with its handling of the support's ends and of invalid shapes,
so the numbers are the same bits (``tests/test_distributions.py`` compares them with
``scipy.stats`` on every path, ends and invalid shapes included).
"""

from __future__ import annotations

import numpy as np
import scipy.special as sc
from scipy.special import _ufuncs as _scu

__all__ = [
    "beta_ppf",
    "chi2_ppf",
    "normal_cdf",
    "normal_isf",
    "normal_pdf",
    "normal_sf",
    "student_isf",
    "student_ppf",
]

_SQRT_2PI = np.sqrt(2 * np.pi)


def _scalar(out):
    return out[()] if out.ndim == 0 else out


def _quantile(inner, q, lower, upper, valid, *shapes):
    """``inner(q, *shapes)`` inside ``(0, 1)``, the support's ends at 0 and 1, NaN elsewhere or
    where the shapes are invalid: ``rv_continuous.ppf`` and ``isf`` for the standard form."""
    q = np.asarray(q, dtype=float)
    shapes = tuple(np.asarray(s, dtype=float) for s in shapes)
    ok = np.asarray(valid(*shapes)) if shapes else np.True_
    with np.errstate(all="ignore"):
        inside = inner(q, *shapes)
    out = np.where(ok & (0 < q) & (q < 1), inside, np.nan)
    out = np.where(ok & (q == 0), lower, out)
    out = np.where(ok & (q == 1), upper, out)
    return _scalar(np.asarray(out, dtype=float))


def _positive(*shapes):
    valid = np.True_
    for s in shapes:
        valid = valid & (s > 0)
    return valid


def normal_pdf(x):
    """Standard normal density."""
    x = np.asarray(x, dtype=float)
    return _scalar(np.asarray(np.where(np.isnan(x), np.nan, np.exp(-(x**2) / 2.0) / _SQRT_2PI)))


def normal_cdf(x):
    """Standard normal distribution function."""
    return _scalar(np.asarray(sc.ndtr(np.asarray(x, dtype=float))))


def normal_sf(x):
    """Standard normal survival function ``1 - Phi(x)``, as ``Phi(-x)``."""
    return _scalar(np.asarray(sc.ndtr(-np.asarray(x, dtype=float))))


def normal_isf(q):
    """Inverse survival function of the standard normal: the level exceeded with probability ``q``."""
    return _quantile(lambda p: -sc.ndtri(p), q, np.inf, -np.inf, None)


def student_ppf(q, df):
    """Quantile of Student's t with ``df`` degrees of freedom."""
    return _quantile(lambda p, d: sc.stdtrit(d, p), q, -np.inf, np.inf, _positive, df)


def student_isf(q, df):
    """Inverse survival function of Student's t with ``df`` degrees of freedom."""
    return _quantile(lambda p, d: -sc.stdtrit(d, p), q, np.inf, -np.inf, _positive, df)


def chi2_ppf(q, df):
    """Quantile of the chi-square distribution with ``df`` degrees of freedom."""
    return _quantile(lambda p, d: 2 * sc.gammaincinv(d / 2, p), q, 0.0, np.inf, _positive, df)


def beta_ppf(q, a, b):
    """Quantile of the beta distribution with shapes ``a``, ``b``."""
    return _quantile(lambda p, x, y: _scu._beta_ppf(p, x, y), q, 0.0, 1.0, _positive, a, b)
