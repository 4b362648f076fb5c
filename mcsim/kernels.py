"""Numba kernels: the right-hand side of the coupled equations and the Runge-Kutta drivers.

Pure array functions (no I/O, no random draws; ``fastmath`` off so that NaN checks survive,
``cache=True``). A block of B realisations is held as ``(n_state, B)`` arrays with the
realisation index innermost: every realisation shares the system matrices and the contact mode
shapes at each stage (they depend on time only), which are computed once per stage in O(n_p),
and the loops over realisations vectorise. Per-realisation arithmetic is the same whatever B,
so results do not depend on the block size.

Inputs come as named tuples (built by :mod:`mcsim.engine.preparation`):

* :class:`KernelModel` - the model's :class:`~mcsim.model.StructuredForm` with the tyre, strut,
  motion and mean-profile constants;
* :class:`RoadTraces` - the block's roughness traces and slopes on their grid;
* :class:`Tableau` - a Butcher tableau (:mod:`mcsim.tableaus`);
* :class:`OutputProgram` - what to record per channel (:func:`mcsim.channels.OutputMap.program`);
* :class:`Recording` - the output arrays the kernels fill.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .channels import CH_ACC, CH_DISP, CH_STRUT, CH_TYRE, CH_VEL, CH_WEIGHTED
from .hermite import hermite_weights
from .kinematics import contact_kinematics_kernel
from .residual import reduced_tyre, residual_at_scalar
from .status import STATUS_MAX_STEPS, STATUS_NONFINITE, STATUS_OK

__all__ = [
    "KernelModel",
    "RoadTraces",
    "Tableau",
    "OutputProgram",
    "Recording",
    "RunwayMaps",
    "rhs_block",
    "integrate_fixed",
    "integrate_fixed_structured",
    "integrate_adaptive",
    "chunk_moments_kernel",
]


class KernelModel(NamedTuple):
    """The model in the kernels' layout (:meth:`mcsim.model.AircraftRunwayModel.structured_form`)."""

    vehicle_damping: np.ndarray  # M_v^-1 C_v (nv, nv)
    vehicle_stiffness: np.ndarray  # M_v^-1 K_v (nv, nv)
    tyre_direction: np.ndarray  # M_v^-1 e_z2 (nv,)
    lift: np.ndarray  # M_v^-1 l (nv,)
    runway_damping: np.ndarray  # c_r / m_r (n_p,)
    runway_stiffness: np.ndarray  # k_r / m_r (n_p,)
    runway_compliance: np.ndarray  # 1 / m_r (n_p,)
    wavenumber: np.ndarray  # runway mode wavenumbers (n_p,)
    tyre_stiffness: float
    tyre_damping: float
    moving_load: float  # W_g on the runway, or 0
    gear_load: float  # W_g: a larger linear tyre force pulls on the runway
    strut_stiffness: float
    strut_damping: float
    x_ref: float  # frozen contact point
    a0: float  # motion: x_c(t) = a0 + speed t + acceleration t^2 / 2
    speed: float
    acceleration: float
    frozen: bool
    unilateral: bool
    mean_coefficients: np.ndarray  # h_m polynomial (x^0, x^1, ...)
    mean_slope_coefficients: np.ndarray  # its derivative
    mean_amplitude: float  # sinusoid amplitude and wavenumber
    mean_wavenumber: float
    mean_origin: float  # h_m(a0): the input is measured from the start
    residual: bool  # residual flexibility of the truncated runway modes (mcsim.residual)
    residual_dt: float  # its table of R(t), R'(t) on t = m residual_dt
    residual_R: np.ndarray
    residual_Rdot: np.ndarray
    pairs: int  # residual pole pairs (mcsim.receptance): the last runway-block coordinates
    pair_omega: np.ndarray  # (pairs,)
    pair_zeta: np.ndarray
    pair_b0: np.ndarray  # numerator tables (pairs, n_t) on t = m residual_dt, and their rates
    pair_b0dot: np.ndarray
    pair_b1: np.ndarray
    pair_b1dot: np.ndarray


