"""The adaptive driver: embedded Runge-Kutta pairs, one realisation at a time."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..support.status import STATUS_MAX_STEPS, STATUS_NONFINITE
from .inputs import RoadTraces
from .rhs import _scratch, record, rhs_block

__all__ = ["integrate_adaptive"]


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
    flag, stop = sc.flag, sc.stop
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
        stop[0] = 0
        rhs_block(t, y, K[0], km, rr, sc.psi, sc.dpsi, sc.h, sc.hd, sc.F, flag, sc.Fs, stop)
        record(0, t, y, K[0], sc.F, sc.Fs, sc.psi, km, program, Yr)
        rec.liftoff[0, r] = flag[0]
        rec.stops[0, r] = stop[0]
        rec.stopped[r] |= stop[0]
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
            anystop = 0
            for i in range(1, s):
                for m in range(2 * n):
                    yt[m, 0] = y[m, 0]
                for j in range(i):
                    a = A[i, j]
                    if a != 0.0:
                        for m in range(2 * n):
                            yt[m, 0] += hstep * a * K[j, m, 0]
                flag[0] = 0
                stop[0] = 0
                rhs_block(t + c[i] * hstep, yt, K[i], km, rr, sc.psi, sc.dpsi, sc.h, sc.hd, sc.F, flag, sc.Fs, stop)
                anyflag |= flag[0]
                anystop |= stop[0]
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
                rec.stopped[r] |= anystop
                if land or not fsal:
                    # evaluate at the new state to fill the output buffers (tyre force, shapes)
                    flag[0] = 0
                    stop[0] = 0
                    rhs_block(t, y, K[0], km, rr, sc.psi, sc.dpsi, sc.h, sc.hd, sc.F, flag, sc.Fs, stop)
                    if land:
                        record(o, t, y, K[0], sc.F, sc.Fs, sc.psi, km, program, Yr)
                        rec.liftoff[o, r] = flag[0]
                        rec.stops[o, r] = stop[0]
                        rec.stopped[r] |= stop[0]
                        o += 1
                else:
                    for m in range(2 * n):  # first same as last
                        K[0, m, 0] = K[s - 1, m, 0]
                dt_prop = max(dt_prop, hstep * fac) if (land and hstep < dt_prop) else hstep * fac
            else:
                dt_prop = hstep * fac
        n_steps_taken[r] = steps
