"""Control variates: a nonlinear run's statistics from its linear twin on the same roughness.

Beside every realisation ``Y`` of a nonlinear run (the oleo strut, unilateral contact) the
engine propagates its *control twin* ``X`` (:func:`mcsim.model.coupled.control_twin`: the case's
linear gear with bilateral contact) on the same runway trace, by the composed maps, at a few
per cent of the nonlinear kernel's cost. The twin's mean ``mu`` and variance ``s2`` are known
exactly (pem on the twin, with the tableau the maps use), so with ``U = (Y - mu)^2`` and
``W = (X - mu)^2`` per channel and time both targets are regressed on both controls ``Z = (X - mu, W)``, whose
means are known (0 and ``s2``):

    mean:   m = mean(Y) - b . (mean(Z) - (0, s2)),   b = S_ZZ^-1 S_ZY
    second: q = mean(U) - c . (mean(Z) - (0, s2)),   c = S_ZZ^-1 S_ZU
    var:    v = q - (m - mu)^2 + se(m)^2

(the last term undoes the bias of squaring an estimated offset). ``W`` takes the part of ``Y``
quadratic in the twin (a stiffening spring); ``X`` the part of ``U`` linear in it, which is
large where the run's mean sits away from the twin's (``U = d^2 + 2 d (Y - m) + ...``, ``d = m
- mu``: a landing's strut on its top-out stop). The coefficients come from the ensemble itself;
their estimation is accounted for by Lavenberg and Welch's factor ``(N - 2) / (N - 4)`` on the
residual variances, so ``se(m)^2 = (S_YY - b . S_ZY) / N x (N - 2) / (N - 4)``, ``se(q)^2``
likewise, and ``se(v)^2 = se(q)^2 + 4 d^2 se(m)^2 - 4 d cov(q, m)`` (delta method, ``cov(q, m) =
(S_YU - b . S_ZU) / N``). The variance reduction factor of a statistic is the plain estimator's
variance over this one's: ``var(Y) / N / se(m)^2`` for the mean, ``var((Y - mean Y)^2) / N /
se(v)^2`` for the variance (the plain estimator's own spread from the fourth moment, not the
Gaussian formula: the responses are not Gaussian; ``U`` is centred on the twin's mean, so it is
``var(U - 2 d0 Y)`` with ``d0 = mean(Y) - mu``).

Memory does not grow with N: per chunk the means of ``(Y, X, U, W)`` and their ten co-moments,
folded in index order by Chan's rule like the plain moments (:mod:`mcsim.ensemble.stats`), so
the estimates are bitwise the same for any block size, thread count, Dask or resume point. Each
batch keeps the means of the four, and its estimates use the whole ensemble's coefficients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..kernels import control_moments_kernel
from ..support.distributions import student_ppf

__all__ = [
    "PAIRS",
    "ControlChunk",
    "control_chunk",
    "ControlFold",
    "ControlReference",
    "ControlEstimates",
    "control_estimates",
    "control_interval",
    "control_key",
]

# co-moment pairs of the variables (Y, X, U, W) = 0, 1, 2, 3
PAIRS = ((0, 0), (1, 1), (2, 2), (3, 3), (0, 1), (2, 3), (0, 2), (0, 3), (1, 2), (1, 3))


@dataclass
class ControlChunk:
    count: int
    mean: np.ndarray  # (4, n_out, n_ch): Y, X, U, W
    co: np.ndarray  # (10, n_out, n_ch): sums of products of deviations, PAIRS


def control_chunk(Y, X, a: int, b: int, ok: np.ndarray, center: np.ndarray) -> ControlChunk:
    """Two-pass moments of the successful realisations ``a..b-1`` of a block: ``Y`` the
    run's channels ``(n_out, n_ch, B)``, ``X`` the twin's, ``center`` the twin's exact mean
    ``(n_out, n_ch)`` (:func:`mcsim.kernels.control_moments_kernel`)."""
    n_out, n_ch = center.shape
    mean = np.empty((4, n_out, n_ch))
    co = np.empty((len(PAIRS), n_out, n_ch))
    count = control_moments_kernel(Y, X, a, b, np.ascontiguousarray(ok, dtype=np.bool_), center, mean, co)
    return ControlChunk(int(count), mean, co)


@dataclass
class ControlFold:
    """The running fold of :class:`ControlChunk` in index order, and each batch's means."""

    n_out: int
    n_ch: int
    n_batches: int
    count: int = 0
    mean: np.ndarray = field(init=False)
    co: np.ndarray = field(init=False)
    batch_count: np.ndarray = field(init=False)
    batch_mean: np.ndarray = field(init=False)  # (K, 4, n_out, n_ch)

    def __post_init__(self):
        self.mean = np.zeros((4, self.n_out, self.n_ch))
        self.co = np.zeros((len(PAIRS), self.n_out, self.n_ch))
        self.batch_count = np.zeros(self.n_batches, dtype=np.int64)
        self.batch_mean = np.zeros((self.n_batches, 4, self.n_out, self.n_ch))

    def fold(self, ch: ControlChunk, batch: int | None) -> None:
        if ch.count == 0:
            return
        if batch is not None:
            nb = int(self.batch_count[batch]) + ch.count
            self.batch_mean[batch] += (ch.mean - self.batch_mean[batch]) * (ch.count / nb)
            self.batch_count[batch] = nb
        n = self.count + ch.count
        delta = ch.mean - self.mean
        w = self.count * ch.count / n
        for k, (i, j) in enumerate(PAIRS):
            self.co[k] += ch.co[k] + delta[i] * delta[j] * w
        self.mean += delta * (ch.count / n)
        self.count = n

    ARRAYS = ("mean", "co", "batch_count", "batch_mean")  # the checkpoint's, with count


