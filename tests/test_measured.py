"""Measured profiles (mcsim.roughness.measured, mcsim profile-import): a synthetic profile of a
known PSD gives its parameters back within the reported intervals over many seeds; the file, its
units and indices; every bad file refused in one line with nothing written."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from conftest import assert_figure, run_cli

from mcsim import load_case
from mcsim.roughness.indices import iri
from mcsim.roughness.measured import fit_gaussian, fit_iso8608, read_profile_csv
from mcsim.roughness.profiles import case_sampler


def _inside(fit, key, true):
    lo, hi = fit[f"{key}_ci"]
    return lo <= true <= hi


@pytest.mark.parametrize(
    "over, fit, truth",
    [
        ({}, fit_gaussian, {"A_r": 5.1e-6, "k_r": 0.102}),
        ({"profile": {"psd": {"kind": "iso8608", "road_class": "C"}}}, fit_iso8608, {"G0": 256e-6, "waviness": 2.0}),
        ({"profile": {"psd": {"kind": "iso8608", "G0": 5e-5, "waviness": 2.5}}}, fit_iso8608, {"G0": 5e-5, "waviness": 2.5}),
    ],
)
def test_a_synthetic_profile_gives_its_parameters_back_within_the_intervals(over, fit, truth):
    """Twenty traces of the built-in runway sampled from a known PSD: each parameter's 95 %
    interval holds the true value in at least 15 of 20 (a correct interval misses that often
    with probability 3e-4), and the estimates centre on it (mean z within 3 / sqrt(20))."""
    sampler = case_sampler(load_case("taxi-60", over))
    h, _ = sampler.sample(range(20), seed=21)
    fits = [fit(sampler.x, row) for row in h]
    for key, true in truth.items():
        assert sum(_inside(f, key, true) for f in fits) >= 15, (key, [f[key] for f in fits])
        z = []
        for f in fits:
            lo, hi = f[f"{key}_ci"]
            log = key in ("A_r", "G0")
            est, a, b, t = (np.log(f[key]), np.log(lo), np.log(hi), np.log(true)) if log else (f[key], lo, hi, true)
            z.append((est - t) / ((b - a) / 2 / 1.959963984540054))
        assert abs(np.mean(z)) < 3 / np.sqrt(20), (key, np.mean(z))
    assert {f.get("road_class") for f in fits} <= {None, "C", "B"}


def _write(path, x, h, header="distance (m),elevation (mm)", scale=1e3, fmt="{:.6f}"):
    with open(path, "w") as fh:
        fh.write("# synthetic: made by mcsim from taxi-60's PSD\n" + header + "\n")
        for a, b in zip(x, h):
            fh.write(f"{fmt.format(a)},{fmt.format(scale * b)}\n")
    return str(path)


def test_import_writes_the_trace_its_indices_and_fits(tmp_path, capsys):
    sampler = case_sampler(load_case("taxi-60"), x_end=400.0)
    h = sampler.sample([0], seed=3)[0][0]
    csv = _write(tmp_path / "runway.csv", sampler.x, h)
    out, png = tmp_path / "m.h5", tmp_path / "m.png"
    code, text, err = run_cli(capsys, "profile-import", csv, "-o", out, "--plot", png)
    assert code == 0, err
    assert "IRI" in text and "Gaussian A_r" in text and "ISO 8608 class" in text
    with h5py.File(out, "r") as f:
        assert f["h"].attrs["units"] == "m" and f.attrs["h_unit"] == "mm"
        assert np.allclose(f["h"][0], np.round(1e3 * h, 6) / 1e3, atol=1e-12)  # mm read back as m
        assert f["iri"][0] == pytest.approx(iri(sampler.x, h).whole[0], rel=1e-6)
        g = json.loads(f.attrs["fit_gaussian"])
        assert g["A_r_ci"][0] < g["A_r"] < g["A_r_ci"][1]
    assert run_cli(capsys, "verify", out)[0] == 0
    assert_figure(str(png))
    # units as options override the header's; a header without units is in metres
    plain = _write(tmp_path / "plain.csv", sampler.x, h, header="x,h", scale=1.0, fmt="{:.9f}")
    x, hm, units = read_profile_csv(plain)
    assert units == {"x_unit": "m", "h_unit": "m", "columns": ["x", "h"]} and np.allclose(hm, h, atol=1e-9)
    x, hmm, units = read_profile_csv(plain, h_unit="mm")
    assert np.allclose(hmm, 1e-3 * hm) and units["h_unit"] == "mm"


@pytest.mark.parametrize(
    "content, fragment",
    [
        ("", "is empty"),
        ("# only a comment\n", "has no header"),
        ("x\n1\n2\n3\n", "the header has 1 column"),
        ("x,h\n0,1\n1,2\n", "has 2 rows; accepted at least 3"),
        ("x,h\n0,1\n1,abc\n2,3\n", "line 3: '1' or 'abc' is not a number"),
        ("x,h\n0,1\n1,nan\n2,3\n", "not a finite number"),
        ("x,h\n0,1\n1,2\n1.5,3\n3,4\n", "not equally spaced"),
        ("x,h\n0,1\n2,2\n1,3\n", "not increasing"),
        ("x (s),h\n0,1\n1,2\n2,3\n", "'s' is not a length"),
    ],
)
def test_bad_files_are_one_line_and_nothing_is_written(tmp_path, capsys, content, fragment):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    out = tmp_path / "o.h5"
    code, _, err = run_cli(capsys, "profile-import", path, "-o", out)
    assert code == 2 and fragment in err and err.count("\n") == 1 and "Traceback" not in err, err
    assert not out.exists()


def test_other_refusals(tmp_path, capsys):
    (tmp_path / "latin.csv").write_bytes("x,h\n0,1\n1,2\n2,\xe9\n".encode("latin-1"))
    code, _, err = run_cli(capsys, "profile-import", tmp_path / "latin.csv", "-o", tmp_path / "o.h5")
    assert code == 2 and "not UTF-8" in err
    code, _, err = run_cli(capsys, "profile-import", tmp_path / "missing.csv", "-o", tmp_path / "o.h5")
    assert code == 2 and "does not exist" in err
    short = tmp_path / "short.csv"
    short.write_text("x,h\n" + "".join(f"{0.25 * k},0\n" for k in range(20)))
    code, _, err = run_cli(capsys, "profile-import", short, "-o", tmp_path / "o.h5")
    assert code == 2 and "start-up needs more than 11 m" in err
    # the input named as the output is refused before anything is read or written
    code, _, err = run_cli(capsys, "profile-import", short, "-o", short)
    assert code == 2 and short.read_text().startswith("x,h")
    assert not (tmp_path / "o.h5").exists()


def _table_case(tmp_path, rows, extra=""):
    table = tmp_path / "runway.csv"
    table.write_text("distance (m),elevation (mm)\n" + "".join(f"{x:.4f},{1e3 * h:.6f}\n" for x, h in rows))
    case = tmp_path / "c.toml"
    case.write_text(f'base = "taxi-60"\nduration = 2.0\n{extra}[profile.mean]\ntable = "runway.csv"\n')
    return str(case), table


def test_a_measured_mean_profile_is_the_sampled_curve_in_every_method(tmp_path):
    """A table that samples the built-in mean profile's sine every 0.25 m gives the deterministic
    response of the sine itself (pem's mean, the stage kernel's) to the interpolation's error,
    and drops the base's slope and sine: the table is the mean profile."""
    x = np.arange(0.0, 1400.01, 0.25)
    sine = 0.05 * np.sin(2 * np.pi * x / (100 * np.pi))
    path, _ = _table_case(tmp_path, zip(x, sine))
    measured = load_case(path)
    assert measured.profile.mean.slope == 0.0 and measured.profile.mean.amplitude == 0.0
    assert measured.profile.mean.table_sha256 is not None
    analytic = load_case("taxi-60", {"duration": 2.0, "profile": {"mean": {"slope": 0.0}}})
    from mcsim.analytic.pem import deterministic_mean
    from mcsim.case.track import MeanProfile

    mp = MeanProfile(measured.profile.mean)
    assert np.allclose(mp.height(x[::40]), sine[::40], atol=1e-9)
    names = ["z1.disp", "tyre.force", "wingL.root_moment"]
    a, b = deterministic_mean(measured, names), deterministic_mean(analytic, names)
    # the table's elevations written to 1e-9 m, its slopes the spline's: 1e-6 of each channel's peak
    assert np.max(np.abs(a - b) / np.abs(b).max(axis=1, keepdims=True)) < 1e-5


