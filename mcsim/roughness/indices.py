"""Pavement indices of a runway profile, as pavement engineers judge one: the International
Roughness Index and the straightedge deviation.

Plain functions of ``(x, h)`` arrays (positions in m, elevations in m, equally spaced), so they
serve the tool's sampled traces and anyone's measured profile alike.

**IRI** (ASTM E1926, the "golden car" of Sayers): a quarter car with, per unit sprung mass, tyre
stiffness ``k1 = 653 s^-2``, suspension stiffness ``k2 = 63.3 s^-2``, damping ``c = 6.0 s^-1``
and unsprung mass ratio ``mu = 0.15``, driven at 80 km/h over the profile; the index is the
average rectified suspension slope ``|z_s' - z_u'| / V`` over the length, in m/km. As the
standard prescribes: a profile sampled more finely than 250 mm is first smoothed by a moving
average over a 250 mm base length; the car starts with both masses moving along the average
slope of the first 11 m (velocities ``V (h(11 m) - h(0)) / 11 m``, no acceleration); the input
is the profile's slope, constant over each sample interval (the elevation linear between
samples), for which each step is exact: the matrix exponential of the car's equations with a
ramp input (Van Loan), not a time-stepping scheme. Per segment (default 100 m) the same average
over the steps that end inside it.

**Straightedge** (the 3 m straightedge of ICAO Annex 14, Attachment A, section 5: a surface
deviation of at most 3 mm under it): a straightedge of the given length resting on the profile
at both ends, as a rolling straightedge rides on a wheel at each end, moved along the profile
one sample at a time; the deviation is the largest gap between it and the surface below, over
every position, and where that gap is. A dip shows as its depth; a bump as nearly its height
too, where one end rests on it and the beam spans the level surface beside it.

Not here yet: the Boeing Bump Index of FAA AC 150/5380-9, whose acceptable, excessive and
unacceptable limits are a table this project has not been able to cite from the circular itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from ..support.errors import MCSimError

__all__ = [
    "GOLDEN_CAR",
    "IRI_SPEED",
    "IRI_BASELENGTH",
    "IRI_STARTUP",
    "STRAIGHTEDGE_LENGTH",
    "STRAIGHTEDGE_CRITERION",
    "IRIResult",
    "iri",
    "expected_iri",
    "golden_car_response",
    "straightedge",
]

GOLDEN_CAR = {"k1": 653.0, "k2": 63.3, "c": 6.0, "mu": 0.15}  # per unit sprung mass (ASTM E1926)
IRI_SPEED = 80.0 / 3.6  # m/s
IRI_BASELENGTH = 0.25  # m: the moving average a finer profile is smoothed with
IRI_STARTUP = 11.0  # m: the initial slope's length
STRAIGHTEDGE_LENGTH = 3.0  # m
STRAIGHTEDGE_CRITERION = 3e-3  # m (ICAO Annex 14)


def _spacing(x, h, what: str) -> tuple[np.ndarray, np.ndarray, float]:
    x = np.asarray(x, dtype=float)
    h = np.asarray(h, dtype=float)
    if x.ndim != 1 or x.size < 3:
        raise MCSimError(f"{what}: x must be a one-dimensional array of at least 3 positions")
    if h.shape[-1] != x.size:
        raise MCSimError(f"{what}: h has {h.shape[-1]} elevations per profile for {x.size} positions")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(h))):
        raise MCSimError(f"{what}: positions and elevations must be finite numbers")
    steps = np.diff(x)
    dx = float(np.mean(steps))
    if not dx > 0 or np.max(np.abs(steps - dx)) > 1e-6 * dx:
        raise MCSimError(f"{what}: positions must be increasing and equally spaced (to 1e-6 of the spacing)")
    return x, h, dx


def _car_matrix() -> tuple[np.ndarray, np.ndarray]:
    k1, k2, c, mu = (GOLDEN_CAR[k] for k in ("k1", "k2", "c", "mu"))
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-k2, -c, k2, c],
            [0.0, 0.0, 0.0, 1.0],
            [k2 / mu, c / mu, -(k1 + k2) / mu, -c / mu],
        ]
    )
    b = np.array([0.0, 0.0, 0.0, k1 / mu])
    return A, b


def golden_car_response(omega) -> np.ndarray:
    """The golden car's suspension velocity ``z_s' - z_u'`` per unit elevation at circular
    frequency ``omega`` (rad/s), complex: the steady state an IRI of a sinusoid tends to."""
    A, b = _car_matrix()
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    out = np.empty(omega.shape, dtype=complex)
    for k, w in enumerate(omega):
        z = np.linalg.solve(1j * w * np.eye(4) - A, b)
        out[k] = z[1] - z[3]
    return out


def expected_iri(psd, dx: float) -> float:
    """The IRI (m/km) a long stationary Gaussian profile of two-sided PSD ``psd`` (``Phi(W)``,
    W in rad/m; :mod:`mcsim.case.psd`) sampled every ``dx`` m has on average, in closed form:
    ``1000 sqrt(2/pi) sigma_v / V`` with ``sigma_v^2 = int |H(V W)|^2 |A(W)|^2 |L(W)|^2 Phi(W) dW``,
    ``H`` the golden car's suspension-velocity response (:func:`golden_car_response`), ``A`` the
    standard's moving average over ``k`` samples (``sin(k W dx / 2) / (k sin(W dx / 2))``), ``L``
    the linear interpolation between samples (``sinc^2``); the mean of ``|v|`` of a Gaussian is
    ``sqrt(2/pi)`` its standard deviation. What it leaves out: the start-up transient and the
    aliases of the sampled profile (both small on a long, finely sampled trace)."""
    from scipy.integrate import quad

    k = max(1, int(round(IRI_BASELENGTH / dx))) if dx < IRI_BASELENGTH else 1
    V = IRI_SPEED

    def integrand(W):
        half = 0.5 * W * dx
        average = 1.0 if k == 1 or half == 0 else math.sin(k * half) / (k * math.sin(half))
        linear = np.sinc(W * dx / (2 * math.pi)) ** 2
        return abs(golden_car_response(V * W)[0]) ** 2 * average**2 * linear**2 * float(psd(W))

    top = min(math.pi / dx, psd.band(1.0 - 1e-10))  # the sampled band, or where Phi has ended
    try:  # where Phi is smooth (a power law's band, a table's intervals)
        pieces = [(a, min(b, top)) for a, b in psd.segments() if a < top]
    except NotImplementedError:  # smooth everywhere
        pieces = [(0.0, top)]
    peaks = [7.0 / V, 60.0 / V]  # the body and wheel-hop resonances (rad/s) as wavenumbers
    var = 0.0
    for a, b in pieces:
        inside = [p for p in peaks if a < p < b]
        var += 2.0 * quad(integrand, a, b, points=inside or None, limit=800, epsrel=1e-9)[0]
    return 1000.0 * math.sqrt(2.0 / math.pi) * math.sqrt(var) / V


@dataclass
class IRIResult:
    """IRI of one or more profiles (m/km): ``whole`` (n_profiles,), ``segments`` (n_profiles,
    n_segments) over ``segment_start`` (n_segments,) of length ``segment_length`` (the last
    segment may be shorter: ``segment_end``)."""

    whole: np.ndarray
    segments: np.ndarray
    segment_start: np.ndarray
    segment_end: np.ndarray
    segment_length: float
    baselength_samples: int  # samples of the moving average (1: none)


def iri(x, h, *, segment: float = 100.0) -> IRIResult:
    """The International Roughness Index of the profiles ``h`` ((n,) or (n_profiles, n)) at the
    equally spaced positions ``x`` (m), over the whole length and per ``segment`` (m)."""
    x, h, dx = _spacing(x, h, "iri")
    if not (isinstance(segment, (int, float)) and math.isfinite(segment) and segment > 0):
        raise MCSimError(f"iri: segment = {segment!r}: accepted a length > 0 (m)")
    H = np.atleast_2d(h)
    k = max(1, int(round(IRI_BASELENGTH / dx))) if dx < IRI_BASELENGTH else 1
    if k > 1:  # the 250 mm moving average: its slope is (h[i + k] - h[i]) / (k dx)
        kernel = np.ones(k) / k
        H = np.stack([np.convolve(row, kernel, mode="valid") for row in H])
        xs = x[: H.shape[1]] + 0.5 * (k - 1) * dx
    else:
        xs = x
    n = H.shape[1]
    i11 = int(round(IRI_STARTUP / dx))
    if i11 >= n:
        raise MCSimError(f"iri: the profile is {xs[-1] - xs[0]:g} m long; the standard's start-up needs more than {IRI_STARTUP:g} m")
    V = IRI_SPEED
    dt = dx / V
    A, b = _car_matrix()
    M = np.zeros((6, 6))
    M[:4, :4], M[:4, 4], M[4, 5] = A, b, 1.0
    E = expm(M * dt)
    Phi, G0, G1 = E[:4, :4], E[:4, 4], E[:4, 5]
    slope0 = (H[:, i11] - H[:, 0]) / (i11 * dx)
    Z = np.stack([H[:, 0], V * slope0, H[:, 0], V * slope0])  # (4, n_profiles)
    rs = np.empty((H.shape[0], n - 1))
    for i in range(n - 1):
        rate = (H[:, i + 1] - H[:, i]) / dt  # the elevation's rate over the interval
        Z = Phi @ Z + np.outer(G0, H[:, i]) + np.outer(G1, rate)
        rs[:, i] = np.abs(Z[1] - Z[3]) / V
    ends = xs[1:]
    start = np.arange(xs[0], xs[-1], segment)
    which = np.minimum(((ends - xs[0]) // segment).astype(int), start.size - 1)
    seg = np.stack(
        [rs[:, which == s].mean(axis=1) if np.any(which == s) else np.full(H.shape[0], np.nan) for s in range(start.size)], axis=1
    )
    whole = 1000.0 * rs.mean(axis=1)
    return IRIResult(
        whole=whole,  # (n_profiles,): one row for a single profile too
        segments=1000.0 * seg,
        segment_start=start,
        segment_end=np.minimum(start + segment, xs[-1]),
        segment_length=float(segment),
        baselength_samples=k,
    )


def straightedge(x, h, *, length: float = STRAIGHTEDGE_LENGTH) -> tuple[np.ndarray, np.ndarray]:
    """``(deviation (m), x of it (m))`` per profile of ``h`` ((n,) or (n_profiles, n)): the largest
    gap under a straightedge of ``length`` (m) resting on the profile at both ends, over every
    position one sample apart (module docstring)."""
    x, h, dx = _spacing(x, h, "straightedge")
    if not (isinstance(length, (int, float)) and math.isfinite(length) and length > 0):
        raise MCSimError(f"straightedge: length = {length!r}: accepted a length > 0 (m)")
    m = int(round(length / dx))
    if m < 2 or m >= x.size:
        raise MCSimError(
            f"straightedge: length = {length:g} m spans {m} samples of {dx:g} m; "
            f"accepted 2 to {x.size - 1} samples (the profile's length)"
        )
    H = np.atleast_2d(h)
    frac = np.arange(m + 1) / m
    dev = np.empty(H.shape[0])
    where = np.empty(H.shape[0])
    for p, row in enumerate(H):
        win = np.lib.stride_tricks.sliding_window_view(row, m + 1)  # (n - m, m + 1)
        chord = win[:, :1] + (win[:, -1:] - win[:, :1]) * frac
        gap = chord - win
        i, j = np.unravel_index(int(np.argmax(gap)), gap.shape)
        dev[p], where[p] = gap[i, j], x[i + j]
    return dev, where
