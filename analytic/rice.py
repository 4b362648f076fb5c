"""Level crossings and first passage of a Gaussian response in closed form.

**Rice's formula, non-stationary.** At each time the response ``x`` and its derivative ``v``
are jointly Gaussian (means ``m``, ``m'``, standard deviations ``s``, ``s'``, correlation
``rho``). Given ``x = b``, ``v`` is Gaussian with mean ``mu = m' + rho s'/s (b - m)`` and
standard deviation ``sc = s' sqrt(1 - rho^2)``, so the up-crossing rate of ``b`` is

    nu+(b, t) = phi((b - m)/s) / s * [sc phi(mu/sc) + mu Phi(mu/sc)]

and the down-crossing rate of a level ``a`` the same with ``E[(-v)+] = sc phi(mu/sc) - mu
Phi(-mu/sc)``. It is exact for a Gaussian process with differentiable paths; the expected
number of up-crossings in ``[0, t]`` is its integral.

**First passage.** The probability that ``x`` (one-sided) or ``|x|`` (two-sided) reaches ``b``
in ``[0, T]``, from a start below the barrier, approximated two ways:

* *Poisson*: crossings independent, ``P = 1 - exp(-int_0^T nu dt)`` with ``nu`` the rate of
  outward crossings (``nu+(b)``, two-sided ``nu+(b) + nu-(-b)``). Known bias: crossings of a
  narrow-band response come in clumps (one envelope excursion, several cycles), so at low and
  moderate levels Poisson over-estimates ``P``; it becomes exact as ``b`` grows.
* *Vanmarcke* (1975): the clumps counted through the envelope, with the spectral bandwidth
  ``q = sqrt(1 - l1^2 / (l0 l2))`` and its empirical ``q_e = q^1.2``; the hazard of each barrier
  side is its crossing rate times ``(1 - exp(-c q_e r)) / (1 - exp(-r^2 / 2))``, ``r`` the barrier's
  distance from the mean in standard deviations, ``c = sqrt(2 pi)`` for a one-sided and
  ``sqrt(pi / 2)`` for each side of a two-sided barrier. Here in its non-stationary form (Corotis,
  Vanmarcke & Cornell 1972): ``r(t)``, ``nu(t)`` and ``q(t)`` at each instant, ``q`` from the
  evolutionary spectral moments of the pseudo-excitation method (:func:`spectral_bandwidth`).
  Known bias: ``q_e`` was fitted to stationary narrow-band oscillators; during a transient and at
  low levels (r < 1) the envelope argument is weak and the hazard formula is not meant for it.

Both approximations start from a response at rest below the barrier (``P = 0`` at ``t = 0``).
"""

from __future__ import annotations

import math

import numpy as np

from mcsim.ensemble.barriers import derivative_channel
from mcsim.support.distributions import normal_cdf, normal_pdf

__all__ = [
    "rice_rates",
    "cumulative",
    "poisson_first_passage",
    "vanmarcke_first_passage",
    "spectral_bandwidth",
    "barrier_reference",
]

_TINY = 1e-300


def _moments(m, md, var, vard, cov):
    s = np.sqrt(np.maximum(var, 0.0))
    sd = np.sqrt(np.maximum(vard, 0.0))
    live = s > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = np.where(live & (sd > 0), cov / np.where(live, s, 1.0) / np.where(sd > 0, sd, 1.0), 0.0)
    rho = np.clip(rho, -1.0, 1.0)
    return s, sd, rho, live


def _positive_part_mean(mu, sc):
    """``E[V+]`` of ``V ~ N(mu, sc^2)`` (``sc`` may be 0)."""
    safe = np.where(sc > 0, sc, 1.0)
    eta = mu / safe
    out = sc * normal_pdf(eta) + mu * normal_cdf(eta)
    return np.where(sc > 0, out, np.maximum(mu, 0.0))


