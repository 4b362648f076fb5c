"""Sampling random runway profiles from a PSD (conventions §4).

Spectral representation, evaluated by one real FFT per trace (O(n log n)):

``h_0(x) = sum_k sqrt(v_k) (a_k cos(W_k x) + b_k sin(W_k x))``,  ``a_k, b_k ~ N(0, 1)`` independent,

on ``W_k = k dW``, ``dW = 2 pi / P``, where ``v_k = int_{cell k} Phi`` over both signs of W is the
exact share of variance of the cell around ``W_k``. With Gaussian coefficients (not random phases
of fixed amplitude) the trace is exactly Gaussian; its variance is exactly the PSD's variance
up to the Nyquist wavenumber, and its correlation is the PSD's correlation made periodic with
period ``P``, which is chosen to exceed the trace length by many correlation lengths.

Non-homogeneous profiles are uniformly modulated (an evolutionary PSD with ``a(W, x) = e(x)``):
``h_R(x) = e(x) h_0(x)``, with local variance ``e(x)^2 sigma^2``.

The grid follows from the PSD: the Nyquist wavenumber ``pi / dx`` must reach the band that
carries 99.9 % of the variance (otherwise the grid aliases and is refused); by default
``dx`` is a quarter of that limit, so that cubic Hermite interpolation between grid points
(values and exact spectral slopes) is accurate wherever the simulator asks.

Trace ``k`` of master seed ``s`` draws from ``numpy.random.default_rng(SeedSequence([k, s]))``:
the same traces whatever the count, order or chunking.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.fft

from ..case.psd import Envelope, RoughnessPSD
from ..support.budget import check_memory, check_steps
from ..support.errors import MCSimError

__all__ = ["ProfileSampler", "trace_generator", "hermite_evaluate", "VARIANCE_FRACTION"]

VARIANCE_FRACTION = 0.999  # the band the grid must resolve without aliasing


def trace_generator(index: int, seed: int) -> np.random.Generator:
    """The random stream of trace (or realisation) ``index`` under master ``seed``."""
    return np.random.default_rng(np.random.SeedSequence([int(index), int(seed)]))


MAX_SEED = 2**63 - 1  # result files store the seed as a 64-bit integer


def check_seed(seed) -> int:
    """A master seed: an integer in ``[0, 2**63 - 1]`` (one line naming ``seed`` otherwise)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= MAX_SEED:
        raise MCSimError(f"seed = {seed!r}: accepted an integer in [0, 2**63 - 1]")
    return int(seed)


@dataclass(frozen=True)
class _Spectrum:
    n_fft: int
    dW: float
    W: np.ndarray  # k dW, k = 0..n_fft/2
    amplitude: np.ndarray  # sqrt(v_k)
    weight: np.ndarray  # the draws' complex weights in the height's inverse transform
    slope_weight: np.ndarray  # and in the slope's


