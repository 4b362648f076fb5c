"""Level crossings and first passage (issue 14): the kernel's counts against an independent count,
the engine's guarantees, Rice's formula against quadrature and against the ensemble on taxi,
take-off and landing, the first-passage approximations' known biases, refusals."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import integrate
from scipy.stats import multivariate_normal

from mcsim import load_case
from mcsim.analytic.rice import (
    barrier_reference,
    poisson_first_passage,
    rice_rates,
    spectral_bandwidth,
    vanmarcke_first_passage,
)
from mcsim.engine import MemoryCheckpoint, make_plan, run_ensemble
from mcsim.ensemble.barriers import SERIES, parse_levels, proportion_interval
from mcsim.ensemble.results import EnsembleResult
from mcsim.support.errors import MCSimError

# ------------------------------------------------------------------------------ Rice's formula


@pytest.mark.parametrize(
    "m, md, s, sd, rho, b",
    [(0.0, 0.0, 1.0, 2.0, 0.0, 1.5), (0.3, -0.4, 0.7, 1.1, 0.6, 0.9), (-0.2, 0.5, 1.3, 0.4, -0.8, 0.4)],
)
def test_rice_rates_equal_the_crossing_integral_by_quadrature(m, md, s, sd, rho, b):
    """nu+(b) = int_0^inf v p(b, v) dv and nu-(-b) = int_-inf^0 |v| p(-b, v) dv by quadrature of
    the joint Gaussian density: an independent evaluation of the closed form."""
    cov = rho * s * sd
    p = multivariate_normal([m, md], [[s * s, cov], [cov, sd * sd]])
    up_q = integrate.quad(lambda v: v * p.pdf([b, v]), 0, np.inf, epsabs=1e-13)[0]
    down_q = integrate.quad(lambda v: -v * p.pdf([-b, v]), -np.inf, 0, epsabs=1e-13)[0]
    up, down = rice_rates(b, np.array([m]), np.array([md]), np.array([s * s]), np.array([sd * sd]), np.array([cov]))
    assert up[0] == pytest.approx(up_q, rel=1e-8)
    assert down[0] == pytest.approx(down_q, rel=1e-8)


def test_rice_stationary_zero_mean_is_the_textbook_rate_and_a_start_at_rest_gives_zero():
    s, sd, b = 0.02, 0.3, 0.05
    up, down = rice_rates(b, np.zeros(2), np.zeros(2), np.array([s * s, 0.0]), np.array([sd * sd, 0.0]), np.zeros(2))
    textbook = sd / (2 * math.pi * s) * math.exp(-0.5 * (b / s) ** 2)
    assert up[0] == pytest.approx(textbook, rel=1e-12)
    assert down[0] == pytest.approx(textbook, rel=1e-12)  # symmetric
    assert up[1] == 0.0 and down[1] == 0.0  # no variance yet: no crossing


def test_first_passage_approximations_in_their_stationary_limits():
    """A constant rate: Poisson is 1 - exp(-nu t); Vanmarcke with q = 1 at a high level tends to
    Poisson (no clumping correction left), with q -> 0 it falls far below (clumped crossings)."""
    t = np.linspace(0, 10, 1001)
    s, b, nu = 1.0, 4.0, 0.02
    rate = np.full_like(t, nu)
    assert poisson_first_passage(t, rate)[-1] == pytest.approx(-math.expm1(-nu * 10), rel=1e-12)
    zero = np.zeros_like(t)
    var = np.full_like(t, s * s)
    broad = vanmarcke_first_passage(t, b, zero, var, rate, rate, np.ones_like(t), two_sided=False)
    narrow = vanmarcke_first_passage(t, b, zero, var, rate, rate, np.full_like(t, 0.05), two_sided=False)
    factor = -math.expm1(-math.sqrt(2 * math.pi) * b) / -math.expm1(-0.5 * b * b)
    assert broad[-1] == pytest.approx(-math.expm1(-nu * factor * 10), rel=1e-10)
    assert broad[-1] == pytest.approx(poisson_first_passage(t, rate)[-1], rel=1e-3)
    assert narrow[-1] < 0.4 * broad[-1]
    assert spectral_bandwidth(1.0, 0.0, 1.0) == pytest.approx(1.0)
    assert spectral_bandwidth(4.0, 2.0 * 3.0, 9.0) == pytest.approx(0.0, abs=1e-7)  # m1^2 = m0 m2: one frequency


def test_proportion_interval_is_clopper_pearson():
    lo, hi = proportion_interval(np.array([0, 7, 20]), 20)
    assert lo[0] == 0.0 and hi[2] == 1.0
    # Clopper-Pearson for 7 of 20, from its definition: P(X >= 7 | lo) = P(X <= 7 | hi) = 0.025
    from scipy.stats import binom

    assert binom.sf(6, 20, lo[1]) == pytest.approx(0.025, rel=1e-6)
    assert binom.cdf(7, 20, hi[1]) == pytest.approx(0.025, rel=1e-6)


# ------------------------------------------------------------------------------ the kernel's counts


def _barrier_plan(case, n=32, **kw):
    return make_plan(
        case,
        n=n,
        seed=5,
        channels=["wingL.1.disp", "z1.vel"],
        crossings=[("wingL.1.disp", 0.02), ("wingL.1.disp", -0.01), ("z1.vel", 0.03)],
        **kw,
    )


def test_counts_equal_an_independent_count_of_every_step():
    """Outputs at every step and all trajectories kept: counting sign changes of the recorded
    histories with NumPy gives the kernel's five series exactly."""
    case = load_case("taxi-60", {"duration": 1.0})
    plan = _barrier_plan(case, output_dt=case.dt, trajectories=32, rate_dt=10 * case.dt)
    res = run_ensemble(plan, workers=2, progress=False)
    cs = res.crossings
    assert cs.stride == 10 and cs.dt == pytest.approx(case.dt)
    for k, (ch, b) in enumerate(plan.crossings):
        x = res.trajectories[:, res.channel(ch), :]  # (N, n_t): every step
        up = (x[:, :-1] < b) & (x[:, 1:] >= b)
        down = (x[:, :-1] > -b) & (x[:, 1:] <= -b)
        up_total = np.concatenate([np.zeros((x.shape[0], 1)), np.cumsum(up, axis=1)], axis=1)
        out_total = np.concatenate([np.zeros((x.shape[0], 1)), np.cumsum(up, axis=1) + np.cumsum(down, axis=1)], axis=1)
        exceeded = np.maximum.accumulate(x >= b, axis=1).astype(float)
        exceeded_abs = np.maximum.accumulate(np.abs(x) >= b, axis=1).astype(float)
        window = up_total.copy()
        for o in range(x.shape[1]):
            start = ((o - 1) // 10) * 10 if o > 0 else 0
            window[:, o] = up_total[:, o] - up_total[:, start]
        assert up_total[:, -1].sum() > 0, "the test needs crossings"
        for name, series in zip(SERIES, (window, up_total, out_total, exceeded, exceeded_abs)):
            s = SERIES.index(name)
            np.testing.assert_allclose(cs.mean[k, s], series.mean(axis=0), rtol=0, atol=1e-12, err_msg=name)
            np.testing.assert_allclose(cs.var[k, s], series.var(axis=0, ddof=1), rtol=1e-9, atol=1e-12, err_msg=name)
    # first passage: counts of 0/1 recovered exactly; the window rate is the window's count over its length
    p, lo, hi = cs.first_passage(0)
    assert np.all(np.rint(p * cs.n) == p * cs.n) and np.all(lo <= p) and np.all(p <= hi)
    t0, t1, rate, se, _, _ = cs.upcrossing_rate(0)
    np.testing.assert_allclose(rate * (t1 - t0), cs.mean[0, 0, cs.window_end])


def _equal_crossings(a, b):
    assert a.barriers == b.barriers
    assert np.array_equal(a.mean, b.mean) and np.array_equal(a.var, b.var) and a.n == b.n


@pytest.fixture(scope="module")
def crossing_reference_run():
    case = load_case("taxi-60", {"duration": 1.5})
    return run_ensemble(_barrier_plan(case, n=80, block=64, rate_dt=0.1, trajectories=2), workers=2, progress=False)


@pytest.mark.parametrize("block, workers", [(16, 1), (32, 2)])
def test_crossing_statistics_are_bitwise_identical_across_blocks_and_threads(crossing_reference_run, block, workers):
    case = load_case("taxi-60", {"duration": 1.5})
    res = run_ensemble(_barrier_plan(case, n=80, block=block, rate_dt=0.1, trajectories=2), workers=workers, progress=False)
    _equal_crossings(crossing_reference_run.crossings, res.crossings)
    assert np.array_equal(crossing_reference_run.mean, res.mean)
    assert np.array_equal(crossing_reference_run.trajectories, res.trajectories)


def test_crossing_statistics_resume_to_the_uninterrupted_result_and_survive_the_file(crossing_reference_run, tmp_path):
    case = load_case("taxi-60", {"duration": 1.5})
    plan = _barrier_plan(case, n=80, block=16, rate_dt=0.1, trajectories=2)
    store = MemoryCheckpoint()
    assert run_ensemble(plan, workers=2, checkpoint=store, stop_after_blocks=2, progress=False) is None
    resumed = run_ensemble(plan, workers=1, checkpoint=store, resume=True, progress=False)
    _equal_crossings(crossing_reference_run.crossings, resumed.crossings)
    path = str(tmp_path / "r.h5")
    resumed.to_hdf5(path)
    back = EnsembleResult.from_hdf5(path)
    _equal_crossings(resumed.crossings, back.crossings)
    assert back.crossings.stride == resumed.crossings.stride and back.crossings.attrs["seed"] == 5


def test_crossings_leave_the_channels_statistics_unchanged():
    """A run with barriers gives the same channel statistics, bit for bit, as one without (by the
    stage kernel, which barriers take)."""
    case = load_case("taxi-60", {"duration": 1.0})
    plain = run_ensemble(make_plan(case, n=32, seed=5, channels=["wingL.1.disp", "z1.vel"], propagation="stages"), progress=False)
    with_barriers = run_ensemble(_barrier_plan(case), progress=False)
    assert plain.crossings is None
    assert np.array_equal(plain.mean, with_barriers.mean) and np.array_equal(plain.var, with_barriers.var)


def test_memory_budget_counts_the_series_but_not_the_ensemble():
    from mcsim.engine import run_budget

    case = load_case("taxi-60", {"duration": 1.0})
    small, large = (run_budget(_barrier_plan(case, n=n)) for n in (32, 32000))
    # against the same propagation (barriers take the stage kernel): the composed maps fold
    # several blocks per call, whose traces in flight would confound the comparison
    plain = run_budget(make_plan(case, n=32, seed=5, channels=["wingL.1.disp", "z1.vel"], propagation="stages"))
    assert small.memory > plain.memory  # the series are held like channels
    assert large.memory - small.memory < 1e6  # only the per-realisation status grows with N


# ------------------------------------------------------------------------------ against Rice


def _validate(case, tmp_path, **kw):
    from mcsim.validation.validate import validate

    return validate(case, n=kw.pop("n", 1000), seed=kw.pop("seed", 2), out_dir=str(tmp_path / "v"), **kw)


@pytest.mark.parametrize(
    "name, duration",
    # the take-off and the landing repeat the taxi's check on other motions: kept as studies (19 s)
    [
        ("taxi-60", 8.0),
        pytest.param("takeoff-2.0", 12.0, marks=pytest.mark.slow),
        pytest.param("landing-1.2", 6.0, marks=pytest.mark.slow),
    ],
)
def test_rice_rate_agrees_with_the_ensemble_at_one_two_and_three_sd(tmp_path, name, duration):
    """Every rate window and the run's expected number of up-crossings, at 1, 2 and 3 standard
    deviations of two channels, against Rice's formula from pem (family-wise 1 %)."""
    case = load_case(name, {"duration": duration})
    summary = _validate(case, tmp_path, channels=["wingL.1.disp"], crossings=["wingL.1.disp", "z1.vel"], levels="1s,2s,3s")
    rows = summary["crossings"]
    assert len(rows) == 6 and all(r["method"] == "pem" for r in rows)
    assert sum(r["expected_up_mc"] * 1000 for r in rows) > 1000, "the test needs crossings"
    for r in rows:
        assert r["agrees"], r
    assert (tmp_path / "v" / "crossings_z1_vel.png").exists()
    assert "Level crossings" in (tmp_path / "v" / "report.md").read_text()


def test_the_rate_comparison_rejects_a_rate_eight_percent_off(tmp_path):
    from mcsim.analytic import pem_statistics
    from mcsim.validation.rice_check import compare_crossings

    case = load_case("taxi-60", {"duration": 8.0})
    an = pem_statistics(case, channels=["wingL.1.disp", "wingL.1.vel"], cov_pairs=["wingL.1.disp:wingL.1.vel"])
    sd = math.sqrt(float(an.var[0].max()))
    bars = [("wingL.1.disp", k * sd) for k in (1.0, 2.0)]
    res = run_ensemble(make_plan(case, n=1000, seed=2, channels=["wingL.1.disp"], crossings=bars, rate_dt=0.4), progress=False)
    good = {k: barrier_reference(an, c, b) for k, (c, b) in enumerate(bars)}
    assert all(r["agrees"] for r in compare_crossings(res.crossings, good, "pem", 0.01))
    off = {}
    for k, ref in good.items():
        off[k] = dict(ref, up=1.08 * ref["up"], expected_up=1.08 * ref["expected_up"])
    rows = compare_crossings(res.crossings, off, "off", 0.01)
    assert not rows[0]["agrees"] and abs(rows[0]["z_expected"]) > rows[0]["z_threshold"]


def test_first_passage_poisson_overestimates_and_vanmarcke_is_closer(tmp_path):
    """The known bias, shown rather than hidden: on the lightly damped first wing mode the
    crossings clump, so Poisson's probability lies far above the ensemble's band at 2 and 3 sd;
    Vanmarcke's clumping correction misses by much less."""
    case = load_case("taxi-60", {"duration": 8.0})
    summary = _validate(case, tmp_path, channels=["wingL.1.disp"], crossings=["wingL.1.disp"], levels="2s,3s")
    rows = [r for r in summary["first_passage"] if r["barrier"] == "x >= b"]
    assert len(rows) == 2
    for r in rows:
        assert r["poisson"] > r["p_hi"] and r["poisson_miss"] > 0
        assert abs(r["vanmarcke_miss"]) < 0.5 * r["poisson_miss"]
    text = (tmp_path / "v" / "report.md").read_text()
    assert "First passage" in text and "Poisson" in text


def test_pem_spectral_moments_give_the_derivative_variance_in_the_stationary_state():
    """Independent check of the evolutionary moments: once the taxi transient has died out, the
    second temporal moment ``V^2 m_2`` is the velocity variance pem gives directly."""
    from mcsim.analytic import pem_statistics

    case = load_case("taxi-60", {"duration": 12.0})
    V = case.forward_speed(0.0)
    m2 = pem_statistics(case, channels=["wingL.1.disp"], spectral_order=2)
    vel = pem_statistics(case, channels=["wingL.1.vel"])
    assert V * V * m2.var[0, -1] == pytest.approx(vel.var[0, -1], rel=2e-2)
    with pytest.raises(MCSimError, match="spectral_order"):
        pem_statistics(case, channels=["wingL.1.disp"], spectral_order=7)


# ------------------------------------------------------------------------------ refusals


def test_levels_parse_and_refuse_in_one_line():
    assert parse_levels("0.01, 2s, 3sigma,-1.5e-3") == [(0.01, False), (2.0, True), (3.0, True), (-1.5e-3, False)]
    for bad in ("", "two", "nan", "2q", "1e30"):
        with pytest.raises(MCSimError, match="levels"):
            parse_levels(bad)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"crossings": [("tyre.force", 1.0)]}, "no derivative channel"),
        ({"crossings": [("nope.disp", 1.0)]}, "unknown channel"),
        ({"crossings": [("z1.disp", float("nan"))]}, "finite"),
        ({"crossings": [("z1.disp", 0.1), ("z1.disp", 0.1)]}, "twice"),
        ({"crossings": [("z1.disp", 0.1)], "method": "dopri54"}, "fixed-step"),
        ({"crossings": [("z1.disp", 0.1)], "rate_dt": 0.015}, "whole number of output intervals"),
        ({"crossings": [("z1.disp", 0.1)], "rate_dt": -1.0}, "rate_dt"),
    ],
)
def test_bad_barriers_are_refused(kw, match):
    case = load_case("taxi-60", {"duration": 1.0})
    with pytest.raises(MCSimError, match=match):
        make_plan(case, n=16, seed=0, **kw)


