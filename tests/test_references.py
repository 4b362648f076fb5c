"""External closed forms in ``mcsim validate``: HDF5, CSV and callable references, interpolated
onto the run's grid, compared like the built-in methods; every unusable reference refused in one
line before the run."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from mcsim import load_case
from mcsim.analytic import analytic_statistics
from mcsim.cli.commands import main
from mcsim.support.errors import MCSimError
from mcsim.validation.references import reference_statistics
from mcsim.validation.validate import validate

CASE = {"duration": 2.0}
CHANNELS = ["z1.disp", "tyre.force", "wingL.1.disp"]


@pytest.fixture(scope="module")
def pem():
    return analytic_statistics(load_case("taxi-60", CASE), "pem", channels=CHANNELS)


def _write_csv(path, pem, *, every=5, var_factor=1.0, channels=CHANNELS, stats=("mean", "var")):
    t = pem.t
    idx = np.arange(0, t.size, every)
    if idx[-1] != t.size - 1:
        idx = np.append(idx, t.size - 1)
    with open(path, "w") as fh:
        fh.write("# my closed form; units: m, N; derived by hand\n")
        fh.write("t," + ",".join(f"{c}.{s}" for c in channels for s in stats) + "\n")
        for k in idx:
            vals = []
            for c in channels:
                i = pem.channel(c)
                vals += [repr(float(pem.mean[i, k]))] * ("mean" in stats) + [repr(float(var_factor * pem.var[i, k]))] * (
                    "var" in stats
                )
            fh.write(f"{float(t[k])!r}," + ",".join(vals) + "\n")
    return str(path)


def test_a_correct_reference_agrees_in_every_form(tmp_path, pem):
    """The pseudo-excitation statistics as a user's CSV on a five times coarser grid, as an HDF5
    file on the run's grid and as a callable: every comparison agrees."""
    case = load_case("taxi-60", CASE)
    csv_path = _write_csv(tmp_path / "mine.csv", pem)
    h5_path = str(tmp_path / "mine.h5")
    pem.to_hdf5(h5_path)

    def formula(t):
        return {c: (np.interp(t, pem.t, pem.mean[pem.channel(c)]), np.interp(t, pem.t, pem.var[pem.channel(c)])) for c in CHANNELS}

    refs = [("csv", csv_path), ("hdf5", h5_path), ("callable", formula)]
    summary = validate(case, n=1000, seed=2, out_dir=str(tmp_path / "v"), channels=CHANNELS, references=refs)
    for label in ("csv", "hdf5", "callable"):
        rows = [r for r in summary["results"] if r["method"] == label]
        assert len(rows) == 2 * len(CHANNELS), label
        assert all(r["agrees"] for r in rows), [(r["channel"], r["statistic"], r["max_abs_z"]) for r in rows if not r["agrees"]]
    report = open(tmp_path / "v" / "report.md").read()
    assert "**csv** (reference " in report and "mine.csv" in report
    assert json.load(open(tmp_path / "v" / "summary.json"))["references"]["hdf5"] == h5_path


def test_a_reference_five_percent_off_in_variance_is_rejected_at_n_2000(tmp_path, pem):
    """The issue's criterion: on a taxi case at N = 2000 the correct reference agrees on every
    comparison and a copy with every variance 5 % too large is rejected. The pointwise
    family-wise test alone cannot see 5 % at this N (one standard error of a variance is 3.2 %);
    the pooled test over time, from the run's 20 independent batches, does."""
    case = load_case("taxi-60", CASE)
    good = _write_csv(tmp_path / "good.csv", pem)
    off = _write_csv(tmp_path / "off.csv", pem, var_factor=1.05)
    summary = validate(case, n=2000, seed=5, out_dir=str(tmp_path / "v"), channels=CHANNELS, references=[("good", good), ("off", off)])
    rows = {m: [r for r in summary["results"] if r["method"] == m] for m in ("good", "off", "pem")}
    assert all(r["agrees"] for r in rows["good"] + rows["pem"])
    assert all(r["batches"] == 20 for r in rows["good"])
    var_off = [r for r in rows["off"] if r["statistic"] == "var"]
    assert not all(r["agrees"] for r in var_off)
    assert max(r["pooled_t"] for r in var_off) > max(r["pooled_threshold"] for r in var_off)
    # the means of the 5 %-off copy are the correct ones: they agree
    assert all(r["agrees"] for r in rows["off"] if r["statistic"] == "mean")


