"""Level crossings (:mod:`mcsim.ensemble.barriers`): five series per barrier, counted at every step."""

from __future__ import annotations

from numba import njit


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
