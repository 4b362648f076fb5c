"""The production fixed-step driver: the vehicle by the tableau's stages, the runway by its exact
per-mode recursion, in O(n_p) per step and realisation."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..model.residual import reduced_tyre, residual_at_scalar
from .crossing_counts import _count_crossings, _record_crossings, _start_crossings
from .rhs import _contact, _initial_block, _output, _pair_weight, _road, _scratch, _strut_extra, _vehicle_acceleration

__all__ = ["integrate_fixed_structured"]


@njit(cache=True, nogil=True)
def _projection_weights(i, psi, dpsi, rinv, recursion, w, gq, pw):
    """Weights shared by the block for stage ``i``'s contact projections ``psi.q``, ``psi.q'``,
    ``psi'.q``: ``w`` on the step's start state (``psi_ij RM[i, j]``), ``gq`` on earlier stage
    inputs. The last ``pw.shape[2]`` coordinates are residual pairs, read through their weights
    ``pw[i]`` (disp, disp_vel, rate, rate_vel) and driven with weight ``psi = 1``."""
    RM, RW = recursion.M, recursion.W
    n_pairs = pw.shape[2]
    npr = psi.shape[1] - n_pairs
    for p in range(n_pairs):
        j = npr + p
        d, dv, rt, rv = pw[i, 0, p], pw[i, 1, p], pw[i, 2, p], pw[i, 3, p]
        w[0, j] = d * RM[i, j, 0, 0] + dv * RM[i, j, 1, 0]
        w[1, j] = d * RM[i, j, 0, 1] + dv * RM[i, j, 1, 1]
        w[2, j] = rv * RM[i, j, 1, 0]
        w[3, j] = rv * RM[i, j, 1, 1]
        w[4, j] = rt * RM[i, j, 0, 0]
        w[5, j] = rt * RM[i, j, 0, 1]
    for j in range(npr):
        p, d = psi[i, j], dpsi[i, j]
        w[0, j] = p * RM[i, j, 0, 0]
        w[1, j] = p * RM[i, j, 0, 1]
        w[2, j] = p * RM[i, j, 1, 0]
        w[3, j] = p * RM[i, j, 1, 1]
        w[4, j] = d * RM[i, j, 0, 0]
        w[5, j] = d * RM[i, j, 0, 1]
    for l in range(i):
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for j in range(npr):
            u = rinv[j] * psi[l, j]
            a0 += psi[i, j] * RW[i, l, j, 0] * u
            a1 += psi[i, j] * RW[i, l, j, 1] * u
            a2 += dpsi[i, j] * RW[i, l, j, 0] * u
        for p in range(n_pairs):
            j = npr + p
            u = rinv[j] * psi[l, j]
            a0 += (pw[i, 0, p] * RW[i, l, j, 0] + pw[i, 1, p] * RW[i, l, j, 1]) * u
            a1 += pw[i, 3, p] * RW[i, l, j, 1] * u
            a2 += pw[i, 2, p] * RW[i, l, j, 0] * u
        gq[0, l] = a0
        gq[1, l] = a1
        gq[2, l] = a2


@njit(cache=True, nogil=True)
def _contact_projections(i, y, nv, n, frozen, w, gq, G, Sq, Sqd, Sdq, n_pairs):
    """Stage ``i``'s ``psi.q`` (``Sq``), ``psi.q'`` (``Sqd``) and ``psi'.q`` (``Sdq``) per
    realisation (the last ``n_pairs`` coordinates: their deflection and rate weights)."""
    nsine = w.shape[1] - n_pairs
    B = y.shape[1]
    for r in range(B):
        Sq[r] = 0.0
        Sqd[r] = 0.0
        Sdq[r] = 0.0
    if frozen:
        for j in range(nsine):
            w0, w1, w2, w3 = w[0, j], w[1, j], w[2, j], w[3, j]
            for r in range(B):
                qj = y[nv + j, r]
                qdj = y[n + nv + j, r]
                Sq[r] += w0 * qj + w1 * qdj
                Sqd[r] += w2 * qj + w3 * qdj
    else:
        for j in range(nsine):
            w0, w1, w2, w3, w4, w5 = w[0, j], w[1, j], w[2, j], w[3, j], w[4, j], w[5, j]
            for r in range(B):
                qj = y[nv + j, r]
                qdj = y[n + nv + j, r]
                Sq[r] += w0 * qj + w1 * qdj
                Sqd[r] += w2 * qj + w3 * qdj
                Sdq[r] += w4 * qj + w5 * qdj
    # the pairs by the moving loop's body, also when frozen (their rate weight does not vanish
    # there); one loop from a variable start over both ran the paper's case 4 % slower
    for j in range(nsine, nsine + n_pairs):
        w0, w1, w2, w3, w4, w5 = w[0, j], w[1, j], w[2, j], w[3, j], w[4, j], w[5, j]
        for r in range(B):
            qj = y[nv + j, r]
            qdj = y[n + nv + j, r]
            Sq[r] += w0 * qj + w1 * qdj
            Sqd[r] += w2 * qj + w3 * qdj
            Sdq[r] += w4 * qj + w5 * qdj
    for l in range(i):
        g0, g1, g2 = gq[0, l], gq[1, l], gq[2, l]
        for r in range(B):
            Sq[r] += g0 * G[l, r]
            Sqd[r] += g1 * G[l, r]
            Sdq[r] += g2 * G[l, r]


@njit(cache=True, nogil=True)
def _vehicle_stage_state(i, y, Kv, A, dt, nv, n, yv):
    """The vehicle rows of stage ``i``'s state: ``yv = y_v + dt sum_l A[i, l] Kv[l]``."""
    B = y.shape[1]
    for m in range(nv):
        for r in range(B):
            yv[m, r] = y[m, r]
            yv[nv + m, r] = y[n + m, r]
    for l in range(i):
        a = A[i, l]
        if a != 0.0:
            ha = dt * a
            for m in range(2 * nv):
                for r in range(B):
                    yv[m, r] += ha * Kv[l, m, r]


