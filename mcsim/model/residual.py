"""Residual flexibility of the runway: the compliance of the truncated modes at the contact.

The runway is a simply supported Euler-Bernoulli beam on a viscously damped Winkler foundation
(:mod:`mcsim.model.runway`). Its modes are sines, and for a constant upward force ``G`` moving at
speed ``V`` every mode settles into a harmonic steady state, so the deflection under the load is
``w = R_full(x, V) G`` with (conventions §3, ``d(k) = E I k^4 - m V^2 k^2 + i c_f V k + k_f``)::

    R_full(x, V) = (2 / L) sum_{j >= 1} sin(k_j x) Im[exp(i k_j x) / d(k_j)],   k_j = j pi / L.

Poisson summation turns the whole series into images of the infinite beam's moving-load
deflection ``w_inf(s; V) = (1 / 2 pi) int exp(i k s) / d(k) dk`` (s: load position minus point)::

    R_full(x, V) = sum_m [w_inf(2 m L) - w_inf(2 x + 2 m L)],

and ``w_inf`` is a sum of residues at the roots of the quartic ``d``: a closed form with the
finite-length end effects (the images) included. The model retains ``n_p`` modes, which respond
by themselves; the truncated ones act as the residual compliance
``R(x, V) = R_full(x, V) - R_retained(x, V)`` (the first ``n_p`` terms of the series), placed in
series between the tyre and the retained modes. It is the steady-state compliance of the moving
load at the current speed, so it carries the truncated modes' dynamic amplification; under frozen
coupling the runway sees a fixed load point and ``V = 0``.

The series spring and the tyre's damper form a first-order relation (derived in
``docs/model.md``): with ``delta'`` the gap the tyre and the residual share and ``alpha = 1 +
K_us R``, the tyre deflection ``delta_t`` obeys ``c_us R delta_t' = delta' - alpha delta_t``. Its
time constant ``tau = C_us R / alpha`` (about 2e-5 s for the paper's data) is far below any step
a Runge-Kutta method can take, and the tyre force follows its slow manifold; to first order in
``tau`` (:func:`reduced_tyre`)::

    F_t = K_eff (delta + R W) + C_eff (delta' + R' W),
    K_eff = K_us / alpha - C_us K_us R' / alpha^3,   C_eff = C_us / alpha^2,

The neglected term is ``tau C_us delta''`` / alpha``: in the frequency domain the reduced
impedance ``K_eff + i omega C_eff`` misses the exact series impedance ``(K_us + i omega C_us) /
(1 + R (K_us + i omega C_us))`` by the relative amount ``omega^2 tau C_us / (alpha K_us)``: 1e-7
at the body modes, 1e-4 at the wheel hop (145 rad/s), 4e-4 at 300 rad/s for the paper's data
(``tests/test_residual.py`` solves the whole model both ways). The static part ``R W``
of the residual deflection acts on the tyre like a depression of the road under the wheel.

``R(t)`` along the run is tabulated with its time derivative at the case's step ``dt`` and read
by cubic Hermite interpolation (:func:`residual_at`), the same numbers in the NumPy forms and in
the kernels.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..support.hermite import hermite_weights

__all__ = [
    "ResidualCompliance",
    "infinite_beam_compliance",
    "full_compliance",
    "retained_compliance",
    "residual_compliance",
    "residual_at",
    "residual_at_scalar",
    "reduced_tyre",
    "moving_harmonic_receptance",
    "retained_receptance",
]


def _quartic_roots(spec, V) -> np.ndarray:
    """Roots of ``d(k) = E I k^4 - m V^2 k^2 + i c_f V k + k_f`` for each speed, ``(..., 4)``;
    scaled by ``lambda_0 = (k_f / E I)^(1/4)`` so the companion matrix is well conditioned."""
    V = np.asarray(V, dtype=float)
    EI, m, kf = spec.bending_stiffness, spec.mass_per_length, spec.foundation_stiffness
    cf = 2.0 * spec.foundation_damping_ratio * np.sqrt(kf * m)
    lam0 = (kf / EI) ** 0.25
    # z^4 + a2 z^2 + a1 z + 1 = 0 with k = lam0 z
    a2 = -m * V**2 / (EI * lam0**2)
    a1 = 1j * cf * V / (EI * lam0**3)
    comp = np.zeros(V.shape + (4, 4), dtype=complex)
    comp[..., 0, 1] = -a2
    comp[..., 0, 2] = -a1
    comp[..., 0, 3] = -1.0
    comp[..., 1, 0] = comp[..., 2, 1] = comp[..., 3, 2] = 1.0
    return lam0 * np.linalg.eigvals(comp)


def _d_prime(spec, V, k):
    m = spec.mass_per_length
    cf = 2.0 * spec.foundation_damping_ratio * np.sqrt(spec.foundation_stiffness * m)
    return 4.0 * spec.bending_stiffness * k**3 - 2.0 * m * V**2 * k + 1j * cf * V


@njit(cache=True, nogil=True)
def _continue_roots(a2, a1, z0):
    """Roots of ``z^4 + a2 z^2 + a1 z + 1`` along sorted coefficient arrays, each from the
    previous speed's by Newton's method (the roots move smoothly with the speed and stay apart);
    ``z0`` holds the first speed's roots. Returns ``(roots (n, 4), converged)``."""
    n = a2.size
    out = np.empty((n, 4), dtype=np.complex128)
    out[0] = z0
    ok = True
    for i in range(1, n):
        for j in range(4):
            z = out[i - 1, j]
            done = False
            for _ in range(50):
                z2 = z * z
                f = (z2 + a2[i]) * z2 + a1[i] * z + 1.0
                df = (4.0 * z2 + 2.0 * a2[i]) * z + a1[i]
                step = f / df
                z = z - step
                if abs(step) <= 4e-16 * abs(z):
                    done = True
                    break
            ok = ok and done
            out[i, j] = z
    return out, ok


