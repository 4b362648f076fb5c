"""``mcsim.support.distributions`` gives scipy.stats' numbers bit for bit, ends and invalid shapes
included, so replacing the 2.5-s import changed no stored interval."""

import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from mcsim.support import distributions as dist

RNG = np.random.default_rng(20261222)
# inside (0, 1) on a log scale down to 1e-300, the ends, outside, NaN
Q = np.concatenate([RNG.uniform(0, 1, 400), 10.0 ** -RNG.uniform(1, 300, 100), [0.0, 1.0, -0.1, 1.1, np.nan]])
Q = np.concatenate([Q, 1 - Q[:100]])
X = np.concatenate([RNG.normal(0, 3, 400), RNG.uniform(-40, 40, 100), [0.0, -0.0, np.inf, -np.inf, np.nan]])


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    assert np.array_equal(a, b, equal_nan=True), np.max(np.abs(a - b)[np.isfinite(a - b)], initial=0)
    assert np.array_equal(np.signbit(a), np.signbit(b))


@pytest.mark.parametrize(
    "ours, theirs",
    [(dist.normal_pdf, stats.norm.pdf), (dist.normal_cdf, stats.norm.cdf), (dist.normal_sf, stats.norm.sf)],
)
def test_normal_functions_of_x(ours, theirs):
    _same(ours(X), theirs(X))
    _same(ours(X.reshape(5, -1)), theirs(X.reshape(5, -1)))
    for x in (0.3, -2.0, np.inf):
        assert type(ours(x)) is type(theirs(x)) and ours(x) == theirs(x)


def test_normal_isf():
    _same(dist.normal_isf(Q), stats.norm.isf(Q))
    assert dist.normal_isf(0.025) == stats.norm.isf(0.025)


@pytest.mark.parametrize("df", [1, 2, 3, 7.5, 19, 127, 1999, 2e5, 0, -1])
def test_student_and_chi2_quantiles(df):
    _same(dist.student_ppf(Q, df), stats.t.ppf(Q, df))
    _same(dist.student_isf(Q, df), stats.t.isf(Q, df))
    _same(dist.chi2_ppf(Q, df), stats.chi2.ppf(Q, df))
    for q in (0.975, 0.025):  # the scalar calls of the intervals: a NumPy scalar, the same bits
        for ours, theirs in ((dist.student_ppf(q, df), stats.t.ppf(q, df)), (dist.chi2_ppf(q, df), stats.chi2.ppf(q, df))):
            assert type(ours) is type(theirs)
            _same(ours, theirs)


def test_student_and_chi2_broadcast_over_df():
    df = np.array([[1.0], [4.0], [0.0], [50.0]])
    _same(dist.student_ppf(Q[None, :50], df), stats.t.ppf(Q[None, :50], df))
    _same(dist.chi2_ppf(Q[None, :50], df), stats.chi2.ppf(Q[None, :50], df))


@pytest.mark.filterwarnings("ignore:Error in function boost")  # both warn alike at k = -1, n + 1
def test_beta_quantiles_of_the_proportion_intervals():
    n = 1000
    k = np.arange(-1, n + 2, dtype=float)
    for a in (0.025, 0.975, 0.5):
        with np.errstate(invalid="ignore"):
            _same(dist.beta_ppf(a, k, n - k + 1), stats.beta.ppf(a, k, n - k + 1))
            _same(dist.beta_ppf(a, k + 1, n - k), stats.beta.ppf(a, k + 1, n - k))
    _same(dist.beta_ppf(Q, 2.5, 7.0), stats.beta.ppf(Q, 2.5, 7.0))


def test_commands_do_not_import_scipy_stats():
    """The point of the module: the command line and the validation never load scipy.stats."""
    code = (
        "import sys, mcsim, mcsim.cli, mcsim.validation.validate, mcsim.analytic.rice, "
        "mcsim.ensemble.exceedance, mcsim.ensemble.control, mcsim.validation.rice_check; "
        "print('scipy.stats' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
