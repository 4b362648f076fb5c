"""Statistics of a block's outputs: the non-finite check and the chunk moments (:mod:`mcsim.ensemble.stats`)."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["nonfinite_realisations", "chunk_moments_kernel", "control_moments_kernel"]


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
def chunk_moments_kernel(Y, a, b, ok, cov_rows, cov2_rows, coarse, mean, m2, co, co2):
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
    for k in range(cov_rows.shape[0]):
        p, q = cov_rows[k, 0], cov_rows[k, 1]
        for o in range(n_out):
            s = 0.0
            for r in range(a, b):
                if ok[r]:
                    s += (Y[o, p, r] - mean[o, p]) * (Y[o, q, r] - mean[o, q])
            co[k, o] = s
    for k in range(cov2_rows.shape[0]):
        p, q = cov2_rows[k, 0], cov2_rows[k, 1]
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


@njit(cache=True, nogil=True)
def control_moments_kernel(Y, X, a, b, ok, center, mean, co):
    """Two-pass moments over realisations ``a..b-1`` whose ``ok`` is set of ``(Y, X, U, W)``
    per output and channel (:mod:`mcsim.ensemble.control`): ``Y`` the run's outputs, ``X`` its
    control twin's (both (n_out, >= n_ch, B)), ``U = (Y - center)^2``, ``W = (X - center)^2``.
    Fills ``mean`` (4, n_out, n_ch) and ``co`` (10, n_out, n_ch), the sums of products of
    deviations in the order of ``PAIRS``; returns the count. Sequential in the realisation index."""
    n_out, n_ch = center.shape
    cnt = 0
    for r in range(a, b):
        if ok[r]:
            cnt += 1
    mean[:, :, :] = 0.0
    co[:, :, :] = 0.0
    if cnt == 0:
        return 0
    v = np.empty(4)
    m = np.empty(4)
    d = np.empty(4)
    for o in range(n_out):
        for c in range(n_ch):
            for i in range(4):
                m[i] = 0.0
            for r in range(a, b):
                if ok[r]:
                    y, x = Y[o, c, r], X[o, c, r]
                    m[0] += y
                    m[1] += x
                    m[2] += (y - center[o, c]) * (y - center[o, c])
                    m[3] += (x - center[o, c]) * (x - center[o, c])
            for i in range(4):
                m[i] /= cnt
                mean[i, o, c] = m[i]
            for r in range(a, b):
                if ok[r]:
                    y, x = Y[o, c, r], X[o, c, r]
                    v[0], v[1] = y, x
                    v[2] = (y - center[o, c]) * (y - center[o, c])
                    v[3] = (x - center[o, c]) * (x - center[o, c])
                    for i in range(4):
                        d[i] = v[i] - m[i]
                    # PAIRS: (0,0) (1,1) (2,2) (3,3) (0,1) (2,3) (0,2) (0,3) (1,2) (1,3)
                    co[0, o, c] += d[0] * d[0]
                    co[1, o, c] += d[1] * d[1]
                    co[2, o, c] += d[2] * d[2]
                    co[3, o, c] += d[3] * d[3]
                    co[4, o, c] += d[0] * d[1]
                    co[5, o, c] += d[2] * d[3]
                    co[6, o, c] += d[0] * d[2]
                    co[7, o, c] += d[0] * d[3]
                    co[8, o, c] += d[1] * d[2]
                    co[9, o, c] += d[1] * d[3]
    return cnt
