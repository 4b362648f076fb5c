"""Runway profile traces as a product: sampling a case's roughness, files and figures.

``mcsim profiles CASE --count N --seed S -o FILE.h5`` writes

* ``x`` (nx, m), ``h`` (N x nx, m): the random part ``h_R`` of each trace; ``h_mean`` (nx, m): the
  case's mean profile ``h_m(x)``; with ``--slope`` also ``h_slope`` (N x nx, dh_R/dx);
* attributes: the PSD (kind, parameters, formula, variance, 99.9 % band), the modulation, grid,
  seed and stream rule, the resolved case as TOML, versions, and ``schema``.

CSV (``--csv DIR``): one file per trace, ``trace_00000.csv`` ..., columns ``x,h,h_mean``, or with
``--csv-layout wide`` one ``profiles.csv`` with columns ``x,h_mean,h_00000,...``; each opens with
``# key: value`` lines giving the format, case, seed and stream, what the columns hold (``h`` is
the random part only), units, dx, PSD, variance, modulation and version (:func:`read_csv_header`).
The figure (``--plot``): a few traces over a stretch, and the
ensemble's Welch PSD against the target, log-log, with its 95 % confidence band.
"""

from __future__ import annotations

import json
import math
import os

import h5py
import numpy as np

from ..case.config import Case, case_to_toml, loads_case
from ..case.psd import Envelope, psd_model
from ..case.track import MeanProfile
from ..support.budget import check_disk, check_memory
from ..support.digests import check_sealed, seal
from ..support.errors import MCSimError
from ..support.intervals import variance_interval
from ..support.io import atomic_directory, attach, dimension, hdf5_output, label, outputs, provenance
from ..support.plotting import pyplot, save_png
from .indices import IRI_SPEED, STRAIGHTEDGE_CRITERION, STRAIGHTEDGE_LENGTH, iri, straightedge
from .sampler import ProfileSampler, check_seed

__all__ = [
    "case_sampler",
    "write_profiles",
    "welch_psd",
    "plot_profiles",
    "read_csv_header",
    "csv_header",
    "check_indices",
    "trace_indices",
    "write_trace_indices",
    "SCHEMA",
    "CSV_LAYOUTS",
]

SCHEMA = "mcsim.profiles/1"
_CHUNK = 256  # traces per write: memory stays bounded whatever the count
MAX_TRACES = 10**7  # traces in one file (disk and memory are checked as well)


def case_sampler(case: Case, *, x_start: float = 0.0, x_end: float | None = None, dx: float | None = None) -> ProfileSampler:
    """The roughness sampler of ``case`` over ``[x_start, x_end]`` (default the whole runway)."""
    x_end = case.runway.length if x_end is None else x_end
    return ProfileSampler(psd_model(case.profile.psd), Envelope(case.profile.modulation), x_start=x_start, x_end=x_end, dx=dx)


def welch_psd(h: np.ndarray, dx: float, nperseg: int | None = None):
    """Ensemble Welch estimate of the two-sided rad/m PSD of traces ``h`` (N x nx).

    Returns ``(W, mean, standard_error)``: per-trace Hann-window Welch estimates converted from
    one-sided cycles/m (``Phi(W) = G(n) / (4 pi)``), averaged over traces; the standard error is
    the spread across traces over sqrt(N).
    """
    # scipy.signal loads scipy.stats (2.5 s): only the commands that estimate a PSD pay for it
    from scipy.signal import welch

    n = h.shape[-1]
    nperseg = nperseg or min(n, 1024)
    f, G = welch(h, fs=1.0 / dx, nperseg=nperseg, axis=-1, detrend=False)
    # scipy's one-sided estimate doubles every bin but DC (and Nyquist for an even segment),
    # which have no mirror image; the two-sided Phi(W) = G(n) / (4 pi) needs all of them doubled
    G = np.array(G, copy=True)
    G[..., 0] *= 2.0
    if nperseg % 2 == 0:
        G[..., -1] *= 2.0
    Phi = G / (4.0 * math.pi)
    mean = Phi.mean(axis=0)
    se = Phi.std(axis=0, ddof=1) / math.sqrt(h.shape[0]) if h.shape[0] > 1 else np.full_like(mean, np.nan)
    return 2.0 * math.pi * f, mean, se