def rice_rates(level: float, m, md, var, vard, cov):
    """``(nu_up(level), nu_down(-level))`` at every time (1/s) of a response of mean ``m``,
    derivative mean ``md``, variances ``var``, ``vard`` and covariance ``cov`` between the
    response and its derivative. Zero where the response has no variance (a start at rest)."""
    m, md, var, vard, cov = (np.asarray(a, dtype=float) for a in (m, md, var, vard, cov))
    s, sd, rho, live = _moments(m, md, var, vard, cov)
    safe = np.where(live, s, 1.0)
    sc = sd * np.sqrt(np.maximum(1.0 - rho * rho, 0.0))
    out = []
    for b, sign in ((level, 1.0), (-level, -1.0)):
        u = (b - m) / safe
        mu = md + rho * sd * u
        # up-crossings need E[v+ | x = b], down-crossings E[(-v)+ | x = -b]
        rate = normal_pdf(u) / safe * _positive_part_mean(sign * mu, sc)
        out.append(np.where(live, rate, 0.0))
    return out[0], out[1]


_REFINE_MAX = 256  # sub-steps per output interval at most


def _refined(t, m, md, var, vard, cov, q=None):
    """``(fine t, refine, (m, md, var, vard, cov), q)`` on sub-steps of the output grid.

    Where the response is nearly deterministic (a touchdown transient, small variance about a
    fast mean) Rice's rate is a peak of width ``s / |m'|`` around each instant the mean crosses
    the level, narrower than an output interval, and the trapezoid rule on the outputs misses it.
    The statistics are interpolated by cubic splines (standard deviations and the correlation,
    not variances, so they stay in range) onto sub-steps of at most a quarter of the narrowest
    peak (up to :data:`_REFINE_MAX` per interval).
    """
    from scipy.interpolate import CubicSpline  # here: scipy.interpolate costs every command 0.3 s to import

    t = np.asarray(t, dtype=float)
    m, md, var, vard, cov = (np.asarray(a, dtype=float) for a in (m, md, var, vard, cov))
    s, sd, rho, live = _moments(m, md, var, vard, cov)
    if t.size < 2:
        return t, 1, (m, md, var, vard, cov), q
    h = float(np.min(np.diff(t)))
    with np.errstate(divide="ignore", invalid="ignore"):
        width = np.where(live[1:] & (np.abs(md[1:]) > 0), s[1:] / np.abs(md[1:]), np.inf)
    narrow = float(np.min(width))
    refine = _REFINE_MAX if narrow <= 0 else int(min(_REFINE_MAX, max(4, math.ceil(4.0 * h / narrow)) if math.isfinite(narrow) else 4))
    fine = np.linspace(t[0], t[-1], (t.size - 1) * refine + 1)
    fm, fmd, fs, fsd, frho = (CubicSpline(t, a)(fine) for a in (m, md, s, sd, rho))
    fs, fsd, frho = np.maximum(fs, 0.0), np.maximum(fsd, 0.0), np.clip(frho, -1.0, 1.0)
    fq = None if q is None else np.clip(CubicSpline(t, np.asarray(q, dtype=float))(fine), 0.0, 1.0)
    return fine, refine, (fm, fmd, fs * fs, fsd * fsd, frho * fs * fsd), fq


def cumulative(t, rate):
    """``int_0^t rate dt`` by the trapezoid rule on the output grid."""
    t = np.asarray(t, dtype=float)
    rate = np.asarray(rate, dtype=float)
    out = np.zeros_like(rate)
    out[1:] = np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))
    return out


def poisson_first_passage(t, rate):
    """``P(t) = 1 - exp(-int_0^t rate)`` (independent crossings)."""
    return -np.expm1(-cumulative(t, rate))


def _clump_factor(r, q_e, c):
    """Vanmarcke's ``(1 - exp(-c q_e r)) / (1 - exp(-r^2 / 2))`` (1 where ``r`` is undefined)."""
    r = np.asarray(r, dtype=float)
    ok = np.isfinite(r) & (r > 1e-3)
    rs = np.where(ok, r, 1.0)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        f = -np.expm1(-c * q_e * rs) / -np.expm1(-0.5 * rs * rs)
    return np.where(ok, f, 1.0)