@dataclass(frozen=True)
class ControlReference:
    """The control twin's exact variance on a plan's outputs (:func:`mcsim.analytic.control_reference`)."""

    var: np.ndarray  # (n_out, n_ch)
    key: str  # what it depends on: control_key of the plans it serves
    twin: str  # what the twin is, for the result's provenance
    method: str  # how its variance was computed


@dataclass
class ControlEstimates:
    """Control-variate estimates, ``(n_ch, n_t)`` each, and the batches' ``(K, n_ch, n_t)``."""

    mean: np.ndarray
    var: np.ndarray
    se_mean: np.ndarray
    se_var: np.ndarray
    se_mean_plain: np.ndarray  # the plain estimators' own: sqrt(var(Y) / N), sqrt(var((Y - mean Y)^2) / N)
    se_var_plain: np.ndarray
    vrf_mean: np.ndarray  # plain estimator's variance / this one's (1 where neither varies)
    vrf_var: np.ndarray
    correlation: np.ndarray  # of Y and X
    batch_mean: np.ndarray | None
    batch_var: np.ndarray | None


_ROUNDING = 1e-24  # of a variance's peak over time: a standard deviation at 1e-12 of its scale


def _inverse(sxx, sxw, sww):
    """``S_ZZ^-1`` of the controls ``Z = (X, W)`` per channel and time as ``(a, b, d)`` of the
    symmetric ``[[a, b], [b, d]]``; where ``S_ZZ`` is singular (one control flat, or the two
    proportional), the inverse of the one control that varies, or nothing."""
    det = sxx * sww - sxw * sxw
    full = (sxx > 0) & (sww > 0) & (det > 1e-12 * sxx * sww)
    only_x = ~full & (sxx > 0)
    only_w = ~full & ~only_x & (sww > 0)
    safe = np.where(full, det, 1.0)
    a = np.where(full, sww / safe, np.where(only_x, 1.0 / np.where(only_x, sxx, 1.0), 0.0))
    d = np.where(full, sxx / safe, np.where(only_w, 1.0 / np.where(only_w, sww, 1.0), 0.0))
    return a, np.where(full, -sxw / safe, 0.0), d


def _solve(inv, sx, sw):
    """``S_ZZ^-1 (s_x, s_w)``: the regression coefficients on the two controls."""
    a, b, d = inv
    return a * sx + b * sw, b * sx + d * sw


