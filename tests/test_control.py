"""Control variates on nonlinear runs (mcsim.ensemble.control): the linear twin beside every
realisation on the same roughness, its exact statistics as controls.

Attacked: the estimates are bitwise the same across blocks, threads, Dask and resume; they are
consistent with plain Monte Carlo at eight times the realisations (within the combined standard
errors) on the nonlinear built-in cases; their standard errors are those the spread of
independent runs shows; the variance reduction reaches its target where the twin is close; a
linear run has none; the file, the CLI and validate carry them; bad input is one line."""

from __future__ import annotations

import dataclasses
import math

import h5py
import numpy as np
import pytest
from conftest import run_cli
from scipy.stats import norm

from mcsim import load_case
from mcsim.analytic import control_reference
from mcsim.engine import make_plan, run_ensemble
from mcsim.ensemble.control import ControlFold, control_chunk, control_estimates
from mcsim.ensemble.results import EnsembleResult
from mcsim.model.coupled import control_twin
from mcsim.support.errors import MCSimError

CHANNELS = ["tyre.force", "wingL.root_moment", "z1.acc", "z2.disp"]


def _plan(case, n, seed=1, **kw):
    return make_plan(case, n=n, seed=seed, channels=CHANNELS, control_variate="auto", **kw)


def _run(plan, **kw):
    return run_ensemble(plan, control_reference=control_reference(plan), progress=False, **kw)


@pytest.fixture(scope="module")
def taxi():
    case = load_case("taxi-60-oleo", {"duration": 1.5})
    return case, _run(_plan(case, 96, block=32, batches=4), workers=2)