def _cli(capsys, *args):
    from mcsim.cli.commands import main

    with pytest.raises(SystemExit) as ex:
        main([str(a) for a in args])
    got = capsys.readouterr()
    return ex.value.code, got.out, got.err


# the command line's plumbing, on the first 4 s of taxi-60 (the statistics are tested above)
SHORT_TAXI = 'base = "taxi-60"\nduration = 4.0\n'


def test_command_line_crossings(tmp_path, capsys):
    out = str(tmp_path / "r.h5")
    (tmp_path / "short.toml").write_text(SHORT_TAXI)
    case = str(tmp_path / "short.toml")
    args = ["run", case, "--n", "32", "-o", out, "--crossings", "wingL.1.disp", "--levels", "0.01,2s", "-q"]
    code, _, _ = _cli(capsys, *args, "--rate-dt", "0.25")
    assert code == 0
    res = EnsembleResult.from_hdf5(out)
    assert [c for c, _ in res.crossings.barriers] == ["wingL.1.disp"] * 2 and res.crossings.levels[0] == 0.01
    assert res.crossings.stride == 25
    bad = str(tmp_path / "bad.h5")
    for extra, fragment in (
        (["--crossings", "tyre.force"], "no derivative channel"),
        (["--crossings", "z1.disp", "--levels", "2x"], "levels"),
        (["--crossings", "z1.disp", "--rate-dt", "0"], "rate_dt"),
        (["--crossings", "z1.disp", "--method", "dopri54"], "fixed-step"),
    ):
        code, _, err = _cli(capsys, "run", case, "--n", "32", "-o", bad, "-q", *extra)
        assert code == 2 and fragment in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "bad.h5").exists()