class RoadTraces(NamedTuple):
    """The block's roughness on the grid ``x0 + dx i``: heights and slopes ``(nx, B)``."""

    height: np.ndarray
    slope: np.ndarray
    x0: float
    dx: float


class Tableau(NamedTuple):
    A: np.ndarray
    b: np.ndarray
    c: np.ndarray


class OutputProgram(NamedTuple):
    """Per channel a kind code (:mod:`mcsim.channels`), an index and, for weighted channels,
    a row of ``weights`` on the vehicle coordinates."""

    kind: np.ndarray
    index: np.ndarray
    weights: np.ndarray


class Recording(NamedTuple):
    """What the drivers fill: outputs ``Y`` (n_out, n_ch, B), per realisation ``status`` and
    ``lifted`` (the linear tyre force exceeded the static load at some stage), and
    ``liftoff[o, r]`` (lift-off at output ``o``)."""

    Y: np.ndarray
    status: np.ndarray
    lifted: np.ndarray
    liftoff: np.ndarray


class RunwayMaps(NamedTuple):
    """The tableau applied to each runway mode (:func:`mcsim.rk_maps.runway_maps`): stage states
    ``M (s, n_p, 2, 2)`` from the step's start, ``W (s, s, n_p, 2)`` from earlier stage inputs;
    the step ``P (n_p, 2, 2)`` and ``Q (s, n_p, 2)``."""

    M: np.ndarray
    W: np.ndarray
    P: np.ndarray
    Q: np.ndarray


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
    for j in range(npr, npr + km.pairs):  # residual pairs: driven by F_t - W itself
        psi[j] = 1.0
        dpsi[j] = 0.0
    return x, V


@njit(cache=True, nogil=True)
def _pair_weight(t, dt, b0_table, b0_rate, b1_table, b1_rate, w, z):
    """A residual pair's deflection weights at ``t`` (``disp``, ``disp_vel``, ``rate``,
    ``rate_vel`` of :meth:`mcsim.model.AircraftRunwayModel.contact_weights`) from its numerator
    tables and its pole ``w``, ``z``. (Arrays and scalars, not the model tuple: passing that
    costs more than the reads.)"""
    b0, b0d = residual_at_scalar(t, dt, b0_table, b0_rate)
    b1, b1d = residual_at_scalar(t, dt, b1_table, b1_rate)
    return b0, b1, b0d - b1 * w * w, b0 - 2.0 * z * w * b1 + b1d


@njit(cache=True, nogil=True)
def _tyre_at(t, km):
    """The tyre's ``(K, C)`` at ``t``, the residual compliance ``R`` and the road depression
    ``R W``, ``R' W`` (:mod:`mcsim.residual`); ``K_us``, ``C_us`` and zeros without it."""
    if km.residual:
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
    TR, TS = road.height, road.slope
    tdx = road.dx
    i0, w00, w10, w01, w11, d00, d10, d01, d11 = hermite_weights((x - road.x0) / tdx, TR.shape[0], tdx)
    for r in range(h.size):
        h[r] = hm + w00 * TR[i0, r] + w10 * TS[i0, r] + w01 * TR[i0 + 1, r] + w11 * TS[i0 + 1, r]
        hd[r] = V * (hmp + d00 * TR[i0, r] + d10 * TS[i0, r] + d01 * TR[i0 + 1, r] + d11 * TS[i0 + 1, r])
    if km.residual:  # the truncated modes' static deflection: a dip in the road under the tyre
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
def _vehicle_acceleration(km, V, F, y, qv, qdv, out, ov):
    """Vehicle rows of ``q''`` into ``out[ov:ov + nv]``: ``-M^-1 (C q' + K q) - M^-1 e_z2 F_t +
    V^2 M^-1 l``, for a block whose vehicle ``q`` and ``q'`` start at rows ``qv`` and ``qdv`` of ``y``."""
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