def test_interpolation_error_is_estimated_off_the_grid(pem):
    case = load_case("taxi-60", CASE)
    from mcsim.case.grid import output_grid
    from mcsim.validation import references

    t = output_grid(case).t

    def formula(times):
        return {"z1.disp": (None, np.interp(times, pem.t, pem.var[pem.channel("z1.disp")]))}

    on_grid = reference_statistics(formula, t, label="f", channel_names=CHANNELS)
    assert np.all(on_grid.var_err == 0) and np.all(np.isnan(on_grid.mean))
    assert on_grid.attrs["interpolation"] == "none (the run's grid)"
    # a reference off the run's grid (every 0.05 s, shifted by half an output step): a cubic
    # through its points, |cubic - linear| as its error, exact at the times it shares with the run
    fine = analytic_statistics(case, "pem", channels=["z1.disp"], output_dt=0.005)
    exact = fine.var[0]
    pick = np.r_[0, np.arange(1, fine.t.size, 10), fine.t.size - 1]
    hit, placed = references._on_grid(fine.t[pick], t, 1e-9)
    assert not placed and np.sum(hit >= 0) == 2  # only the two ends fall on the grid
    value, err, refused = references._interpolate(fine.t[pick], exact[pick], t, hit)
    truth = exact[::2]
    ok = ~refused
    assert np.max(err) > 0 and np.all(np.abs(value[ok] - truth[ok]) <= err[ok] + 1e-12 * np.max(truth))
    assert np.all(np.isnan(value[refused]))
    # a statistic that jumps within one step is not interpolated there; a resolved one nowhere
    jump = np.where(fine.t[pick] < 0.3, 0.0, 1.0)
    _, _, gone = references._interpolate(fine.t[pick], jump, t, hit)
    assert np.all(gone == ((t > 0.255) & (t < 0.305)))
    smooth = np.sin(fine.t[pick])
    assert not np.any(references._interpolate(fine.t[pick], smooth, t, hit)[2])


def test_a_coarse_reference_from_rest_is_compared_at_its_own_times(tmp_path):
    """The quarter car from rest, its variances written every 0.05 s while the run writes every
    0.01 s: interpolated, the variances rising within the first reference step were rejected
    (|z| 8.2 and 12.7 on z1.vel, z2.vel); compared at the file's own times they agree on 4 of 4,
    the same file 5 % off is still rejected, and the file shifted off the run's grid is
    interpolated, refused inside the steps it does not resolve, and agrees."""
    mod, toml = _example()
    case = load_case(toml, {"duration": 3.0})
    channels = ["z1.disp", "z1.vel", "z2.disp", "z2.vel"]
    fine = analytic_statistics(case, "pem", channels=channels, output_dt=0.005)

    def write(name, factor=1.0, shift=0):
        pick = list(range(shift, fine.t.size, 10))
        pick = sorted({0, *pick, fine.t.size - 1})
        path = tmp_path / name
        with open(path, "w") as fh:
            fh.write("t," + ",".join(f"{c}.var" for c in channels) + "\n")
            for k in pick:
                row = [repr(factor * float(fine.var[fine.channel(c), k])) for c in channels]
                fh.write(f"{float(fine.t[k])!r}," + ",".join(row) + "\n")
        return str(path)

    refs = [("coarse", write("coarse.csv")), ("off", write("off.csv", 1.05)), ("shifted", write("shifted.csv", shift=1))]
    s = validate(case, n=2000, seed=3, out_dir=str(tmp_path / "v"), channels=channels, references=refs)
    rows = {(r["method"], r["channel"]): r for r in s["results"] if r["statistic"] == "var"}
    assert all(rows[("coarse", c)]["agrees"] for c in channels), [rows[("coarse", c)] for c in channels]
    assert not all(rows[("off", c)]["agrees"] for c in channels)
    assert all(rows[("shifted", c)]["agrees"] for c in channels)
    grids = s["reference_grids"]
    assert grids["coarse"].startswith("none: compared at its own 61 times")
    assert grids["shifted"].startswith("cubic spline off the run's grid") and " 0 (channel" not in grids["shifted"]
    report = (tmp_path / "v" / "report.md").read_text()
    assert "compared at its own 61 times" in report and "refused where the statistic changes" in report


@pytest.mark.parametrize(
    "content, fragment",
    [
        ("", "is empty"),
        ("x,z1.disp.var\n0,1\n2,1\n", "must start with 't'"),
        ("t,z1.disp.std\n0,1\n2,1\n", "'z1.disp.std' is not '<channel>.mean' or '<channel>.var'"),
        ("t,z1.disp.var,z1.disp.var\n0,1,1\n2,1,1\n", "appears twice"),
        ("t,z1.disp.var\n0,1\n1,abc\n2,1\n", "line 3, column 'z1.disp.var': 'abc' is not a number"),
        ("t,z1.disp.var\n0,1\n1,nan\n2,1\n", "line 3, column 'z1.disp.var': nan is not a finite number"),
        ("t,z1.disp.var\n0,1\n1,2,3\n", "line 3: 3 values, the header has 2 columns"),
        ("t,z1.disp.var\n0,1\n", "at least two times"),
        ("t,z1.disp.var\n0,1\n0,1\n", "not strictly increasing"),
        ("t,z1.disp.var\n0,1\n1.5,1\n", "covers t in [0, 1.5] s; the run needs [0, 2] s"),
        ("t,nose.disp.var\n0,1\n2,1\n", "names channel 'nose.disp', which this case does not have"),
    ],
)
def test_malformed_csv_references_are_refused_in_one_line_before_the_run(tmp_path, capsys, content, fragment, monkeypatch):
    path = tmp_path / "ref.csv"
    path.write_text(content)
    (tmp_path / "c.toml").write_text('base = "taxi-60"\nduration = 2.0\n')
    monkeypatch.setattr("mcsim.validation.validate.run_ensemble", lambda *a, **k: pytest.fail("the run started"))
    with pytest.raises(SystemExit) as ex:
        main(["validate", str(tmp_path / "c.toml"), "--n", "16", "-o", str(tmp_path / "v"), "--reference", f"mine={path}"])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and err.count("\n") == 1 and err.startswith("mcsim: error: reference 'mine': "), err
    assert fragment in err, err
    assert not os.path.exists(tmp_path / "v")


