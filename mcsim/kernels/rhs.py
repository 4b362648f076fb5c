"""The model's pieces at one time and the right-hand side of the coupled equations for a block.

A block of B realisations is held as ``(n_state, B)`` arrays with the realisation index
innermost: every realisation shares the system matrices and the contact mode shapes at each
stage (they depend on time only), which are computed once per stage in O(n_p), and the loops
over realisations vectorise. Per-realisation arithmetic is the same whatever B, so results do
not depend on the block size. Pure array functions (no I/O, no random draws; ``fastmath`` off
so that NaN checks survive, ``cache=True``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ..case.kinematics import contact_kinematics_kernel
from ..model.channels import CH_ACC, CH_DISP, CH_STRUT, CH_TYRE, CH_VEL, CH_WEIGHTED
from ..model.oleo import gas_force_from_table
from ..model.residual import reduced_tyre, residual_at_scalar
from ..support.hermite import hermite_weights
from ..support.status import STATUS_NONFINITE, STATUS_OK

__all__ = ["rhs_block", "record"]


# ------------------------------------------------------------------------------------------
# the model's pieces at one time


@njit(cache=True, nogil=True)
def _polyval(p, x):
    acc = 0.0
    for i in range(p.size - 1, -1, -1):
        acc = acc * x + p[i]
    return acc


@njit(cache=True, nogil=True)
def _contact(t, km, psi, dpsi):
    """Runway mode shapes at the contact and their rate; returns (x_c, V)."""
    x, V = contact_kinematics_kernel(t, km.a0, km.speed, km.acceleration)
    frozen = km.frozen
    xs = km.x_ref if frozen else x
    kw = km.wavenumber
    npr = kw.size
    if npr > 0:
        th = kw[0] * xs
        s1, c1 = np.sin(th), np.cos(th)
        sj, cj = s1, c1
        for j in range(npr):
            psi[j] = sj
            dpsi[j] = 0.0 if frozen else V * kw[j] * cj
            # rotation recurrence for sin((j+1) th), cos((j+1) th): error grows only like j eps
            sj, cj = sj * c1 + cj * s1, cj * c1 - sj * s1
    for j in range(npr, npr + km.n_pairs):  # residual pairs: driven by F_t - W itself
        psi[j] = 1.0
        dpsi[j] = 0.0
    return x, V


@njit(cache=True, nogil=True)
def _pair_weight(t, dt, b0_table, b0_rate, b1_table, b1_rate, w, z):
    """A residual pair's deflection weights at ``t`` (``disp``, ``disp_vel``, ``rate``,
    ``rate_vel`` of :meth:`mcsim.model.coupled.AircraftRunwayModel.contact_weights`) from its numerator
    tables and its pole ``w``, ``z``. (Arrays and scalars, not the model tuple: passing that
    costs more than the reads.)"""
    b0, b0d = residual_at_scalar(t, dt, b0_table, b0_rate)
    b1, b1d = residual_at_scalar(t, dt, b1_table, b1_rate)
    return b0, b1, b0d - b1 * w * w, b0 - 2.0 * z * w * b1 + b1d


@njit(cache=True, nogil=True)
def _tyre_at(t, km):
    """The tyre's ``(K, C)`` at ``t``, the residual compliance ``R`` and the road depression
    ``R W``, ``R' W`` (:mod:`mcsim.model.residual`); ``K_us``, ``C_us`` and zeros without it."""
    if km.residual_flexibility:
        R, Rd = residual_at_scalar(t, km.residual_dt, km.residual_R, km.residual_Rdot)
        k, c = reduced_tyre(km.tyre_stiffness, km.tyre_damping, R, Rd)
        return k, c, R, R * km.moving_load, Rd * km.moving_load
    return km.tyre_stiffness, km.tyre_damping, 0.0, 0.0, 0.0


