"""Reference kernels used only by the tests: the generic fixed-step Runge-Kutta driver, every
stage through the production right-hand side, which the structured driver is tested against."""

from __future__ import annotations

import numpy as np
from numba import njit

from mcsim.kernels.rhs import _derivative, _initial_block, _output, _scratch

__all__ = ["integrate_fixed", "segment_maps_plain"]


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
            _derivative(t + c[i] * dt, yt, K[i], km, road, sc, rec)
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
            _derivative(t + dt, y, K[0], km, road, sc, rec)


@njit(cache=True)
def segment_maps_plain(A, bw, dt, point, n_points, MK0, MC0, kt, ct, mb, b, db, xv, extra, ms, us, dk, dc, strut):
    """:func:`mcsim.kernels.step_maps.segment_maps` written out entry by entry, without its
    padding, shortcuts or layout: every entry's operations in the order the production kernel
    promises, so the two agree bit for bit (the production one is only a faster schedule)."""
    n_seg, stride, s, n = mb.shape
    N = 2 * n
    R = np.zeros((n_seg, N, N))
    G = np.zeros((n_seg, N, n_points))
    MK, MC = np.empty((n, n)), np.empty((n, n))
    KY, KU = np.zeros((s, N, N)), np.zeros((s, s, N))
    P, QB = np.empty((N, N)), np.empty((N, s))
    Tm, Rm = np.empty((N, N)), np.empty((N, N))

    def apply(X, cols, out):  # out = [[0, I], [-MK, -MC]] X, each entry's sum over k in order
        for r in range(n):
            for c in range(cols):
                out[r, c] = X[n + r, c]
                acc = 0.0
                for q in range(n):
                    acc -= MK[r, q] * X[q, c] + MC[r, q] * X[n + q, c]
                out[n + r, c] = acc

    for k in range(n_seg):
        Tm[:, :] = 0.0  # the map from the end of step m to the interval's end
        for r in range(N):
            Tm[r, r] = 1.0
        for m in range(stride - 1, -1, -1):
            for i in range(s):
                for r in range(n):
                    for q in range(n):
                        MK[r, q] = MK0[r, q] + mb[k, m, i, r] * (kt[k, m, i] * b[k, m, i, q] + ct[k, m, i] * db[k, m, i, q])
                        MC[r, q] = MC0[r, q] + ct[k, m, i] * mb[k, m, i, r] * b[k, m, i, q]
                        if extra:
                            MC[r, q] += mb[k, m, i, r] * xv[k, m, i, q]
                        if strut:
                            MK[r, q] += dk[k, m, i] * ms[r] * us[q]
                            MC[r, q] += dc[k, m, i] * ms[r] * us[q]
                for r in range(N):
                    for c in range(N):
                        P[r, c] = 1.0 if r == c else 0.0
                        for j in range(i):
                            a = dt * A[i, j]
                            if a != 0.0:
                                P[r, c] += a * KY[j, r, c]
                apply(P, N, KY[i])
                for r in range(N):
                    for l in range(i):
                        acc = 0.0
                        for j in range(l, i):
                            acc += dt * A[i, j] * KU[j, l, r]
                        QB[r, l] = acc
                out = np.empty((N, s))
                apply(QB, i, out)
                for l in range(s):
                    for r in range(N):
                        if l < i:
                            KU[i, l, r] = out[r, l]
                        elif l == i:
                            KU[i, l, r] = mb[k, m, i, r - n] if r >= n else 0.0
                        else:
                            KU[i, l, r] = 0.0
            for r in range(N):
                for c in range(N):
                    Rm[r, c] = 1.0 if r == c else 0.0
                    for i in range(s):
                        Rm[r, c] += dt * bw[i] * KY[i, r, c]
            for l in range(s):
                for r in range(N):
                    acc = 0.0
                    for j in range(N):
                        q = 0.0
                        for i in range(l, s):
                            q += dt * bw[i] * KU[i, l, j]
                        acc += Tm[r, j] * q
                    G[k, r, point[m, l]] += acc
            new = np.zeros((N, N))
            for r in range(N):
                for c in range(N):
                    acc = 0.0
                    for j in range(N):
                        acc += Tm[r, j] * Rm[j, c]
                    new[r, c] = acc
            Tm[:, :] = new
        R[k] = Tm
    return R, G