@njit(cache=True, nogil=True)
def rhs_block(t, y, dy, km, road, psi, dpsi, h, hd, F, lifted):
    """``dy = f(t, y)`` for a block ``y`` of shape ``(2n, B)`` (q then q'); the tyre force into ``F``."""
    nv = km.vehicle_damping.shape[0]
    nsine = km.wavenumber.size
    npr = nsine + km.pairs
    n = nv + npr
    B = y.shape[1]
    _contact(t, km, psi, dpsi)
    x, V = _road(t, km, road, h, hd)
    # tyre deflection and rate through the rank-one contact (constants read directly without
    # residual flexibility: see integrate_fixed_structured)
    if km.residual:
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
    for p in range(km.pairs):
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
    _vehicle_acceleration(km, V, F, y, 0, n, dy, n)
    wload = km.moving_load
    rc, rk, rinv = km.runway_damping, km.runway_stiffness, km.runway_compliance
    for j in range(npr):
        pj, cj, kj, mj = psi[j], rc[j], rk[j], rinv[j]
        for r in range(B):
            dy[n + nv + j, r] = -cj * y[n + nv + j, r] - kj * y[nv + j, r] + pj * mj * (F[r] - wload)


@njit(cache=True, nogil=True)
def record(o, t, y, dy, F, psi, km, program, Y):
    """Channel values of the block at output index ``o`` (time ``t``) into ``Y[o, :, :]``."""
    ch_w = program.weights
    nv = ch_w.shape[1]
    n = y.shape[0] // 2
    B = y.shape[1]
    rc = _tyre_at(t, km)[2]  # the residual compliance at this time (0 without it), once per block
    pair_disp = np.empty(km.pairs)  # the residual pairs' deflection weights, once per block
    pair_vel = np.empty(km.pairs)
    for p in range(km.pairs):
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
            elif kind == CH_STRUT:
                v = km.strut_stiffness * (y[0, r] - y[1, r]) + km.strut_damping * (y[n, r] - y[n + 1, r])
            elif kind == CH_WEIGHTED:
                v = 0.0
                for k in range(nv):
                    v += ch_w[idx, k] * y[k, r]
            else:  # CH_CONTACT
                v = 0.0
                for j in range(psi.size - km.pairs):
                    v += psi[j] * y[nv + j, r]
                for p in range(km.pairs):  # the residual pairs' b0 y + b1 y'
                    j = psi.size - km.pairs + p
                    v += pair_disp[p] * y[nv + j, r] + pair_vel[p] * y[n + nv + j, r]
                if km.residual:  # and the truncated modes' R (F_t - W)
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


@njit(cache=True, nogil=True)
def _scratch(n_runway, B):
    return _Scratch(np.empty(n_runway), np.empty(n_runway), np.empty(B), np.empty(B), np.empty(B), np.zeros(B, dtype=np.int8))


@njit(cache=True, nogil=True)
def _derivative(t, y, dy, km, road, sc, lifted):
    """``dy = f(t, y)``, lift-off flags of this evaluation in ``sc.flag`` and ``lifted``."""
    flag = sc.flag
    for r in range(flag.size):
        flag[r] = 0
    rhs_block(t, y, dy, km, road, sc.psi, sc.dpsi, sc.h, sc.hd, sc.F, flag)
    for r in range(flag.size):
        if flag[r]:
            lifted[r] = 1


@njit(cache=True, nogil=True)
def _output(o, t, y, dy, km, road, sc, psi, program, rec):
    """Derivative at ``(t, y)`` into ``dy``, channels into ``Y[o]``, lift-off flags, and the
    non-finite check of each realisation's state. ``psi`` receives the contact shapes."""
    flag = sc.flag
    B = y.shape[1]
    for r in range(B):
        flag[r] = 0
    rhs_block(t, y, dy, km, road, psi, sc.dpsi, sc.h, sc.hd, sc.F, flag)
    record(o, t, y, dy, sc.F, psi, km, program, rec.Y)
    for r in range(B):
        rec.liftoff[o, r] = flag[r]
        if flag[r]:
            rec.lifted[r] = 1
        if rec.status[r] == STATUS_OK:
            for m in range(y.shape[0]):
                if not np.isfinite(y[m, r]):
                    rec.status[r] = STATUS_NONFINITE
                    break