@njit(cache=True, nogil=True)
def _road(t, km, road, h, hd):
    """Road input at the contact for every realisation: ``h`` and its rate ``hd``; returns (x, V)."""
    x, V = contact_kinematics_kernel(t, km.a0, km.speed, km.acceleration)
    hk = km.mean_wavenumber
    hm = _polyval(km.mean_coefficients, x) - km.mean_origin
    hmp = _polyval(km.mean_slope_coefficients, x)
    if km.mean_amplitude != 0.0:
        hm += km.mean_amplitude * np.sin(hk * x)
        hmp += km.mean_amplitude * hk * np.cos(hk * x)
    if km.mean_table_h.size > 1:  # a measured mean profile, by the same Hermite cubics as the traces
        MH, MS, mdx = km.mean_table_h, km.mean_table_s, km.mean_table_dx
        u = min(max((x - km.mean_table_x0) / mdx, 0.0), MH.size - 1.0)
        j, v00, v10, v01, v11, e00, e10, e01, e11 = hermite_weights(u, MH.size, mdx)
        hm += v00 * MH[j] + v10 * MS[j] + v01 * MH[j + 1] + v11 * MS[j + 1]
        hmp += e00 * MH[j] + e10 * MS[j] + e01 * MH[j + 1] + e11 * MS[j + 1]
    TR, TS = road.height, road.slope
    tdx = road.dx
    i0, w00, w10, w01, w11, d00, d10, d01, d11 = hermite_weights((x - road.x0) / tdx, TR.shape[0], tdx)
    for r in range(h.size):
        h[r] = hm + w00 * TR[i0, r] + w10 * TS[i0, r] + w01 * TR[i0 + 1, r] + w11 * TS[i0 + 1, r]
        hd[r] = V * (hmp + d00 * TR[i0, r] + d10 * TS[i0, r] + d01 * TR[i0 + 1, r] + d11 * TS[i0 + 1, r])
    if km.residual_flexibility:  # the truncated modes' static deflection: a dip in the road under the tyre
        R, Rd = residual_at_scalar(t, km.residual_dt, km.residual_R, km.residual_Rdot)
        sh, shd = R * km.moving_load, Rd * km.moving_load
        for r in range(h.size):
            h[r] -= sh
            hd[r] -= shd
    return x, V


@njit(cache=True, nogil=True)
def _limit_tyre_force(f, gear_load, unilateral, r, lifted):
    """The tyre force of realisation ``r``: flags a linear force that would pull on the runway,
    and caps it at the static load under unilateral contact. (Scalars, not the model tuple: in
    the per-realisation loop a tuple argument costs a factor of four.)"""
    if f > gear_load:
        lifted[r] = 1
        if unilateral:
            f = gear_load
    return f


@njit(cache=True, nogil=True)
def _strut_extra(km, y, qv, qdv, Fs, stop):
    """The oleo strut's force beyond its linear twin per realisation into ``Fs`` (rows ``qv``,
    ``qdv`` of ``y`` hold the vehicle's ``q`` and ``q'``), the stops it reaches into ``stop``."""
    law, gas, slope = km.strut_law, km.strut_gas, km.strut_gas_slope
    kt, ct, sg, load = km.strut_stiffness, km.strut_damping, km.strut_s_g, km.strut_load
    for r in range(Fs.size):
        s = sg + y[qv + 1, r] - y[qv, r]
        v = y[qdv + 1, r] - y[qdv, r]
        f, code = gas_force_from_table(s, v, law, gas, slope)
        Fs[r] = f - load - (kt * (s - sg) + ct * v)
        stop[r] |= code


@njit(cache=True, nogil=True)
def _vehicle_acceleration(km, V, F, Fs, y, qv, qdv, out, ov):
    """Vehicle rows of ``q''`` into ``out[ov:ov + nv]``: ``-M^-1 (C q' + K q) - M^-1 e_z2 F_t +
    V^2 M^-1 l`` (and, for an oleo strut, ``+ M^-1 (e_z1 - e_z2) Fs``, its force beyond the
    twin), for a block whose vehicle ``q`` and ``q'`` start at rows ``qv`` and ``qdv`` of ``y``."""
    MC, MK, mz2, ml = km.vehicle_damping, km.vehicle_stiffness, km.tyre_direction, km.lift
    nv = MC.shape[0]
    B = F.size
    V2 = V * V
    for i in range(nv):
        base = V2 * ml[i]
        for r in range(B):
            out[ov + i, r] = base - mz2[i] * F[r]
        for k in range(nv):
            a, b = MC[i, k], MK[i, k]
            if a != 0.0 or b != 0.0:
                for r in range(B):
                    out[ov + i, r] -= a * y[qdv + k, r] + b * y[qv + k, r]
    if km.oleo:
        ms = km.strut_direction
        for i in range(nv):
            for r in range(B):
                out[ov + i, r] += ms[i] * Fs[r]


