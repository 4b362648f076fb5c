"""Measured runway profiles: read, judge by the pavement indices, and fit the PSD models.

``mcsim profile-import FILE.csv`` reads a profile (a distance and an elevation column; ``#``
comment lines anywhere before the header; units in the header, ``x (m)``, ``h [mm]``, or given
as options) under the reliability rules of every input file (read once and bounded, refused in
one line that names the file and the problem), and writes a profile file with the trace, its
indices (:mod:`mcsim.roughness.indices`), its PSD and the two models fitted to it with 95 %
confidence intervals.

**The fit.** The profile, less its least-squares line, is tapered by a Hann window and its
periodogram ``P_j`` taken at the Fourier wavenumbers ``W_j = 2 pi j / (N dx)`` (two-sided, rad/m,
normalised so that ``E[P_j] = Phi(W_j)`` for a smooth ``Phi``). The parameters ``theta`` of a model
minimise Whittle's negative log-likelihood ``sum_j log Phi(W_j; theta) + P_j / Phi(W_j; theta)``
(the ordinates are independent exponentials of mean ``Phi``); their covariance is the inverse of
``sum_j g_j g_j^T``, ``g_j = d log Phi(W_j) / d theta``, times the taper's variance inflation ``N
sum w^4 / (sum w^2)^2`` (35/18 for Hann; Dahlhaus 1983). Models, each on its own band:

* Gaussian (the paper's): ``Phi = A_r exp(-k_r W^2)``, parameters ``(ln A_r, k_r)``, on the
  wavelengths under 20 m (the roughness; longer waves are the runway's geometry, a mean profile
  such as the built-in cases' 314 m sine) up to where the profile's smoothed periodogram falls
  below 1 % of its largest value there (beyond, a measured spectrum is noise and rounding);
* ISO 8608: ``G_d(n) = G_d(n0) (n / n0)^-w``, ``n0`` = 0.1 cycles/m, a free waviness ``w``,
  parameters ``(ln G_d(n0), w)``, on the ISO band 0.011-2.83 cycles/m within the profile's; the
  class is the one whose limits hold the fitted ``G_d(n0)``.
"""

from __future__ import annotations

import math

import numpy as np

from ..case.profile_table import read_profile_csv
from ..case.psd import ISO8608_CLASSES, iso8608_class_range
from ..support.errors import MCSimError

__all__ = ["read_profile_csv", "periodogram", "fit_gaussian", "fit_iso8608", "import_profile"]

ISO_BAND = (0.011, 2.83)  # cycles/m
ISO_N0 = 0.1  # cycles/m
GAUSSIAN_LOW = 2 * math.pi / 20.0  # rad/m: the Gaussian model is fitted to wavelengths under 20 m


def _hann(n: int) -> np.ndarray:
    return 0.5 - 0.5 * np.cos(2 * np.pi * (np.arange(n) + 0.5) / n)