# ------------------------------------------------------------------------------------------
# the generic fixed-step driver (the reference the structured one is tested against)


@njit(cache=True, nogil=True)
def _stage_state(i, y, K, A, dt, yt):
    """``yt = y + dt sum_j A[i, j] K[j]``, row by row so each row stays in cache."""
    B = y.shape[1]
    for m in range(y.shape[0]):
        first = True
        for j in range(i):
            a = A[i, j]
            if a != 0.0:
                ha = dt * a
                if first:
                    for r in range(B):
                        yt[m, r] = y[m, r] + ha * K[j, m, r]
                    first = False
                else:
                    for r in range(B):
                        yt[m, r] += ha * K[j, m, r]
        if first:
            for r in range(B):
                yt[m, r] = y[m, r]


@njit(cache=True, nogil=True)
def integrate_fixed(tab, km, road, q0, qd0, dt, n_steps, stride, program, rec):
    """Fixed-step explicit Runge-Kutta over ``n_steps`` steps of ``dt`` for a block, every stage
    through :func:`rhs_block`. Outputs every ``stride`` steps (and at t = 0) into ``rec``."""
    A, b, c = tab.A, tab.b, tab.c
    n = km.vehicle_damping.shape[0] + km.runway_stiffness.size
    B = road.height.shape[1]
    s = b.size
    y = _initial_block(q0, qd0, B)
    K = np.empty((s, 2 * n, B))
    yt = np.empty((2 * n, B))
    sc = _scratch(km.runway_stiffness.size, B)
    # derivative at the start: it is both the first output's acceleration and stage 1 of step 1
    _output(0, 0.0, y, K[0], km, road, sc, sc.psi, program, rec)
    o = 0
    for step in range(n_steps):
        t = step * dt
        for i in range(1, s):
            _stage_state(i, y, K, A, dt, yt)
            _derivative(t + c[i] * dt, yt, K[i], km, road, sc, rec.lifted)
        for m in range(2 * n):
            for i in range(s):
                bi = dt * b[i]
                if bi != 0.0:
                    for r in range(B):
                        y[m, r] += bi * K[i, m, r]
        # derivative at the new point: the next step's first stage, and the output's acceleration
        if (step + 1) % stride == 0:
            o += 1
            _output(o, t + dt, y, K[0], km, road, sc, sc.psi, program, rec)
        else:
            _derivative(t + dt, y, K[0], km, road, sc, rec.lifted)


# ------------------------------------------------------------------------------------------
# the adaptive driver


