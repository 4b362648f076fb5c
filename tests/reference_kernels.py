"""Reference kernels used only by the tests: the generic fixed-step Runge-Kutta driver, every
stage through the production right-hand side, which the structured driver is tested against."""

from __future__ import annotations

import numpy as np
from numba import njit

from mcsim.kernels.rhs import _derivative, _initial_block, _output, _scratch

__all__ = ["integrate_fixed"]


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
