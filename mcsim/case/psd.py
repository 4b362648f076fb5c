"""Roughness PSD models and modulation envelopes (conventions §4).

Convention everywhere: **two-sided** wavenumber PSD ``Phi(W)`` in W (rad/m) on (-inf, inf), so
that the variance is ``int Phi dW`` and the correlation ``R(xi) = int Phi(W) cos(W xi) dW``.
Families given in another convention are converted once, here:

* ISO 8608 gives a one-sided displacement PSD ``G_d(n)`` in n (cycles/m):
  ``int_0^inf G_d dn = int_-inf^inf Phi dW`` with ``W = 2 pi n`` gives ``Phi(W) = G_d(|W| / 2 pi) / (4 pi)``.

Every model knows its variance, its cumulative ``int_0^W Phi`` (used to give each FFT cell its
exact share of variance), the band that carries a given fraction of the variance, and its
correlation function (closed form for the Gaussian, quadrature otherwise).
"""

from __future__ import annotations

import hashlib
import io
import math
import warnings

import numpy as np
from scipy.special import erf, erfinv

from ..support.errors import CaseError, MCSimError
from ..support.inputs import read_input

ISO8608_CLASSES = "ABCDEFGH"
_MAX_TABLE_BYTES = 64 * 2**20  # a PSD table is a few thousand rows; a larger file is a wrong path

__all__ = [
    "ISO8608_CLASSES",
    "RoughnessPSD",
    "GaussianRoughness",
    "ISO8608Roughness",
    "TabulatedRoughness",
    "psd_model",
    "Envelope",
    "iso8608_class_G0",
    "iso8608_class_range",
]


def iso8608_class_G0(road_class: str) -> float:
    """Geometric-mean ``G_d(n0)`` (m^3) of an ISO 8608 class: 16e-6 for A, times 4 per class."""
    return 16e-6 * 4.0 ** ISO8608_CLASSES.index(road_class)


def iso8608_class_range(road_class: str) -> tuple[float, float]:
    """``(lower, upper)`` limits of ``G_d(n0)`` for a class (A has no lower, H no upper limit)."""
    g = iso8608_class_G0(road_class)
    lower = 0.0 if road_class == "A" else g / 2.0
    upper = math.inf if road_class == "H" else g * 2.0
    return lower, upper


class RoughnessPSD:
    """Base class: a two-sided, even wavenumber PSD with finite variance."""

    kind = "base"

    def __call__(self, W):
        """``Phi(W)`` (m^3/rad) at wavenumbers ``W`` (rad/m), even in W."""
        raise NotImplementedError

    def cumulative(self, W):
        """``int_0^W Phi(u) du`` for ``W >= 0`` (half the variance as W -> inf)."""
        raise NotImplementedError

    @property
    def variance(self) -> float:
        raise NotImplementedError

    @property
    def correlation_length(self) -> float:
        """A length beyond which the correlation is negligible at the 1e-6 level (m)."""
        raise NotImplementedError

    def band(self, fraction: float = 0.999) -> float:
        """The wavenumber ``W_f`` with ``int_{-W_f}^{W_f} Phi = fraction * variance`` (rad/m)."""
        target = 0.5 * fraction * self.variance
        lo, hi = 0.0, 1.0
        while self.cumulative(hi) < target:
            hi *= 2.0
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.cumulative(mid) < target else (lo, mid)
            if hi - lo < 1e-13 * hi:
                break
        return hi

    def correlation(self, xi):
        """``R(xi) = 2 int_0^inf Phi(W) cos(W xi) dW`` by adaptive quadrature."""
        xi = np.atleast_1d(np.asarray(xi, dtype=float))
        out = np.empty_like(xi)
        for i, x in enumerate(xi):
            out[i] = 2.0 * sum(self._segment_integral(a, b, abs(x)) for a, b in self._segments())
        return out

    def segments(self) -> list:
        """``[(a, b), ...]``: the wavenumber intervals (rad/m, W >= 0) on which ``Phi`` is nonzero
        and smooth (its band, or the intervals between tabulated points)."""
        return list(self._segments())

    def _segments(self):
        raise NotImplementedError

    def _segment_integral(self, a, b, x):
        from scipy.integrate import quad  # here: importing scipy.integrate costs every command 0.2-0.4 s

        if x == 0.0:
            return quad(self, a, b, limit=400, epsabs=0.0, epsrel=1e-11)[0]
        return quad(self, a, b, weight="cos", wvar=x, limit=400, epsabs=0.0, epsrel=1e-10)[0]

    def describe(self) -> dict:
        """Plain parameters for file attributes."""
        raise NotImplementedError