@njit(cache=True, nogil=True)
def integrate_adaptive(tab, error_weights, fsal, km, road, q0, qd0, t_out, rtol, atol, h0, max_steps, program, rec, n_steps_taken):
    """Adaptive embedded Runge-Kutta (FSAL pairs such as Dormand-Prince 5(4)), one realisation
    at a time, steps clipped to land on every output time ``t_out``.

    The error of each step is ``dt * sum_i e_i k_i`` (``e = b - b_low``), measured in the RMS
    norm of ``err / (atol + rtol max(|y|, |y_new|))``; the step controller is the standard one
    (safety 0.9, factor in [0.2, 5], exponent 1/5). ``rec.status`` becomes ``STATUS_MAX_STEPS``
    if ``max_steps`` is exceeded, ``STATUS_NONFINITE`` on a non-finite error.
    """
    A, b, c, e = tab.A, tab.b, tab.c, error_weights
    n = km.vehicle_damping.shape[0] + km.runway_stiffness.size
    TR, TS = road.height, road.slope
    B = TR.shape[1]
    s = b.size
    n_out = t_out.size
    sc = _scratch(km.runway_stiffness.size, 1)
    flag = sc.flag
    y = np.empty((2 * n, 1))
    yn = np.empty((2 * n, 1))
    yt = np.empty((2 * n, 1))
    K = np.empty((s, 2 * n, 1))
    for r in range(B):
        # this realisation's trace as a one-column block
        rr = RoadTraces(TR[:, r : r + 1], TS[:, r : r + 1], road.x0, road.dx)
        Yr = rec.Y[:, :, r : r + 1]
        for i in range(n):
            y[i, 0] = q0[i]
            y[n + i, 0] = qd0[i]
        t = t_out[0]
        flag[0] = 0
        rhs_block(t, y, K[0], km, rr, sc.psi, sc.dpsi, sc.h, sc.hd, sc.F, flag)
        record(0, t, y, K[0], sc.F, sc.psi, km, program, Yr)
        rec.liftoff[0, r] = flag[0]
        if flag[0]:
            rec.lifted[r] = 1
        dt_prop = h0  # the controller's step; a step may be clipped to land on an output time
        steps = 0
        o = 1
        while o < n_out:
            if steps >= max_steps:
                rec.status[r] = STATUS_MAX_STEPS
                break
            t_next = t_out[o]
            land = t + dt_prop >= t_next - 1e-12 * max(1.0, abs(t_next))
            hstep = t_next - t if land else dt_prop
            anyflag = 0
            for i in range(1, s):
                for m in range(2 * n):
                    yt[m, 0] = y[m, 0]
                for j in range(i):
                    a = A[i, j]
                    if a != 0.0:
                        for m in range(2 * n):
                            yt[m, 0] += hstep * a * K[j, m, 0]
                flag[0] = 0
                rhs_block(t + c[i] * hstep, yt, K[i], km, rr, sc.psi, sc.dpsi, sc.h, sc.hd, sc.F, flag)
                anyflag |= flag[0]
            err = 0.0
            for m in range(2 * n):
                acc = 0.0
                ea = 0.0
                for i in range(s):
                    acc += b[i] * K[i, m, 0]
                    ea += e[i] * K[i, m, 0]
                yn[m, 0] = y[m, 0] + hstep * acc
                scale = atol[m] + rtol * max(abs(y[m, 0]), abs(yn[m, 0]))
                q = hstep * ea / scale
                err += q * q
            err = np.sqrt(err / (2 * n))
            steps += 1
            if not np.isfinite(err):
                rec.status[r] = STATUS_NONFINITE
                break
            fac = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err**-0.2))
            if err <= 1.0:
                t = t_next if land else t + hstep
                for m in range(2 * n):
                    y[m, 0] = yn[m, 0]
                if anyflag:
                    rec.lifted[r] = 1
                if land or not fsal:
                    # evaluate at the new state to fill the output buffers (tyre force, shapes)
                    flag[0] = 0
                    rhs_block(t, y, K[0], km, rr, sc.psi, sc.dpsi, sc.h, sc.hd, sc.F, flag)
                    if land:
                        record(o, t, y, K[0], sc.F, sc.psi, km, program, Yr)
                        rec.liftoff[o, r] = flag[0]
                        o += 1
                else:
                    for m in range(2 * n):  # first same as last
                        K[0, m, 0] = K[s - 1, m, 0]
                dt_prop = max(dt_prop, hstep * fac) if (land and hstep < dt_prop) else hstep * fac
            else:
                dt_prop = hstep * fac
        n_steps_taken[r] = steps


# ------------------------------------------------------------------------------------------
# the production fixed-step driver: the runway by its exact per-mode recursion