@njit(cache=True, nogil=True)
def _advance_vehicle(y, Kv, b, dt, nv, n):
    B = y.shape[1]
    for m in range(nv):
        for i in range(b.size):
            bi = dt * b[i]
            if bi != 0.0:
                for r in range(B):
                    y[m, r] += bi * Kv[i, m, r]
                    y[n + m, r] += bi * Kv[i, nv + m, r]


@njit(cache=True, nogil=True)
def _advance_runway(y, G, psi, rinv, recursion, nv, n, omq, omd):
    """The runway modes over one step by their recursion ``z <- P z + sum_i Q_i u_i``."""
    RP, RQ = recursion.P, recursion.Q
    s, npr = psi.shape
    B = y.shape[1]
    for i in range(s):
        for j in range(npr):
            u = rinv[j] * psi[i, j]
            omq[i, j] = RQ[i, j, 0] * u
            omd[i, j] = RQ[i, j, 1] * u
    for j in range(npr):
        p00, p01, p10, p11 = RP[j, 0, 0], RP[j, 0, 1], RP[j, 1, 0], RP[j, 1, 1]
        if s == 4:  # the common case in one pass (same sums, same order as the loop below)
            a0, a1, a2, a3 = omq[0, j], omq[1, j], omq[2, j], omq[3, j]
            b0, b1, b2, b3 = omd[0, j], omd[1, j], omd[2, j], omd[3, j]
            for r in range(B):
                qj = y[nv + j, r]
                qdj = y[n + nv + j, r]
                g0, g1, g2, g3 = G[0, r], G[1, r], G[2, r], G[3, r]
                y[nv + j, r] = p00 * qj + p01 * qdj + a0 * g0 + a1 * g1 + a2 * g2 + a3 * g3
                y[n + nv + j, r] = p10 * qj + p11 * qdj + b0 * g0 + b1 * g1 + b2 * g2 + b3 * g3
        else:
            for r in range(B):
                qj = y[nv + j, r]
                qdj = y[n + nv + j, r]
                y[nv + j, r] = p00 * qj + p01 * qdj
                y[n + nv + j, r] = p10 * qj + p11 * qdj
            for i in range(s):
                a1, b1 = omq[i, j], omd[i, j]
                for r in range(B):
                    y[nv + j, r] += a1 * G[i, r]
                    y[n + nv + j, r] += b1 * G[i, r]