class GaussianRoughness(RoughnessPSD):
    """``Phi(W) = A_r exp(-k_r W^2)``: variance ``A_r sqrt(pi/k_r)``,
    correlation ``A_r sqrt(pi/k_r) exp(-xi^2 / (4 k_r))``."""

    kind = "gaussian"

    def __init__(self, A_r: float, k_r: float):
        self.A_r, self.k_r = float(A_r), float(k_r)

    def __call__(self, W):
        return self.A_r * np.exp(-self.k_r * np.asarray(W, dtype=float) ** 2)

    def cumulative(self, W):
        return 0.5 * self.variance * erf(math.sqrt(self.k_r) * np.asarray(W, dtype=float))

    @property
    def variance(self) -> float:
        return self.A_r * math.sqrt(math.pi / self.k_r)

    @property
    def correlation_length(self) -> float:
        # exp(-xi^2 / (4 k_r)) < 1e-6 beyond xi = sqrt(4 k_r ln 1e6)
        return math.sqrt(4.0 * self.k_r * math.log(1e6))

    def band(self, fraction: float = 0.999) -> float:
        return float(erfinv(fraction) / math.sqrt(self.k_r))

    def correlation_reach(self, eps: float) -> float:
        """The lag beyond which ``R(xi) < eps R(0)`` (m)."""
        return math.sqrt(4.0 * self.k_r * math.log(1.0 / eps))

    def correlation(self, xi):
        xi = np.asarray(xi, dtype=float)
        return self.variance * np.exp(-(xi**2) / (4.0 * self.k_r))

    def describe(self) -> dict:
        return {"kind": self.kind, "A_r": self.A_r, "k_r": self.k_r, "formula": "Phi(W) = A_r exp(-k_r W^2), two-sided, W in rad/m"}


class ISO8608Roughness(RoughnessPSD):
    """ISO 8608 ``G_d(n) = G0 (n/n0)^-w`` on ``[n_min, n_max]`` (one-sided, cycles/m), as a
    two-sided rad/m PSD ``Phi(W) = G_d(|W|/2pi) / (4 pi)``."""

    kind = "iso8608"

    def __init__(
        self,
        G0: float,
        waviness: float = 2.0,
        n0: float = 0.1,
        n_min: float = 0.011,
        n_max: float = 2.83,
        road_class: str | None = None,
    ):
        self.G0, self.w, self.n0 = float(G0), float(waviness), float(n0)
        self.n_min, self.n_max = float(n_min), float(n_max)
        self.road_class = road_class

    def G_d(self, n):
        """The one-sided ISO displacement PSD (m^3) at n (cycles/m), zero outside the band."""
        n = np.abs(np.asarray(n, dtype=float))
        inside = (n >= self.n_min) & (n <= self.n_max)
        safe = np.where(inside, n, self.n0)
        return np.where(inside, self.G0 * (safe / self.n0) ** (-self.w), 0.0)

    def __call__(self, W):
        return self.G_d(np.asarray(W, dtype=float) / (2.0 * math.pi)) / (4.0 * math.pi)

    def _one_sided_integral(self, n):
        """int_{n_min}^{clip(n)} G_d dn."""
        n = np.clip(np.asarray(n, dtype=float), self.n_min, self.n_max)
        c = self.G0 * self.n0**self.w
        if self.w == 1.0:
            return c * np.log(n / self.n_min)
        return c * (n ** (1.0 - self.w) - self.n_min ** (1.0 - self.w)) / (1.0 - self.w)

    def cumulative(self, W):
        # int_0^W Phi dW' = 1/2 int_0^{W/2pi} G_d dn
        return 0.5 * self._one_sided_integral(np.asarray(W, dtype=float) / (2.0 * math.pi))

    @property
    def variance(self) -> float:
        return float(self._one_sided_integral(self.n_max))

    @property
    def correlation_length(self) -> float:
        # a sharply band-limited power law decorrelates like (2 pi n_min xi)^-2: below 1e-4 of the
        # variance beyond twenty of its longest wavelengths
        return 20.0 / self.n_min

    def _segments(self):
        return [(2 * math.pi * self.n_min, 2 * math.pi * self.n_max)]

    def describe(self) -> dict:
        return {
            "kind": self.kind,
            "road_class": self.road_class or "",
            "G0": self.G0,
            "waviness": self.w,
            "n0": self.n0,
            "n_min": self.n_min,
            "n_max": self.n_max,
            "formula": "G_d(n) = G0 (n/n0)^-w one-sided in cycles/m on [n_min, n_max]; Phi(W) = G_d(|W|/2pi)/(4pi) two-sided in rad/m",
        }


