"""The mean equation of the Gaussian closure (``method = "eqlin"``), marched by a Runge-Kutta
tableau on the dense state.

Given the standard deviations of the strut closure ``s``, its rate ``s'`` and the linear tyre
force ``F_t`` at every stage time (from the previous iteration's covariance), the mean obeys the
linear twin's equations with each nonlinear element replaced by its Gaussian expectation
(:mod:`mcsim.model.gaussian`)::

    q'' = -M^-1 K_0 q - M^-1 C_0 q' + a_loads(t) - M^-1 d E[min(F_t, W)] + M^-1 (e_z1 - e_z2) e_s,
    e_s = E[F(s, s')] - W_s - K_twin (s - s_g) - c_twin s'

(``E[min(F_t, W)] = F_t`` for bilateral contact, ``e_s = 0`` for the linear gear). The kernel
also returns the means ``s``, ``s'`` and ``F_t`` at every stage, where the linearised
coefficients of the covariance step are evaluated. Pure array function (``cache=True``,
``fastmath`` off).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..model.gaussian import capped_expectations, strut_expectations

__all__ = ["closure_mean"]


@njit(cache=True, nogil=True)
def _closure_derivative(y, m, i, MK0, MC0, kt, ct, mb, b, db, hm, hmd, load, strut, unilateral, sd, mu, dy):
    """The mean's derivative at stage ``i`` of step ``m``; writes the stage's means of ``s``,
    ``s'`` and ``F_t`` into ``mu[:, m, i]``."""
    n = MK0.shape[0]
    oleo, law, s_g, W_s, K_tw, c_tw, us, mup, W_g, gl_x, gl_w = strut
    bq, bqd, dbq = 0.0, 0.0, 0.0
    for k in range(n):
        bq += b[m, i, k] * y[k]
        bqd += b[m, i, k] * y[n + k]
        dbq += db[m, i, k] * y[k]
    Ft = kt[m, i] * (bq - hm[m, i]) + ct[m, i] * (bqd + dbq - hmd[m, i])
    mu[2, m, i] = Ft
    Feff = Ft
    if unilateral:
        Feff = capped_expectations(Ft, sd[2, m, i], W_g)[0]
    e = 0.0
    if oleo:
        s, v = s_g, 0.0
        for k in range(n):
            s += us[k] * y[k]
            v += us[k] * y[n + k]
        mu[0, m, i], mu[1, m, i] = s, v
        EF = strut_expectations(s, sd[0, m, i], v, sd[1, m, i], law, gl_x, gl_w)[0]
        e = EF - W_s - K_tw * (s - s_g) - c_tw * v
    for r in range(n):
        dy[r] = y[n + r]
        acc = load[m, i, r] - mb[m, i, r] * Feff + mup[r] * e
        for k in range(n):
            acc -= MK0[r, k] * y[k] + MC0[r, k] * y[n + k]
        dy[n + r] = acc


@njit(cache=True, nogil=True)
def closure_mean(A, bw, dt, n_steps, stride, y0, MK0, MC0, kt, ct, mb, b, db, hm, hmd, load, strut, unilateral, sd, Y, mu):
    """March the closure's mean over ``n_steps`` steps of ``dt``.

    Parameters
    ----------
    A, bw : the tableau (s, s) and its weights (s,)
    y0 : (2n,) the initial mean state ``[q; q']``
    MK0, MC0 : (n, n) ``M^-1 K_0``, ``M^-1 C_0`` of the linear twin, tyre excluded
    kt, ct, hm, hmd : (n_steps, s) tyre coefficients and the mean road input at every stage
    mb, b, db, load : (n_steps, s, n) the tyre force's response direction ``M^-1 d``, the contact
        vector and its rate, and the loads' accelerations (lift, moving gear load)
    strut : ``(oleo, law (10,), s_g, W_s, K_twin, c_twin, u_s (n,), M^-1 (e_z1 - e_z2) (n,), W_g,
        gl_x, gl_w)`` with ``s = s_g + u_s . q``
    unilateral : cap the tyre force at ``W_g`` in expectation
    sd : (3, n_steps, s) standard deviations of ``s``, ``s'``, ``F_t`` at every stage
    Y : (n_steps // stride + 1, 2n) out: the mean state at every output time
    mu : (3, n_steps, s) out: the means of ``s``, ``s'``, ``F_t`` at every stage
    """
    s = bw.size
    N = y0.size
    y = y0.copy()
    K = np.zeros((s, N))
    tmp = np.empty(N)
    Y[0] = y
    for m in range(n_steps):
        for i in range(s):
            for r in range(N):
                acc = y[r]
                for j in range(i):
                    if A[i, j] != 0.0:
                        acc += dt * A[i, j] * K[j, r]
                tmp[r] = acc
            _closure_derivative(tmp, m, i, MK0, MC0, kt, ct, mb, b, db, hm, hmd, load, strut, unilateral, sd, mu, K[i])
        for r in range(N):
            acc = 0.0
            for i in range(s):
                acc += bw[i] * K[i, r]
            y[r] += dt * acc
        if (m + 1) % stride == 0:
            Y[(m + 1) // stride] = y
    return Y
