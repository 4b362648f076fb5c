"""Runway profiles against their PSD (conventions §4), with fixed seeds and thresholds of about
five standard errors, the standard errors estimated from the spread across independent traces."""

import json
import math
import os

import h5py
import numpy as np
import pytest
from conftest import assert_figure
from scipy import stats

from mcsim import CaseError, MCSimError, load_case
from mcsim.case.psd import GaussianRoughness, TabulatedRoughness, iso8608_class_G0, iso8608_class_range, psd_model
from mcsim.roughness.profiles import case_sampler, welch_psd, write_profiles
from mcsim.roughness.sampler import ProfileSampler, hermite_evaluate

Z = 5.0  # standard errors


def within(estimate, target, se, z=Z):
    return np.all(np.abs(np.asarray(estimate) - target) <= z * np.asarray(se))


@pytest.fixture(scope="module")
def gaussian_traces():
    case = load_case("taxi-60")
    sampler = case_sampler(case, x_end=600.0)
    h, dh = sampler.sample(range(1500), seed=20261212)
    return sampler, h, dh


def test_gaussian_psd_closed_forms():
    psd = GaussianRoughness(0.51e-5, 0.102)
    assert psd.variance == pytest.approx(2.830e-5, rel=2e-4)  # conventions §4
    assert 2 * psd.cumulative(psd.band()) == pytest.approx(0.999 * psd.variance, rel=1e-12)
    xi = np.array([0.0, 0.3, 1.0, 2.0])
    # the closed-form correlation against the generic quadrature of the base class
    generic = [2 * psd._segment_integral(0, 40.0, x) for x in xi]
    assert np.allclose(psd.correlation(xi), generic, rtol=1e-8, atol=1e-18)


def test_ensemble_variance_matches_integral(gaussian_traces):
    sampler, h, _ = gaussian_traces
    # points 20 m apart are independent (correlation < 1e-6 beyond 2.4 m)
    per_trace = np.mean(h[:, ::186] ** 2, axis=1)
    se = per_trace.std(ddof=1) / math.sqrt(len(per_trace))
    assert sampler.captured_variance == pytest.approx(sampler.psd.variance, rel=1e-9)
    assert within(per_trace.mean(), sampler.psd.variance, se)
    assert se < 0.01 * sampler.psd.variance  # the check has teeth: 5 SE < 5 %
    assert abs(h.mean()) < Z * math.sqrt(sampler.psd.variance / h[:, ::186].size)


def test_welch_psd_matches_target_across_band(gaussian_traces):
    sampler, h, _ = gaussian_traces
    W, mean, se = welch_psd(h, sampler.dx, nperseg=1024)
    target = sampler.psd(W)
    band = (W > 0) & (target > 1e-4 * target.max())
    assert band.sum() > 50
    z = (mean[band] - target[band]) / se[band]
    assert np.max(np.abs(z)) < Z, np.max(np.abs(z))
    # and the relative agreement that tolerance implies
    assert np.max(np.abs(mean[band] / target[band] - 1)) < 0.1


def test_correlation_function_matches_exact(gaussian_traces):
    sampler, h, _ = gaussian_traces
    lags = np.arange(0, 30)  # grid lags, up to 3.1 m
    anchors = np.arange(0, h.shape[1] - 40, 186)
    est = np.array([np.mean(h[:, anchors] * h[:, anchors + L], axis=1) for L in lags])  # lags x traces
    mean = est.mean(axis=1)
    se = est.std(axis=1, ddof=1) / math.sqrt(est.shape[1])
    exact = sampler.psd.correlation(lags * sampler.dx)
    assert within(mean, exact, se)


def test_gaussian_marginals(gaussian_traces):
    sampler, h, _ = gaussian_traces
    u = h[:, ::186].ravel() / math.sqrt(sampler.psd.variance)
    n = u.size
    assert abs(stats.skew(u)) < Z * math.sqrt(6.0 / n)
    assert abs(stats.kurtosis(u)) < Z * math.sqrt(24.0 / n)
    assert stats.kstest(u, "norm").pvalue > 1e-6