def _roots_of_speeds(spec, V):
    """Roots and ``d'`` at the roots for every speed of ``V``: once per distinct speed, by the
    companion matrix for few speeds and by Newton continuation from one to the next for many
    (a take-off has one speed per step), checked to stay four distinct roots."""
    V = np.asarray(V, dtype=float)
    speeds, inverse = np.unique(V, return_inverse=True)
    if speeds.size <= 64:
        roots = _quartic_roots(spec, speeds)
    else:
        EI, m, kf = spec.bending_stiffness, spec.mass_per_length, spec.foundation_stiffness
        cf = 2.0 * spec.foundation_damping_ratio * np.sqrt(kf * m)
        lam0 = (kf / EI) ** 0.25
        a2 = -m * speeds**2 / (EI * lam0**2) + 0j
        a1 = 1j * cf * speeds / (EI * lam0**3)
        z, ok = _continue_roots(a2, a1, _quartic_roots(spec, speeds[:1])[0] / lam0)
        gaps = np.abs(z[:, :, None] - z[:, None, :]) + np.eye(4)[None] * 1e300
        if not ok or gaps.min() < 1e-6:  # a root jumped onto another: solve each speed directly
            roots = _quartic_roots(spec, speeds)
        else:
            roots = lam0 * z
    dp = _d_prime(spec, speeds[:, None], roots)
    return roots[inverse].reshape(V.shape + (4,)), dp[inverse].reshape(V.shape + (4,))


def _residues(roots, dp, s, derivative: bool):
    """``w_inf(s)`` (or its slope) from the roots: ``s >= 0`` closes in the upper half plane,
    ``s < 0`` in the lower one."""
    sg = np.asarray(s, dtype=float)[..., None]
    upper = roots.imag > 0.0
    take = np.where(sg >= 0.0, upper, ~upper)
    sign = np.where(sg >= 0.0, 1.0, -1.0)
    term = np.where(take, sign * 1j * np.exp(1j * roots * np.where(take, sg, 0.0)) / dp, 0.0)
    if derivative:
        term = term * 1j * roots
    return np.sum(term, axis=-1).real