def test_other_unusable_references(tmp_path, pem):
    case = load_case("taxi-60", CASE)
    out = str(tmp_path / "v")
    with pytest.raises(MCSimError, match="reference 'x': the file '.*nope.csv' does not exist"):
        validate(case, n=16, out_dir=out, references=[("x", str(tmp_path / "nope.csv"))])
    with pytest.raises(MCSimError, match="already taken"):
        validate(case, n=16, out_dir=out, references=[("pem", _write_csv(tmp_path / "a.csv", pem))])
    with pytest.raises(MCSimError, match="the callable raised ZeroDivisionError"):
        validate(case, n=16, out_dir=out, references=[("f", lambda t: 1 / 0)])
    with pytest.raises(MCSimError, match="its var is not finite"):
        validate(case, n=16, out_dir=out, references=[("f", lambda t: {"z1.disp": (None, np.full(t.size, np.nan))})])
    bad = str(tmp_path / "bad.h5")
    pem.to_hdf5(bad)
    import h5py

    with h5py.File(bad, "r+") as f:
        f["var"][0, 3] = np.inf  # edited by hand: the digest no longer matches
    with pytest.raises(MCSimError, match="reference 'h' .*damaged"):
        validate(case, n=16, out_dir=out, references=[("h", bad)])
    assert not os.path.exists(out)


def test_cli_labels(tmp_path, capsys, pem):
    csv_path = _write_csv(tmp_path / "mine.csv", pem)
    with pytest.raises(SystemExit) as ex:
        main(["validate", "taxi-60", "--reference", csv_path, "--reference", csv_path, "--label", "a", "-o", str(tmp_path / "v")])
    assert ex.value.code == 2 and "--reference LABEL=FILE" in capsys.readouterr().err


# ------------------------------------------------------------------------------ the worked example


def _example():
    import importlib.util

    here = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "examples")
    spec = importlib.util.spec_from_file_location("quarter_car", os.path.join(here, "quarter_car.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod, os.path.join(here, "quarter-car.toml")


def test_worked_example_a_users_quarter_car_formula_agrees_and_five_percent_off_fails(tmp_path):
    """docs/validation.md's worked example, as written: the user's stationary quarter-car
    variances (an independent frequency-domain formula, no mcsim inside) agree on every channel
    from t = 10 s; the copy 5 % off is rejected on every channel, at N = 2000."""
    mod, toml = _example()
    mine, off = str(tmp_path / "mine.csv"), str(tmp_path / "off.csv")
    mod.write(mine)
    mod.write(off, factor=1.05)
    case = load_case(toml)
    channels = ["z1.disp", "z1.vel", "z1.acc", "z2.disp"]
    s = validate(
        case,
        n=2000,
        seed=0,
        out_dir=str(tmp_path / "qc"),
        channels=channels,
        references=[("mine", mine), ("off", off)],
        compare_from=10.0,
    )
    rows = {(r["method"], r["channel"]): r for r in s["results"] if r["statistic"] == "var"}
    for ch in channels:
        assert rows[("mine", ch)]["agrees"], rows[("mine", ch)]
        assert not rows[("off", ch)]["agrees"], rows[("off", ch)]
        assert rows[("pem", ch)]["agrees"]
    # the formula is the stationary limit of pem: the two agree to the quadrature's accuracy
    pem = analytic_statistics(case, "pem", channels=channels)
    assert mod.stationary_variance(0, 0) == pytest.approx(pem.var[0, -1], rel=2e-3)
    assert "compared from t = 10 s" in (tmp_path / "qc" / "report.md").read_text()


def test_a_stationary_reference_needs_compare_from_and_compare_from_is_checked(tmp_path):
    mod, toml = _example()
    mine = str(tmp_path / "mine.csv")
    mod.write(mine)
    case = load_case(toml)
    with pytest.raises(MCSimError, match=r"covers t in \[10, 20\] s; the run needs \[0, 20\] s"):
        validate(case, n=100, out_dir=str(tmp_path / "a"), channels=["z1.disp"], references=[("mine", mine)])
    for bad in (-1.0, 20.0, float("nan"), True):
        with pytest.raises(MCSimError, match="compare_from"):
            validate(case, n=100, out_dir=str(tmp_path / "b"), channels=["z1.disp"], compare_from=bad)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
