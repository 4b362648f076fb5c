"""The deterministic part of the track: the mean profile h_m(x) (conventions §4).

``h_m(x) = slope x + amplitude sin(2 pi x / wavelength) + sum_i c_i x^i``, evaluated as a function
(never as the paper's truncated Taylor polynomial, which loses all precision once the sine's
argument is large). The vehicle feels ``h_m(x_c(t)) - h_m(a_0)``: the input is measured from the
start point.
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

    @property
    def is_flat(self) -> bool:
        return not np.any(self.coefficients) and self.spec.amplitude == 0.0

    def height(self, x):
        """h_m(x) (m)."""
        x = np.asarray(x, dtype=float)
        out = npoly.polyval(x, self.coefficients)
        if self.wavenumber:
            out = out + self.spec.amplitude * np.sin(self.wavenumber * x)
        return out

    def slope(self, x):
        """dh_m/dx."""
        x = np.asarray(x, dtype=float)
        out = npoly.polyval(x, self.slope_coefficients) + 0.0 * x
        if self.wavenumber:
            out = out + self.spec.amplitude * self.wavenumber * np.cos(self.wavenumber * x)
        return out
