"""Independent references for the Monte Carlo tests: nothing here calls the Numba kernels.

The engine's random input is a finite sum of sinusoids with Gaussian coefficients (the profile
sampler's spectral representation), so for the linear model the exact response variance is
``Var y(t) = sum_k amp_k^2 |z_k(t)|^2`` with ``z_k`` the complex response, from rest, to the road
input ``exp(i W_k x)`` felt along ``x_c(t)``; the mean is the deterministic response to the mean
profile, lift and moving load from the initial state.
"""

import dataclasses

import numpy as np
from scipy.integrate import solve_ivp

from mcsim import build_model, output_map


def deterministic(model, t_eval, rtol=1e-11, atol=1e-13):
    """Mean response by DOP853 on the NumPy structured model: (q, qd, qdd) at ``t_eval``."""
    n = model.n
    q0, qd0 = model.initial_state()

    def rhs(t, y):
        h, hd = model.mean_input(t)
        return np.concatenate([y[n:], model.acceleration(t, y[:n], y[n:], h, hd)])

    sol = solve_ivp(rhs, (0.0, t_eval[-1]), np.concatenate([q0, qd0]), method="DOP853", t_eval=t_eval, rtol=rtol, atol=atol)
    q, qd = sol.y[:n], sol.y[n:]
    qdd = np.stack([rhs(t, sol.y[:, i])[n:] for i, t in enumerate(t_eval)], axis=1)
    return q, qd, qdd


def _linear_part(model):
    """The same model without its deterministic loads (lift, moving gear load): input-linear."""
    case = model.case
    lin = dataclasses.replace(
        case,
        aero=dataclasses.replace(case.aero, lift=False),
        runway=dataclasses.replace(case.runway, moving_weight=False, x_ref=model.x_ref),
    )
    return build_model(lin)


def random_response(model, sampler, t_eval, channels, amp_floor=1e-7):
    """``Var`` (len(channels), len(t_eval)) and the complex responses of the sampled process.

    Frozen coupling at constant speed: modal closed form. Otherwise: DOP853 on complex states.
    """
    lin = _linear_part(model)
    spec = sampler._spec
    keep = spec.amplitude > amp_floor * spec.amplitude.max()
    W, amp = spec.W[keep], spec.amplitude[keep]
    n = lin.n
    case = lin.case
    const_speed = case.motion.acceleration == 0.0
    if lin.frozen and const_speed:
        mats = lin.matrices(0.0)
        V = case.motion.speed
        Minv = np.linalg.inv(mats.M)
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ mats.K, -Minv @ mats.C]])
        b, _ = lin.contact_vector(0.0)
        Bk = np.concatenate([np.zeros(n), Minv @ (b * lin.tyre_stiffness)])
        Bc = np.concatenate([np.zeros(n), Minv @ (b * lin.tyre_damping)])
        lam, Vm = np.linalg.eig(A)
        Vinv = np.linalg.inv(Vm)
        a0 = case.motion.a0
        Z = np.zeros((2 * n, len(W), len(t_eval)), dtype=complex)
        for k, w in enumerate(W):
            s = 1j * w * V
            forcing = Vinv @ ((Bk + s * Bc) * np.exp(1j * w * a0))  # modal input amplitudes
            for it, t in enumerate(t_eval):
                g = (np.exp(s * t) - np.exp(lam * t)) / (s - lam)  # int_0^t e^{lam (t-u)} e^{s u} du
                Z[:, k, it] = Vm @ (forcing * g)
        q, qd = Z[:n], Z[n:]
    else:
        K = len(W)

        def rhs(t, y):
            y = y.reshape(2 * n, K)
            x = case.contact_position(t)
            V = case.forward_speed(t)
            h = np.exp(1j * W * x)
            return np.concatenate([y[n:], lin.acceleration(t, y[:n], y[n:], h, 1j * W * V * h)]).ravel()

        sol = solve_ivp(
            rhs, (0.0, t_eval[-1]), np.zeros(2 * n * K, dtype=complex), method="DOP853", t_eval=t_eval, rtol=1e-9, atol=1e-16
        )
        Y = sol.y.reshape(2 * n, K, len(t_eval))
        q, qd = Y[:n], Y[n:]
    out = np.empty((len(channels), len(t_eval)))
    for it, t in enumerate(t_eval):
        x, V = case.contact_position(t), case.forward_speed(t)
        h = np.exp(1j * W * x)
        qdd = lin.acceleration(t, q[:, :, it], qd[:, :, it], h, 1j * W * V * h)
        omap = output_map(lin, t, channels)
        z = (
            omap.disp @ q[:, :, it]
            + omap.vel @ qd[:, :, it]
            + omap.acc @ qdd
            + np.outer(omap.road, h)
            + np.outer(omap.road_rate, 1j * W * V * h)
        )
        out[:, it] = np.sum(amp**2 * np.abs(z) ** 2, axis=1)
    return out