@njit(cache=True, nogil=True)
def _projection_weights(i, psi, dpsi, rinv, maps, w, gq, pw):
    """Weights shared by the block for stage ``i``'s contact projections ``psi.q``, ``psi.q'``,
    ``psi'.q``: ``w`` on the step's start state (``psi_ij RM[i, j]``), ``gq`` on earlier stage
    inputs. The last ``pw.shape[2]`` coordinates are residual pairs, read through their weights
    ``pw[i]`` (disp, disp_vel, rate, rate_vel) and driven with weight ``psi = 1``."""
    RM, RW = maps.M, maps.W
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
def _advance_runway(y, G, psi, rinv, maps, nv, n, omq, omd):
    """The runway modes over one step by their recursion ``z <- P z + sum_i Q_i u_i``."""
    RP, RQ = maps.P, maps.Q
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
def integrate_fixed_structured(tab, km, road, q0, qd0, dt, n_steps, stride, maps, program, rec, cross):
    """Fixed-step explicit Runge-Kutta exploiting the runway's structure; the same scheme as
    :func:`integrate_fixed`, reorganised.

    Each runway mode is a linear oscillator driven only by ``u = psi_j (F_t - W) / m_j``, so the
    tableau applied to it is an exact linear recursion with constant 2 x 2 blocks (``maps``,
    :class:`RunwayMaps`). The tyre then needs only the three contact projections ``psi.q``,
    ``psi.q'``, ``psi'.q`` at each stage: per realisation, dot products with weights shared by
    the block. The vehicle rows take the generic stages. The barriers of ``cross``
    (:class:`mcsim.crossings.CrossingProgram`) are followed at every step into the series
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
    pw = np.empty((s, 4, km.pairs))  # the residual pairs' deflection weights at each stage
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
            for p in range(km.pairs):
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
            _projection_weights(i, psi, dpsi, rinv, maps, w, gq, pw)
            _contact_projections(i, y, nv, n, km.frozen, w, gq, G, Sq, Sqd, Sdq, km.pairs)
            _vehicle_stage_state(i, y, Kv, A, dt, nv, n, yv)
            x, V = _road(ti, km, road, h, hd)
            # the constants read directly when there is no residual: through the call the loop
            # below runs 7 % slower
            if km.residual:  # the table read here, not through _tyre_at(km): the call costs 6 %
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
            _vehicle_acceleration(km, V, F, yv, 0, nv, Kv[i], nv)
        # the step: vehicle by the weights, runway by its recursion
        _advance_vehicle(y, Kv, b, dt, nv, n)
        _advance_runway(y, G, psi, rinv, maps, nv, n, omq, omd)
        _count_crossings(y, cross, previous, counts)
        if (step + 1) % stride == 0:
            o += 1
            _output(o, t + dt, y, full, km, road, sc, psi[0], program, rec)
            _record_crossings(o, cross, counts, rec.Y)


# ------------------------------------------------------------------------------------------
# level crossings (:mod:`mcsim.crossings`): five series per barrier, counted at every step


@njit(cache=True, nogil=True)
def _start_crossings(y, cross, previous, counts):
    """Each barrier's value at t = 0, and whether the start already reaches the level."""
    for k in range(cross.row.size):
        row, level = cross.row[k], cross.level[k]
        for r in range(y.shape[1]):
            v = y[row, r]
            previous[k, r] = v
            counts[3, k, r] = 1.0 if v >= level else 0.0
            counts[4, k, r] = 1.0 if abs(v) >= level else 0.0


@njit(cache=True, nogil=True)
def _count_crossings(y, cross, previous, counts):
    """One step: an up-crossing goes from ``x < b`` to ``x >= b``; the two-sided barrier also
    counts a down-crossing from ``x > -b`` to ``x <= -b``; the indicators latch."""
    for k in range(cross.row.size):
        row, level = cross.row[k], cross.level[k]
        for r in range(y.shape[1]):
            v = y[row, r]
            p = previous[k, r]
            if p < level and v >= level:
                counts[0, k, r] += 1.0
                counts[1, k, r] += 1.0
                counts[2, k, r] += 1.0
            if p > -level and v <= -level:
                counts[2, k, r] += 1.0
            if v >= level:
                counts[3, k, r] = 1.0
            if abs(v) >= level:
                counts[4, k, r] = 1.0
            previous[k, r] = v


@njit(cache=True, nogil=True)
def _record_crossings(o, cross, counts, Y):
    """The series at output ``o`` into ``Y[o, base + 5 k + s]``; a rate window closes every
    ``stride`` outputs."""
    nb = cross.row.size
    close = o > 0 and o % cross.stride == 0
    for k in range(nb):
        for s in range(5):
            for r in range(Y.shape[2]):
                Y[o, cross.base + 5 * k + s, r] = counts[s, k, r]
        if close:
            for r in range(Y.shape[2]):
                counts[0, k, r] = 0.0