def test_grid_interpolation_matches_direct_spectral_sum():
    sampler = case_sampler(load_case("taxi-60"), x_start=37.3, x_end=137.3)
    z = sampler.standard_normals(4, 9)
    h, dh = sampler.homogeneous(z[None])
    hd, dhd = sampler.direct(z, sampler.x)
    assert np.allclose(h[0], hd, rtol=0, atol=1e-12 * math.sqrt(sampler.psd.variance))
    assert np.allclose(dh[0], dhd, rtol=0, atol=1e-11 * math.sqrt(sampler.psd.variance))
    xm = sampler.x[:-1] + 0.37 * sampler.dx
    v, d = hermite_evaluate(sampler.x[0], sampler.dx, h[0], dh[0], xm)
    hv, dv = sampler.direct(z, xm)
    sigma = math.sqrt(sampler.psd.variance)
    sigma_slope = math.sqrt(sampler.psd.variance / (2 * sampler.psd.k_r))  # int W^2 Phi
    assert np.max(np.abs(v - hv)) < 1e-3 * sigma
    assert np.max(np.abs(d - dv)) < 1e-2 * sigma_slope
    # the interpolant's derivative is the grid slope at the nodes
    v0, d0 = hermite_evaluate(sampler.x[0], sampler.dx, h[0], dh[0], sampler.x[5:9])
    assert np.allclose(d0, dh[0, 5:9]) and np.allclose(v0, h[0, 5:9])


def _factors(n: int) -> set:
    out, p = set(), 2
    while p * p <= n:
        while n % p == 0:
            out.add(p)
            n //= p
        p += 1
    return out | ({n} if n > 1 else set())


@pytest.mark.parametrize("case", ["taxi-60", "takeoff-2.0", "landing-1.2"])
def test_fft_length_is_even_with_only_small_factors(case):
    """The period is even (a real Nyquist term) and a product of 2, 3 and 5: the next 5-smooth
    number after the span plus one to make it even was 3126 = 2 x 3 x 521 for taxi-60, a
    transform ten times as costly. Any span: the length covers it and is the smallest such."""
    spans = [(0.0, float(n)) for n in (99, 300, 1000, 3124, 3125)]
    spans.append(load_case(case).contact_range())
    for x_lo, x_hi in spans:
        sampler = case_sampler(load_case(case), x_start=x_lo, x_end=x_hi)
        n = sampler.n_fft
        assert n % 2 == 0 and _factors(n) <= {2, 3, 5}, n
        need = int(math.ceil(((sampler.n - 1) * sampler.dx + sampler.psd.correlation_length) / sampler.dx)) + 1
        assert n >= need
        assert not any(m % 2 == 0 and _factors(m) <= {2, 3, 5} for m in range(need, n)), (need, n)


def test_same_seed_same_traces_whatever_count_or_chunking():
    sampler = case_sampler(load_case("taxi-40"), x_end=200.0)
    many, _ = sampler.sample(range(12), seed=5)
    few, _ = sampler.sample([3, 7], seed=5)
    assert np.array_equal(many[[3, 7]], few)
    chunked = np.vstack([sampler.sample(range(a, a + 4), seed=5)[0] for a in (0, 4, 8)])
    assert np.array_equal(chunked, many)


def test_different_seeds_are_independent():
    sampler = case_sampler(load_case("taxi-40"), x_end=1400.0)
    a, _ = sampler.sample(range(4), seed=5)
    b, _ = sampler.sample(range(4), seed=6)
    sub = slice(None, None, 30)  # 3.2 m apart: nearly independent samples
    n = a[:, sub].size
    r = np.corrcoef(a[:, sub].ravel(), b[:, sub].ravel())[0, 1]
    assert abs(r) < Z / math.sqrt(n)
    # seeds r and r+1 share no traces (the root + k pitfall)
    for k in range(3):
        r = np.corrcoef(a[k + 1, sub], b[k, sub])[0, 1]
        assert abs(r) < Z / math.sqrt(a[0, sub].size)