def vanmarcke_first_passage(t, level: float, m, var, up, down, q, two_sided: bool):
    """Vanmarcke's first-passage probability by ``t`` (module docstring), from the mean ``m``,
    variance ``var``, Rice's rates ``up`` (of ``level``) and ``down`` (of ``-level``) and the
    bandwidth ``q`` at every time."""
    s = np.sqrt(np.maximum(np.asarray(var, dtype=float), 0.0))
    live = s > 0
    safe = np.where(live, s, 1.0)
    q_e = np.clip(np.asarray(q, dtype=float), 0.0, 1.0) ** 1.2
    r_up = np.where(live, (level - m) / safe, np.inf)
    if not two_sided:
        hazard = up * _clump_factor(r_up, q_e, math.sqrt(2.0 * math.pi))
    else:
        r_down = np.where(live, (level + m) / safe, np.inf)
        c = math.sqrt(math.pi / 2.0)
        hazard = up * _clump_factor(r_up, q_e, c) + down * _clump_factor(r_down, q_e, c)
    return -np.expm1(-cumulative(t, np.where(live, hazard, 0.0)))


def spectral_bandwidth(m0, m1, m2):
    """``q = sqrt(1 - m1^2 / (m0 m2))`` from the evolutionary spectral moments (any common
    factor of speed cancels); 1 (broad band) where the response has no spectrum yet."""
    m0, m1, m2 = (np.asarray(a, dtype=float) for a in (m0, m1, m2))
    den = m0 * m2
    with np.errstate(invalid="ignore", divide="ignore"):
        q2 = np.where(den > _TINY, 1.0 - m1 * m1 / np.where(den > _TINY, den, 1.0), 1.0)
    return np.sqrt(np.clip(q2, 0.0, 1.0))


def barrier_reference(an, channel: str, level: float, bandwidth=None) -> dict:
    """Rice's rates, expected crossings and both first-passage approximations of barrier
    ``(channel, level)`` from the analytical statistics ``an`` (which must hold the channel, its
    derivative channel and their covariance ``"x|x'"``), on ``an.t``; the integrals over time on
    sub-steps of the output grid (:func:`_refined`, their count in ``refine``).

    ``bandwidth``: ``q(t)`` for Vanmarcke (:func:`spectral_bandwidth`); without it the Vanmarcke
    entries are omitted. Returns arrays keyed ``up``, ``down``, ``out`` (rates, 1/s),
    ``expected_up``, ``expected_out`` (numbers in ``[0, t]``), ``poisson``, ``poisson_abs``,
    ``vanmarcke``, ``vanmarcke_abs`` (probabilities by ``t``).
    """
    d = derivative_channel(channel)
    i, j = an.channel(channel), an.channel(d)
    cov = an.cov.get(f"{channel}|{d}")
    if cov is None:
        cov = an.cov.get(f"{d}|{channel}")
    if cov is None:
        raise KeyError(f"{channel}|{d}")
    stats = (an.mean[i], an.mean[j], an.var[i], an.var[j], cov)
    up, down = rice_rates(level, *stats)
    fine, refine, fstats, fq = _refined(an.t, *stats, q=bandwidth)
    f_up, f_down = rice_rates(level, *fstats)
    n_up, n_down = cumulative(fine, f_up)[::refine], cumulative(fine, f_down)[::refine]
    out = {
        "up": up,
        "down": down,
        "out": up + down,
        "expected_up": n_up,
        "expected_out": n_up + n_down,
        "poisson": -np.expm1(-n_up),
        "poisson_abs": -np.expm1(-(n_up + n_down)),
        "refine": refine,
    }
    if bandwidth is not None:
        out["q"] = np.asarray(bandwidth, dtype=float)
        for key, two in (("vanmarcke", False), ("vanmarcke_abs", True)):
            out[key] = vanmarcke_first_passage(fine, level, fstats[0], fstats[2], f_up, f_down, fq, two)[::refine]
    return out