@njit(cache=True, nogil=True)
def rhs_block(t, y, dy, km, road, psi, dpsi, h, hd, F, lifted, Fs, stop):
    """``dy = f(t, y)`` for a block ``y`` of shape ``(2n, B)`` (q then q'); the tyre force into
    ``F``, an oleo strut's force beyond its twin into ``Fs`` and its stops into ``stop``."""
    nv = km.vehicle_damping.shape[0]
    nsine = km.wavenumber.size
    npr = nsine + km.n_pairs
    n = nv + npr
    B = y.shape[1]
    _contact(t, km, psi, dpsi)
    x, V = _road(t, km, road, h, hd)
    # tyre deflection and rate through the rank-one contact (constants read directly without
    # residual flexibility: see integrate_fixed_structured)
    if km.residual_flexibility:
        kus, cus, _, _, _ = _tyre_at(t, km)
    else:
        kus, cus = km.tyre_stiffness, km.tyre_damping
    for r in range(B):
        F[r] = y[1, r] - h[r]
        hd[r] = y[n + 1, r] - hd[r]
    for j in range(nsine):
        pj, dj = psi[j], dpsi[j]
        for r in range(B):
            F[r] -= pj * y[nv + j, r]
            hd[r] -= pj * y[n + nv + j, r] + dj * y[nv + j, r]
    for p in range(km.n_pairs):
        j = nsine + p
        d, dv, rt, rv = _pair_weight(
            t, km.residual_dt, km.pair_b0[p], km.pair_b0dot[p], km.pair_b1[p], km.pair_b1dot[p], km.pair_omega[p], km.pair_zeta[p]
        )
        for r in range(B):
            F[r] -= d * y[nv + j, r] + dv * y[n + nv + j, r]
            hd[r] -= rv * y[n + nv + j, r] + rt * y[nv + j, r]
    wgear, unilateral = km.gear_load, km.unilateral
    for r in range(B):
        F[r] = _limit_tyre_force(kus * F[r] + cus * hd[r], wgear, unilateral, r, lifted)
    for i in range(n):
        for r in range(B):
            dy[i, r] = y[n + i, r]
    if km.oleo:
        _strut_extra(km, y, 0, n, Fs, stop)
    _vehicle_acceleration(km, V, F, Fs, y, 0, n, dy, n)
    wload = km.moving_load
    rc, rk, rinv = km.runway_damping, km.runway_stiffness, km.runway_compliance
    for j in range(npr):
        pj, cj, kj, mj = psi[j], rc[j], rk[j], rinv[j]
        for r in range(B):
            dy[n + nv + j, r] = -cj * y[n + nv + j, r] - kj * y[nv + j, r] + pj * mj * (F[r] - wload)