def infinite_beam_compliance(spec, V, s=0.0, derivative: bool = False):
    """The infinite beam's steady-state deflection per unit moving force ``w_inf(s; V)`` (m/N)
    at ``s`` = load position minus observation point, by residues; ``derivative`` gives
    ``d w_inf / d s`` (1/N). ``V`` and ``s`` broadcast. Beyond the critical speed
    ``sqrt(2 sqrt(k_f E I) / m)`` of an undamped beam the value stays finite with damping."""
    V, s = np.broadcast_arrays(np.asarray(V, dtype=float), np.asarray(s, dtype=float))
    roots, dp = _roots_of_speeds(spec, V)
    return _residues(roots, dp, s, derivative)


def full_compliance(spec, x, V, derivative: bool = False):
    """``R_full(x, V)`` of the finite simply supported beam by images of the infinite beam
    (m/N); ``derivative`` gives ``d R_full / d x``. Images fainter than 1e-18 of the direct
    term are left out (they decay like ``exp(-Im k |s|)``)."""
    x, V = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(V, dtype=float))
    L = spec.length
    roots, dp = _roots_of_speeds(spec, V)
    decay = np.min(np.abs(roots.imag)) if roots.size else 1.0
    n_img = int(min(1000, np.ceil(45.0 / max(2.0 * L * decay, 1e-300)) + 1))
    out = np.zeros(x.shape)
    for m in range(-n_img, n_img + 1):
        if not derivative:
            out += _residues(roots, dp, np.full(x.shape, 2.0 * m * L), False)
            out -= _residues(roots, dp, 2.0 * x + 2.0 * m * L, False)
        else:
            out -= 2.0 * _residues(roots, dp, 2.0 * x + 2.0 * m * L, True)
    return out