def write_profiles(
    case: Case,
    path: str,
    *,
    count: int,
    seed: int,
    length: float | None = None,
    dx: float | None = None,
    slope: bool = False,
    csv_dir: str | None = None,
    plot: str | None = None,
    csv_layout: str = "per-trace",
    indices: bool = False,
    indices_plot: str | None = None,
    segment: float = 100.0,
    straightedge_length: float = STRAIGHTEDGE_LENGTH,
) -> ProfileSampler:
    """Sample ``count`` traces of ``case``'s roughness and write them (see module docstring).

    ``indices``: also the pavement indices of every trace's runway height ``h_mean + h``
    (:mod:`mcsim.roughness.indices`: IRI over the whole trace and per ``segment`` m, the largest
    gap under a straightedge of ``straightedge_length`` m), into the file and the CSV headers;
    ``indices_plot``: a PNG of their distribution over the traces.

    Every output path is checked before any sampling; the outputs are written under temporary
    names and moved into place together at the end, so a failure at any step leaves every
    existing file as it was (:class:`mcsim.support.io.Outputs`).
    """

    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or not 1 <= count <= MAX_TRACES:
        raise MCSimError(f"count = {count!r}: accepted an integer in [1, {MAX_TRACES}]")
    seed = check_seed(seed)
    if length is not None and (
        isinstance(length, bool) or not isinstance(length, (int, float)) or not (math.isfinite(length) and length > 0)
    ):
        raise MCSimError(f"length = {length!r} m: accepted a number > 0")
    if csv_layout not in CSV_LAYOUTS:
        raise MCSimError(f"csv layout = {csv_layout!r}: accepted one of {', '.join(CSV_LAYOUTS)}")
    with outputs() as out:
        out.file(path, "output file")
        if csv_dir:
            out.folder(csv_dir, "CSV folder")
        if plot:
            out.file(plot, "plot file")
        if indices_plot:
            if not indices:
                raise MCSimError("indices plot: it draws the pavement indices; accepted with --indices")
            out.file(indices_plot, "indices plot file")
        sampler = case_sampler(case, x_end=length, dx=dx)
        if indices:  # refused before any sampling, as every other bad setting
            check_indices(sampler.x, segment, straightedge_length)
        per_trace = 8.0 * sampler.n * (2 if slope else 1)
        check_memory(f"{min(count, _CHUNK)} traces of {sampler.n} points at a time", 4 * min(count, _CHUNK) * 8.0 * sampler.n_fft)
        check_disk("output file", path, count * per_trace)
        if csv_dir:
            check_disk("CSV folder", csv_dir, count * sampler.n * 40.0)
        psd = sampler.psd
        mean = MeanProfile(case.profile.mean).height(sampler.x)
        attrs = {
            "schema": SCHEMA,
            "psd": json.dumps(psd.describe()),
            "psd_kind": psd.kind,
            "psd_convention": "two-sided wavenumber PSD Phi(W), W in rad/m, variance = int Phi dW",
            "variance": psd.variance,
            "captured_variance": sampler.captured_variance,
            "band_0999": sampler.band,
            "modulation": json.dumps({k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(case.profile.modulation).items()}),
            "dx": sampler.dx,
            "n_fft": sampler.n_fft,
            "seed": seed,
            "count": int(count),
            "stream": "trace k draws from numpy.random.default_rng(SeedSequence([k, seed]))",
            "method": "spectral representation by FFT with Gaussian coefficients; h_R = e(x) h_0(x)",
            "case": case.name,
            "case_toml": case_to_toml(case),
            **provenance(),
        }
        with hdf5_output(path, estimated_bytes=count * per_trace + 16.0 * sampler.n + 65536.0) as f:
            xs = dimension(f.create_dataset("x", data=sampler.x, fletcher32=True), "x", "m", "position along the runway")
            trace = dimension(f.create_dataset("trace", data=np.arange(count)), "trace", "1", "trace index k")
            label(attach(f.create_dataset("h_mean", data=mean, fletcher32=True), xs), "m", "mean profile h_m(x)")
            chunks = (min(count, 16), sampler.n)
            dh = f.create_dataset("h", shape=(count, sampler.n), dtype="f8", chunks=chunks, fletcher32=True)
            label(attach(dh, trace, xs), "m", "random part of the profile h_R(x) = e(x) h_0(x)")
            ds = f.create_dataset("h_slope", shape=(count, sampler.n), dtype="f8", chunks=chunks, fletcher32=True) if slope else None
            if ds is not None:
                label(attach(ds, trace, xs), "1", "slope of the random part dh_R/dx (m/m)")
            for name, value in attrs.items():
                f.attrs[name] = value
            found = []
            for start in range(0, count, _CHUNK):
                idx = np.arange(start, min(count, start + _CHUNK))
                h, hs = sampler.sample(idx, seed)
                dh[idx[0] : idx[-1] + 1] = h
                if ds is not None:
                    ds[idx[0] : idx[-1] + 1] = hs
                if indices:
                    found.append(trace_indices(sampler.x, mean + h, segment, straightedge_length))
            if indices:
                write_trace_indices(f, found, xs, trace, segment, straightedge_length)
            f.flush()
            seal(f)
        # the CSV and the figure read the new file before anything is moved into place
        written = out.staged(path)
        if csv_dir:
            _write_csv(csv_dir, written, csv_layout)
        if plot:
            plot_profiles(written, plot)
        if indices_plot:
            plot_indices(written, indices_plot)
    return sampler


