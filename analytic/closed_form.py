"""Closed-form mean and covariance at constant speed with frozen coupling (conventions §7).

Random input: the Gaussian roughness felt at speed V, ``R(tau) = sigma^2 exp(-tau^2 / (2 theta^2))``
with ``theta^2 = 2 k_r / V^2``, switched on at t = 0. Each output's transient frequency response
(paper eq. 21) is, with ``s = i omega``,

    Y(omega, t) = e^{s t} [P0 + P1 s + sum_i rho_i / (s - lambda_i)]
                  - sum_i e^{lambda_i t} [c_i e_i + rho_i / (s - lambda_i)],

and ``Cov(y_a(t1), y_b(t2)) = int S(omega) Y_a(omega, t1) Y_b(-omega, t2) d omega``. Expanding the
products, every term is one of ``R``, ``R'``, ``R''`` or the causal building block

    I(lambda, tau) = int S(omega) e^{i omega tau} / (i omega - lambda) d omega
                   = int_0^inf e^{lambda u} R(tau - u) du
                   = sigma^2 theta sqrt(pi/2) e^{-tau^2/(2 theta^2)} w(-i (tau + lambda theta^2) / (theta sqrt 2))

with the Faddeeva function ``w`` (``scipy.special.wofz``; conventions §7). ``method="published"``
replaces it by the paper's eq. (37) factor, ``sigma^2 theta sqrt(pi/2) e^{lambda |tau|} e^{lambda^2 theta^2 / 2}``
(``exp(k_r alpha^2 / V^2)``): the same at tau = 0 but for the factor ``erfc(alpha theta / sqrt 2)``
the paper drops.

The mean is the deterministic response to the mean profile (polynomial and sinusoid), the
constant loads and the initial state, in closed form through the functions
``phi_k(z) = sum_j z^j / (j + k)!``, evaluated by series for ``|z| < 1`` and by their stable
recurrence otherwise (the paper's eq. 31 cancels catastrophically when ``|alpha| t`` is small).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import Polynomial
from scipy.special import wofz

from mcsim.case.config import GaussianPSD
from mcsim.support.errors import MCSimError

from .modal import ModalSystem

__all__ = ["phi", "causal_block", "covariance", "variance", "mean", "CLOSED_FORMS"]

CLOSED_FORMS = ("exact", "published")


# ------------------------------------------------------------------------------------------
# mean


def phi(k: int, z) -> np.ndarray:
    """``phi_k(z) = sum_{j>=0} z^j / (j + k)!`` (``phi_0 = e^z``), complex, elementwise."""
    z = np.asarray(z, dtype=complex)
    out = np.empty_like(z)
    small = np.abs(z) < 1.0
    if np.any(small):
        zs = z[small]
        acc = np.zeros_like(zs)
        term = np.full_like(zs, 1.0 / math.factorial(k))
        for j in range(30):
            acc += term
            term = term * zs / (j + k + 1)
        out[small] = acc
    if np.any(~small):
        zl = z[~small]
        p = np.exp(zl)
        for m in range(1, k + 1):  # phi_m = (phi_{m-1} - 1/(m-1)!) / z: stable for |z| >= 1
            p = (p - 1.0 / math.factorial(m - 1)) / zl
        out[~small] = p
    return out


def _conv_power(lam, r, t):
    """``int_0^t e^{lam (t - s)} s^r ds = r! t^{r+1} phi_{r+1}(lam t)``, shape (modes, times)."""
    z = np.multiply.outer(lam, t)
    return math.factorial(r) * t ** (r + 1) * phi(r + 1, z)


def _conv_exp(lam, mu, t):
    """``int_0^t e^{lam (t - s)} e^{mu s} ds``, without cancellation or overflow."""
    z = np.multiply.outer(mu - lam, t)
    elt = np.exp(np.multiply.outer(lam, t))
    out = (np.exp(mu * t)[None, :] - elt) / (mu - lam)[:, None]
    near = np.abs(z) < 1.0  # there the difference cancels: e^{lam t} t phi_1((mu - lam) t)
    out[near] = (elt * t[None, :])[near] * phi(1, z[near])
    return out


def mean(ms: ModalSystem, case, t) -> np.ndarray:
    """Mean of each output channel at times ``t``: shape ``(n_ch, len(t))``."""
    t = np.asarray(t, dtype=float)
    V = ms.speed
    a0 = case.motion.a0
    pm = case.profile.mean
    # the felt input h(s) = h_m(a0 + V s) - h_m(a0): a polynomial in s plus a sinusoid
    coeffs = np.zeros(len(pm.polynomial) + 2)
    coeffs[1] += pm.slope
    coeffs[1 : len(pm.polynomial) + 1] += pm.polynomial
    poly = Polynomial(coeffs)(Polynomial([a0, V])) - Polynomial(coeffs)(a0)
    dpoly = poly.deriv()
    lam = ms.lam
    xi = np.exp(np.multiply.outer(lam, t)) * (ms.Vinv @ ms.x0)[:, None]
    xi += ms.phi0[:, None] * _conv_power(lam, 0, t)
    for r, c in enumerate(poly.coef):
        if c != 0.0:
            xi += (ms.g * c)[:, None] * _conv_power(lam, r, t)
    for r, c in enumerate(dpoly.coef):
        if c != 0.0:
            xi += (ms.e * c)[:, None] * _conv_power(lam, r, t)
    h = poly(t)
    hd = dpoly(t)
    if pm.amplitude != 0.0:
        k = 2.0 * math.pi / pm.wavelength
        th0, Om = k * a0, k * V
        A0 = pm.amplitude
        # A0 (sin(th0 + Om s) - sin th0), its rate A0 Om cos(th0 + Om s)
        for sign in (1.0, -1.0):
            # sin x = sum_sign sign e^{i sign x} / 2i, cos x = sum_sign e^{i sign x} / 2
            amp_h = A0 * sign * np.exp(sign * 1j * th0) / 2j
            amp_hd = A0 * Om * np.exp(sign * 1j * th0) / 2.0
            xi += (ms.g * amp_h + ms.e * amp_hd)[:, None] * _conv_exp(lam, sign * 1j * Om, t)
        xi -= (ms.g * A0 * math.sin(th0))[:, None] * _conv_power(lam, 0, t)
        h = h + A0 * (np.sin(th0 + Om * t) - math.sin(th0))
        hd = hd + A0 * Om * np.cos(th0 + Om * t)
    y = ms.C_modal @ xi
    out = y.real + np.outer(ms.D, h) + np.outer(ms.E, hd) + ms.y0[:, None]
    return out


# ------------------------------------------------------------------------------------------
# covariance


def _theta(psd: GaussianPSD, V: float) -> float:
    return math.sqrt(2.0 * psd.k_r) / V


def causal_block(lam, tau, sigma2, theta, method="exact"):
    """``I(lambda, tau)`` for modes ``lam`` (m,) and lags ``tau`` (T,): shape (m, T)."""
    lam = np.asarray(lam, dtype=complex)[:, None]
    tau = np.asarray(tau, dtype=float)[None, :]
    theta = np.asarray(theta, dtype=float)
    if theta.ndim:  # one theta per lag (the local-speed mapping)
        theta = theta[None, :]
    pref = sigma2 * theta * math.sqrt(math.pi / 2.0)
    if method == "published":
        with np.errstate(over="ignore", invalid="ignore"):
            return pref * np.exp(lam * np.abs(tau) + lam * lam * theta * theta / 2.0)
    gauss = np.exp(-tau * tau / (2.0 * theta * theta))
    zeta = -1j * (tau + lam * theta * theta) / (theta * math.sqrt(2.0))
    upper = zeta.imag >= 0.0
    out = np.empty(np.broadcast(lam, tau).shape, dtype=complex)
    zu = np.where(upper, zeta, 0.0)
    out = gauss * wofz(zu)
    # lower half plane: w(z) = 2 e^{-z^2} - w(-z); the first term is the whole-line integral
    zl = np.where(upper, 0.0, -zeta)
    with np.errstate(over="ignore", invalid="ignore"):
        lower = 2.0 * np.exp(lam * tau + lam * lam * theta * theta / 2.0) - gauss * wofz(zl)
    out = np.where(upper, out, lower)
    return pref * out


def _R(tau, sigma2, theta, order):
    g = sigma2 * np.exp(-tau * tau / (2.0 * theta * theta))
    if order == 0:
        return g
    if order == 1:
        return -tau / theta**2 * g
    return (tau * tau / theta**4 - 1.0 / theta**2) * g


def covariance(ms: ModalSystem, psd: GaussianPSD, a: int, b: int, t1, t2, method="exact", speed=None):
    """``Cov(y_a(t1), y_b(t2))`` for time arrays ``t1``, ``t2`` of equal length (pairs).

    With ``X(s) = x0 + x1 s + sum_i xr_i / (s - lam_i)`` and ``Y`` likewise, the pairing
    ``int S e^{i w tau} X(i w) Y(-i w) dw`` is
    ``R (x0 y0 - y1 sum xr - x1 sum yr) + R' (x1 y0 - x0 y1) - R'' x1 y1
    + sum_i xr_i I(lam_i, tau) (y0 - y1 lam_i - sum_k yr_k / (lam_i + lam_k))
    + sum_k yr_k I(lam_k, -tau) (x0 - x1 lam_k - sum_i xr_i / (lam_i + lam_k))``;
    the four products of the stationary and transient parts of ``Y_a`` and ``Y_b`` use it at the
    lags ``t1 - t2``, ``t1``, ``-t2`` and 0.

    ``speed`` (an array like ``t1``, for ``t1 = t2``) applies the paper's local-speed mapping
    (eq. 3): at each time the constant-speed formula with ``theta = sqrt(2 k_r) / V(t)``.
    """
    if method not in CLOSED_FORMS:
        raise MCSimError(f"method = {method!r}: accepted one of {', '.join(CLOSED_FORMS)}")
    if not isinstance(psd, GaussianPSD):
        raise MCSimError(f"the closed forms need the Gaussian PSD; profile.psd.kind = {psd.kind!r}")
    t1 = np.asarray(t1, dtype=float)
    t2 = np.asarray(t2, dtype=float)
    lam = ms.lam
    s2 = psd.variance
    if speed is None:
        th = _theta(psd, ms.speed)
    else:
        th = math.sqrt(2.0 * psd.k_r) / np.asarray(speed, dtype=float)
    ca, cb = ms.C_modal[a], ms.C_modal[b]
    ra = ca * (ms.g + ms.e * lam)  # residues of the stationary response at lam_i
    rb = cb * (ms.g + ms.e * lam)
    x0, x1 = ms.D[a] + ca @ ms.e, ms.E[a]
    y0, y1 = ms.D[b] + cb @ ms.e, ms.E[b]
    ta, tb = ca * ms.e, cb * ms.e  # constant parts of the transient terms
    inv = 1.0 / (lam[:, None] + lam[None, :])
    Sa = inv.T @ ra  # sum_i ra_i / (lam_i + lam_k), indexed by k
    Sb = inv @ rb  # sum_k rb_k / (lam_i + lam_k), indexed by i

    def block(tau):
        return causal_block(lam, tau, s2, th, method)

    def R(tau, k):
        return _R(tau, s2, th, k)

    # stationary x stationary, tau = t1 - t2
    tau = t1 - t2
    out = (
        R(tau, 0) * (x0 * y0 - y1 * ra.sum() - x1 * rb.sum())
        + R(tau, 1) * (x1 * y0 - x0 * y1)
        - R(tau, 2) * x1 * y1
        + ((ra * (y0 - y1 * lam - Sb))[:, None] * block(tau)).sum(axis=0)
        + ((rb * (x0 - x1 * lam - Sa))[:, None] * block(-tau)).sum(axis=0)
    )
    eA = np.exp(np.multiply.outer(lam, t1))  # (m, T)
    eB = np.exp(np.multiply.outer(lam, t2))
    # stationary a x transient b (mode k), tau = t1: Y-part (tb_k, 0, rb_k at k)
    Ia = ra[:, None] * block(t1)  # (m_i, T)
    term = (
        R(t1, 0)[None, :] * (x0 * tb - x1 * rb)[:, None]
        + R(t1, 1)[None, :] * (x1 * tb)[:, None]
        + tb[:, None] * Ia.sum(axis=0)[None, :]
        - rb[:, None] * (inv.T @ Ia)
        + (rb * (x0 - x1 * lam - Sa))[:, None] * block(-t1)
    )
    out = out - (eB * term).sum(axis=0)
    # transient a (mode i) x stationary b, tau = -t2: X-part (ta_i, 0, ra_i at i)
    Ib = rb[:, None] * block(t2)  # I(lam_k, -tau) = I(lam_k, t2)
    term = (
        R(-t2, 0)[None, :] * (ta * y0 - y1 * ra)[:, None]
        - R(-t2, 1)[None, :] * (ta * y1)[:, None]
        + (ra * (y0 - y1 * lam - Sb))[:, None] * block(-t2)
        + ta[:, None] * Ib.sum(axis=0)[None, :]
        - ra[:, None] * (inv @ Ib)
    )
    out = out - (eA * term).sum(axis=0)
    # transient x transient, tau = 0 (theta may vary with time under the local-speed mapping)
    if np.ndim(th):
        I0 = block(np.zeros(t1.size))  # (m, T)
        Q = (
            s2 * np.outer(ta, tb)[:, :, None]
            + (ra[:, None] * I0)[:, None, :] * (tb[None, :] - rb[None, :] * inv)[:, :, None]
            + (rb[:, None] * I0)[None, :, :] * (ta[:, None] - ra[:, None] * inv)[:, :, None]
        )
        return out + np.einsum("it,ikt,kt->t", eA, Q, eB)
    I0 = block(np.zeros(1))[:, 0]
    Q = (
        R(np.zeros(1), 0)[0] * np.outer(ta, tb)
        + (ra * I0)[:, None] * (tb[None, :] - rb[None, :] * inv)
        + (rb * I0)[None, :] * (ta[:, None] - ra[:, None] * inv)
    )
    return out + np.einsum("it,ik,kt->t", eA, Q, eB)


def variance(ms: ModalSystem, psd: GaussianPSD, t, method="exact", speed=None) -> np.ndarray:
    """Variance of every channel of ``ms`` at times ``t``: shape ``(n_ch, len(t))``.

    Raises :class:`~mcsim.support.errors.MCSimError` where the method has no finite, real value.
    """
    t = np.asarray(t, dtype=float)
    out = np.empty((len(ms.channels), t.size))
    for a in range(len(ms.channels)):
        with np.errstate(over="ignore", invalid="ignore"):
            v = covariance(ms, psd, a, a, t, t, method, speed=speed)
        scale = np.nanmax(np.abs(v.real)) if np.any(np.isfinite(v.real)) else np.inf
        if not np.all(np.isfinite(v)):
            bad = int(np.argmax(~np.isfinite(v)))
            raise MCSimError(
                f"method = {method!r} has no finite value for channel {ms.channels[a]} at t = {t[bad]:.6g} s "
                f"(the factor exp(k_r alpha^2 / V^2) overflows for the modes with the largest |alpha|); "
                f'use method = "exact"'
            )
        if np.max(np.abs(v.imag)) > 1e-6 * max(scale, 1e-300):
            raise MCSimError(
                f"method = {method!r}: the variance of {ms.channels[a]} is not real "
                f"(imaginary part {np.max(np.abs(v.imag)):.3g}); the closed form does not hold here"
            )
        out[a] = v.real
    return out
