"""Response criteria (mcsim.ensemble.exceedance): counted per time and over the run, bitwise
across blocks, threads and resume; against the Gaussian prediction in validate (agreeing where
it is true, rejecting a wrong one); units and refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli

from mcsim import load_case
from mcsim.analytic import analytic_statistics
from mcsim.engine import make_plan, run_ensemble
from mcsim.ensemble.exceedance import gaussian_exceedance, parse_exceedances, wilson_interval
from mcsim.ensemble.results import EnsembleResult
from mcsim.model.channels import channel_names
from mcsim.model.coupled import build_model
from mcsim.support.errors import MCSimError
from mcsim.validation.validate import exceedance_rows

CRITERIA = ["|z1.acc|:0.05g", "z2.disp:4mm"]


@pytest.fixture(scope="module")
def run():
    case = load_case("taxi-60", {"duration": 3.0})
    return case, run_ensemble(
        make_plan(case, n=2000, seed=4, block=64, channels=["z1.acc"], exceedances=CRITERIA), workers=2, progress=False
    )


def test_counts_are_the_realisations_beyond_the_level(run):
    """The counts equal what the kept trajectories show, and the channels join the recorded ones."""
    case, res = run
    plan = make_plan(case, n=48, seed=4, channels=["z1.acc"], exceedances=CRITERIA, trajectories=48)
    small = run_ensemble(plan, workers=1, progress=False)
    assert small.channels == ["z1.acc", "z2.disp"]
    y = small.trajectories  # (48, n_ch, n_t)
    beyond = np.abs(y[:, 0]) > 0.05 * 9.80665
    assert np.array_equal(small.exceedance.per_time[0], beyond.sum(axis=0))
    assert small.exceedance.ever[0] == np.any(beyond, axis=1).sum()
    assert np.array_equal(small.exceedance.per_time[1], (y[:, 1] > 4e-3).sum(axis=0))


@pytest.mark.parametrize("block, workers", [(16, 1), (128, 2)])
def test_bitwise_across_blocks_and_threads(run, block, workers):
    case, res = run
    other = run_ensemble(
        make_plan(case, n=2000, seed=4, block=block, channels=["z1.acc"], exceedances=CRITERIA), workers=workers, progress=False
    )
    assert np.array_equal(other.exceedance.per_time, res.exceedance.per_time) and np.array_equal(
        other.exceedance.ever, res.exceedance.ever
    )


def test_resume_and_the_file_keep_them(run, tmp_path):
    case, res = run
    plan = make_plan(case, n=2000, seed=4, block=64, channels=["z1.acc"], exceedances=CRITERIA)
    ckpt = str(tmp_path / "r.ckpt")
    assert run_ensemble(plan, workers=2, checkpoint=ckpt, stop_after_blocks=3, progress=False) is None
    back = run_ensemble(plan, workers=1, checkpoint=ckpt, resume=True, progress=False)
    assert np.array_equal(back.exceedance.per_time, res.exceedance.per_time)
    path = str(tmp_path / "r.h5")
    res.to_hdf5(path)
    read = EnsembleResult.from_hdf5(path)
    assert read.exceedance.criteria == res.exceedance.criteria and np.array_equal(read.exceedance.per_time, res.exceedance.per_time)
    # a run without criteria records what it always did
    plain = make_plan(case, n=16, seed=4)
    assert "exceedances" not in json.loads(plain.to_json())


def test_the_gaussian_prediction_agrees_and_a_wrong_one_is_rejected(run):
    """taxi-60 is linear and Gaussian: pem's prediction holds at every time (N = 2000); pem with a
    variance 30 % too large does not."""
    case, res = run
    pem = analytic_statistics(case, "pem", channels=["z1.acc", "z2.disp"])
    rows = exceedance_rows(res, {"pem": pem})
    assert all(r["agrees"] and r["tested_times"] > 100 for r in rows), rows
    assert all(r["over_run_consistent"] for r in rows)
    wrong = analytic_statistics(case, "pem", channels=["z1.acc", "z2.disp"])
    wrong.var = wrong.var * 1.3
    assert not any(r["agrees"] for r in exceedance_rows(res, {"wrong": wrong}))


def test_units_forms_and_refusals():
    names = channel_names(build_model(load_case("taxi-60")))
    (ch, level, absolute), (ch2, level2, _) = parse_exceedances(["|z1.acc|:0.4g", "tyre.force:2MN"], names)
    assert (ch, absolute) == ("z1.acc", True) and level == pytest.approx(0.4 * 9.80665) and level2 == 2e6
    assert parse_exceedances("z2.disp:-3.5mm", names)[0][1] == pytest.approx(-3.5e-3)
    for text, fragment in (
        ("z1.acc:0.4kN", "is not a unit of z1.acc"),
        ("nope:1", "is not one of this case's channels"),
        ("|z1.acc:1", "accepted CHANNEL:LEVEL"),
        ("z1.acc", "accepted CHANNEL:LEVEL"),
        ("|z1.acc|:-1", "a level > 0 for an absolute value"),
        ("z1.acc:1,z1.acc:1", "asked twice"),
        ("z1.acc:1e400", "finite"),
    ):
        with pytest.raises(MCSimError, match=fragment):
            parse_exceedances(text, names)
    # the Gaussian prediction and the interval at their edges
    assert gaussian_exceedance([0.0], [1.0], 0.0, False)[0] == pytest.approx(0.5)
    assert gaussian_exceedance([0.0], [1.0], 1.0, True)[0] == pytest.approx(0.31731050786291415)
    assert gaussian_exceedance([2.0], [0.0], 1.0, False)[0] == 1.0
    lo, hi = wilson_interval(0, 100)
    assert lo == 0.0 and 0.03 < hi < 0.04


def test_cli_lines_and_one_line_errors(tmp_path, capsys):
    toml = tmp_path / "c.toml"
    toml.write_text('base = "taxi-60"\nduration = 1.0\n')
    out = tmp_path / "r.h5"
    code, text, err = run_cli(capsys, "run", toml, "--n", 64, "-o", out, "-q", "--exceedance", "|z1.acc|:0.03g")
    assert code == 0 and "exceedance |z1.acc| > 0.294" in text and "over the run" in text
    assert run_cli(capsys, "verify", out)[0] == 0
    bad = tmp_path / "b.h5"
    code, _, err = run_cli(capsys, "run", toml, "--n", 16, "-o", bad, "--exceedance", "z1.acc:0.4kN")
    assert code == 2 and "mcsim: error: exceedance" in err and "Traceback" not in err and not bad.exists()
    code, text, err = run_cli(
        capsys,
        "validate",
        toml,
        "--n",
        200,
        "--channels",
        "z1.acc",
        "-o",
        tmp_path / "v",
        "--exceedance",
        "|z1.acc|:0.03g,z2.disp:1mm",
    )
    assert code == 0 and "exceedance |z1.acc| > 0.294" in text and "pem agrees per time" in text
    report = (tmp_path / "v" / "report.md").read_text()
    assert "**Exceedance**" in report
    rows = {r["criterion"]: r for r in json.loads((tmp_path / "v" / "summary.json").read_text())["exceedance"]}
    # Rice's rate needs the derivative's covariance: a displacement has it, an acceleration not
    assert rows["|z1.acc| > 0.294199 m/s^2"]["over_run_poisson"] is None
    # an approximation: at a level this low (89 % beyond it at one time) it may fall below the bound
    assert 0.0 <= rows["z2.disp > 0.001 m"]["over_run_poisson"] <= 1.0