class TabulatedRoughness(RoughnessPSD):
    """A PSD through tabulated points (two-sided, rad/m after conversion), a power law between
    neighbouring points and zero outside the table."""

    kind = "table"

    sha256: str | None = None  # the digest of the file it was read from

    def __init__(self, W, Phi, source: str = ""):
        W, Phi = np.asarray(W, dtype=float), np.asarray(Phi, dtype=float)
        self.W, self.Phi, self.source = W, Phi, source
        self.slope = np.diff(np.log(Phi)) / np.diff(np.log(W))
        seg = np.array([self._power_integral(W[i], Phi[i], self.slope[i], W[i + 1]) for i in range(len(W) - 1)])
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])

    @staticmethod
    def _power_integral(Wa, Pa, s, Wb):
        """int_{Wa}^{Wb} Pa (W/Wa)^s dW."""
        if abs(s + 1.0) < 1e-12:
            return Pa * Wa * math.log(Wb / Wa)
        return Pa * Wa / (s + 1.0) * ((Wb / Wa) ** (s + 1.0) - 1.0)

    @classmethod
    def from_file(cls, path: str, convention: str = "two-sided-rad", sha256: str | None = None) -> TabulatedRoughness:
        """Read a table; with ``sha256`` (recorded when its case loaded) the file must still have it."""
        key = "profile.psd.file"
        try:
            raw = read_input(path, f"case key '{key}': the file", _MAX_TABLE_BYTES)
        except MCSimError as exc:
            raise CaseError(str(exc)) from None
        digest = hashlib.sha256(raw).hexdigest()
        if sha256 is not None and digest != sha256:
            raise CaseError(
                f"case key '{key}' = {path!r}: the file changed since the case was loaded "
                f"(sha256 {sha256[:12]}... recorded, {digest[:12]}... now)"
            )
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # an empty file is reported below, not as a warning
                data = np.loadtxt(io.StringIO(raw.decode("utf-8-sig")), delimiter=",", comments="#", ndmin=2)
        except (ValueError, UnicodeDecodeError) as exc:
            raise CaseError(
                f"case key '{key}' = {path!r}: accepted a CSV of two numeric columns "
                f"(wavenumber, PSD); reading failed: {' '.join(str(exc).split())}"
            ) from None
        if data.shape[1] != 2 or data.shape[0] < 2:
            raise CaseError(
                f"case key '{key}' = {path!r}: accepted a CSV of two numeric columns and at least two rows, got shape {data.shape}"
            )
        x, y = data[:, 0], data[:, 1]
        if not (np.all(np.isfinite(data)) and np.all(x > 0) and np.all(np.diff(x) > 0) and np.all(y > 0)):
            raise CaseError(
                f"case key '{key}' = {path!r}: accepted finite rows with wavenumbers > 0 strictly increasing and PSD values > 0"
            )
        if convention == "one-sided-cycles":
            x, y = 2.0 * math.pi * x, y / (4.0 * math.pi)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # judged just below
            table = cls(x, y, source=path)
        if not (math.isfinite(table.variance) and np.all(np.isfinite(table._cum)) and np.all(np.isfinite(table.slope))):
            raise CaseError(
                f"case key '{key}' = {path!r}: the PSD's integral (the roughness variance) is not finite in double "
                "precision; accepted a table whose variance is a finite number"
            )
        table.sha256 = digest
        return table

    def __call__(self, W):
        W = np.abs(np.asarray(W, dtype=float))
        i = np.clip(np.searchsorted(self.W, W, side="right") - 1, 0, len(self.W) - 2)
        inside = (W >= self.W[0]) & (W <= self.W[-1])
        safe = np.where(inside, W, self.W[0])
        return np.where(inside, self.Phi[i] * (safe / self.W[i]) ** self.slope[i], 0.0)

    def cumulative(self, W):
        W = np.clip(np.asarray(W, dtype=float), self.W[0], self.W[-1])
        i = np.clip(np.searchsorted(self.W, W, side="right") - 1, 0, len(self.W) - 2)
        partial = np.vectorize(self._power_integral)(self.W[i], self.Phi[i], self.slope[i], W)
        return self._cum[i] + partial

    @property
    def variance(self) -> float:
        return 2.0 * float(self._cum[-1])

    @property
    def correlation_length(self) -> float:
        return 20.0 * 2.0 * math.pi / self.W[0]

    def _segments(self):
        return list(zip(self.W[:-1], self.W[1:]))

    def describe(self) -> dict:
        return {
            "kind": self.kind,
            "file": self.source,
            "points": len(self.W),
            "formula": "power law between tabulated (W rad/m, Phi two-sided) points",
        }