def _ratio(num, den):
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def control_estimates(fold: ControlFold, mu: np.ndarray, s2: np.ndarray) -> ControlEstimates:
    """The estimates of the module docstring from the fold, the twin's exact mean ``mu`` and
    variance ``s2`` (both ``(n_out, n_ch)``); results transposed to ``(n_ch, n_t)``."""
    N = fold.count
    S = {p: fold.co[k] / (N - 1) for k, p in enumerate(PAIRS)}
    # where a channel has no variance beyond rounding (a start at rest) there is nothing to
    # control: its correlations would be rounding noise, so they are set to none
    for v in range(4):
        flat = S[(v, v)] <= _ROUNDING * np.max(S[(v, v)], axis=0, keepdims=True)
        for p in PAIRS:
            if v in p:
                S[p] = np.where(flat, 0.0, S[p])
    my, mx, mu_u, mw = fold.mean
    # both targets regressed on both controls, X - mu and W, whose means are known (0 and s2):
    # Y's quadratic part follows W, and U = (Y - mu)^2 = d^2 + 2 d (Y - m) + ... follows X where
    # the run's mean m sits away from the twin's (a landing's strut on its stop)
    inv = _inverse(S[(1, 1)], S[(1, 3)], S[(3, 3)])
    b = _solve(inv, S[(0, 1)], S[(0, 3)])
    c = _solve(inv, S[(1, 2)], S[(2, 3)])
    factor = (N - 2) / (N - 4) if N > 4 else math.inf  # Lavenberg and Welch, two controls
    m = my - b[0] * (mx - mu) - b[1] * (mw - s2)
    q = mu_u - c[0] * (mx - mu) - c[1] * (mw - s2)
    v_m = np.maximum(S[(0, 0)] - b[0] * S[(0, 1)] - b[1] * S[(0, 3)], 0.0) / N * factor
    v_q = np.maximum(S[(2, 2)] - c[0] * S[(1, 2)] - c[1] * S[(2, 3)], 0.0) / N * factor
    # covariance of the two estimates, of their residuals: S_YU - b . S_ZU
    c_qm = (S[(0, 2)] - b[0] * S[(1, 2)] - b[1] * S[(2, 3)]) / N
    d = m - mu
    var = np.maximum(q - d * d + v_m, 0.0)
    v_v = np.maximum(v_q + 4.0 * d * d * v_m - 4.0 * d * c_qm, 0.0)
    # the plain estimators' variances: of mean(Y), and of the sample variance, whose fourth-moment
    # spread is var((Y - mean Y)^2) = var(U - 2 d0 Y) with d0 = mean(Y) - mu (U is centred on mu)
    d0 = my - mu
    p_m = np.maximum(S[(0, 0)], 0.0) / N
    p_v = np.maximum(S[(2, 2)] - 4.0 * d0 * S[(0, 2)] + 4.0 * d0 * d0 * S[(0, 0)], 0.0) / N
    # where the twin is the run (a start at rest), the control leaves no error at all
    vrf_mean = np.where(v_m > 0, _ratio(p_m, v_m), np.where(p_m > 0, np.inf, 1.0))
    vrf_var = np.where(v_v > 0, _ratio(p_v, v_v), np.where(p_v > 0, np.inf, 1.0))
    r1 = np.clip(_ratio(S[(0, 1)] ** 2, S[(0, 0)] * S[(1, 1)]), 0.0, 1.0)
    bm = bv = None
    if fold.n_batches:
        by, bx, bu, bw = np.moveaxis(fold.batch_mean, 1, 0)  # (K, n_out, n_ch) each
        bm = by - b[0] * (bx - mu) - b[1] * (bw - s2)
        bv = np.maximum(bu - c[0] * (bx - mu) - c[1] * (bw - s2) - (bm - mu) ** 2, 0.0)
        bm, bv = np.transpose(bm, (0, 2, 1)).copy(), np.transpose(bv, (0, 2, 1)).copy()
    return ControlEstimates(
        mean=m.T.copy(),
        var=var.T.copy(),
        se_mean=np.sqrt(v_m).T.copy(),
        se_var=np.sqrt(v_v).T.copy(),
        se_mean_plain=np.sqrt(p_m).T.copy(),
        se_var_plain=np.sqrt(p_v).T.copy(),
        vrf_mean=vrf_mean.T.copy(),
        vrf_var=vrf_var.T.copy(),
        correlation=np.sqrt(r1).T * np.sign(S[(0, 1)]).T,
        batch_mean=bm,
        batch_var=bv,
    )


def control_interval(value, se, n: int, level: float = 0.95):
    """Student-t interval ``value -+ t_{(1+level)/2, n-3} se`` (a mean and two coefficients estimated)."""
    half = student_ppf(0.5 + level / 2, max(n - 3, 1)) * se
    return value - half, value + half


def control_key(plan) -> str:
    """What a control twin's exact variance depends on: the case, channels, output grid and
    tableau of ``plan`` (not its size, seed or blocks: one reference serves every such run)."""
    import json

    return json.dumps([plan.case_toml, list(plan.channels), plan.output_dt, plan.method])