@njit(cache=True, nogil=True)
def integrate_fixed_structured(tab, km, road, q0, qd0, dt, n_steps, stride, recursion, program, rec, cross):
    """Fixed-step explicit Runge-Kutta exploiting the runway's structure; the same scheme as
    :func:`integrate_fixed`, reorganised.

    Each runway mode is a linear oscillator driven only by ``u = psi_j (F_t - W) / m_j``, so the
    tableau applied to it is an exact linear recursion with constant 2 x 2 blocks (``recursion``,
    :class:`RunwayRecursion`). The tyre then needs only the three contact projections ``psi.q``,
    ``psi.q'``, ``psi'.q`` at each stage: per realisation, dot products with weights shared by
    the block. The vehicle rows take the generic stages. The barriers of ``cross``
    (:class:`mcsim.ensemble.barriers.CrossingProgram`) are followed at every step into the series
    channels of ``rec.Y``.
    """
    A, b, c = tab.A, tab.b, tab.c
    nv = km.vehicle_damping.shape[0]
    npr = km.runway_stiffness.size  # the sine modes, then the residual pairs
    n = nv + npr
    B = road.height.shape[1]
    s = b.size
    wload, wgear = km.moving_load, km.gear_load
    unilateral = km.unilateral
    lifted = rec.lifted
    rinv = km.runway_compliance
    y = _initial_block(q0, qd0, B)
    Kv = np.empty((s, 2 * nv, B))
    yv = np.empty((2 * nv, B))
    G = np.empty((s, B))  # F_t - W at each stage
    psi = np.empty((s, npr))
    dpsi = np.empty((s, npr))
    w = np.empty((6, npr))  # projection weights of the current stage
    gq = np.empty((3, s))  # input couplings of the projections to earlier stages
    pw = np.empty((s, 4, km.n_pairs))  # the residual pairs' deflection weights at each stage
    Sq = np.empty(B)
    Sqd = np.empty(B)
    Sdq = np.empty(B)
    sc = _scratch(npr, B)
    h, hd, F = sc.h, sc.hd, sc.F
    omq = np.empty((s, npr))
    omd = np.empty((s, npr))
    full = np.empty((2 * n, B))
    _output(0, 0.0, y, full, km, road, sc, psi[0], program, rec)
    counts = np.zeros((5, cross.row.size, B))
    previous = np.empty((cross.row.size, B))
    _start_crossings(y, cross, previous, counts)
    _record_crossings(0, cross, counts, rec.Y)
    o = 0
    for step in range(n_steps):
        t = step * dt
        for i in range(s):
            ti = t + c[i] * dt
            _contact(ti, km, psi[i], dpsi[i])
            for p in range(km.n_pairs):
                pw[i, 0, p], pw[i, 1, p], pw[i, 2, p], pw[i, 3, p] = _pair_weight(
                    ti,
                    km.residual_dt,
                    km.pair_b0[p],
                    km.pair_b0dot[p],
                    km.pair_b1[p],
                    km.pair_b1dot[p],
                    km.pair_omega[p],
                    km.pair_zeta[p],
                )
            _projection_weights(i, psi, dpsi, rinv, recursion, w, gq, pw)
            _contact_projections(i, y, nv, n, km.frozen, w, gq, G, Sq, Sqd, Sdq, km.n_pairs)
            _vehicle_stage_state(i, y, Kv, A, dt, nv, n, yv)
            x, V = _road(ti, km, road, h, hd)
            # the constants read directly when there is no residual: through the call the loop
            # below runs 7 % slower
            if km.residual_flexibility:  # the table read here, not through _tyre_at(km): the call costs 6 %
                R, Rd = residual_at_scalar(ti, km.residual_dt, km.residual_R, km.residual_Rdot)
                kus, cus = reduced_tyre(km.tyre_stiffness, km.tyre_damping, R, Rd)
            else:
                kus, cus = km.tyre_stiffness, km.tyre_damping
            for r in range(B):
                # _limit_tyre_force written out: as a call it keeps this loop from vectorising
                f = kus * (yv[1, r] - Sq[r] - h[r]) + cus * (yv[nv + 1, r] - Sqd[r] - Sdq[r] - hd[r])
                if f > wgear:
                    lifted[r] = 1
                    if unilateral:
                        f = wgear
                F[r] = f
                G[i, r] = f - wload
            for m in range(nv):
                for r in range(B):
                    Kv[i, m, r] = yv[nv + m, r]
            if km.oleo:
                _strut_extra(km, yv, 0, nv, sc.Fs, rec.stopped)
            _vehicle_acceleration(km, V, F, sc.Fs, yv, 0, nv, Kv[i], nv)
        # the step: vehicle by the weights, runway by its recursion
        _advance_vehicle(y, Kv, b, dt, nv, n)
        _advance_runway(y, G, psi, rinv, recursion, nv, n, omq, omd)
        _count_crossings(y, cross, previous, counts)
        if (step + 1) % stride == 0:
            o += 1
            _output(o, t + dt, y, full, km, road, sc, psi[0], program, rec)
            _record_crossings(o, cross, counts, rec.Y)