def test_a_measured_runway_with_roughness_validates(tmp_path):
    """The aircraft over a measured runway with the case's random roughness on top: Monte Carlo
    against pem, every comparison agrees; the closed forms without a mean for a table refuse."""
    from mcsim.analytic import analytic_statistics
    from mcsim.support.errors import MCSimError
    from mcsim.validation.validate import validate

    sampler = case_sampler(load_case("taxi-60"), x_end=1400.0)
    rough = sampler.sample([0], seed=9)[0][0]
    path, _ = _table_case(tmp_path, zip(sampler.x, 0.5 * rough), extra='[runway]\ncoupling = "frozen"\n')
    case = load_case(path)
    s = validate(case, n=600, seed=2, out_dir=str(tmp_path / "v"), channels=["z1.disp", "tyre.force"])
    assert s["methods"] == ["pem"] and all(r["agrees"] for r in s["results"]), [
        (r["channel"], r["statistic"], r["max_abs_z"]) for r in s["results"] if not r["agrees"]
    ]
    assert any("measured mean profile" in n for n in s["notes"])
    with pytest.raises(MCSimError, match="measured mean profile"):
        analytic_statistics(case, "exact", channels=["z1.disp"])


def test_a_bad_or_changed_table_is_one_line(tmp_path, capsys):
    from mcsim.support.errors import CaseError

    x = np.arange(0.0, 110.01, 0.5)  # the wheel rolls from 100 m to 133 m in 2 s
    path, table = _table_case(tmp_path, zip(x, 0 * x))
    with pytest.raises(CaseError, match=r"covers x in \[0, 110\] m; the wheel rolls over"):
        load_case(path)
    long = np.arange(0.0, 1400.01, 0.5)
    path, table = _table_case(tmp_path, zip(long, 0 * long))
    case = load_case(path)
    table.write_text(table.read_text().replace("0.000000", "1.000000", 1))
    from mcsim.case.track import MeanProfile

    with pytest.raises(CaseError, match="the file changed since the case was loaded"):
        MeanProfile(case.profile.mean)
    (tmp_path / "runway.csv").unlink()
    code, _, err = run_cli(capsys, "show", path)
    assert code == 2 and "profile.mean.table" in err and "does not exist" in err and "Traceback" not in err
