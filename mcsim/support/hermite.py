"""Cubic Hermite interpolation on a uniform grid, compiled once for the kernels: the one
definition of the weights that the runway traces (:func:`mcsim.kernels._road`) and the residual
compliance table (:func:`mcsim.model.residual.residual_at_scalar`) are read with."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["hermite_weights"]


@njit(cache=True, nogil=True)
def hermite_weights(u, n, dx):
    """Cell and weights at ``u`` grid spacings from the first of ``n`` nodes ``dx`` apart.

    Returns ``(i, w00, w10, w01, w11, d00, d10, d01, d11)``: the value is
    ``w00 f[i] + w10 f'[i] + w01 f[i+1] + w11 f'[i+1]`` and its derivative the same with the
    ``d`` weights. Beyond either end the end cell's cubic continues.
    """
    i = int(np.floor(u))
    if i < 0:
        i = 0
    if i > n - 2:
        i = n - 2
    s = u - i
    s2 = s * s
    s3 = s2 * s
    w00, w10, w01, w11 = 2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * dx, -2 * s3 + 3 * s2, (s3 - s2) * dx
    d00, d10, d01, d11 = (6 * s2 - 6 * s) / dx, 3 * s2 - 4 * s + 1, (-6 * s2 + 6 * s) / dx, 3 * s2 - 2 * s
    return i, w00, w10, w01, w11, d00, d10, d01, d11
