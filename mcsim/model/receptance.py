"""Stationary frequency-domain response at the tyre: what the quasi-static residual leaves out.

At a constant speed ``V``, away from the runway's ends, the tyre sees three receptances in
series with its own impedance ``kappa = K_us + i omega C_us``: the vehicle's at the gear
(``z2`` of the tyre-free vehicle block), the retained runway modes' (their stationary part,
:func:`mcsim.model.residual.retained_receptance`) and the truncated modes'. The model's residual
flexibility holds the truncated modes as their quasi-static compliance ``R(V)``; their exact
receptance under the moving harmonic tyre force is the infinite beam's
(:func:`mcsim.model.residual.moving_harmonic_receptance`) less the retained modes'. With the road's
PSD in time ``Phi(omega / V) / V`` (two-sided)::

    F_t / h = -kappa / (1 + kappa (G_v + H_ret + H_res)),   w_c / h = (H_ret + H_res) F_t / h,

and the variances are ``2 int_0^inf |.|^2 Phi(omega / V) / V d omega``.
:func:`quasi_static_residual_error` compares them with ``H_res`` quasi-static and exact: an a
priori estimate of what the residual's quasi-static form misses on a case (``mcsim modes``
prints it; runs and pem warn when it exceeds 1 %). ``tests/test_residual.py`` checks it
against pem with ``R`` (the time-invariant n_p = 0 case) and against runs with 3000 modes.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..case.psd import psd_model
from .residual import moving_harmonic_receptance, residual_at, retained_receptance

__all__ = [
    "gear_receptance",
    "stationary_variances",
    "quasi_static_residual_error",
    "residual_error",
    "residual_estimate",
    "residual_note",
    "fit_residual_pairs",
    "pair_numerators",
    "ResidualPairs",
    "WARN_ABOVE",
]

#: estimates above this relative variance error are reported by the run commands as a warning
WARN_ABOVE = 0.01


def gear_receptance(model, omega) -> np.ndarray:
    """The tyre-free vehicle's receptance at the gear ``z2`` (m/N) at the frequencies ``omega``
    (rad/s, > 0: the vehicle floats on the tyre, so it is singular at 0)."""
    omega = np.asarray(omega, dtype=float)
    nv = model.n_vehicle
    Z = -(omega[:, None, None] ** 2) * model.vehicle_mass + 1j * omega[:, None, None] * model.vehicle_damping + model.vehicle_stiffness
    rhs = np.zeros((omega.size, nv, 1), dtype=complex)
    rhs[:, model.Z2, 0] = 1.0
    return np.linalg.solve(Z, rhs)[:, model.Z2, 0]


def _frequency_grid(model, V: float, points: int = 6000) -> np.ndarray:
    """Geometric from the body modes' decade to past the road band and the foundation's
    frequency: the resonances of the runway (damping ratio a few percent) and of the vehicle
    are resolved by 6000 points (the variances move by 1e-7 from 5000 to 40 000)."""
    sp = model.case.runway
    road_top = V * psd_model(model.case.profile.psd).band(1.0 - 1e-9)
    foundation = np.sqrt(sp.foundation_stiffness / sp.mass_per_length)
    return np.geomspace(1e-3, max(road_top, 8.0 * foundation), points)


def truncated_receptance(model, V: float, omega) -> np.ndarray:
    """The truncated runway modes' exact receptance at the tyre moving at ``V`` (m/N): the
    infinite beam's less the retained modes' (stationary parts; the runway's ends left out).
    Under frozen coupling the load stands still on the runway: ``V = 0`` there."""
    sp = model.case.runway
    V_runway = 0.0 if model.frozen else float(V)
    return moving_harmonic_receptance(sp, V_runway, omega) - retained_receptance(sp, model.runway.n_modes, V_runway, omega)


def _tyre_response(model, V: float, omega, residual, gear=None):
    """The tyre force per unit road height and the runway's receptance at the tyre, with the
    truncated modes' receptance ``residual`` (an array on ``omega``) and the vehicle's ``gear``
    (computed when not given)."""
    sp = model.case.runway
    ac = model.case.aircraft
    kappa = ac.tyre_stiffness + 1j * omega * ac.tyre_damping
    runway = retained_receptance(sp, model.runway.n_modes, 0.0 if model.frozen else V, omega) + residual
    gear = gear_receptance(model, omega) if gear is None else gear
    return -kappa / (1.0 + kappa * (gear + runway)), runway


def _road(model, V: float, omega) -> np.ndarray:
    """The road height's two-sided PSD in time at the contact: ``Phi(omega / V) / V``."""
    return psd_model(model.case.profile.psd)(omega / V) / V


def stationary_variances(model, V: float, residual, omega=None) -> tuple[float, float]:
    """``(var tyre force, var contact deflection)`` at constant speed ``V`` > 0 with the
    truncated modes' receptance ``residual(omega)`` (a callable; m/N), in N^2 and m^2."""
    omega = _frequency_grid(model, V) if omega is None else np.asarray(omega, dtype=float)
    return _variances(model, V, omega, residual(omega), gear_receptance(model, omega))


def _variances(model, V: float, omega, residual, gear) -> tuple[float, float]:
    F, runway = _tyre_response(model, V, omega, residual, gear)
    weights = 2.0 * np.gradient(omega) * _road(model, V, omega)  # trapezoid-like on the uneven grid
    return float(np.sum(weights * np.abs(F) ** 2)), float(np.sum(weights * np.abs(runway * F) ** 2))


def _variance_errors(model, V: float, approximate) -> tuple[float, float]:
    """Relative variance errors ``(tyre force, contact deflection)`` of the truncated modes'
    receptance ``approximate`` (a callable) against their exact one, at speed ``V`` (the
    vehicle's receptance computed once for both)."""
    omega = _frequency_grid(model, V)
    gear = gear_receptance(model, omega)
    exact = _variances(model, V, omega, truncated_receptance(model, V, omega), gear)
    approx = _variances(model, V, omega, approximate(omega), gear)
    return approx[0] / exact[0] - 1.0, approx[1] / exact[1] - 1.0


def _run_speeds(case) -> list[float]:
    """The case's speed, or eight speeds over an accelerating run's range (standstill left out:
    the road input vanishes there)."""
    if case.motion.acceleration == 0.0:
        return [float(case.forward_speed(0.0))]
    ends = sorted([case.forward_speed(0.0), case.forward_speed(case.duration)])
    return [float(v) for v in np.linspace(ends[0], ends[1], 8) if v > 1e-3 * max(abs(ends[1]), 1.0)]


def _report(speeds, errors) -> dict:
    out: dict = {"speeds": [float(v) for v in speeds]}
    out["tyre.force"] = [e[0] for e in errors]
    out["runway.contact.disp"] = [e[1] for e in errors]
    out["worst"] = {}
    for ch in ("tyre.force", "runway.contact.disp"):
        if out[ch]:
            i = int(np.argmax(np.abs(out[ch])))
            out["worst"][ch] = (float(out[ch][i]), out["speeds"][i])
    return out


def quasi_static_residual_error(model, speeds=None) -> dict:
    """Relative variance errors of the quasi-static residual against the truncated modes' exact
    moving receptance, for ``tyre.force`` and ``runway.contact.disp``.

    Evaluated at each speed of ``speeds`` (m/s; default the case's speed, or eight speeds over
    an accelerating run's range, standstill excluded) in the stationary frequency domain
    (module docstring). Returns ``{"speeds": [...], "tyre.force": [...],
    "runway.contact.disp": [...], "worst": {channel: (error, speed)}}``; an error of ``-0.47``
    means the model's variance is 47 % low.
    """
    return _errors(model, speeds, lambda V, r: lambda w: np.full(np.shape(w), r))


def _errors(model, speeds, approximation) -> dict:
    """:func:`_report` of the receptance ``approximation(V, R(V))`` (a callable of omega) at
    each speed (default :func:`_run_speeds`)."""
    speeds = _run_speeds(model.case) if speeds is None else [float(v) for v in speeds]
    errors = []
    for V in speeds:
        static = float(truncated_receptance(model, V, 0.0).real)  # R(V) of the truncated modes
        errors.append(_variance_errors(model, V, approximation(V, static)))
    return _report(speeds, errors)


def residual_error(model, speeds=None) -> dict:
    """:func:`quasi_static_residual_error`, or with residual pairs the same comparison for the
    pairs' realisation (:meth:`ResidualPairs.receptance`) against the exact receptance."""
    if model.residual_pairs is None:
        return quasi_static_residual_error(model, speeds)
    return _errors(model, speeds, lambda V, r: lambda w: model.residual_pairs.receptance(w, V, r))


def residual_estimate(model) -> dict | None:
    """:func:`residual_error` at the run's speeds, or None where there is nothing to estimate
    (no residual flexibility, no roughness)."""
    if model.residual is None or psd_model(model.case.profile.psd).variance == 0.0:
        return None
    return residual_error(model)


def residual_note(model) -> str | None:
    """The warning a run of ``model`` issues when its residual flexibility misses more than
    :data:`WARN_ABOVE` of a variance by :func:`residual_error` (None: no residual flexibility,
    no roughness, standing still, or within it)."""
    if model.residual is None:
        return None
    c = model.case
    key = repr((c.aircraft, c.wings, c.runway, c.motion, c.duration, c.profile.psd, model.frozen))
    if key not in _NOTES:  # a plan and pem's own plans ask for the same case
        if len(_NOTES) >= 32:
            _NOTES.pop(next(iter(_NOTES)))
        _NOTES[key] = _note(model)
    return _NOTES[key]


_NOTES: dict = {}


def _note(model) -> str | None:
    est = residual_estimate(model)
    if est is None or not est["speeds"]:
        return None
    (tyre, _), (contact, at) = est["worst"]["tyre.force"], est["worst"]["runway.contact.disp"]
    if max(abs(tyre), abs(contact)) <= WARN_ABOVE:
        return None
    if model.residual_pairs is None:
        what, remedy = "runway.residual_flexibility is quasi-static", "runway.residual_pairs (docs/model.md) or more runway.n_modes"
    else:
        what, remedy = f"runway.residual_pairs = {model.n_pairs}", "more pairs"
    return (
        f"{what}: against the truncated modes' moving receptance the variance of runway.contact.disp is "
        f"{100 * contact:+.1f} % off at {at:.4g} m/s and tyre.force's {100 * tyre:+.1f} % (the worst of "
        f"the run's speeds; stationary estimate, see `mcsim modes`); {remedy} shrink it"
    )


def _pair_basis(omega, poles, general: bool, proper: bool) -> np.ndarray:
    """Columns of the rational basis for pole pairs ``(omega_0, zeta)``: ``1 / d - 1 / omega_0^2``
    (the static part goes to the remainder) and, for general numerators, ``s / d`` (``proper``:
    the last pair's less each other's, so the ``b1`` sum to zero), ``d = s^2 + 2 zeta omega_0 s
    + omega_0^2``, ``s = i omega``."""
    s = 1j * np.asarray(omega, dtype=float)[:, None]
    w0, z = poles[:, 0][None, :], poles[:, 1][None, :]
    d = s * s + 2.0 * z * w0 * s + w0 * w0
    cols = [1.0 / d - 1.0 / (w0 * w0)]
    if general:
        rate = s / d
        cols.append(rate[:, :-1] - rate[:, -1:] if proper else rate)
    return np.concatenate(cols, axis=1)


def _numerators(coef, n_pairs: int, general: bool, proper: bool) -> np.ndarray:
    """``(b0, b1)`` per pair, shape ``(n_pairs, 2)``, from the basis coefficients."""
    out = np.zeros((n_pairs, 2))
    out[:, 0] = coef[:n_pairs]
    if general:
        b1 = coef[n_pairs:]
        out[:, 1] = np.append(b1, -np.sum(b1)) if proper else b1
    return out


def _fit_data(model, V: float, fit_points: int):
    """One speed's fit target: frequencies, the truncated receptance's dynamic part relative to
    its static value ``R(V)``, the weights and ``R(V)``."""
    omega = _frequency_grid(model, V, points=fit_points)
    exact = truncated_receptance(model, V, omega)
    static = float(truncated_receptance(model, V, 0.0).real)
    F, _ = _tyre_response(model, V, omega, exact)
    # per log-frequency, by the tyre force's response to a unit road height: a property of the
    # aircraft, the runway and the speed, not of the roughness (a flat variant fits the same)
    weight = np.abs(F) * np.sqrt(np.gradient(omega) / omega)
    return omega, (exact - static) / abs(static), weight / weight.max() + 1e-3, static


def _nnls(A, y):
    from scipy.optimize import nnls  # imported by the fit only (every command would pay 0.1 s)

    return nnls(A, y)


def _project(data, poles, general: bool, proper: bool, positive: bool):
    """The numerators' weighted least-squares coefficients per speed and the weighted misfit."""
    coefs, misfit = [], []
    for omega, target, weight, _ in data:
        B = _pair_basis(omega, poles, general, proper)
        A, y = B * weight[:, None], target * weight
        Ar, yr = np.concatenate([A.real, A.imag]), np.concatenate([y.real, y.imag])
        c = _nnls(Ar, yr)[0] if positive else np.linalg.lstsq(Ar, yr, rcond=None)[0]
        r = (B @ c - target) * weight
        coefs.append(c)
        misfit += [r.real, r.imag]
    return coefs, np.concatenate(misfit)


def _basis_derivatives(omega, poles, general: bool):
    """Per pole pair the derivatives of its basis columns by its two parameters (``log omega_0``
    and ``logit zeta``, as the fit holds them): ``(d col0, d rate)``, each ``(n_omega, n_pairs, 2)``."""
    s = 1j * np.asarray(omega, dtype=float)[:, None]
    w0, z = poles[:, 0][None, :], poles[:, 1][None, :]
    d = s * s + 2.0 * z * w0 * s + w0 * w0
    dd = np.stack([(2.0 * z * s + 2.0 * w0) * w0, (2.0 * w0 * s) * z * (1.0 - z)], axis=-1)  # by the two parameters
    inv2 = (1.0 / (d * d))[..., None]
    dcol0 = -dd * inv2
    dcol0[..., 0] += 2.0 / (w0 * w0)  # d(-1/omega_0^2) by log omega_0
    drate = -s[..., None] * dd * inv2 if general else None
    return dcol0, drate


class _Projection:
    """The variable projection of the pole fit at one parameter vector at a time: the misfit of
    :func:`_project` and its exact (Golub-Pereyra) Jacobian ``P dA c - (A+)^T dA^T r`` by the pole
    parameters (``P`` the projector off ``A``'s columns), sharing one factorisation per speed
    (the solver asks for both at each point)."""

    def __init__(self, data, unpack, general: bool, proper: bool):
        self.data, self.unpack, self.general, self.proper = data, unpack, general, proper
        self._q = None

    def _at(self, q):
        if self._q is not None and np.array_equal(q, self._q):
            return
        poles = self.unpack(q)
        self.poles, self.parts = poles, []
        for omega, target, weight, _ in self.data:
            A = _pair_basis(omega, poles, self.general, self.proper) * weight[:, None]
            Ar = np.concatenate([A.real, A.imag])
            y = target * weight
            yr = np.concatenate([y.real, y.imag])
            Q, Rm = np.linalg.qr(Ar)
            c = np.linalg.lstsq(Rm, Q.T @ yr, rcond=None)[0]  # lstsq: coinciding poles leave R singular
            self.parts.append((Q, Rm, c, Ar @ c - yr))
        self._q = np.array(q, copy=True)

    def misfit(self, q) -> np.ndarray:
        self._at(q)
        return np.concatenate([r for *_, r in self.parts])

    def jacobian(self, q) -> np.ndarray:
        self._at(q)
        n_pairs = self.poles.shape[0]
        blocks = []
        for (omega, _, weight, _), (Q, Rm, c, r) in zip(self.data, self.parts):
            dcol0, drate = _basis_derivatives(omega, self.poles, self.general)
            m, n_cols = omega.size, Rm.shape[1]
            r_c = r[:m] + 1j * r[m:]  # the misfit as complex numbers, so that Re(conj(u) r) is u . r
            wcol0 = dcol0 * weight[:, None, None]
            # dA c per parameter, and dA^T r (nonzero only in the columns the parameter's pole enters)
            dv = wcol0 * c[:n_pairs][None, :, None]
            G = np.zeros((n_cols, n_pairs, 2))
            G[np.arange(n_pairs), np.arange(n_pairs), :] = np.real(np.einsum("mjk,m->jk", np.conj(wcol0), r_c))
            if self.general:
                c1 = c[n_pairs:]
                gamma = np.append(c1, -np.sum(c1)) if self.proper else c1  # each pair's rate coefficient
                wrate = drate * weight[:, None, None]
                dv = dv + wrate * gamma[None, :, None]
                rate_r = np.real(np.einsum("mjk,m->jk", np.conj(wrate), r_c))
                own = n_pairs - 1 if self.proper else n_pairs
                G[n_pairs + np.arange(own), np.arange(own), :] = rate_r[:own]
                if self.proper:  # the last pair's rate is taken from every proper column
                    G[n_pairs:, n_pairs - 1, :] = -rate_r[n_pairs - 1]
            dv = dv.reshape(m, 2 * n_pairs)  # parameters: (omega_j, zeta_j) interleaved
            V = np.concatenate([dv.real, dv.imag])
            G = G.reshape(n_cols, 2 * n_pairs)
            blocks.append(V - Q @ (Q.T @ V) - Q @ np.linalg.lstsq(Rm.T, G, rcond=None)[0])
        return np.concatenate(blocks)


def pair_numerators(model, poles, speeds, *, fit_points: int = 300) -> list[np.ndarray]:
    """The general, proper numerators ``(b0, b1)`` (``(n_pairs, 2)`` each) of fixed ``poles`` at
    each of ``speeds``: the linear part of :func:`fit_residual_pairs`."""
    data = [_fit_data(model, float(V), fit_points) for V in np.atleast_1d(speeds)]
    coefs, _ = _project(data, poles, True, True, False)
    return [abs(d[3]) * _numerators(c, poles.shape[0], True, True) for c, d in zip(coefs, data)]


def fit_residual_pairs(
    model, speeds, n_pairs: int, *, numerators: str = "general", proper: bool = True, fit_points: int = 300, evaluate: bool = True
) -> dict:
    """A rational realisation of the truncated modes' moving receptance: ``n_pairs`` pole pairs
    shared by the ``speeds`` (m/s), numerators per speed, and the quasi-static remainder that
    keeps the static compliance ``R(V)`` exact::

        H(omega) ~ D(V) + sum_i (b0_i(V) + b1_i(V) s) / (s^2 + 2 zeta_i omega_i s + omega_i^2).

    ``numerators``: "general" (``b0 + b1 s``), "constant" (``b1 = 0``: oscillators read at
    their own displacement, ``b0`` of either sign) or "positive" (``b1 = 0``, ``b0 >= 0`` by
    non-negative least squares: oscillators driven and read through one shape ``sqrt(b0)``, as
    runway modes are, which the model's symmetric rank-one contact can hold).
    ``proper`` imposes ``sum_i b1_i = 0`` so the deflection has no instantaneous response to the
    force (relative degree 2: no algebraic loop through the tyre's damper). The poles are
    found by variable projection (weighted linear least squares for the numerators inside a
    nonlinear fit of the poles, the pairs added one at a time from five starting frequencies
    about the foundation's), on ``fit_points`` frequencies weighted per log-frequency by each
    speed's tyre-force response to a unit road height (not by the road's spectrum: the pairs
    belong to the aircraft, the runway and the speed, whatever the roughness). Returns
    ``{"poles": (n_pairs, 2) (omega_0, zeta), "numerators": [(n_pairs, 2) (b0, b1) per speed],
    "static": [R(V)]}`` and, with
    ``evaluate``, per speed the realisation's variance errors against the exact receptance (as
    :func:`quasi_static_residual_error`, on its finer grid).
    """
    if numerators not in ("general", "constant", "positive"):
        raise ValueError(f"numerators = {numerators!r}: accepted general, constant or positive")
    general, positive = numerators == "general", numerators == "positive"
    speeds = [float(v) for v in np.atleast_1d(speeds)]
    data = [_fit_data(model, V, fit_points) for V in speeds]

    def unpack(p):
        return np.stack([np.exp(p[0::2]), 1.0 / (1.0 + np.exp(-np.clip(p[1::2], -700.0, 700.0)))], axis=1)

    from scipy.optimize import least_squares  # imported by the fit only (every command would pay 0.1 s)

    sp = model.case.runway
    foundation = np.sqrt(sp.foundation_stiffness / sp.mass_per_length)
    p = np.zeros(0)
    for k in range(1, n_pairs + 1):
        tries = []
        for w in foundation * np.array([0.7, 1.0, 1.4, 2.0, 3.0]):
            start = np.r_[p, np.log(w), np.log(0.25)]
            if positive:  # the active set of the non-negative fit has no closed-form Jacobian
                fit = least_squares(
                    lambda q: _project(data, unpack(q), general, proper, positive)[1], start, method="trf", max_nfev=200 * k
                )
            else:
                projection = _Projection(data, unpack, general, proper)
                fit = least_squares(projection.misfit, start, jac=projection.jacobian, method="trf", max_nfev=200 * k)
            tries.append(fit)
        p = min(tries, key=lambda sol: sol.cost).x
    poles = unpack(p)
    coefs, _ = _project(data, poles, general, proper, positive)
    statics = [d[3] for d in data]
    result: dict = {"speeds": speeds}
    if evaluate:
        errors = []
        for V, c, static in zip(speeds, coefs, statics):

            def fitted(w, c=c, static=static):
                return static + abs(static) * (_pair_basis(w, poles, general, proper) @ c)

            errors.append(_variance_errors(model, V, fitted))
        result = _report(speeds, errors)
    result.update(
        poles=poles,
        numerators=[abs(st) * _numerators(c, n_pairs, general, proper) for c, st in zip(coefs, statics)],  # (b0, b1)
        static=statics,
    )
    return result


_PAIR_FITS: dict = {}


def _pair_fit(model, n_pairs: int):
    """The fitted poles and the numerators (a constant ``(n_pairs, 2)`` array or a cubic spline
    in the speed), with the fitted speed range; kept per aircraft, runway, motion and coupling
    (the fit reads nothing else: not the roughness, the step or the channels), so the variants
    the methods build (flat, frozen, finer step) share one."""
    from scipy.interpolate import CubicSpline  # here: scipy.interpolate costs every command 0.3 s to import

    case = model.case
    # the receptances are stationary (no contact point) and take no static load: x_ref and the
    # moving weight play no part, so pem's variants share the fit
    runway = dataclasses.replace(case.runway, x_ref=None, moving_weight=True, coupling="frozen" if model.frozen else "moving")
    key = repr((case.aircraft, case.wings, runway, case.motion, case.duration, n_pairs))
    if key in _PAIR_FITS:
        return _PAIR_FITS[key]
    t = np.linspace(0.0, case.duration, 257)
    V = np.abs(case.forward_speed(t))
    top = float(np.max(V))
    low = max(float(np.min(V)), 0.05 * top)  # the road input vanishes at standstill
    varying = case.motion.acceleration != 0.0 and not model.frozen and top > low * (1 + 1e-9)
    if not varying:
        fit = fit_residual_pairs(model, [top], n_pairs, evaluate=False)
        out = (fit["poles"], fit["numerators"][0], top, top)
    else:
        fit = fit_residual_pairs(model, np.linspace(low, top, 6), n_pairs, evaluate=False)
        grid = np.linspace(low, top, 24)
        spline = CubicSpline(grid, np.stack(pair_numerators(model, fit["poles"], grid)), axis=0)
        out = (fit["poles"], spline, low, top)
    if len(_PAIR_FITS) >= 32:
        _PAIR_FITS.pop(next(iter(_PAIR_FITS)))
    _PAIR_FITS[key] = out
    return out


class ResidualPairs:
    """The truncated modes' dynamics along a run as ``n_pairs`` pole pairs (the model's
    ``residual.k`` coordinates, docs/model.md): each ``y'' + 2 zeta omega y' + omega^2 y = F_t -
    W``, read at the contact as ``b0(t) y + b1(t) y'``.

    The poles are fitted once (:func:`fit_residual_pairs`): at the case's speed, or under moving
    coupling with a varying speed shared by six speeds over the run's range, whose numerators
    on 24 speeds are joined by cubic splines in the speed (frozen coupling: the runway's
    receptance does not move, one fit at the fastest speed, constant numerators). The
    numerators and their rates are tabulated at the case's ``dt`` like ``R`` and read by the
    same Hermite cubic; ``static(t) = sum b0 / omega^2`` is the part of ``R`` they take over.
    """

    def __init__(self, model, n_pairs: int):
        case = model.case
        self.n_pairs = int(n_pairs)
        self.dt = float(case.dt)
        n = int(np.ceil(case.duration / self.dt - 1e-9)) + 2
        V = np.abs(case.forward_speed(np.arange(n) * self.dt))
        self.poles, self._numerators, self.low, self.top = _pair_fit(model, self.n_pairs)
        self.omega = np.ascontiguousarray(self.poles[:, 0])
        self.zeta = np.ascontiguousarray(self.poles[:, 1])
        b, db_dV = self.numerators_at(V)
        inside = (V > self.low) & (V < self.top)  # beyond the fitted range the numerators stay put
        bdot = db_dV * np.where(inside, case.motion.acceleration, 0.0)[:, None, None]
        b, bdot = np.moveaxis(b, 0, -1), np.moveaxis(bdot, 0, -1)  # (pairs, 2, n)
        self.b0, self.b1 = np.ascontiguousarray(b[:, 0]), np.ascontiguousarray(b[:, 1])
        self.b0dot, self.b1dot = np.ascontiguousarray(bdot[:, 0]), np.ascontiguousarray(bdot[:, 1])

    def numerators_at(self, V):
        """``(b0, b1)`` per pair at the speeds ``V`` and their speed derivative: shapes
        ``np.shape(V) + (n_pairs, 2)``."""
        V = np.clip(np.abs(np.asarray(V, dtype=float)), self.low, self.top)
        if callable(self._numerators):
            return self._numerators(V), self._numerators(V, 1)
        b = np.broadcast_to(self._numerators, V.shape + self._numerators.shape)
        return np.array(b), np.zeros(b.shape)

    def receptance(self, omega, V, static: float) -> np.ndarray:
        """The realisation's receptance ``D + sum (b0 + b1 s) / d(s)`` at speed ``V`` (m/N) with
        the truncated modes' static compliance ``static`` there."""
        b = self.numerators_at(V)[0]
        s = 1j * np.asarray(omega, dtype=float)[..., None]
        w, z = self.omega, self.zeta
        D = static - np.sum(b[:, 0] / w**2)
        return D + np.sum((b[:, 0] + b[:, 1] * s) / (s * s + 2.0 * z * w * s + w * w), axis=-1)

    def at(self, t):
        """``(b0, b0', b1, b1')`` at the times ``t``, each ``(n_pairs,) + np.shape(t)``."""
        t = np.asarray(t, dtype=float)
        flat = t.ravel()
        out = np.empty((4, self.n_pairs, flat.size))
        for p in range(self.n_pairs):
            out[0, p], out[1, p] = residual_at(flat, self.dt, self.b0[p], self.b0dot[p])
            out[2, p], out[3, p] = residual_at(flat, self.dt, self.b1[p], self.b1dot[p])
        return tuple(o.reshape((self.n_pairs,) + t.shape) for o in out)

    def static(self, t):
        """``(sum b0 / omega^2, its rate)`` at ``t``: the pairs' share of ``R``."""
        b0, b0d, _, _ = self.at(t)
        w2 = (self.omega**2).reshape((-1,) + (1,) * np.ndim(t))
        return np.sum(b0 / w2, axis=0), np.sum(b0d / w2, axis=0)