def test_modulated_patch_local_variance():
    case = load_case(
        "taxi-60", {"profile": {"modulation": {"shape": "patch", "start": 300.0, "end": 500.0, "factor": 3.0, "taper": 20.0}}}
    )
    sampler = case_sampler(case, x_start=200.0, x_end=600.0)
    h, _ = sampler.sample(range(1500), seed=77)
    x = sampler.x
    sigma2 = sampler.psd.variance
    for lo, hi, e in ((310.0, 490.0, 3.0), (200.0, 275.0, 1.0), (525.0, 600.0, 1.0)):
        idx = np.flatnonzero((x >= lo) & (x <= hi))[::93]
        per_trace = np.mean(h[:, idx] ** 2, axis=1)
        se = per_trace.std(ddof=1) / math.sqrt(len(per_trace))
        assert within(per_trace.mean(), e**2 * sigma2, se), (lo, hi)
    # in the taper, point by point against the envelope
    idx = np.flatnonzero((x > 280.0) & (x < 300.0))[::40]
    est = h[:, idx] ** 2
    se = est.std(axis=0, ddof=1) / math.sqrt(est.shape[0])
    assert within(est.mean(axis=0), sampler.local_variance()[idx], se)
    assert np.all(np.diff(sampler.local_variance()[idx]) > 0)


def test_spatially_varying_amplitude_from_table():
    """A_r(x) rising linearly from A_r to 4 A_r: e(x) = sqrt(A_r(x) / A_r)."""
    xs = np.linspace(0.0, 400.0, 9)
    e = np.sqrt(1.0 + 3.0 * xs / 400.0)
    case = load_case("taxi-60", {"profile": {"modulation": {"shape": "table", "x": xs.tolist(), "e": e.tolist()}}})
    sampler = case_sampler(case, x_end=400.0)
    h, dh = sampler.sample(range(1200), seed=3)
    idx = np.searchsorted(sampler.x, [50.0, 200.0, 350.0])
    est = h[:, idx] ** 2
    se = est.std(axis=0, ddof=1) / math.sqrt(est.shape[0])
    target = sampler.psd.variance * (1.0 + 3.0 * sampler.x[idx] / 400.0)
    assert within(est.mean(axis=0), target, se, z=Z)
    assert np.allclose(sampler.local_variance()[idx], target, rtol=2e-3)  # monotone cubic vs linear


@pytest.mark.parametrize("road_class", list("ABCDEFGH"))
def test_iso8608_class_variance(road_class):
    case = load_case("taxi-60", {"profile": {"psd": {"kind": "iso8608", "road_class": road_class}}})
    psd = psd_model(case.profile.psd)
    n1, n2, n0 = 0.011, 2.83, 0.1
    span = n0**2 * (1 / n1 - 1 / n2)  # int (n/n0)^-2 dn over the band
    assert psd.variance == pytest.approx(iso8608_class_G0(road_class) * span, rel=1e-12)
    lo, hi = iso8608_class_range(road_class)
    assert lo * span < psd.variance < hi * span
    if road_class in "CF":  # sampling is class-independent up to scale: check two classes
        sampler = case_sampler(case, x_end=300.0)
        h, _ = sampler.sample(range(800), seed=8)
        per_trace = h[:, 0] ** 2  # one point a trace: the long wavelengths correlate along x
        se = per_trace.std(ddof=1) / math.sqrt(len(per_trace))
        assert within(per_trace.mean(), sampler.captured_variance, se)
        assert lo * span < per_trace.mean() < hi * span
        assert sampler.captured_variance == pytest.approx(psd.variance, rel=2e-3)


