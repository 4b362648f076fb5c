"""Statistics of a block's outputs: the non-finite check and the chunk moments (:mod:`mcsim.ensemble.stats`)."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "nonfinite_realisations",
    "chunk_counts",
    "slab_moments",
    "folded_slab_moments",
    "block_moments_kernel",
    "chunk_comoments_kernel",
    "control_moments_kernel",
    "chan_merge_kernel",
]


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
def chunk_counts(ok, chunk, count):
    """``count[k]``: the realisations of chunk ``k`` (``k chunk .. (k + 1) chunk - 1``) whose ``ok`` is set."""
    B = ok.size
    for k in range(count.size):
        count[k] = 0
        for r in range(k * chunk, min((k + 1) * chunk, B)):
            if ok[r]:
                count[k] += 1


@njit(cache=True, nogil=True)
def slab_moments(slab, o, ok, chunk, count, mean, m2, finite):
    """One output time's part of :func:`block_moments_kernel`: the slab ``slab`` (n_ch, B) of
    time ``o`` into ``mean[:, o]``, ``m2[:, o]`` (:func:`_chunk_moments`), and into ``finite``
    (B,) the sum of ``v - v`` over its values (0 where all are finite, NaN otherwise)."""
    n_ch, B = slab.shape
    for c in range(n_ch):
        row = slab[c]
        for r in range(B):
            v = row[r]
            finite[r] += v - v
    _chunk_moments(slab, o, ok, chunk, count, mean, m2)


@njit(cache=True, nogil=True)
def folded_slab_moments(slab, o, ok, chunk, count, mean, m2):
    """:func:`slab_moments` without the per-value finite check, for a driver that folds each
    output as it makes it (:func:`mcsim.kernels.composed.integrate_composed`; the same
    numbers, never stored) with every realisation ``ok``: a non-finite value then makes its
    chunk's ``m2`` NaN, so the caller checks ``m2`` once per block instead."""
    _chunk_moments(slab, o, ok, chunk, count, mean, m2)


@njit(cache=True, nogil=True)
def _chunk_moments(slab, o, ok, chunk, count, mean, m2):
    """The chunks' two-pass moments of one output time's slab (n_ch, B) into ``mean[:, o]`` and
    ``m2[:, o]``: per chunk and channel the sums in the realisation index's order, from +0.

    A chunk's sum is a chain of dependent additions, each waiting for the last; where every
    realisation of the chunk is ok, four channels' chains advance side by side in scalars, which
    hides that latency (1.4-1.5x the turned slab's fold of 2026-12-24, the same numbers)."""
    n_ch, B = slab.shape
    for k in range(count.size):
        a, b = k * chunk, min((k + 1) * chunk, B)
        n = count[k]
        if n == 0:
            for c in range(n_ch):
                mean[k, o, c] = 0.0
                m2[k, o, c] = 0.0
            continue
        every = n == b - a
        c4 = n_ch - n_ch % 4 if every else 0
        for c0 in range(0, c4, 4):
            x0, x1, x2, x3 = slab[c0, a:b], slab[c0 + 1, a:b], slab[c0 + 2, a:b], slab[c0 + 3, a:b]
            s0 = s1 = s2 = s3 = 0.0
            for r in range(b - a):
                s0 += x0[r]
                s1 += x1[r]
                s2 += x2[r]
                s3 += x3[r]
            u0, u1, u2, u3 = s0 / n, s1 / n, s2 / n, s3 / n
            q0 = q1 = q2 = q3 = 0.0
            for r in range(b - a):
                d0, d1, d2, d3 = x0[r] - u0, x1[r] - u1, x2[r] - u2, x3[r] - u3
                q0 += d0 * d0
                q1 += d1 * d1
                q2 += d2 * d2
                q3 += d3 * d3
            mean[k, o, c0], mean[k, o, c0 + 1], mean[k, o, c0 + 2], mean[k, o, c0 + 3] = u0, u1, u2, u3
            m2[k, o, c0], m2[k, o, c0 + 1], m2[k, o, c0 + 2], m2[k, o, c0 + 3] = q0, q1, q2, q3
        for c in range(c4, n_ch):
            x = slab[c, a:b]
            s = 0.0
            for r in range(b - a):
                if ok[a + r]:
                    s += x[r]
            u = s / n
            q = 0.0
            for r in range(b - a):
                if ok[a + r]:
                    d = x[r] - u
                    q += d * d
            mean[k, o, c] = u
            m2[k, o, c] = q


@njit(cache=True, nogil=True)
def block_moments_kernel(Y, ok, chunk, count, mean, m2, bad):
    """Two-pass moments of every chunk of a block, and its non-finite check, in one pass over
    ``Y`` (n_out, n_ch, B).

    Chunk ``k`` holds realisations ``k chunk .. min((k + 1) chunk, B) - 1``; those whose ``ok``
    is set enter its ``count[k]``, ``mean[k]`` and ``m2[k]`` (n_out, n_ch): per time and channel
    the sum in the realisation index's order, so the result depends only on the chunk's data.
    ``bad[r] = 1`` where realisation ``r`` has a non-finite output anywhere (its sums are then
    not to be used: the caller clears ``ok`` and calls again). Each output time's slab is summed
    from the cache (:func:`slab_moments`), where the block is read once.
    """
    n_out, n_ch, B = Y.shape
    chunk_counts(ok, chunk, count)
    finite = np.zeros(B)
    for o in range(n_out):
        slab_moments(Y[o], o, ok, chunk, count, mean, m2, finite)
    for r in range(B):
        bad[r] = 0 if finite[r] == 0.0 else 1


@njit(cache=True, nogil=True)
def chunk_comoments_kernel(Y, a, b, ok, mean, cov_rows, cov2_rows, coarse, co, co2):
    """Co-moments about the chunk's ``mean`` (n_out, n_ch) over realisations ``a..b-1`` of ``Y``
    whose ``ok`` is set: ``co`` (n_pairs, n_out) of channel pairs at equal times, ``co2``
    (n_pairs2, n_c, n_c) at the ``coarse`` output times. Sequential in the realisation index."""
    for k in range(cov_rows.shape[0]):
        p, q = cov_rows[k, 0], cov_rows[k, 1]
        for o in range(Y.shape[0]):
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


@njit(cache=True, nogil=True)
def chan_merge_kernel(mean, m2, c_mean, c_m2, w, f, delta):
    """Chan's pairwise rule in place over flat arrays, in one pass: ``delta = c_mean - mean``,
    ``m2 += c_m2 + delta delta w`` and ``mean += delta f`` (``w = n_a n_b / n``, ``f = n_b / n``).
    Each entry takes NumPy's operations in NumPy's order (no contraction: fastmath is off), so
    the numbers are those of the array expressions, without their five temporaries. ``delta``
    is written only if it has ``mean``'s size (the co-moments need it; pass an empty array)."""
    keep = delta.size == mean.size
    for i in range(mean.size):
        d = c_mean[i] - mean[i]
        if keep:
            delta[i] = d
        m2[i] += c_m2[i] + d * d * w
        mean[i] += d * f