@njit(cache=True, nogil=True)
def record(o, t, y, dy, F, Fs, psi, km, program, Y):
    """Channel values of the block at output index ``o`` (time ``t``) into ``Y[o, :, :]``."""
    ch_w = program.weights
    nv = ch_w.shape[1]
    n = y.shape[0] // 2
    B = y.shape[1]
    rc = _tyre_at(t, km)[2]  # the residual compliance at this time (0 without it), once per block
    pair_disp = np.empty(km.n_pairs)  # the residual pairs' deflection weights, once per block
    pair_vel = np.empty(km.n_pairs)
    for p in range(km.n_pairs):
        pair_disp[p], pair_vel[p], _, _ = _pair_weight(
            t, km.residual_dt, km.pair_b0[p], km.pair_b0dot[p], km.pair_b1[p], km.pair_b1dot[p], km.pair_omega[p], km.pair_zeta[p]
        )
    for c in range(program.kind.size):
        kind, idx = program.kind[c], program.index[c]
        for r in range(B):
            if kind == CH_DISP:
                v = y[idx, r]
            elif kind == CH_VEL:
                v = y[n + idx, r]
            elif kind == CH_ACC:
                v = dy[n + idx, r]
            elif kind == CH_TYRE:
                v = F[r]
            elif kind == CH_STRUT:  # positive extending: the twin's, less the oleo strut's force beyond it
                v = km.strut_stiffness * (y[0, r] - y[1, r]) + km.strut_damping * (y[n, r] - y[n + 1, r])
                if km.oleo:
                    v -= Fs[r]
            elif kind == CH_WEIGHTED:
                v = 0.0
                for k in range(nv):
                    v += ch_w[idx, k] * y[k, r]
            else:  # CH_CONTACT
                v = 0.0
                for j in range(psi.size - km.n_pairs):
                    v += psi[j] * y[nv + j, r]
                for p in range(km.n_pairs):  # the residual pairs' b0 y + b1 y'
                    j = psi.size - km.n_pairs + p
                    v += pair_disp[p] * y[nv + j, r] + pair_vel[p] * y[n + nv + j, r]
                if km.residual_flexibility:  # and the truncated modes' R (F_t - W)
                    v += rc * (F[r] - km.moving_load)
            Y[o, c, r] = v


@njit(cache=True, nogil=True)
def _initial_block(q0, qd0, B):
    """The block's state ``(2n, B)``: every realisation starts from the same deterministic state."""
    n = q0.size
    y = np.empty((2 * n, B))
    for i in range(n):
        for r in range(B):
            y[i, r] = q0[i]
            y[n + i, r] = qd0[i]
    return y


class _Scratch(NamedTuple):
    psi: np.ndarray
    dpsi: np.ndarray
    h: np.ndarray
    hd: np.ndarray
    F: np.ndarray
    flag: np.ndarray
    Fs: np.ndarray  # an oleo strut's force beyond its twin
    stop: np.ndarray  # the stops it reached in this evaluation


@njit(cache=True, nogil=True)
def _scratch(n_runway, B):
    return _Scratch(
        np.empty(n_runway),
        np.empty(n_runway),
        np.empty(B),
        np.empty(B),
        np.empty(B),
        np.zeros(B, dtype=np.int8),
        np.zeros(B),
        np.zeros(B, dtype=np.int8),
    )


@njit(cache=True, nogil=True)
def _derivative(t, y, dy, km, road, sc, rec):
    """``dy = f(t, y)``, lift-off flags of this evaluation in ``sc.flag`` and ``rec.lifted``,
    stops in ``sc.stop`` and ``rec.stopped``."""
    flag, stop = sc.flag, sc.stop
    for r in range(flag.size):
        flag[r] = 0
        stop[r] = 0
    rhs_block(t, y, dy, km, road, sc.psi, sc.dpsi, sc.h, sc.hd, sc.F, flag, sc.Fs, stop)
    for r in range(flag.size):
        if flag[r]:
            rec.lifted[r] = 1
        rec.stopped[r] |= stop[r]


@njit(cache=True, nogil=True)
def _output(o, t, y, dy, km, road, sc, psi, program, rec):
    """Derivative at ``(t, y)`` into ``dy``, channels into ``Y[o]``, lift-off flags, and the
    non-finite check of each realisation's state. ``psi`` receives the contact shapes."""
    flag, stop = sc.flag, sc.stop
    B = y.shape[1]
    for r in range(B):
        flag[r] = 0
        stop[r] = 0
    rhs_block(t, y, dy, km, road, psi, sc.dpsi, sc.h, sc.hd, sc.F, flag, sc.Fs, stop)
    record(o, t, y, dy, sc.F, sc.Fs, psi, km, program, rec.Y)
    for r in range(B):
        rec.liftoff[o, r] = flag[r]
        if flag[r]:
            rec.lifted[r] = 1
        rec.stops[o, r] = stop[r]
        rec.stopped[r] |= stop[r]
        if rec.status[r] == STATUS_OK:
            for m in range(y.shape[0]):
                if not np.isfinite(y[m, r]):
                    rec.status[r] = STATUS_NONFINITE
                    break