class ProfileSampler:
    """Draws traces of a (possibly modulated) Gaussian roughness on a uniform grid.

    Parameters
    ----------
    psd : RoughnessPSD
    envelope : Envelope, optional
        Uniform modulation e(x); default none.
    x_start, x_end : float
        The stretch of runway (m) the traces cover; the grid's last point is at or beyond x_end.
    dx : float, optional
        Grid spacing (m). Default: a quarter of the aliasing limit ``pi / W_0.999``.

    Attributes
    ----------
    x : grid positions (m); dx; band : ``W_0.999`` (rad/m); captured_variance : the variance
    the grid represents (the PSD's below Nyquist).
    """

    def __init__(self, psd: RoughnessPSD, envelope: Envelope | None = None, *, x_start: float, x_end: float, dx: float | None = None):
        if not (math.isfinite(x_start) and math.isfinite(x_end)) or not x_end > x_start:
            raise MCSimError(f"profile length = {x_end - x_start!r} m: accepted a length > 0")
        self.psd = psd
        self.envelope = envelope or Envelope()
        self.band = psd.band(VARIANCE_FRACTION)
        dx_max = math.pi / self.band
        if dx is None:
            dx = dx_max / 4.0
        if not (isinstance(dx, (int, float)) and math.isfinite(dx) and dx > 0):
            raise MCSimError(f"profile dx = {dx!r} m: accepted a number > 0")
        if dx > dx_max * (1 + 1e-12):
            raise MCSimError(
                f"profile dx = {dx:g} m aliases the roughness: 99.9% of its variance lies below "
                f"W = {self.band:.6g} rad/m; accepted dx <= pi/W = {dx_max:.6g} m"
            )
        self.dx = float(dx)
        self.x_start = float(x_start)
        points = (x_end - x_start) / self.dx + 1
        span_points = points + psd.correlation_length / self.dx
        check_steps("profile dx", dx, points, "profile_points", f"trace length {x_end - x_start:g} m / dx; raise dx or shorten")
        check_steps("profile dx", dx, span_points, "profile_points", f"FFT period of {span_points * self.dx:g} m / dx; raise dx")
        # the spectrum, the grid and one trace with its slope and FFT workspace
        check_memory(f"a profile of {points:.3g} points (dx = {dx:g} m)", 8.0 * (4 * points + 6 * span_points))
        self.n = int(math.ceil((x_end - x_start) / self.dx - 1e-9)) + 1
        self.x = self.x_start + self.dx * np.arange(self.n)
        # period: the trace plus many correlation lengths, so the periodic correlation is exact
        # on every lag within the trace
        span = (self.n - 1) * self.dx + psd.correlation_length
        # an even length (the Nyquist term is real) with only the factors 2, 3, 5: the next
        # 5-smooth number plus one can carry a large prime (3125 + 1 = 2 x 3 x 521), whose
        # transform costs ten times as much
        n_fft = scipy.fft.next_fast_len(int(math.ceil(span / self.dx)) + 1, real=True)
        while n_fft % 2:
            n_fft = scipy.fft.next_fast_len(n_fft + 1, real=True)
        dW = 2.0 * math.pi / (n_fft * self.dx)
        k = np.arange(n_fft // 2 + 1)
        W = k * dW
        edges = np.concatenate([[0.0], (k[:-1] + 0.5) * dW, [W[-1]]])
        # both signs of W: twice the one-sided cell integral
        cells = 2.0 * np.diff(psd.cumulative(edges))
        cells = np.maximum(cells, 0.0)
        amplitude = np.sqrt(cells)
        # irfft(C)[m] = (1/N) [C_0 + 2 Re sum_{0<k<N/2} C_k e^{2 pi i k m / N} + C_{N/2} (-1)^m]
        scale = np.full(W.size, 0.5 * n_fft)
        scale[0] = scale[-1] = n_fft
        # the grid starts at x_start, not at 0; weights once per sampler, not per trace
        weight = amplitude * scale * np.exp(1j * W * self.x_start)
        slope_weight = 1j * W * weight
        slope_weight[-1] = 0.0  # the Nyquist term has no slope on the grid; it carries ~no variance
        self._spec = _Spectrum(n_fft=n_fft, dW=dW, W=W, amplitude=amplitude, weight=weight, slope_weight=slope_weight)
        self.captured_variance = float(cells.sum())

    @property
    def n_fft(self) -> int:
        return self._spec.n_fft

    def standard_normals(self, index: int, seed: int) -> np.ndarray:
        """The ``2 x (n_fft/2 + 1)`` normal draws of trace ``index`` (its whole randomness)."""
        return trace_generator(index, seed).standard_normal((2, self._spec.W.size))

    def homogeneous(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(h_0, h_0')`` on the grid from draws ``z`` of shape ``(..., 2, n_fft/2 + 1)``."""
        sp = self._spec
        N = sp.n_fft
        zc = z[..., 0, :] - 1j * z[..., 1, :]
        C = sp.weight * zc
        # a real transform reads only the real part of the DC and Nyquist terms, which is what
        # their cosine-plus-sine pair contributes on the grid
        C[..., 0] = C[..., 0].real
        C[..., -1] = C[..., -1].real
        h = scipy.fft.irfft(C, n=N, axis=-1)[..., : self.n]
        zc *= sp.slope_weight  # the DC term has no slope (W = 0), nor the Nyquist term
        dh = scipy.fft.irfft(zc, n=N, axis=-1)[..., : self.n]
        return h, dh

    def direct(self, z: np.ndarray, x) -> tuple[np.ndarray, np.ndarray]:
        """``(h_0, h_0')`` of one trace's draws ``z`` (``2 x (n_fft/2+1)``) summed directly at
        arbitrary positions ``x``: O(n_fft) per point, the reference the grid interpolation is
        checked against."""
        sp = self._spec
        x = np.asarray(x, dtype=float)
        arg = np.multiply.outer(x, sp.W)
        cos, sin = np.cos(arg), np.sin(arg)
        a, b = sp.amplitude * z[0], sp.amplitude * z[1]
        # the Nyquist pair is represented on the grid by its cosine part only (see homogeneous)
        b = b.copy()
        b[-1] = 0.0
        a_ny = a[-1] * np.cos(sp.W[-1] * self.x_start) + z[1, -1] * sp.amplitude[-1] * np.sin(sp.W[-1] * self.x_start)
        a = a.copy()
        a[-1] = 0.0
        h = cos @ a + sin @ b + a_ny * np.cos(sp.W[-1] * (x - self.x_start))
        dh = (sin * -sp.W) @ a + (cos * sp.W) @ b
        return h, dh

    def sample(self, indices, seed: int, *, chunk: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """Random parts ``(h_R, h_R')`` of traces ``indices`` (shape ``(len(indices), n)``).

        Traces are transformed ``chunk`` at a time, so the working memory beyond the output is
        that of ``chunk`` spectra whatever the count.
        """
        seed = check_seed(seed)
        indices = np.atleast_1d(np.asarray(indices, dtype=np.int64))
        h = np.empty((len(indices), self.n))
        dh = np.empty((len(indices), self.n))
        if self.envelope.is_uniform:
            e = de = None
        else:
            e, de = self.envelope(self.x)
        for a in range(0, len(indices), chunk):
            sel = indices[a : a + chunk]
            z = np.empty((len(sel), 2, self._spec.W.size))
            for j, k in enumerate(sel):  # the same stream as standard_normals, without copies
                trace_generator(int(k), seed).standard_normal(out=z[j])
            h0, dh0 = self.homogeneous(z)
            if e is None:
                h[a : a + len(sel)], dh[a : a + len(sel)] = h0, dh0
            else:
                h[a : a + len(sel)] = e * h0
                dh[a : a + len(sel)] = de * h0 + e * dh0
        return h, dh

    def local_variance(self) -> np.ndarray:
        """Exact variance of the sampled process at each grid point: ``e(x)^2 * captured``."""
        e, _ = self.envelope(self.x)
        return e**2 * self.captured_variance


def hermite_evaluate(x0: float, dx: float, h: np.ndarray, slope: np.ndarray, x):
    """Cubic Hermite interpolation of grid values ``h`` and slopes ``slope`` at positions ``x``.

    ``h`` and ``slope`` have the grid on their last axis; returns ``(value, derivative)`` with
    shape ``h.shape[:-1] + np.shape(x)``. Positions must lie on the grid's span.
    """
    x = np.asarray(x, dtype=float)
    n = h.shape[-1]
    u = (x - x0) / dx
    if np.any(u < -1e-9) or np.any(u > n - 1 + 1e-9):
        raise MCSimError(f"profile evaluated at x outside its grid [{x0:g}, {x0 + (n - 1) * dx:g}] m")
    i = np.clip(np.floor(u).astype(np.int64), 0, n - 2)
    t = u - i
    t2, t3 = t * t, t * t * t
    h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2
    d00, d10, d01, d11 = 6 * t2 - 6 * t, 3 * t2 - 4 * t + 1, -6 * t2 + 6 * t, 3 * t2 - 2 * t
    y0, y1 = h[..., i], h[..., i + 1]
    m0, m1 = slope[..., i] * dx, slope[..., i + 1] * dx
    value = h00 * y0 + h10 * m0 + h01 * y1 + h11 * m1
    deriv = (d00 * y0 + d10 * m0 + d01 * y1 + d11 * m1) / dx
    return value, deriv