def test_iso8608_one_sided_convention_round_trip():
    """Welch's one-sided cycles/m estimate of the traces against G_d(n) itself."""
    from scipy.signal import welch

    case = load_case("taxi-60", {"profile": {"psd": {"kind": "iso8608", "road_class": "D"}}})
    sampler = case_sampler(case, x_end=1400.0)
    h, _ = sampler.sample(range(200), seed=1)
    f, G = welch(h, fs=1 / sampler.dx, nperseg=8192, axis=-1, detrend=False)
    mean, se = G.mean(axis=0), G.std(axis=0, ddof=1) / math.sqrt(h.shape[0])
    psd = sampler.psd
    sel = (f > 0.05) & (f < 2.0)
    # Hann leakage from the steep low end biases the bins by well under 5 %; allow it beside 5 SE
    tol = Z * se[sel] + 0.05 * psd.G_d(f[sel])
    assert np.all(np.abs(mean[sel] - psd.G_d(f[sel])) < tol)
    assert psd.correlation([0.0])[0] == pytest.approx(psd.variance, rel=1e-8)


def test_tabulated_psd(tmp_path):
    gauss = GaussianRoughness(0.51e-5, 0.102)
    W = np.geomspace(1e-3, 15.0, 400)
    path = tmp_path / "psd.csv"
    np.savetxt(path, np.column_stack([W, gauss(W)]), delimiter=",", header="W rad/m, Phi two-sided")
    table = TabulatedRoughness.from_file(str(path))
    # zero outside the table: the Gaussian's variance over the tabulated band, up to the power-law
    # interpolation between 400 geometric points (1e-4 where the Gaussian bends in log-log)
    in_band = 2 * (gauss.cumulative(W[-1]) - gauss.cumulative(W[0]))
    assert table.variance == pytest.approx(in_band, rel=3e-4)
    assert table.variance < gauss.variance
    # its cumulative integral against quadrature of its own interpolant
    from scipy.integrate import quad

    assert table.cumulative(3.0) == pytest.approx(quad(table, 0, 3.0, limit=500, points=W[W < 3])[0], rel=1e-7)
    n = W / (2 * np.pi)
    path2 = tmp_path / "psd_iso.csv"
    np.savetxt(path2, np.column_stack([n, 4 * np.pi * gauss(W)]), delimiter=",")
    table2 = TabulatedRoughness.from_file(str(path2), "one-sided-cycles")
    assert np.allclose(table2(W[5:-5]), table(W[5:-5]), rtol=1e-10)
    # a case file names its table relative to itself
    case_file = tmp_path / "case.toml"
    case_file.write_text('base = "taxi-60"\n[profile.psd]\nkind = "table"\nfile = "psd.csv"\n')
    case = load_case(case_file)
    sampler = case_sampler(case, x_end=100.0)
    assert sampler.psd.variance == pytest.approx(table.variance)


def test_profiles_file_layout(tmp_path):
    case = load_case("taxi-80")
    out = tmp_path / "p.h5"
    sampler = write_profiles(
        case, str(out), count=5, seed=11, length=120.0, slope=True, csv_dir=str(tmp_path / "csv"), plot=str(tmp_path / "p.png")
    )
    with h5py.File(out, "r") as f:
        assert f["h"].shape == (5, sampler.n) and f["h_slope"].shape == (5, sampler.n)
        assert np.array_equal(f["x"][...], sampler.x)
        h, hs = sampler.sample(range(5), 11)
        assert np.array_equal(f["h"][...], h) and np.array_equal(f["h_slope"][...], hs)
        k = 2 * np.pi / (100 * np.pi)
        assert np.allclose(f["h_mean"][...], 0.001 * sampler.x + 0.05 * np.sin(k * sampler.x))
        assert f.attrs["seed"] == 11 and f.attrs["schema"] == "mcsim.profiles/1"
        assert json.loads(f.attrs["psd"])["A_r"] == 0.51e-5
        assert "numpy_version" in f.attrs and 'base = "taxi-80"' in f.attrs["case_toml"]
    files = sorted(os.listdir(tmp_path / "csv"))
    assert files == [".mcsim-output"] + [f"trace_{k:05d}.csv" for k in range(5)]  # the manifest lists what mcsim wrote
    assert json.load(open(tmp_path / "csv" / ".mcsim-output"))["files"] == files[1:]
    data = np.loadtxt(tmp_path / "csv" / "trace_00002.csv", delimiter=",", comments="#", skiprows=12)
    assert np.allclose(data[:, 1], h[2], rtol=1e-9, atol=1e-15)
    assert_figure(tmp_path / "p.png")


