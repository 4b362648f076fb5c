"""Gaussian expectations of the nonlinear elements: the statistical linearisation of the oleo
strut and of the unilateral tyre (docs/analytic.md, "Statistical linearisation").

For a Gaussian closure each element's force is replaced, at every time, by its expectation and
its expected gradients over the response's current Gaussian marginals: for the strut
``E[F]``, ``E[dF/ds]``, ``E[dF/ds']`` (``s ~ N(mu_s, sd_s)``, ``s' ~ N(mu_v, sd_v)``); the force
is a sum of a function of ``s`` and a function of ``s'``, so only the marginals enter (by
Stein's lemma ``E[dF/ds]`` is also ``d E[F] / d mu_s``, the Newton slope of the mean equation).

* The orifice and linear damping ``c(v) v|v| + c_l v`` have closed forms in the normal pdf and
  cdf (:func:`damper_expectations`).
* The gas spring on ``[0, stroke]`` is smooth (its singularity at ``V0 = A s`` lies beyond the
  stroke) and is integrated against the normal density by 48-point Gauss-Legendre over the part
  of ``[0, stroke]`` within 12 standard deviations of the mean; the stops beyond ``0`` and
  ``stroke`` are linear in ``s`` and integrated in closed form, so neither the singularity nor a
  stop's kink meets a quadrature point (:func:`spring_expectations`).
* The unilateral tyre caps the tyre force at the static load, ``min(F_t, W)``: its expectation,
  second moment and gain ``P(F_t < W)`` are closed forms (:func:`capped_expectations`).

Compiled (``cache=True``, ``fastmath`` off) so that the closure kernels read them per stage.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .oleo import strut_force

__all__ = [
    "normal_cdf",
    "spring_expectations",
    "damper_expectations",
    "strut_expectations",
    "capped_expectations",
    "linearised_coefficients",
]

_SQRT2 = math.sqrt(2.0)
_INV_SQRT2PI = 1.0 / math.sqrt(2.0 * math.pi)
_GL_X, _GL_W = np.polynomial.legendre.leggauss(48)
_REACH = 12.0  # standard deviations: the normal density beyond is below 1e-31 of its peak


@njit(cache=True, nogil=True)
def normal_cdf(x):
    return 0.5 * math.erfc(-x / _SQRT2)


@njit(cache=True, nogil=True)
def _pdf(x):
    return _INV_SQRT2PI * math.exp(-0.5 * x * x)


@njit(cache=True, nogil=True)
def spring_expectations(mu, sd, area, volume, p0, n, p_atm, stroke, k_stop, gl_x, gl_w):
    """``(E[G], E[G'])`` of the strut's spring force ``G(s)`` (gas and stops, no damping) for
    ``s ~ N(mu, sd)``; ``sd = 0`` gives ``G(mu)``, ``G'(mu)``."""
    if not sd > 0.0:
        f, k, _, _ = strut_force(mu, 0.0, area, volume, p0, n, p_atm, 0.0, 0.0, 0.0, stroke, k_stop)
        return f, k
    # below full extension: G = preload + k_stop s
    a = -mu / sd
    Pa, pa = normal_cdf(a), _pdf(a)
    preload = area * (p0 - p_atm)
    e_f = preload * Pa + k_stop * (mu * Pa - sd * pa)
    e_k = k_stop * Pa
    # beyond the stroke: G = G(stroke) + k_stop (s - stroke)
    b = (stroke - mu) / sd
    Qb, pb = normal_cdf(-b), _pdf(b)
    g_end = area * (p0 * (volume / (volume - area * stroke)) ** n - p_atm)
    e_f += g_end * Qb + k_stop * ((mu - stroke) * Qb + sd * pb)
    e_k += k_stop * Qb
    # the gas spring on the stroke, where the density reaches
    lo, hi = max(0.0, mu - _REACH * sd), min(stroke, mu + _REACH * sd)
    if hi > lo:
        half, mid = 0.5 * (hi - lo), 0.5 * (hi + lo)
        for j in range(gl_x.size):
            s = mid + half * gl_x[j]
            w = gl_w[j] * half * _pdf((s - mu) / sd) / sd
            ratio = volume / (volume - area * s)
            p = p0 * ratio**n
            e_f += w * area * (p - p_atm)
            e_k += w * n * area * area * p / (volume - area * s)
    return e_f, e_k


@njit(cache=True, nogil=True)
def damper_expectations(mu, sd, c_comp, c_ext, c_lin):
    """``(E[D], E[D'])`` of ``D(v) = c(v) v|v| + c_l v`` for ``v ~ N(mu, sd)`` (``c`` is
    ``c_comp`` for ``v >= 0``, ``c_ext`` below)."""
    if not sd > 0.0:
        c = c_comp if mu >= 0.0 else c_ext
        return c * mu * abs(mu) + c_lin * mu, 2.0 * c * abs(mu) + c_lin
    al = mu / sd
    P, Q, ph = normal_cdf(al), normal_cdf(-al), _pdf(al)
    m2 = mu * mu + sd * sd
    pos2, neg2 = m2 * P + mu * sd * ph, m2 * Q - mu * sd * ph  # E[v^2; v > 0], E[v^2; v < 0]
    pos1, neg1 = mu * P + sd * ph, -mu * Q + sd * ph  # E[v; v > 0], E[-v; v < 0]
    return c_comp * pos2 - c_ext * neg2 + c_lin * mu, 2.0 * (c_comp * pos1 + c_ext * neg1) + c_lin


@njit(cache=True, nogil=True)
def strut_expectations(mu_s, sd_s, mu_v, sd_v, law, gl_x, gl_w):
    """``(E[F], E[dF/ds], E[dF/ds'])`` of the strut of :func:`mcsim.model.oleo.strut_force` with
    parameters ``law`` (its 10 scalars) over independent marginals (module docstring)."""
    area, volume, p0, n, p_atm, c_comp, c_ext, c_lin, stroke, k_stop = (
        law[0],
        law[1],
        law[2],
        law[3],
        law[4],
        law[5],
        law[6],
        law[7],
        law[8],
        law[9],
    )
    f, k = spring_expectations(mu_s, sd_s, area, volume, p0, n, p_atm, stroke, k_stop, gl_x, gl_w)
    d, c = damper_expectations(mu_v, sd_v, c_comp, c_ext, c_lin)
    return f + d, k, c


@njit(cache=True, nogil=True)
def capped_expectations(mu, sd, cap):
    """``(E[min(F, cap)], E[min(F, cap)^2], P(F < cap))`` for ``F ~ N(mu, sd)``."""
    if not sd > 0.0:
        m = min(mu, cap)
        return m, m * m, 1.0 if mu < cap else 0.0
    a = (cap - mu) / sd
    P, ph = normal_cdf(a), _pdf(a)
    Q = normal_cdf(-a)
    excess = (mu - cap) * Q + sd * ph  # E[(F - cap)+]
    below2 = mu * mu * P - 2.0 * mu * sd * ph + sd * sd * (P - a * ph)  # E[F^2; F < cap]
    return mu - excess, below2 + cap * cap * Q, P


@njit(cache=True, nogil=True)
def linearised_coefficients(mu, sd, oleo, unilateral, law, K_twin, c_twin, cap, gl_x, gl_w):
    """The statistically linearised coefficients at ``m`` points from the means and deviations
    ``(3, m)`` of ``s``, ``s'`` and ``F_t``: the tyre gain ``P(F_t < cap)`` (1 for bilateral
    contact) and the strut's ``E[dF/ds] - K_twin``, ``E[dF/ds'] - c_twin`` (0 for the linear gear)."""
    m = mu.shape[1]
    gain, dk, dc = np.ones(m), np.zeros(m), np.zeros(m)
    for j in range(m):
        if unilateral:
            gain[j] = capped_expectations(mu[2, j], sd[2, j], cap)[2]
        if oleo:
            _, k, c = strut_expectations(mu[0, j], sd[0, j], mu[1, j], sd[1, j], law, gl_x, gl_w)
            dk[j], dc[j] = k - K_twin, c - c_twin
    return gain, dk, dc


def gauss_legendre() -> tuple[np.ndarray, np.ndarray]:
    """The nodes and weights :func:`spring_expectations` takes."""
    return _GL_X, _GL_W