def psd_model(spec) -> RoughnessPSD:
    """The :class:`RoughnessPSD` of a ``[profile.psd]`` spec (:mod:`mcsim.case.config`), by its ``kind``."""
    kind = getattr(spec, "kind", None)
    if kind == "gaussian":
        return GaussianRoughness(spec.A_r, spec.k_r)
    if kind == "iso8608":
        G0 = spec.G0 if spec.G0 is not None else iso8608_class_G0(spec.road_class)
        return ISO8608Roughness(
            G0, spec.waviness, spec.n0, spec.n_min, spec.n_max, road_class=None if spec.G0 is not None else spec.road_class
        )
    if kind == "table":
        return TabulatedRoughness.from_file(spec.file, spec.convention, getattr(spec, "sha256", None))
    raise TypeError(f"not a PSD spec: {spec!r}")


class _Unmodulated:
    shape = "none"
    factor = 1.0


_UNMODULATED = _Unmodulated()


class Envelope:
    """The modulation ``e(x)`` of a uniformly modulated profile, with its slope ``e'(x)``."""

    def __init__(self, spec=None):
        """``spec``: a ``[profile.modulation]`` spec (:class:`mcsim.case.config.ModulationSpec`);
        ``None`` is the unmodulated profile, ``e = 1``."""
        self.spec = spec if spec is not None else _UNMODULATED
        s = self.spec
        self._pchip = None
        if s.shape == "table":
            from scipy.interpolate import PchipInterpolator  # here: scipy.interpolate costs every command 0.3 s to import

            self._pchip = PchipInterpolator(np.asarray(s.x), np.asarray(s.e), extrapolate=False)

    @property
    def is_uniform(self) -> bool:
        s = self.spec
        return s.shape == "none" or (s.shape in ("patch", "touchdown") and s.factor == 1.0)

    def _window(self, x):
        """Raised-cosine window: 1 inside the zone, 0 beyond the tapers; and its slope."""
        s = self.spec
        tau = s.taper
        left = -math.inf if s.shape == "touchdown" else s.start
        right = s.end
        w = np.zeros_like(x)
        dw = np.zeros_like(x)
        inside = (x >= left) & (x <= right)
        w[inside] = 1.0
        lt = (x >= left - tau) & (x < left)
        u = (x[lt] - (left - tau)) / tau
        w[lt] = 0.5 * (1 - np.cos(np.pi * u))
        dw[lt] = 0.5 * np.pi / tau * np.sin(np.pi * u)
        rt = (x > right) & (x <= right + tau)
        u = (x[rt] - right) / tau
        w[rt] = 0.5 * (1 + np.cos(np.pi * u))
        dw[rt] = -0.5 * np.pi / tau * np.sin(np.pi * u)
        return w, dw

    def __call__(self, x):
        """``(e(x), e'(x))``."""
        x = np.asarray(x, dtype=float)
        s = self.spec
        if s.shape == "none":
            return np.ones_like(x), np.zeros_like(x)
        if s.shape == "table":
            xc = np.clip(x, s.x[0], s.x[-1])
            e = self._pchip(xc)
            de = np.where((x > s.x[0]) & (x < s.x[-1]), self._pchip.derivative()(xc), 0.0)
            return e, de
        w, dw = self._window(x)
        return 1.0 + (s.factor - 1.0) * w, (s.factor - 1.0) * dw
