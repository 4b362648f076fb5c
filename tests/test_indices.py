"""Pavement indices (mcsim.roughness.indices): IRI against the golden car's frequency response
and against an independent integration of the standard over exported traces; the straightedge
against profiles whose answer is known; the profile file, CSV and figure; refusals."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from conftest import assert_figure, run_cli
from scipy.integrate import solve_ivp

from mcsim.roughness.indices import GOLDEN_CAR, IRI_SPEED, golden_car_response, iri, straightedge
from mcsim.roughness.profiles import read_csv_header
from mcsim.support.errors import MCSimError


@pytest.mark.parametrize("wavelength", [1.5, 2.2, 5.0, 17.0, 25.0])
def test_iri_of_a_sinusoid_is_the_golden_cars_steady_state(wavelength):
    """Past the start-up, every whole-period segment of a sinusoid's IRI equals (2 / pi) |H(omega)|
    A / V, with H the car's suspension-velocity response, the 250 mm moving average's and the
    linear interpolation's known factors: to 0.1 %."""
    dx, A = 0.025, 0.002
    x = np.arange(0.0, wavelength * round(600 / wavelength) + dx / 2, dx)
    res = iri(x, A * np.sin(2 * np.pi * x / wavelength), segment=wavelength * round(100 / wavelength))
    k = res.baselength_samples
    assert k == 10
    omega = 2 * np.pi * IRI_SPEED / wavelength
    average = np.sin(np.pi * k * dx / wavelength) / (k * np.sin(np.pi * dx / wavelength))
    steady = 1000 * (2 / np.pi) * abs(golden_car_response(omega)[0]) * A * np.sinc(dx / wavelength) ** 2 * average / IRI_SPEED
    inner = res.segments[0, 1:-1]
    assert np.max(np.abs(inner / steady - 1)) < 1e-3, inner / steady - 1


def _independent_iri(x, h):
    """ASTM E1926 written again from the standard's text, integrated by DOP853: the 250 mm moving
    average by cumulative sums, the 11 m start-up, the rectified slope summed at every sample.
    The filtered profile is linear between samples, so DOP853 runs from sample to sample, never
    across a kink (across them it rejected every other step: 8 s a trace instead of 0.6 s)."""
    dx = x[1] - x[0]
    k = max(1, int(round(0.25 / dx)))
    c = np.concatenate([[0.0], np.cumsum(h)])
    hs = (c[k:] - c[:-k]) / k
    xs = x[: hs.size]
    V = 80 / 3.6
    k1, k2, cd, mu = GOLDEN_CAR["k1"], GOLDEN_CAR["k2"], GOLDEN_CAR["c"], GOLDEN_CAR["mu"]
    i11 = int(round(11.0 / dx))
    s0 = (hs[i11] - hs[0]) / (xs[i11] - xs[0])
    t = (xs - xs[0]) / V
    z = np.array([hs[0], V * s0, hs[0], V * s0])
    rectified = np.empty(t.size - 1)
    for i in range(t.size - 1):
        t_a, y_a, slope = t[i], hs[i], (hs[i + 1] - hs[i]) / (t[i + 1] - t[i])

        def rhs(tt, zz, t_a=t_a, y_a=y_a, slope=slope):
            zs, vs, zu, vu = zz
            f = k2 * (zs - zu) + cd * (vs - vu)
            return [vs, -f, vu, (f - k1 * (zu - (y_a + slope * (tt - t_a)))) / mu]

        z = solve_ivp(rhs, (t[i], t[i + 1]), z, method="DOP853", rtol=1e-10, atol=1e-12).y[:, -1]
        rectified[i] = abs(z[1] - z[3])
    return 1000 * np.mean(rectified) / V