@pytest.mark.parametrize(
    "over, fragment",
    [
        ({"profile": {"psd": {"A_r": -1.0}}}, "profile.psd.A_r"),
        ({"profile": {"psd": {"k_r": math.nan}}}, "profile.psd.k_r"),
        ({"profile": {"modulation": {"shape": "bumpy"}}}, "profile.modulation.shape"),
        ({"profile": {"modulation": {"shape": "patch", "start": 500.0, "end": 100.0}}}, "profile.modulation.end"),
        ({"profile": {"psd": {"kind": "iso8608", "road_class": "Z"}}}, "profile.psd.road_class"),
        ({"profile": {"psd": {"kind": "iso8608", "n_min": 3.0}}}, "profile.psd.n_max"),
        ({"profile": {"psd": {"kind": "table", "file": "/nonexistent/psd.csv"}}}, "does not exist"),
    ],
)
def test_bad_profile_cases(over, fragment):
    with pytest.raises(CaseError, match=None) as err:
        load_case("taxi-60", over)
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_aliasing_grid_and_zero_length_refused():
    psd = GaussianRoughness(0.51e-5, 0.102)
    with pytest.raises(MCSimError, match="aliases"):
        ProfileSampler(psd, x_start=0.0, x_end=100.0, dx=0.5)
    with pytest.raises(MCSimError, match="length"):
        ProfileSampler(psd, x_start=0.0, x_end=0.0)


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--dx", "0.6"], "aliases"),
        (["--length", "0"], "length"),
        (["--count", "0"], "count"),
        (["--seed", "-4"], "seed"),
    ],
)
def test_profiles_cli_refusals_leave_no_file(tmp_path, capsys, args, fragment):
    from mcsim.cli.commands import main

    out = tmp_path / "p.h5"
    with pytest.raises(SystemExit) as ex:
        main(["profiles", "taxi-60", "-o", str(out), "--plot", str(tmp_path / "p.png"), "--csv", str(tmp_path / "csv")] + args)
    err = capsys.readouterr().err
    assert ex.value.code == 2 and fragment in err and err.count("\n") == 1
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("layout", ["per-trace", "wide"])
def test_csv_header_gives_units_and_provenance_and_reads_back(tmp_path, layout):
    """The documented CSV format (docs/profiles.md), read back with the csv module alone: the
    header's units, seed and case, and the columns equal to the HDF5 file to 10 digits."""
    import csv

    from mcsim.roughness.profiles import read_csv_header

    case = load_case("taxi-60")
    out = tmp_path / "p.h5"
    write_profiles(case, str(out), count=3, seed=17, length=60.0, csv_dir=str(tmp_path / "csv"), csv_layout=layout)
    with h5py.File(out, "r") as f:
        x, h, mean = f["x"][...], f["h"][...], f["h_mean"][...]
    name = "trace_00001.csv" if layout == "per-trace" else "profiles.csv"
    path = tmp_path / "csv" / name
    with open(path, newline="") as fh:
        lines = fh.read().splitlines()
    header = {}
    for line in lines:
        if not line.startswith("# "):
            break
        key, _, value = line[2:].partition(": ")
        header[key] = value
    assert header == read_csv_header(str(path))
    assert header["seed"] == "17" and header["case"] == "taxi-60" and header["format"].startswith("mcsim.profiles.csv/1")
    assert header["units"] == "x m; h m; h_mean m" and "random part" in header["content"]
    assert float(header["dx"].split()[0]) == pytest.approx(x[1] - x[0], rel=1e-15)
    rows = list(csv.reader(line for line in lines if not line.startswith("#")))
    columns, values = rows[0], np.array(rows[1:], dtype=float)
    if layout == "per-trace":
        assert columns == ["x", "h", "h_mean"]
        expect = np.column_stack([x, h[1], mean])
    else:
        assert columns == ["x", "h_mean", "h_00000", "h_00001", "h_00002"]
        expect = np.column_stack([x, mean, h.T])
    assert values.shape == expect.shape
    assert np.allclose(values, expect, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("nperseg", [256, 255])
def test_welch_psd_is_two_sided_on_every_bin_including_dc_and_nyquist(nperseg):
    """White noise of variance s2 on a grid dx has the flat two-sided PSD s2 dx / (2 pi) on
    |W| <= pi/dx: every bin of the estimate, DC and Nyquist included, within 5 standard errors
    (was: the DC bin came out at half, scipy's one-sided DC not being doubled)."""
    from mcsim.roughness.profiles import welch_psd

    rng = np.random.default_rng(2024)
    dx, s2 = 0.25, 3.0
    h = rng.normal(0.0, math.sqrt(s2), size=(400, 4096))
    W, mean, se = welch_psd(h, dx, nperseg=nperseg)
    target = s2 * dx / (2 * math.pi)
    assert W[0] == 0.0 and (nperseg % 2 or W[-1] == pytest.approx(math.pi / dx))
    z = (mean - target) / se
    assert np.all(np.abs(z) < 5), (z[0], z[-1], np.abs(z).max())
    assert abs(mean[0] / target - 1) < 0.1 and abs(mean[-1] / target - 1) < 0.1


@pytest.mark.parametrize(
    "over, modulated",
    [
        ({}, False),
        ({"profile": {"psd": {"kind": "iso8608", "road_class": "C"}}}, False),
        ({"profile": {"modulation": {"shape": "patch", "factor": 2.0, "start": 400.0, "end": 600.0}}}, True),
    ],
)
def test_profile_figure_has_its_ratio_and_variance_panels_and_resolves_the_iso_low_end(tmp_path, over, modulated):
    from mcsim.roughness.profiles import lowest_wavenumber, plot_profiles, welch_psd, welch_segment

    case = load_case("taxi-60", over)
    out = tmp_path / "p.h5"
    write_profiles(case, str(out), count=40, seed=3)
    info = plot_profiles(str(out), str(tmp_path / "p.png"))
    assert_figure(tmp_path / "p.png", min_height=700)
    assert info["panels"] == ["traces"] + (["variance along x"] if modulated else []) + ["PSD", "ratio"]
    assert info["resolved_from"] <= max(info["lowest_wavenumber"], 0.25)
    if over.get("profile", {}).get("psd"):
        # ISO 8608: the segment puts the band's low edge at least four bins above zero, and the
        # first bins inside the band are no longer biased low (each within 5 standard errors)
        from mcsim.case.psd import psd_model

        psd = psd_model(case.profile.psd)
        W_lo = lowest_wavenumber(psd)
        assert info["resolved_from"] <= W_lo and info["welch_segment_m"] >= 4 * 2 * np.pi / W_lo
        with h5py.File(out, "r") as f:
            h, dx = f["h"][...], float(f.attrs["dx"])
        W, mean, se = welch_psd(h, dx, nperseg=welch_segment(h.shape[1], dx, psd))
        first = np.flatnonzero(W >= 1.5 * W_lo)[:5]
        z = (mean[first] - psd(W[first])) / se[first]
        assert np.all(np.abs(z) < 5), z
