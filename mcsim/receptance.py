"""Stationary frequency-domain response at the tyre: what the quasi-static residual leaves out.

At a constant speed ``V``, away from the runway's ends, the tyre sees three receptances in
series with its own impedance ``kappa = K_us + i omega C_us``: the vehicle's at the gear
(``z2`` of the tyre-free vehicle block), the retained runway modes' (their stationary part,
:func:`mcsim.residual.retained_receptance`) and the truncated modes'. The model's residual
flexibility holds the truncated modes as their quasi-static compliance ``R(V)``; their exact
receptance under the moving harmonic tyre force is the infinite beam's
(:func:`mcsim.residual.moving_harmonic_receptance`) less the retained modes'. With the road's
PSD in time ``Phi(omega / V) / V`` (two-sided)::

    F_t / h = -kappa / (1 + kappa (G_v + H_ret + H_res)),   w_c / h = (H_ret + H_res) F_t / h,

and the variances are ``2 int_0^inf |.|^2 Phi(omega / V) / V d omega``.
:func:`quasi_static_residual_error` compares them with ``H_res`` quasi-static and exact: an a
priori estimate of what the residual's quasi-static form misses on a case (``mcsim modes``
prints it; runs and pem warn when it exceeds 1 %). ``tests/test_residual.py`` checks it
against pem with ``R`` (the time-invariant n_p = 0 case) and against runs with 3000 modes.
"""

from __future__ import annotations

import numpy as np

from .psd import psd_model
from .residual import moving_harmonic_receptance, retained_receptance

__all__ = ["gear_receptance", "stationary_variances", "quasi_static_residual_error", "residual_note", "WARN_ABOVE"]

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


def _frequency_grid(model, V: float) -> np.ndarray:
    """Geometric from the body modes' decade to past the road band and the foundation's
    frequency: the resonances of the runway (damping ratio a few percent) and of the vehicle
    are resolved by 6000 points (the variances move by 1e-7 from 5000 to 40 000)."""
    sp = model.case.runway
    road_top = V * psd_model(model.case.profile.psd).band(1.0 - 1e-9)
    foundation = np.sqrt(sp.foundation_stiffness / sp.mass_per_length)
    return np.geomspace(1e-3, max(road_top, 8.0 * foundation), 6000)


def stationary_variances(model, V: float, residual, omega=None) -> tuple[float, float]:
    """``(var tyre force, var contact deflection)`` at constant speed ``V`` > 0 with the
    truncated modes' receptance ``residual(omega)`` (a callable; m/N), in N^2 and m^2."""
    omega = _frequency_grid(model, V) if omega is None else np.asarray(omega, dtype=float)
    sp = model.case.runway
    V_runway = 0.0 if model.frozen else V  # frozen: the load stays at x_ref on the runway
    ac = model.case.aircraft
    kappa = ac.tyre_stiffness + 1j * omega * ac.tyre_damping
    runway = retained_receptance(sp, model.n_runway, V_runway, omega) + residual(omega)
    F = -kappa / (1.0 + kappa * (gear_receptance(model, omega) + runway))
    road = psd_model(model.case.profile.psd)(omega / V) / V
    weights = np.gradient(omega)  # trapezoid-like weights on the uneven grid
    return (
        float(2.0 * np.sum(weights * np.abs(F) ** 2 * road)),
        float(2.0 * np.sum(weights * np.abs(runway * F) ** 2 * road)),
    )


def quasi_static_residual_error(model, speeds=None) -> dict:
    """Relative variance errors of the quasi-static residual against the truncated modes' exact
    moving receptance, for ``tyre.force`` and ``runway.contact.disp``.

    Evaluated at each speed of ``speeds`` (m/s; default the case's speed, or eight speeds over
    an accelerating run's range, standstill excluded) in the stationary frequency domain
    (module docstring). Returns ``{"speeds": [...], "tyre.force": [...],
    "runway.contact.disp": [...], "worst": {channel: (error, speed)}}``; an error of ``-0.47``
    means the model's variance is 47 % low.
    """
    case = model.case
    sp = case.runway
    if speeds is None:
        if case.motion.acceleration == 0.0:
            speeds = [case.forward_speed(0.0)]
        else:
            ends = sorted([case.forward_speed(0.0), case.forward_speed(case.duration)])
            speeds = [v for v in np.linspace(ends[0], ends[1], 8) if v > 1e-3 * max(abs(ends[1]), 1.0)]
    out: dict = {"speeds": [float(v) for v in speeds], "tyre.force": [], "runway.contact.disp": []}
    for V in speeds:
        V_runway = 0.0 if model.frozen else float(V)
        omega = _frequency_grid(model, float(V))

        def exact(w, V_runway=V_runway):
            return moving_harmonic_receptance(sp, V_runway, w) - retained_receptance(sp, model.n_runway, V_runway, w)

        quasi_value = complex(exact(np.zeros(1))[0]).real  # the stationary R(V) of the truncated modes
        ex = stationary_variances(model, float(V), exact, omega)
        qs = stationary_variances(model, float(V), lambda w, r=quasi_value: np.full(w.size, r), omega)
        out["tyre.force"].append(qs[0] / ex[0] - 1.0)
        out["runway.contact.disp"].append(qs[1] / ex[1] - 1.0)
    out["worst"] = {}
    for ch in ("tyre.force", "runway.contact.disp"):
        i = int(np.argmax(np.abs(out[ch])))
        out["worst"][ch] = (float(out[ch][i]), out["speeds"][i])
    return out


def residual_note(model) -> str | None:
    """The warning a run of ``model`` issues when its quasi-static residual misses more than
    :data:`WARN_ABOVE` of a variance by :func:`quasi_static_residual_error` (None: no residual
    flexibility, no roughness, standing still, or within it)."""
    if model.residual is None or psd_model(model.case.profile.psd).variance == 0.0:
        return None
    est = quasi_static_residual_error(model)
    if not est["speeds"]:
        return None
    (tyre, _), (contact, at) = est["worst"]["tyre.force"], est["worst"]["runway.contact.disp"]
    if max(abs(tyre), abs(contact)) <= WARN_ABOVE:
        return None
    return (
        f"runway.residual_flexibility is quasi-static: against the truncated modes' moving receptance the "
        f"variance of runway.contact.disp is {100 * contact:+.1f} % off at {at:.4g} m/s and tyre.force's "
        f"{100 * tyre:+.1f} % (the worst of the run's speeds; stationary estimate, see `mcsim modes`); "
        "more runway.n_modes shrink it"
    )