def periodogram(x, h) -> tuple[np.ndarray, np.ndarray, float]:
    """``(W_j (rad/m), P_j (m^3/rad), inflation)`` of the detrended, Hann-tapered profile at the
    Fourier wavenumbers ``0 < W_j < pi/dx``: two-sided, ``E[P_j] = Phi(W_j)``; ``inflation`` the
    taper's variance factor for Whittle estimates."""
    x = np.asarray(x, dtype=float)
    h = np.asarray(h, dtype=float)
    n = x.size
    dx = float(x[1] - x[0])
    A = np.column_stack([np.ones(n), x - x.mean()])
    resid = h - A @ np.linalg.lstsq(A, h, rcond=None)[0]
    w = _hann(n)
    F = np.fft.rfft(w * resid)
    j = np.arange(1, (n - 1) // 2 + 1)
    W = 2 * np.pi * j / (n * dx)
    P = dx * np.abs(F[j]) ** 2 / (2 * np.pi * np.sum(w * w))
    inflation = n * np.sum(w**4) / np.sum(w * w) ** 2
    return W, P, float(inflation)


def _whittle(W, P, log_phi, grad, theta0, inflation):
    def nll(theta):
        lp = log_phi(W, theta)
        return float(np.sum(lp + P * np.exp(-lp)))

    def jac(theta):
        lp = log_phi(W, theta)
        g = grad(W, theta)  # (k, n)
        return g @ (1.0 - P * np.exp(-lp))

    from scipy.optimize import minimize  # imported by the fit only (every command would pay 0.1 s)

    res = minimize(nll, theta0, jac=jac, method="BFGS", options={"gtol": 1e-10, "maxiter": 500})
    g = grad(W, res.x)
    info = g @ g.T
    cov = np.linalg.inv(info) * inflation
    return res.x, cov


def _smoothed_top(W, P, fraction: float = 0.01) -> float:
    """The largest wavenumber at which the periodogram, smoothed over 1 % of its bins, is above
    ``fraction`` of its peak."""
    k = max(1, W.size // 100)
    smooth = np.convolve(P, np.ones(k) / k, mode="same")
    above = np.flatnonzero(smooth >= fraction * smooth.max())
    return float(W[above[-1]])


def fit_gaussian(x, h) -> dict:
    """The paper's Gaussian PSD fitted to the profile (module docstring): ``A_r`` (m^3/rad) and
    ``k_r`` (m^2/rad^2) with 95 % intervals, and the band it was fitted on."""
    W, P, inflation = periodogram(x, h)
    short = W >= GAUSSIAN_LOW  # the roughness, not the runway's long-wave geometry
    W, P = W[short], P[short]
    if W.size < 4:
        raise MCSimError("fit: fewer than 4 wavenumbers above 2 pi / 20 m; accepted a finer profile")
    sel = W <= _smoothed_top(W, P)
    W, P = W[sel], P[sel]
    if W.size < 4:
        raise MCSimError("fit: fewer than 4 wavenumbers carry the profile's power; accepted a longer or finer profile")

    def log_phi(W, t):
        return t[0] - t[1] * W * W

    def grad(W, t):
        return np.vstack([np.ones_like(W), -W * W])

    # start: a line through log P against W^2
    slope, icpt = np.polyfit(W * W, np.log(np.maximum(P, 1e-300)), 1)
    theta, cov = _whittle(W, P, log_phi, grad, np.array([icpt + 0.5772, max(-slope, 1e-6)]), inflation)
    sd = np.sqrt(np.diag(cov))
    z = 1.959963984540054
    return {
        "A_r": float(math.exp(theta[0])),
        "A_r_ci": [float(math.exp(theta[0] - z * sd[0])), float(math.exp(theta[0] + z * sd[0]))],
        "k_r": float(theta[1]),
        "k_r_ci": [float(theta[1] - z * sd[1]), float(theta[1] + z * sd[1])],
        "band": [float(W[0]), float(W[-1])],
        "ordinates": int(W.size),
    }


def fit_iso8608(x, h) -> dict:
    """ISO 8608's power law fitted to the profile on the ISO band (module docstring):
    ``G_d(n0)`` (m^3) and ``w`` with 95 % intervals, and the class holding ``G_d(n0)``."""
    W, P, inflation = periodogram(x, h)
    n = W / (2 * np.pi)
    sel = (n >= ISO_BAND[0]) & (n <= ISO_BAND[1])
    W, P, n = W[sel], P[sel], n[sel]
    if W.size < 4:
        raise MCSimError(
            f"fit: fewer than 4 wavenumbers of the profile lie in ISO 8608's band {ISO_BAND[0]}-{ISO_BAND[1]} cycles/m; "
            "accepted a longer profile"
        )
    # Phi(W) = G_d(n) / (4 pi): log Phi = ln G0 - w ln(n / n0) - ln(4 pi)
    u = np.log(n / ISO_N0)

    def log_phi(W, t):
        return t[0] - t[1] * u - math.log(4 * math.pi)

    def grad(W, t):
        return np.vstack([np.ones_like(u), -u])

    slope, icpt = np.polyfit(u, np.log(np.maximum(P, 1e-300)) + math.log(4 * math.pi), 1)
    theta, cov = _whittle(W, P, log_phi, grad, np.array([icpt + 0.5772, -slope]), inflation)
    sd = np.sqrt(np.diag(cov))
    z = 1.959963984540054
    G0 = float(math.exp(theta[0]))
    road_class = next(c for c in ISO8608_CLASSES if iso8608_class_range(c)[0] <= G0 < iso8608_class_range(c)[1])
    return {
        "G0": G0,
        "G0_ci": [float(math.exp(theta[0] - z * sd[0])), float(math.exp(theta[0] + z * sd[0]))],
        "waviness": float(theta[1]),
        "waviness_ci": [float(theta[1] - z * sd[1]), float(theta[1] + z * sd[1])],
        "n0": ISO_N0,
        "road_class": road_class,
        "band": [float(n[0]), float(n[-1])],
        "ordinates": int(W.size),
    }


def import_profile(
    path: str,
    output: str,
    *,
    x_unit: str | None = None,
    h_unit: str | None = None,
    plot: str | None = None,
    segment: float = 100.0,
    straightedge_length: float = 3.0,
) -> dict:
    """Read the profile CSV ``path`` and write ``output`` (HDF5): ``x``, ``h`` (m), the indices
    (as ``mcsim profiles --indices``: one trace), the Welch PSD (``psd_W``, ``psd``) and both
    fits (attributes ``fit_gaussian``, ``fit_iso8608`` as JSON); ``plot`` a figure of the trace
    and its PSD against the fitted models. Returns the fits and the indices."""
    import json

    from ..support.digests import seal
    from ..support.io import attach, dimension, hdf5_output, label, outputs, provenance
    from .profiles import check_indices, trace_indices, welch_psd, write_trace_indices

    with outputs() as out:
        out.file(output, "output file")
        if plot:
            out.file(plot, "plot file")
        out.input(path, "profile file")
        x, h, units = read_profile_csv(path, x_unit=x_unit, h_unit=h_unit)
        check_indices(x, segment, straightedge_length)
        fits = {"gaussian": fit_gaussian(x, h), "iso8608": fit_iso8608(x, h)}
        found = [trace_indices(x, h[None, :], segment, straightedge_length)]
        dx = float(x[1] - x[0])
        W, Phi, _ = welch_psd(h[None, :] - np.polyval(np.polyfit(x, h, 1), x), dx, nperseg=min(x.size, 2048))
        with hdf5_output(output, estimated_bytes=32.0 * x.size + 65536.0) as f:
            xs = dimension(f.create_dataset("x", data=x, fletcher32=True), "x", "m", "position along the runway")
            trace = dimension(f.create_dataset("trace", data=np.arange(1)), "trace", "1", "trace index (one measured profile)")
            label(attach(f.create_dataset("h", data=h[None, :], fletcher32=True), trace, xs), "m", "measured elevation")
            ws = dimension(f.create_dataset("psd_W", data=W, fletcher32=True), "psd_W", "rad/m", "wavenumber")
            label(
                attach(f.create_dataset("psd", data=Phi, fletcher32=True), ws),
                "m^3/rad",
                "Welch PSD of the detrended profile, two-sided",
            )
            write_trace_indices(f, found, xs, trace, segment, straightedge_length)
            attrs = {
                "schema": "mcsim.measured_profile/1",
                "source": str(path),
                "x_unit": units["x_unit"],
                "h_unit": units["h_unit"],
                "dx": dx,
                "count": 1,
                "case": "measured",
                "fit_gaussian": json.dumps(fits["gaussian"]),
                "fit_iso8608": json.dumps(fits["iso8608"]),
                "fit_method": "Whittle likelihood on the Hann-tapered periodogram of the detrended profile; "
                "95 % intervals from the Fisher information times the taper's inflation (35/18)",
                **provenance(),
            }
            for k, v in attrs.items():
                f.attrs[k] = v
            f.flush()
            seal(f)
        if plot:
            _plot_measured(out.staged(output), plot, fits)
    return {"fits": fits, "iri": float(found[0]["iri"][0]), "straightedge": float(found[0]["dev"][0])}


def _plot_measured(h5_path: str, png: str, fits: dict) -> None:
    import h5py

    from ..support.plotting import pyplot, save_png

    plt = pyplot()
    with h5py.File(h5_path, "r") as f:
        x, h, W, Phi = f["x"][...], f["h"][0], f["psd_W"][...], f["psd"][...]
        src, iri_value = f.attrs["source"], float(f["iri"][0])
    fig, axes = plt.subplots(2, 1, figsize=(9, 7))
    axes[0].plot(x, 1e3 * h, lw=0.6)
    axes[0].set_xlabel("x (m)")
    axes[0].set_ylabel("elevation (mm)")
    axes[0].set_title(f"{src}: IRI {iri_value:.3g} m/km", fontsize=9)
    ax = axes[1]
    keep = W > 0
    ax.loglog(W[keep], Phi[keep], "k-", lw=0.7, label="Welch PSD")
    g, iso = fits["gaussian"], fits["iso8608"]
    Wg = W[keep][W[keep] <= g["band"][1]]
    ax.loglog(Wg, g["A_r"] * np.exp(-g["k_r"] * Wg**2), "C0--", label=f"Gaussian A_r {g['A_r']:.3g}, k_r {g['k_r']:.3g}")
    n = W[keep] / (2 * np.pi)
    band = (n >= iso["band"][0]) & (n <= iso["band"][1])
    ax.loglog(
        W[keep][band],
        iso["G0"] * (n[band] / iso["n0"]) ** -iso["waviness"] / (4 * np.pi),
        "C1--",
        label=f"ISO 8608 class {iso['road_class']}: G_d(n0) {iso['G0']:.3g}, w {iso['waviness']:.3g}",
    )
    ax.set_xlabel("W (rad/m)")
    ax.set_ylabel("Phi (m^3/rad)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, png, dpi=100)