def check_indices(x, segment, straightedge_length) -> None:
    """The indices' settings against the traces' grid, refused in one line before any sampling."""
    for name, v in (("segment", segment), ("straightedge length", straightedge_length)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise MCSimError(f"{name} = {v!r} m: accepted a number > 0")
    probe = np.zeros((1, x.size))
    iri(x, probe, segment=segment)
    straightedge(x, probe, length=straightedge_length)


def trace_indices(x, heights, segment, length) -> dict:
    """IRI (whole and per segment) and the straightedge gap of the traces ``heights`` (rows) on ``x``,
    as :func:`write_trace_indices` stores them (measured profiles take the same path)."""
    r = iri(x, heights, segment=segment)
    dev, at = straightedge(x, heights, length=length)
    return {"iri": r.whole, "iri_segments": r.segments, "start": r.segment_start, "end": r.segment_end, "dev": dev, "at": at}


def write_trace_indices(f, found: list, xs, trace, segment: float, length: float) -> None:
    """The indices' datasets, from :func:`trace_indices` of each batch of traces in ``found``
    (module docstring of :mod:`mcsim.roughness.indices`)."""
    cat = {k: np.concatenate([d[k] for d in found]) for k in ("iri", "iri_segments", "dev", "at")}
    seg = dimension(
        f.create_dataset("iri_segment_start", data=found[0]["start"], fletcher32=True), "iri_segment", "m", "start of each IRI segment"
    )
    label(attach(f.create_dataset("iri_segment_end", data=found[0]["end"], fletcher32=True), seg), "m", "end of each IRI segment")
    what = f"International Roughness Index (ASTM E1926) of h_mean + h, {IRI_SPEED * 3.6:g} km/h"
    label(attach(f.create_dataset("iri", data=cat["iri"], fletcher32=True), trace), "m/km", what + ", whole trace")
    label(
        attach(f.create_dataset("iri_segments", data=cat["iri_segments"], fletcher32=True), trace, seg), "m/km", what + ", per segment"
    )
    label(
        attach(f.create_dataset("straightedge", data=cat["dev"], fletcher32=True), trace),
        "m",
        f"largest gap under a {length:g} m straightedge resting on h_mean + h at both ends",
    )
    label(attach(f.create_dataset("straightedge_x", data=cat["at"], fletcher32=True), trace), "m", "where that gap is")
    f.attrs["iri_segment_length"] = float(segment)
    f.attrs["straightedge_length"] = float(length)
    f.attrs["straightedge_criterion"] = STRAIGHTEDGE_CRITERION


def indices_header(f, trace: int | None) -> list:
    """The CSV header lines of the indices (one trace's, or every trace's in the wide layout)."""
    if "iri" not in f:
        return []
    L = float(f.attrs["straightedge_length"])
    if trace is not None:
        return [
            f"iri: {float(f['iri'][trace]):.6g} m/km (ASTM E1926, whole trace)",
            f"straightedge_{L:g}m: {float(f['straightedge'][trace]):.6g} m at x = {float(f['straightedge_x'][trace]):.6g} m",
        ]
    return [
        "iri (m/km, ASTM E1926, whole trace, per column): " + ",".join(f"{v:.6g}" for v in f["iri"][...]),
        f"straightedge_{L:g}m (m, per column): " + ",".join(f"{v:.6g}" for v in f["straightedge"][...]),
    ]


def plot_indices(h5_path: str, png_path: str) -> None:
    """The distribution of each trace's IRI and straightedge gap, with the 3 mm criterion."""
    plt = pyplot()
    with h5py.File(h5_path, "r") as f:
        values, dev = f["iri"][...], f["straightedge"][...]
        L, case, count = float(f.attrs["straightedge_length"]), f.attrs["case"], int(f.attrs["count"])
        segments = f["iri_segments"][...].ravel()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    fig.suptitle(f"{case}: pavement indices of {count} traces (h_mean + h)", fontsize=10)
    ax = axes[0]
    ax.hist(values, bins=max(5, min(40, count // 3)), color="C0", alpha=0.7, label="whole trace")
    ax.hist(segments[np.isfinite(segments)], bins=40, color="C1", alpha=0.4, label="per segment")
    ax.set_xlabel("IRI (m/km)")
    ax.set_ylabel("count")
    ax.legend(fontsize=8)
    ax = axes[1]
    ax.hist(1e3 * dev, bins=max(5, min(40, count // 3)), color="C2", alpha=0.7)
    ax.axvline(1e3 * STRAIGHTEDGE_CRITERION, color="k", ls="--", label=f"ICAO {1e3 * STRAIGHTEDGE_CRITERION:g} mm")
    ax.set_xlabel(f"largest gap under a {L:g} m straightedge (mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_png(fig, png_path, dpi=100)


CSV_FORMAT = "mcsim.profiles.csv/1"
CSV_LAYOUTS = ("per-trace", "wide")


def csv_header(attrs, *, count: int, trace: int | None = None) -> list:
    """The ``# key: value`` lines that open every profile CSV (units and provenance)."""
    what = f"trace {trace} of {count}" if trace is not None else f"{count} traces, one column each"
    return [
        f"format: {CSV_FORMAT} ({what})",
        f"case: {attrs['case']}",
        f"seed: {int(attrs['seed'])}",
        f"stream: {attrs['stream']}",
        "content: h is the random part h_R(x) = e(x) h_0(x) only; h_mean is the case's mean profile h_m(x); "
        "the runway height is h_mean + h",
        "units: x m; h m; h_mean m",
        f"dx: {float(attrs['dx']):.17g} m",
        f"psd: {attrs['psd']} ({attrs['psd_convention']})",
        f"variance: {float(attrs['variance']):.17g} m^2",
        f"modulation: {attrs['modulation']}",
        f"mcsim_version: {attrs['mcsim_version']}",
    ]


def read_csv_header(path: str) -> dict:
    """The ``# key: value`` header of a profile CSV as a dictionary (the inverse of :func:`csv_header`)."""
    out = {}
    with open(path) as fh:
        for line in fh:
            if not line.startswith("# "):
                break
            key, _, value = line[2:].rstrip("\n").partition(": ")
            out[key] = value
    return out


def _write_csv(csv_dir: str, h5_path: str, layout: str = "per-trace") -> None:
    """The traces of a profile file as CSV: one file per trace (``trace_00000.csv``: columns
    ``x,h,h_mean``) or one ``profiles.csv`` (columns ``x,h_mean,h_00000,...``), each opened by
    the header of :func:`csv_header`; 10 significant digits."""
    with atomic_directory(csv_dir) as tmp, h5py.File(h5_path, "r") as f:
        x, mean, attrs = f["x"][...], f["h_mean"][...], dict(f.attrs)
        count = f["h"].shape[0]
        if layout == "wide":
            columns = "x,h_mean," + ",".join(f"h_{k:05d}" for k in range(count))
            with open(os.path.join(tmp, "profiles.csv"), "w") as fh:
                _csv_head(fh, csv_header(attrs, count=count) + indices_header(f, None), columns)
                step = max(1, 2**22 // max(1, count))  # rows per write: bounded memory
                for a in range(0, x.size, step):
                    _csv_rows(fh, np.column_stack([x[a : a + step], mean[a : a + step], f["h"][:, a : a + step].T]))
            return
        for k in range(count):
            with open(os.path.join(tmp, f"trace_{k:05d}.csv"), "w") as fh:
                _csv_head(fh, csv_header(attrs, count=count, trace=k) + indices_header(f, k), "x,h,h_mean")
                _csv_rows(fh, np.column_stack([x, f["h"][k], mean]))


def _csv_rows(fh, block: np.ndarray) -> None:
    """Rows of ``block`` as ``%.10g`` CSV, byte for byte what ``np.savetxt`` writes, about three
    times faster (one C-level format of the whole block instead of one per row)."""
    row = ",".join(["%.10g"] * block.shape[1]) + "\n"
    fh.write((row * block.shape[0]) % tuple(block.ravel().tolist()))


def _csv_head(fh, lines: list, columns: str) -> None:
    fh.write("".join(f"# {line}\n" for line in lines) + columns + "\n")


def lowest_wavenumber(psd) -> float:
    """The lower edge of a PSD's support (rad/m): ISO 8608's ``2 pi n_min``, a table's first
    wavenumber, 0 for a PSD that reaches W = 0 (the Gaussian)."""
    if getattr(psd, "kind", None) == "iso8608":
        return 2.0 * math.pi * psd.n_min
    if getattr(psd, "kind", None) == "table":
        return float(psd.W[0])
    return 0.0


def welch_segment(n: int, dx: float, psd) -> int:
    """Points per Welch segment: 1024, or more so that the PSD's lowest wavenumber lies at least
    four bins above zero (the steep low end of an ISO 8608 road would otherwise leak into the
    first bins), never more than the trace."""
    W_lo = lowest_wavenumber(psd)
    need = 1024 if W_lo <= 0 else max(1024, int(2 ** math.ceil(math.log2(8.0 * math.pi / (W_lo * dx)))))
    return min(n, need)


def plot_profiles(h5_path: str, png_path: str, *, n_traces: int = 3, stretch: float = 50.0) -> dict:
    """Figure of a profile file, and what it shows (a dict: its panels, the Welch segment and the
    lowest wavenumber it resolves).

    Panels: a few traces (the first ``stretch`` m, or the whole length with the +-2 sigma
    envelope when the roughness is modulated); for a modulated case, the ensemble's variance
    along x with its 95 % band against ``e(x)^2 sigma^2``; the ensemble Welch PSD with its 95 %
    band against the target; the ratio estimate / target with its band. Titles give the case,
    N and seed; axes give units.
    """
    plt = pyplot()

    with h5py.File(h5_path, "r") as f:
        check_sealed(f, h5_path, "profile file")
        x = f["x"][...]
        count = f["h"].shape[0]
        n_use = min(count, 256)
        h = f["h"][:n_use]
        dx = float(f.attrs["dx"])
        case_toml = f.attrs["case_toml"]
        seed = int(f.attrs["seed"])
        captured = float(f.attrs["captured_variance"])
    case = loads_case(case_toml)
    psd = psd_model(case.profile.psd)
    e, _ = Envelope(case.profile.modulation)(x)
    modulated = case.profile.modulation.shape != "none"
    panels = ["traces"] + (["variance along x"] if modulated else []) + ["PSD", "ratio"]
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.9 * len(panels)))
    ax = dict(zip(panels, axes))
    used = f"N = {n_use}" + (f" of {count}" if n_use < count else "")
    fig.suptitle(f"{case.name}: random roughness h_R, {psd.kind} PSD; {used} traces, seed {seed}", fontsize=10)
    # traces
    sel = np.ones_like(x, dtype=bool) if modulated else x <= x[0] + stretch
    if modulated:
        sd = 1e3 * np.sqrt(captured) * e
        ax["traces"].fill_between(x, -1.96 * sd, 1.96 * sd, color="0.85", lw=0, label="+-1.96 sigma e(x)")
    for k in range(min(n_traces, h.shape[0])):
        ax["traces"].plot(x[sel], 1e3 * h[k, sel], lw=0.7, label=f"trace {k}")
    ax["traces"].set_xlabel("x (m)")
    ax["traces"].set_ylabel("h_R (mm)")
    ax["traces"].legend(loc="upper right", fontsize=7)
    # variance along x (modulated roughness)
    if modulated:
        var = h.var(axis=0, ddof=1)
        lo, hi = variance_interval(var, n_use)
        a = ax["variance along x"]
        a.fill_between(x, 1e6 * lo, 1e6 * hi, color="C0", alpha=0.3, lw=0, label="95% band")
        a.plot(x, 1e6 * var, "C0-", lw=0.6, label=f"ensemble variance, N = {n_use}")
        a.plot(x, 1e6 * captured * e**2, "k-", lw=1.2, label="target e(x)^2 sigma^2")
        a.set_xlabel("x (m)")
        a.set_ylabel("Var h_R (mm^2)")
        a.legend(loc="upper right", fontsize=7)
    # PSD and ratio
    nperseg = welch_segment(x.size, dx, psd)
    W, mean, se = welch_psd(h, dx, nperseg=nperseg)
    resolved_from = 4.0 * 2.0 * math.pi / (nperseg * dx)  # four bins above zero
    target = psd(W) * (np.mean(e**2) if modulated else 1.0)
    ok = W > 0
    live = ok & (target > 1e-4 * target[ok].max())
    band = psd.band()
    a = ax["PSD"]
    a.loglog(W[ok], target[ok], "k-", lw=1.5, label="target Phi(W)" + (" x mean e(x)^2" if modulated else ""))
    a.loglog(W[ok], mean[ok], "C0-", lw=0.9, label=f"Welch, N = {n_use}, segment {nperseg * dx:.4g} m")
    if n_use > 1:
        a.fill_between(
            W[ok], np.maximum(mean - 1.96 * se, mean * 1e-3)[ok], (mean + 1.96 * se)[ok], color="C0", alpha=0.3, label="95% band"
        )
    a.axvline(band, color="0.5", ls=":", lw=1, label="99.9% variance band")
    W_lo = lowest_wavenumber(psd)
    if W_lo > 0:
        a.axvline(W_lo, color="C3", ls="--", lw=0.8, label=f"lowest wavenumber of the PSD, {W_lo:.3g} rad/m")
    peak = target[ok].max()
    a.set_ylim(peak * 1e-6, peak * 10)
    x_lo = min(W[ok][0], 0.5 * W_lo) if W_lo > 0 else W[ok][0]
    a.set_xlim(x_lo, min(W[-1], 4 * band))
    a.set_xlabel("W (rad/m)")
    a.set_ylabel("Phi (m^3/rad), two-sided")
    a.legend(fontsize=7)
    a = ax["ratio"]
    ratio = np.where(live, mean / np.where(live, target, 1.0), np.nan)
    if n_use > 1:
        rse = np.where(live, se / np.where(live, target, 1.0), np.nan)
        a.fill_between(W[live], (ratio - 1.96 * rse)[live], (ratio + 1.96 * rse)[live], color="C0", alpha=0.3, lw=0, label="95% band")
    a.semilogx(W[live], ratio[live], "C0.-", lw=0.7, ms=2, label="Welch / target")
    a.axhline(1.0, color="k", lw=1)
    if W_lo > 0 and resolved_from > W_lo:  # a PSD with a low edge the segment cannot resolve
        a.axvspan(
            W[live][0], resolved_from, color="C3", alpha=0.1, label=f"below {resolved_from:.3g} rad/m: not resolved by the segment"
        )
    a.set_xlim(ax["PSD"].get_xlim())
    a.set_ylim(0.5, 1.5)
    a.set_xlabel("W (rad/m)")
    a.set_ylabel("estimate / target (1)")
    a.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    save_png(fig, png_path, dpi=110)
    return {
        "panels": panels,
        "welch_segment_m": nperseg * dx,
        "resolved_from": resolved_from,
        "lowest_wavenumber": W_lo,
        "traces": n_use,
    }