def test_validate_command_line_with_crossings(tmp_path, capsys):
    out = tmp_path / "v"
    (tmp_path / "short.toml").write_text(SHORT_TAXI)
    case = str(tmp_path / "short.toml")
    code, text, err = _cli(
        capsys,
        "validate",
        case,
        "--n",
        "200",
        "-o",
        out,
        "--channels",
        "wingL.1.disp",
        "--crossings",
        "wingL.1.disp",
        "--levels",
        "2s",
    )
    assert code == 0, err
    assert "crossings: pem: Rice agrees on 1 of 1 barriers" in text and "first passage wingL.1.disp" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["crossings"][0]["level"] > 0 and (out / "crossings_wingL_1_disp.png").exists()
    code, _, err = _cli(capsys, "validate", case, "--n", "200", "-o", tmp_path / "w", "--crossings", "tyre.force")
    assert code == 2 and "no derivative channel" in err and not (tmp_path / "w").exists()


def test_dask_workers_give_the_same_crossing_statistics(crossing_reference_run):
    pytest.importorskip("distributed")
    case = load_case("taxi-60", {"duration": 1.5})
    res = run_ensemble(_barrier_plan(case, n=80, block=32, rate_dt=0.1, trajectories=2), dask="local:2", progress=False)
    _equal_crossings(crossing_reference_run.crossings, res.crossings)