# ------------------------------------------------------------------------------------------
# statistics


@njit(cache=True, nogil=True)
def nonfinite_realisations(Y, bad):
    """``bad[r] = 1`` where realisation ``r`` has a non-finite output anywhere in ``Y``
    (n_out, n_ch, B): one pass, no temporary the size of ``Y``."""
    n_out, n_ch, B = Y.shape
    for r in range(B):
        bad[r] = 0
    for o in range(n_out):
        for c in range(n_ch):
            for r in range(B):
                v = Y[o, c, r]
                if v - v != 0.0:  # NaN or infinite (fastmath is off: the test survives)
                    bad[r] = 1


@njit(cache=True, nogil=True)
def chunk_moments_kernel(Y, a, b, ok, pairs, pairs2, coarse, mean, m2, co, co2):
    """Two-pass moments over realisations ``a..b-1`` of ``Y`` (n_out, n_ch, B) whose ``ok`` is set.

    Sequential in the realisation index, so the result depends only on the chunk's data.
    Returns the count; fills ``mean``, ``m2`` (n_out, n_ch), ``co`` (n_pairs, n_out) and
    ``co2`` (n_pairs2, n_c, n_c).
    """
    n_out, n_ch = Y.shape[0], Y.shape[1]
    cnt = 0
    for r in range(a, b):
        if ok[r]:
            cnt += 1
    for o in range(n_out):
        for c in range(n_ch):
            mean[o, c] = 0.0
            m2[o, c] = 0.0
    if cnt == 0:
        co[:, :] = 0.0
        co2[:, :, :] = 0.0
        return 0
    # per (time, channel) the same sequential sums over the chunk's realisations, taken for 32
    # of them side by side: independent chains hide the adds' latency, the order stays fixed
    n_oc = n_out * n_ch
    Yf = Y.reshape(n_oc, Y.shape[2])
    mf = mean.reshape(n_oc)
    sf = m2.reshape(n_oc)
    acc = np.empty(32)
    for k0 in range(0, n_oc, 32):
        nk = min(n_oc, k0 + 32) - k0
        for k in range(nk):
            acc[k] = 0.0
        for r in range(a, b):
            if ok[r]:
                for k in range(nk):
                    acc[k] += Yf[k0 + k, r]
        for k in range(nk):
            mf[k0 + k] = acc[k] / cnt
            acc[k] = 0.0
        for r in range(a, b):
            if ok[r]:
                for k in range(nk):
                    dev = Yf[k0 + k, r] - mf[k0 + k]
                    acc[k] += dev * dev
        for k in range(nk):
            sf[k0 + k] = acc[k]
    for k in range(pairs.shape[0]):
        p, q = pairs[k, 0], pairs[k, 1]
        for o in range(n_out):
            s = 0.0
            for r in range(a, b):
                if ok[r]:
                    s += (Y[o, p, r] - mean[o, p]) * (Y[o, q, r] - mean[o, q])
            co[k, o] = s
    for k in range(pairs2.shape[0]):
        p, q = pairs2[k, 0], pairs2[k, 1]
        for i in range(coarse.size):
            oi = coarse[i]
            for j in range(coarse.size):
                oj = coarse[j]
                s = 0.0
                for r in range(a, b):
                    if ok[r]:
                        s += (Y[oi, p, r] - mean[oi, p]) * (Y[oj, q, r] - mean[oj, q])
                co2[k, i, j] = s
    return cnt


# ------------------------------------------------------------------------------------------
# the map driver: linear contact, one composed map per output interval (mcsim.engine.maps)


