"""The map driver: linear contact, one composed map per output interval (:mod:`mcsim.engine.composed_maps`)."""

from __future__ import annotations

import numpy as np
from numba import njit

from .moments import chunk_counts, folded_slab_moments

__all__ = ["integrate_composed", "input_maps", "window_rows"]


@njit(cache=True, nogil=True)
def input_maps(G, H):
    """``M[k] = G[k] @ H[k]`` for stacks ``G (n, N, P)`` and ``H (n, P, Q)``: the numbers of
    ``np.einsum("kNp,kpq->kNq", G, H)`` (each entry summed over ``p`` in order from +0, no fused
    multiply-add; checked on the built-in cases), skipping the zeros of ``H`` (the trace weights
    fill a quarter to a half of it). A skipped product is a signed zero, which leaves a sum that
    starts at +0 unchanged, unless ``G`` holds an infinity or a NaN: then nothing is skipped."""
    n, N, P = G.shape
    Q = H.shape[2]
    M = np.zeros((n, N, Q))
    finite = True
    for k in range(n):
        for i in range(N):
            for p in range(P):
                if not np.isfinite(G[k, i, p]):
                    finite = False
    for k in range(n):
        for p in range(P):
            for q in range(Q):
                h = H[k, p, q]
                if h != 0.0 or not finite:
                    for i in range(N):
                        M[k, i, q] += G[k, i, p] * h
    return M


@njit(cache=True, nogil=True)
def window_rows(j, weights, width):
    """Rows ``(M, 2 width)`` on a trace window ``[h[first..first+width), h'[...]]`` from each
    point's Hermite weights ``(M, 4)`` of ``(h[i0], h'[i0], h[i0+1], h'[i0+1])``, ``j = i0 -
    first``: heights at columns ``j`` and ``j + 1``, slopes ``width`` further. Each entry is
    ``+0`` plus at most one weight: the numbers of ``np.add.at``, which took 36-90 ms of a
    landing's preparation (25-32 ms this way, its allocations included). A ``j`` outside
    ``[0, width - 2]`` raises, where NumPy would raise or wrap."""
    M = j.size
    out = np.zeros((M, 2 * width))
    for m in range(M):
        c = j[m]
        if c < 0 or c > width - 2:
            raise IndexError("a point's trace cell lies outside its window")
        out[m, c] += weights[m, 0]
        out[m, width + c] += weights[m, 1]
        out[m, c + 1] += weights[m, 2]
        out[m, width + c + 1] += weights[m, 3]
    return out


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
def _map_outputs(o, S, p, d, maps, gear_load, F, rec, sums):
    """Outputs at ``t_o``: the channels into ``rec.Y[o]`` (or into its one slab, which then
    only the chunk ``sums`` read), the linear tyre force (the last row) into ``F`` and its
    lift-off flags."""
    n_ch = maps.ncols.size - 1
    slab = rec.Y[o % rec.Y.shape[0]]
    for c in range(n_ch):
        _map_row(slab[c], o, c, S, p, d, maps)
    _map_row(F, o, n_ch, S, p, d, maps)
    for r in range(F.size):
        if F[r] > gear_load:
            rec.liftoff[o, r] = 1
            rec.lifted[r] = 1
    if sums.count.size:
        folded_slab_moments(slab, o, sums.ok, sums.chunk, sums.count, sums.mean, sums.m2)


@njit(cache=True, nogil=True)
def integrate_composed(maps, road, gear_load, rec, sums):
    """The block's outputs by the composed maps: per interval one ``N x N`` and one
    ``N x 2 width`` product per realisation, in a fixed order (results do not depend on the
    block size). Lift-off is checked at the output times. With ``sums`` not empty
    (:class:`~mcsim.kernels.inputs.ChunkSums`) each output's chunk moments are folded while it is
    in the cache, and ``rec.Y`` may hold one output time only: a block's outputs, ten times
    the maps' size, then never travel to memory and back."""
    R, M = maps.R, maps.M
    n_seg, N = R.shape[0], R.shape[1]
    n_in = M.shape[2]
    width = n_in // 2
    TR, TS = road.height, road.slope
    B = TR.shape[1]
    S = np.zeros((2, N, B))  # the state before and after an interval (one array: no aliasing doubt)
    d = np.empty((n_in, B))
    F = np.empty(B)
    if sums.count.size:
        chunk_counts(sums.ok, sums.chunk, sums.count)
    _window(TR, TS, maps.first[0], width, d)
    _map_outputs(0, S, 0, d, maps, gear_load, F, rec, sums)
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
        _map_outputs(k + 1, S, dst, d, maps, gear_load, F, rec, sums)