def retained_compliance(spec, n_modes: int, x, V, derivative: bool = False):
    """The first ``n_modes`` terms of the modal series: what the retained modes deflect under a
    constant force moving at ``V`` in their steady state (m/N); ``derivative``: d/dx."""
    x = np.asarray(x, dtype=float)
    V = np.asarray(V, dtype=float)
    x, V = np.broadcast_arrays(x, V)
    out = np.zeros(x.shape)
    if n_modes == 0:
        return out
    L, EI, m, kf = spec.length, spec.bending_stiffness, spec.mass_per_length, spec.foundation_stiffness
    cf = 2.0 * spec.foundation_damping_ratio * np.sqrt(kf * m)
    flat_x, flat_V = x.ravel(), V.ravel()
    res = np.zeros(flat_x.size)
    chunk = max(1, 2_000_000 // n_modes)
    k = np.arange(1, n_modes + 1) * np.pi / L
    for a in range(0, flat_x.size, chunk):
        xs, Vs = flat_x[a : a + chunk, None], flat_V[a : a + chunk, None]
        g = 1.0 / (EI * k**4 + kf - m * k**2 * Vs**2 + 1j * cf * Vs * k)
        e = np.exp(1j * k * xs) * g
        if derivative:
            terms = k * (np.cos(k * xs) * e.imag + np.sin(k * xs) * e.real)
        else:
            terms = np.sin(k * xs) * e.imag
        res[a : a + chunk] = (2.0 / L) * terms.sum(axis=1)
    return res.reshape(x.shape)


def residual_compliance(spec, n_modes: int, x, V, derivative: bool = False):
    """``R(x, V) = R_full - R_retained``: the truncated modes' compliance at the load (m/N);
    ``derivative``: d/dx."""
    return full_compliance(spec, x, V, derivative) - retained_compliance(spec, n_modes, x, V, derivative)


def moving_harmonic_receptance(spec, V, omega):
    """The infinite beam's deflection at a harmonic force ``exp(i omega t)`` moving at ``V``, at
    the force (m/N): ``(1 / 2 pi) int dk / D(k)`` with ``D(k) = E I k^4 + k_f - m (omega - V k)^2
    + i c_f (omega - V k)``, by residues at the quartic's two roots above the real axis (damping
    keeps every root off it). ``omega = 0`` is :func:`infinite_beam_compliance` at ``s = 0``.

    It is the exact frequency response of the runway under the moving tyre: the truncated modes'
    dynamic part that the quasi-static residual ``R`` leaves out is its difference from
    ``R`` (:func:`retained_receptance` removes the retained modes). ``V`` and ``omega`` broadcast.
    """
    V, w = np.broadcast_arrays(np.asarray(V, dtype=float), np.asarray(omega, dtype=float))
    EI, m, kf = spec.bending_stiffness, spec.mass_per_length, spec.foundation_stiffness
    cf = 2.0 * spec.foundation_damping_ratio * np.sqrt(kf * m)
    lam0 = (kf / EI) ** 0.25
    # D(lam0 z) / k_f = z^4 + a2 z^2 + a1 z + a0
    a2 = -m * V**2 / (EI * lam0**2) + 0j
    a1 = (2.0 * m * w * V - 1j * cf * V) * lam0 / kf
    a0 = 1.0 - m * w * w / kf + 1j * cf * w / kf
    comp = np.zeros(V.shape + (4, 4), dtype=complex)
    comp[..., 0, 1] = -a2
    comp[..., 0, 2] = -a1
    comp[..., 0, 3] = -a0
    comp[..., 1, 0] = comp[..., 2, 1] = comp[..., 3, 2] = 1.0
    k = lam0 * np.linalg.eigvals(comp)
    dD = 4.0 * EI * k**3 - 2.0 * m * V[..., None] ** 2 * k + (2.0 * m * w * V - 1j * cf * V)[..., None]
    return np.sum(np.where(k.imag > 0.0, 1j / dD, 0.0), axis=-1)


def retained_receptance(spec, n_modes: int, V, omega):
    """The stationary part of the first ``n_modes`` sine modes' response at a harmonic force
    moving at ``V`` (m/N): a mode forced through ``sin(k_j x(t))`` answers at ``omega -+ k_j V``
    and is read through the same shape, so at ``omega`` it gives
    ``(1 / 2L) [G_j(omega - k_j V) + G_j(omega + k_j V)]``, ``G_j(nu) = 1 / (E I k_j^4 + k_f -
    m nu^2 + i c_f nu)``; the rest beats at ``omega -+ 2 k_j V`` with the position. As
    ``n_modes`` grows it tends to :func:`moving_harmonic_receptance` (a Riemann sum of its
    integral with step ``pi / L``). ``V`` and ``omega`` broadcast."""
    V, w = np.broadcast_arrays(np.asarray(V, dtype=float), np.asarray(omega, dtype=float))
    out = np.zeros(V.shape, dtype=complex)
    if n_modes == 0:
        return out
    L, EI, m, kf = spec.length, spec.bending_stiffness, spec.mass_per_length, spec.foundation_stiffness
    cf = 2.0 * spec.foundation_damping_ratio * np.sqrt(kf * m)
    k = np.arange(1, n_modes + 1) * np.pi / L
    stiff = EI * k**4 + kf
    flat_V, flat_w = V.ravel(), w.ravel()
    res = np.zeros(flat_V.size, dtype=complex)
    chunk = max(1, 2_000_000 // n_modes)
    for a in range(0, flat_V.size, chunk):
        Vs, ws = flat_V[a : a + chunk, None], flat_w[a : a + chunk, None]
        for sign in (1.0, -1.0):
            nu = ws - sign * k * Vs
            res[a : a + chunk] += np.sum(1.0 / (stiff - m * nu * nu + 1j * cf * nu), axis=1)
    return (res / (2.0 * L)).reshape(V.shape)


class ResidualCompliance:
    """``R(t)`` and ``dR/dt`` along a case's run, tabulated at its step ``dt`` from t = 0 to the
    end (one step beyond), the one table every method reads (:func:`residual_at`).

    Moving coupling: ``R(x_c(t), V(t))``, ``dR/dt = V dR/dx + a dR/dV`` (dR/dV by a central
    difference of 1e-2 m/s: R varies on the scale of the critical speed, so its error is some
    1e-8 of the speed term). Frozen coupling: ``R(x_ref, 0)``, constant.
    """

    def __init__(self, case, n_modes: int, frozen: bool, x_ref: float):
        spec = case.runway
        self.dt = float(case.dt)
        n = int(np.ceil(case.duration / self.dt - 1e-9)) + 2
        t = np.arange(n) * self.dt
        if frozen:
            R0 = float(residual_compliance(spec, n_modes, x_ref, 0.0))
            self.R, self.Rdot = np.full(n, R0), np.zeros(n)
        else:
            x, V = case.contact_position(t), case.forward_speed(t)
            self.R = residual_compliance(spec, n_modes, x, V)
            self.Rdot = V * residual_compliance(spec, n_modes, x, V, derivative=True)
            a = case.motion.acceleration
            if a != 0.0:
                dV = 1e-2
                dR = residual_compliance(spec, n_modes, x, V + dV) - residual_compliance(spec, n_modes, x, V - dV)
                self.Rdot = self.Rdot + a * dR / (2.0 * dV)
        self.R = np.ascontiguousarray(self.R, dtype=float)
        self.Rdot = np.ascontiguousarray(self.Rdot, dtype=float)

    @property
    def times(self) -> np.ndarray:
        """The table's times ``m dt``."""
        return np.arange(self.R.size) * self.dt

    def minus(self, R, Rdot) -> ResidualCompliance:
        """A new table of this one less ``R``, ``Rdot`` on the same times (the compliance the
        residual pairs leave to the quasi-static remainder)."""
        out = object.__new__(ResidualCompliance)
        out.dt = self.dt
        out.R = np.ascontiguousarray(self.R - R)
        out.Rdot = np.ascontiguousarray(self.Rdot - Rdot)
        return out

    def at(self, t):
        """``(R, dR/dt)`` at the times ``t`` (any shape)."""
        t = np.asarray(t, dtype=float)
        R, Rd = residual_at(t.ravel(), self.dt, self.R, self.Rdot)
        return R.reshape(t.shape), Rd.reshape(t.shape)


@njit(cache=True, nogil=True)
def residual_at_scalar(t, dt, R, Rdot):
    """Cubic Hermite reading of the table at one time (the end cells continue beyond it)."""
    i, w00, w10, w01, w11, d00, d10, d01, d11 = hermite_weights(t / dt, R.size, dt)
    r = w00 * R[i] + w10 * Rdot[i] + w01 * R[i + 1] + w11 * Rdot[i + 1]
    rd = d00 * R[i] + d10 * Rdot[i] + d01 * R[i + 1] + d11 * Rdot[i + 1]
    return r, rd


@njit(cache=True, nogil=True)
def residual_at(t, dt, R, Rdot):
    """:func:`residual_at_scalar` at every time of the 1-d array ``t``."""
    r = np.empty(t.size)
    rd = np.empty(t.size)
    for m in range(t.size):
        r[m], rd[m] = residual_at_scalar(t[m], dt, R, Rdot)
    return r, rd


@njit(cache=True, nogil=True)
def reduced_tyre(kt, ct, R, Rdot):
    """``(K_eff, C_eff)`` of the tyre in series with the residual compliance ``R`` (its rate
    ``Rdot``): the slow manifold of the series relation to first order in its time constant."""
    alpha = 1.0 + kt * R
    return kt / alpha - ct * kt * Rdot / alpha**3, ct / (alpha * alpha)
