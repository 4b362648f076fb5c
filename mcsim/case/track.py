"""The deterministic part of the track: the mean profile h_m(x) (conventions §4).

``h_m(x) = slope x + amplitude sin(2 pi x / wavelength) + sum_i c_i x^i``, evaluated as a function
(never as the paper's truncated Taylor polynomial, which loses all precision once the sine's
argument is large), plus a measured profile where the case gives one (``profile.mean.table``):
the table's elevations and the slopes of its cubic spline (not-a-knot) at its equally spaced
points, interpolated by the cubic Hermite polynomials the kernels evaluate too. The vehicle feels
``h_m(x_c(t)) - h_m(a_0)``: the input is measured from the start point.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import polynomial as npoly

from .config import MeanProfileSpec

__all__ = ["MeanProfile"]


class MeanProfile:
    """Mean runway elevation and slope as functions of the runway coordinate x (m)."""

    def __init__(self, spec: MeanProfileSpec):
        self.spec = spec
        # coefficients of x^0, x^1, ... (the slope is the x^1 term), of the slope, and the
        # sinusoid's wavenumber (0 without one): what the kernels evaluate
        poly = np.zeros(max(2, len(spec.polynomial) + 1))
        poly[1] += spec.slope
        poly[1 : len(spec.polynomial) + 1] += np.asarray(spec.polynomial, dtype=float)
        self.coefficients = poly
        self.slope_coefficients = npoly.polyder(poly)
        self.wavenumber = 2.0 * np.pi / spec.wavelength if spec.amplitude != 0.0 else 0.0
        # a measured profile: (x0, dx, heights, slopes) on its grid, for the Hermite cubics
        self.table: tuple[float, float, np.ndarray, np.ndarray] | None = None
        if spec.table is not None:
            from scipy.interpolate import CubicSpline  # here: scipy.interpolate costs every command 0.3 s to import

            from .profile_table import read_mean_table

            x, h, _ = read_mean_table(spec.table, spec.table_sha256)
            slopes = CubicSpline(x, h)(x, 1)
            self.table = (float(x[0]), float(x[1] - x[0]), np.ascontiguousarray(h), np.ascontiguousarray(slopes))

    @property
    def is_flat(self) -> bool:
        return not np.any(self.coefficients) and self.spec.amplitude == 0.0 and self.table is None

    def _table(self, x, derivative: bool):
        assert self.table is not None
        x0, dx, h, s = self.table
        u = np.clip((x - x0) / dx, 0.0, h.size - 1.0)
        i = np.minimum(np.floor(u).astype(np.int64), h.size - 2)
        t = u - i
        t2, t3 = t * t, t * t * t
        if not derivative:
            value = (2 * t3 - 3 * t2 + 1) * h[i] + (-2 * t3 + 3 * t2) * h[i + 1]
            return value + ((t3 - 2 * t2 + t) * s[i] + (t3 - t2) * s[i + 1]) * dx
        rate = ((6 * t2 - 6 * t) * h[i] + (-6 * t2 + 6 * t) * h[i + 1]) / dx
        return rate + (3 * t2 - 4 * t + 1) * s[i] + (3 * t2 - 2 * t) * s[i + 1]

    def height(self, x):
        """h_m(x) (m)."""
        x = np.asarray(x, dtype=float)
        out = npoly.polyval(x, self.coefficients)
        if self.wavenumber:
            out = out + self.spec.amplitude * np.sin(self.wavenumber * x)
        if self.table is not None:
            out = out + self._table(x, False)
        return out

    def slope(self, x):
        """dh_m/dx."""
        x = np.asarray(x, dtype=float)
        out = npoly.polyval(x, self.slope_coefficients) + 0.0 * x
        if self.wavenumber:
            out = out + self.spec.amplitude * self.wavenumber * np.cos(self.wavenumber * x)
        if self.table is not None:
            out = out + self._table(x, True)
        return out