def _same(a, b):
    for name in ("mean", "var", "mean_lo", "mean_hi", "var_lo", "var_hi", "batch_mean", "batch_var"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for name in a.control:
        assert np.array_equal(a.control[name], b.control[name]), name


@pytest.mark.parametrize("block, workers", [(16, 1), (64, 2)])
def test_bitwise_across_blocks_and_threads(taxi, block, workers):
    case, ref = taxi
    _same(ref, _run(_plan(case, 96, block=block, batches=4), workers=workers))


def test_resume_gives_the_same_bits(taxi, tmp_path):
    case, ref = taxi
    plan = _plan(case, 96, block=16, batches=4)
    ckpt = str(tmp_path / "cv.ckpt")
    reference = control_reference(plan)
    assert run_ensemble(plan, workers=2, checkpoint=ckpt, stop_after_blocks=2, progress=False, control_reference=reference) is None
    _same(ref, run_ensemble(plan, workers=1, checkpoint=ckpt, resume=True, progress=False, control_reference=reference))


def test_dask_workers_give_the_same_bits(taxi):
    pytest.importorskip("distributed")
    case, ref = taxi
    plan = _plan(case, 96, block=32, batches=4)
    _same(ref, run_ensemble(plan, dask="local:2", progress=False, control_reference=control_reference(plan)))


def test_the_plain_statistics_beside_them_are_the_run_without(taxi):
    """Off, a run is what it always was; on, its plain statistics are kept beside the controlled ones."""
    case, ref = taxi
    plain = run_ensemble(make_plan(case, n=96, seed=1, channels=CHANNELS, block=32, batches=4), workers=2, progress=False)
    assert plain.control is None and "control_variate" not in plain.attrs
    assert "control_variate" not in json_plan(plain)
    assert np.array_equal(plain.mean, ref.control["mean_plain"]) and np.array_equal(plain.var, ref.control["var_plain"])
    assert ref.attrs["control_variate"] == "twin" and "linear gear" in ref.attrs["control_twin"]


def json_plan(res):
    import json

    return json.loads(res.attrs["plan"])


def test_the_estimator_on_a_small_exact_example():
    """Y = X + e with e independent of X: the controlled mean error is that of e alone, and the
    formulas equal a direct evaluation of the module docstring's."""
    rng = np.random.default_rng(0)
    N = 4000
    X = rng.normal(2.0, 3.0, N)
    Y = 0.5 + X + rng.normal(0.0, 0.1, N) + 0.05 * X**2
    fold = ControlFold(1, 1, 0)
    for a in range(0, N, 16):
        ch = control_chunk(Y[None, None, :], X[None, None, :], a, min(a + 16, N), np.ones(N, dtype=bool), np.full((1, 1), 2.0))
        fold.fold(ch, None)
    est = control_estimates(fold, np.full((1, 1), 2.0), np.full((1, 1), 9.0))
    # the two-control regression of the module docstring, by NumPy
    Z = np.column_stack([X - 2.0, (X - 2.0) ** 2])
    U = (Y - 2.0) ** 2
    Szz = np.cov(Z.T)
    b = np.linalg.solve(Szz, [np.cov(Z[:, k], Y)[0, 1] for k in range(2)])
    c = np.linalg.solve(Szz, [np.cov(Z[:, k], U)[0, 1] for k in range(2)])
    shift = Z.mean(axis=0) - [0.0, 9.0]
    m = Y.mean() - b @ shift
    assert est.mean[0, 0] == pytest.approx(m, rel=1e-12)
    resid = np.var(Y, ddof=1) - b @ [np.cov(Z[:, k], Y)[0, 1] for k in range(2)]
    se_m2 = resid / N * (N - 2) / (N - 4)
    v = U.mean() - c @ shift - (m - 2.0) ** 2 + se_m2
    assert est.var[0, 0] == pytest.approx(v, rel=1e-10)
    assert est.se_mean[0, 0] == pytest.approx(math.sqrt(se_m2), rel=1e-10)
    # the plain sample variance's own spread, by its definition: about its own mean, not the twin's
    assert est.se_var_plain[0, 0] == pytest.approx(np.std((Y - Y.mean()) ** 2, ddof=1) / math.sqrt(N), rel=1e-9)
    # the exact moments of Y: with X = 2 + 3 Z, Y = 3.15 + 3.6 Z + 0.45 (Z^2 - 1) + e
    exact_mean = 0.5 + 2.0 + 0.05 * 13.0
    exact_var = 3.6**2 + 2 * 0.45**2 + 0.01
    assert abs(est.mean[0, 0] - exact_mean) < 5 * est.se_mean[0, 0]
    assert abs(est.var[0, 0] - exact_var) < 5 * est.se_var[0, 0]
    # X and its square take all of Y but e: 13.375 / 0.01
    assert est.vrf_mean[0, 0] == pytest.approx(13.375 / 0.01, rel=0.15)


def test_standard_errors_are_the_spread_of_independent_runs():
    """Twelve runs of 64 on different seeds: the spread of their control-variate estimates is
    what the standard errors say (a chi-square bound on the ratio of the two)."""
    case = load_case("taxi-60-oleo", {"duration": 1.0})
    runs = [_run(_plan(case, 64, seed=100 + k, block=64), workers=2) for k in range(12)]
    i, k = CHANNELS.index("tyre.force"), 60  # mid-run
    for stat, se in (("mean", "se_mean"), ("var", "se_var")):
        values = np.array([getattr(r, stat)[i, k] for r in runs])
        predicted = np.mean([r.control[se][i, k] ** 2 for r in runs])
        ratio = np.var(values, ddof=1) / predicted
        # 11 degrees of freedom: the 0.1 % and 99.9 % points of chi2/11 are 0.17 and 2.9
        assert 0.15 < ratio < 3.0, (stat, ratio)


@pytest.mark.parametrize(
    "name, contact, duration",
    [
        ("taxi-60-oleo", "linear", 2.0),
        ("landing-0.6", "unilateral", 1.5),
        ("landing-1.2-oleo", "unilateral", 1.0),
        ("takeoff-2.0-oleo", "linear", 2.0),
        ("landing-1.2", "unilateral", 2.0),
        ("landing-1.2-oleo", "linear", 2.0),
    ],
)
def test_consistent_with_plain_monte_carlo_at_eight_times_the_realisations(name, contact, duration):
    """The control-variate estimates of N = 128 against the plain ones of N = 1024 on other
    seeds: per channel and statistic the time average of the standardised difference (with
    both standard errors) is inside the family-wise bound, and so is every time."""
    case = load_case(name, {"duration": duration})
    cv = _run(_plan(case, 128, seed=11, contact=contact), workers=2)
    # the plain run keeps its twin too, only for the plain estimators' own standard errors (from
    # the fourth moment, not the Gaussian formula: the responses are not Gaussian)
    big = _run(_plan(case, 1024, seed=12, contact=contact), workers=2)
    for i, ch in enumerate(CHANNELS):
        v = big.control["var_plain"][i]
        live = v > 0.05 * np.percentile(v, 90)
        for stat, se in (("mean", "se_mean"), ("var", "se_var")):
            plain = big.control[f"{stat}_plain"][i]
            se_plain = big.control[f"{se}_plain"][i]
            z = (getattr(cv, stat)[i] - plain)[live] / np.hypot(cv.control[se][i], se_plain)[live]
            # Bonferroni at 1 % over everything this test compares (channels, statistics, times):
            # the test a random seed passes 99 times in 100
            bound = float(norm.isf(0.005 / (2 * len(CHANNELS) * live.sum())))
            assert np.max(np.abs(z)) < bound, (ch, stat, float(np.max(np.abs(z))), bound)


def test_variance_reduction_reaches_its_target_on_the_taxi_oleo_run():
    """The tyre force and the wing-root moment: at least 10 (the twin damps as the orifice does)."""
    case = load_case("taxi-60-oleo", {"duration": 4.0})
    res = _run(_plan(case, 256, block=64), workers=2)
    vrf = res.variance_reduction()
    assert vrf["tyre.force"][1] >= 10 and vrf["wingL.root_moment"][1] >= 10, vrf
    assert all(m >= v for m, v in vrf.values())  # means gain more than variances
    # the twin is the case's linear gear: the paper's, not the tangent at rest
    twin = control_twin(case)
    assert twin.gear.model == "linear" and twin.aircraft.strut_damping == case.aircraft.strut_damping


def test_a_linear_run_has_no_control_and_bad_input_is_one_line(tmp_path, capsys):
    case = load_case("taxi-60", {"duration": 0.5})
    assert make_plan(case, n=16, seed=1, control_variate="auto").control_variate == "off"
    assert make_plan(load_case("taxi-60-oleo", {"duration": 0.5}), n=16, seed=1, control_variate="off").control_variate == "off"
    adaptive = make_plan(load_case("taxi-60-oleo", {"duration": 0.2}), n=16, seed=1, method="dopri54", control_variate="auto")
    assert adaptive.control_variate == "off"
    with pytest.raises(MCSimError, match=r"control_variate = 'on': accepted one of auto, off"):
        make_plan(case, n=16, seed=1, control_variate="on")
    oleo = _plan(load_case("taxi-60-oleo", {"duration": 0.2}), 16)
    with pytest.raises(MCSimError, match="control_reference: the plan follows a control twin"):
        run_ensemble(oleo, progress=False)
    other = _plan(load_case("taxi-60-oleo", {"duration": 0.3}), 16)
    with pytest.raises(MCSimError, match="computed for another plan"):
        run_ensemble(oleo, progress=False, control_reference=control_reference(other))
    # one reference serves any size and seed of the same case, channels, grid and tableau
    bigger = dataclasses.replace(oleo, n=32, seed=9)
    assert run_ensemble(bigger, progress=False, control_reference=control_reference(oleo)).n_realizations == 32
    out = tmp_path / "x.h5"
    code, _, err = run_cli(capsys, "run", "taxi-60-oleo", "--n", "16", "-o", str(out), "--control-variate", "maybe")
    assert code == 2
    assert "control_variate = 'maybe': accepted one of auto, off" in err and "Traceback" not in err and not out.exists()


def test_the_cli_reports_and_the_file_carries_them(tmp_path, capsys):
    case = tmp_path / "c.toml"
    case.write_text('name = "c"\nbase = "taxi-60-oleo"\nduration = 1.0\n')
    out = tmp_path / "cv.h5"
    code, line, _ = run_cli(capsys, "run", str(case), "--n", "32", "-o", str(out), "-q", "--channels", ",".join(CHANNELS))
    assert code == 0 and "control twin: variance reduction" in line
    assert run_cli(capsys, "verify", str(out))[0] == 0
    with h5py.File(out, "r") as f:
        assert f.attrs["control_variate"] == "twin" and f["control/vrf_var"].shape == (4, 101)
        assert list(f["control/se_var"].attrs["units"][:1]) == ["N^2"]
    back = EnsembleResult.from_hdf5(str(out))
    assert set(back.control) >= {"mean_plain", "var_plain", "vrf_mean", "vrf_var"}
    assert run_cli(capsys, "run", str(case), "--n", "32", "-o", str(tmp_path / "p.h5"), "-q", "--control-variate", "off")[0] == 0
    with h5py.File(tmp_path / "p.h5", "r") as f:
        assert "control" not in f and "control_variate" not in f.attrs


def test_a_linear_strut_on_an_oleo_base_stays_linear(tmp_path):
    """The control twin's case text: omitting [gear] would load the base's oleo strut back."""
    from mcsim.case.config import case_to_toml, loads_case

    twin = control_twin(load_case("taxi-60-oleo", {"duration": 1.0}))
    assert loads_case(case_to_toml(twin)).gear.model == "linear"
    path = tmp_path / "u.toml"
    path.write_text('name = "u"\nbase = "taxi-60-oleo"\n[gear]\nmodel = "linear"\n')
    user = load_case(path)
    plan = make_plan(dataclasses.replace(user, duration=0.2), n=16, seed=1)
    assert plan.propagation == "maps" and loads_case(plan.case_toml).gear.model == "linear"


def test_converge_shows_the_width_against_n_for_both_estimators():
    from mcsim.validation.converge import control_study

    study = control_study(load_case("taxi-60-oleo", {"duration": 1.0}), counts=(64, 128, 256, 512), channels=CHANNELS)
    for key in ("plain", "control"):
        assert -0.7 < study["slope"][key] < -0.3, study["slope"]  # both converge as N^-1/2
    assert min(study["reduction"]) > 3  # the control divides the width
    assert control_study(load_case("taxi-60", {"duration": 0.5}), counts=(64, 128)) is None