def test_iri_of_exported_traces_matches_an_independent_implementation(tmp_path, capsys):
    """Two traces of taxi-60 written by mcsim profiles as CSV, read back: their IRI by an
    independent integration within 0.5 % of what the profile file records."""
    out = tmp_path / "p.h5"
    code, text, err = run_cli(
        capsys, "profiles", "taxi-60", "--count", 2, "--length", 120, "-o", out, "--indices", "--csv", tmp_path / "csv"
    )
    assert code == 0, err
    assert "IRI median" in text and "straightedge gap" in text
    with h5py.File(out, "r") as f:
        recorded = f["iri"][...]
        assert f["iri"].attrs["units"] == "m/km" and f["straightedge"].attrs["units"] == "m"
        assert f["iri_segments"].shape == (2, 2) and f.attrs["straightedge_length"] == 3.0
    for k in range(2):
        path = tmp_path / "csv" / f"trace_{k:05d}.csv"
        data = np.loadtxt(path, delimiter=",", comments="#", skiprows=sum(1 for line in open(path) if line.startswith("#")) + 1)
        x, h, h_mean = data.T
        assert _independent_iri(x, h + h_mean) == pytest.approx(recorded[k], rel=5e-3)
        header = read_csv_header(str(path))
        assert header["iri"].startswith(f"{recorded[k]:.6g} m/km")
    assert run_cli(capsys, "verify", out)[0] == 0


def test_straightedge_finds_a_dip_and_the_trough_of_a_wave():
    x = np.arange(0.0, 40.0, 0.01)
    dip = np.where((x > 20.0) & (x < 20.5), -0.004, 0.0)
    dev, at = straightedge(x, dip)
    assert dev[0] == pytest.approx(0.004) and 20.0 < at[0] < 20.5
    # a 3 m wave under a 3 m straightedge: ends on two crests, the trough 2 A below
    A = 0.002
    wave = A * np.sin(2 * np.pi * x / 3.0)
    dev, at = straightedge(x, wave)
    assert dev[0] == pytest.approx(2 * A, rel=1e-6)
    assert np.isclose(np.sin(2 * np.pi * at[0] / 3.0), -1.0, atol=1e-4)
    # a bump lifts the beam when one end rests on it (a rolling straightedge's wheel): the gap
    # beside it is the bump's height less the beam's slope over one sample; a slope has none
    assert straightedge(x, -dip)[0][0] == pytest.approx(0.004 * (1 - 0.01 / 3.0), rel=1e-9)
    assert straightedge(x, 0.01 * x)[0][0] == pytest.approx(0.0, abs=1e-12)


def test_bad_profiles_and_settings_are_one_line(tmp_path, capsys):
    x = np.arange(0.0, 50.0, 0.25)
    for call, fragment in (
        (lambda: iri(x**1.01, x), "equally spaced"),
        (lambda: iri(x[:20], x[:20]), "start-up needs more than 11 m"),
        (lambda: iri(x, x, segment=0.0), "segment = 0.0"),
        (lambda: iri(x, x[:-1]), "elevations per profile"),
        (lambda: iri(x, np.full(x.size, np.nan)), "finite"),
        (lambda: straightedge(x, x, length=100.0), "accepted 2 to"),
    ):
        with pytest.raises(MCSimError, match=fragment):
            call()
    out = tmp_path / "p.h5"
    code, _, err = run_cli(capsys, "profiles", "taxi-60", "--count", 2, "-o", out, "--segment", 50)
    assert code == 2 and "accepted with --indices" in err and not out.exists()
    code, _, err = run_cli(capsys, "profiles", "taxi-60", "--count", 2, "--length", 30, "-o", out, "--indices", "--straightedge", 40)
    assert code == 2 and "straightedge: length = 40 m" in err and not out.exists() and "Traceback" not in err


def test_the_indices_figure(tmp_path, capsys):
    png = tmp_path / "i.png"
    code, _, err = run_cli(
        capsys, "profiles", "taxi-60", "--count", 8, "--length", 60, "-o", tmp_path / "p.h5", "--indices", "--indices-plot", png
    )
    assert code == 0, err
    assert_figure(str(png))


def test_sampled_traces_have_the_iri_the_closed_form_gives():
    """ISO 8608 class C traces of 1 km: their mean IRI within 5 standard errors of the Gaussian
    closed form (the car's response integrated against the PSD): a second method, independent of
    the stepping."""
    from mcsim import load_case
    from mcsim.roughness.indices import expected_iri
    from mcsim.roughness.profiles import case_sampler

    case = load_case("taxi-60", {"profile": {"psd": {"kind": "iso8608", "road_class": "C"}}})
    sampler = case_sampler(case, x_end=1000.0)
    h, _ = sampler.sample(range(200), seed=1)
    values = iri(sampler.x, h).whole
    se = values.std(ddof=1) / np.sqrt(values.size)
    assert abs(values.mean() - expected_iri(sampler.psd, sampler.dx)) < 5 * se