class EnsembleMaps(NamedTuple):
    """The random part of a linear run as maps (:func:`mcsim.engine.maps.ensemble_maps`).

    Over output interval ``k`` the state moves by ``x <- R[k] x + M[k] d_k``, ``d_k`` the trace
    values ``[h[first[k] + j], h'[first[k] + j]]``, ``j < width``; output row ``c`` at ``t_o`` is
    ``mean[o, c] + C[o, c] x + D[o, c] d`` with ``C`` stored by columns ``cols[c, :ncols[c]]``.
    The rows are the channels and, last, the tyre force, checked against the static load."""

    R: np.ndarray  # (n_seg, N, N)
    M: np.ndarray  # (n_seg, N, 2 width)
    first: np.ndarray  # (n_out,) int64: the trace window of the interval ending at each output
    cols: np.ndarray  # (n_ch + 1, K) int64
    ncols: np.ndarray  # (n_ch + 1,) int64
    C: np.ndarray  # (n_out, n_ch + 1, K)
    D: np.ndarray  # (n_out, n_ch + 1, 2 width)
    mean: np.ndarray  # (n_out, n_ch + 1): the deterministic response (mean profile, loads, start)
    trace_grid: np.ndarray  # (x0, dx, nx) of the traces the windows index


@njit(cache=True, nogil=True)
def _window(TR, TS, first, width, d):
    """The trace values of one interval's window into ``d`` (2 width, B)."""
    nx = TR.shape[0]
    B = TR.shape[1]
    for j in range(width):
        g = min(first + j, nx - 1)  # beyond the trace the weights are zero
        for r in range(B):
            d[j, r] = TR[g, r]
            d[width + j, r] = TS[g, r]


@njit(cache=True, nogil=True)
def _map_row(out, o, c, S, p, d, maps):
    """Output row ``c`` at ``t_o`` from the state ``S[p]`` and the window ``d`` into ``out`` (B,)."""
    base = maps.mean[o, c]
    B = out.size
    for r in range(B):
        out[r] = base
    for kk in range(maps.ncols[c]):
        w = maps.C[o, c, kk]
        j = maps.cols[c, kk]
        for r in range(B):
            out[r] += w * S[p, j, r]
    for q in range(d.shape[0]):
        w = maps.D[o, c, q]
        if w != 0.0:
            for r in range(B):
                out[r] += w * d[q, r]


@njit(cache=True, nogil=True)
def _map_outputs(o, S, p, d, maps, gear_load, F, rec):
    """Outputs at ``t_o``: the channels into ``rec.Y[o]``, the linear tyre force (the last row)
    into ``F`` and its lift-off flags."""
    n_ch = maps.ncols.size - 1
    for c in range(n_ch):
        _map_row(rec.Y[o, c], o, c, S, p, d, maps)
    _map_row(F, o, n_ch, S, p, d, maps)
    for r in range(F.size):
        if F[r] > gear_load:
            rec.liftoff[o, r] = 1
            rec.lifted[r] = 1


@njit(cache=True, nogil=True)
def integrate_maps(maps, road, gear_load, rec):
    """The block's outputs by the composed maps: per interval one ``N x N`` and one
    ``N x 2 width`` product per realisation, in a fixed order (results do not depend on the
    block size). Lift-off is checked at the output times."""
    R, M = maps.R, maps.M
    n_seg, N = R.shape[0], R.shape[1]
    n_in = M.shape[2]
    width = n_in // 2
    TR, TS = road.height, road.slope
    B = TR.shape[1]
    S = np.zeros((2, N, B))  # the state before and after an interval (one array: no aliasing doubt)
    d = np.empty((n_in, B))
    F = np.empty(B)
    _window(TR, TS, maps.first[0], width, d)
    _map_outputs(0, S, 0, d, maps, gear_load, F, rec)
    for k in range(n_seg):
        _window(TR, TS, maps.first[k + 1], width, d)
        src = k % 2
        dst = 1 - src
        for i in range(N):
            for r in range(B):
                S[dst, i, r] = 0.0
            for j in range(N):
                w = R[k, i, j]
                if w != 0.0:
                    for r in range(B):
                        S[dst, i, r] += w * S[src, j, r]
            for q in range(n_in):
                w = M[k, i, q]
                if w != 0.0:
                    for r in range(B):
                        S[dst, i, r] += w * d[q, r]
        _map_outputs(k + 1, S, dst, d, maps, gear_load, F, rec)
