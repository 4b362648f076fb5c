"""Statistical linearisation by Gaussian closure (``method = "eqlin"``, docs/analytic.md): its
Gaussian expectations against quadrature, pem's numbers on every linear case, a quarter car's
stationary closure against an independent spectral fixed point, and the Monte Carlo of the
nonlinear cases as the judge of how far it is."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import run_cli
from scipy import integrate, optimize
from scipy.stats import norm

from mcsim import MCSimError, build_model, load_case, paper_case_names
from mcsim.analytic import analytic_statistics
from mcsim.analytic.eqlin import eqlin_statistics
from mcsim.analytic.pem import pem_statistics
from mcsim.engine import make_plan, run_ensemble
from mcsim.model.gaussian import capped_expectations, gauss_legendre, strut_expectations

DESIGN = load_case("taxi-60-oleo").gear


def _spring(spec, s, k_stop):
    """The gas spring and its stops, written out (tests/test_oleo.py's formula, no damping)."""
    A, V0, p0, n, pa = spec.piston_area, spec.gas_volume, spec.inflation_pressure, spec.polytropic_exponent, spec.atmospheric_pressure
    sg = min(max(s, 0.0), spec.stroke)
    return A * (p0 * (V0 / (V0 - A * sg)) ** n - pa) + k_stop * (min(s, 0.0) + max(s - spec.stroke, 0.0))


def _normal_density(x, mu, sd):
    """``norm.pdf(x, mu, sd)`` as scipy.stats writes it, for one point: its array machinery cost
    0.27 ms a call, 28 s of the quarter-car closure's 100,000 quadrature points."""
    z = (x - mu) / sd
    return math.exp(-(z * z) / 2.0) / math.sqrt(2.0 * math.pi) / sd


def _gaussian_quad(f, mu, sd, breaks=()):
    pts = sorted(b for b in breaks if mu - 12 * sd < b < mu + 12 * sd)
    return integrate.quad(
        lambda x: f(x) * _normal_density(x, mu, sd), mu - 12 * sd, mu + 12 * sd, points=pts or None, limit=400, epsabs=0, epsrel=1e-12
    )[0]


def test_the_references_density_is_scipys():
    x = np.linspace(-0.3, 0.5, 801)
    ours = np.array([_normal_density(v, 0.1, 0.07) for v in x])
    assert np.allclose(ours, norm.pdf(x, 0.1, 0.07), rtol=1e-14, atol=0)


@pytest.mark.parametrize("mu, sd", [(0.25, 0.004), (0.01, 0.02), (0.295, 0.01), (-0.002, 0.001), (0.15, 0.2)])
def test_strut_expectations_equal_quadrature_across_the_stops(mu, sd):
    model = build_model(load_case("taxi-60-oleo"))
    strut = model.oleo
    law = np.array(strut.parameters)
    k_stop = strut.k_stop
    EF, Ek, _ = strut_expectations(mu, sd, 0.0, 0.0, law, *gauss_legendre())
    h = 1e-7
    ref_F = _gaussian_quad(lambda s: _spring(DESIGN, s, k_stop), mu, sd, (0.0, DESIGN.stroke))
    ref_k = _gaussian_quad(
        lambda s: (_spring(DESIGN, s + h, k_stop) - _spring(DESIGN, s - h, k_stop)) / (2 * h), mu, sd, (0.0, DESIGN.stroke)
    )
    assert EF == pytest.approx(ref_F, rel=1e-10)
    assert Ek == pytest.approx(ref_k, rel=1e-6)


@pytest.mark.parametrize("mu, sd", [(0.0, 0.06), (0.05, 0.02), (-0.1, 0.3)])
def test_damper_and_capped_tyre_expectations_equal_quadrature(mu, sd):
    cq, ce, cl = 8.81e6, 3.0e6, 2.06e5
    law = np.array([0.1, 0.05, 1e6, 1.3, 1e5, cq, ce, cl, 0.3, 1e9])
    _, _, c = strut_expectations(0.1, 0.0, mu, sd, law, *gauss_legendre())
    F_ref = _gaussian_quad(lambda v: (cq if v >= 0 else ce) * v * abs(v) + cl * v, mu, sd, (0.0,))
    c_ref = _gaussian_quad(lambda v: 2 * (cq if v >= 0 else ce) * abs(v) + cl, mu, sd, (0.0,))
    EF = (
        strut_expectations(0.1, 0.0, mu, sd, law, *gauss_legendre())[0]
        - strut_expectations(0.1, 0.0, 0.0, 0.0, law, *gauss_legendre())[0]
    )
    assert EF == pytest.approx(F_ref, rel=1e-10, abs=1e-6) and c == pytest.approx(c_ref, rel=1e-10)
    W = 1.0
    m1, m2, g = capped_expectations(mu, sd, W * sd + mu * 0.5)
    cap = W * sd + mu * 0.5
    assert m1 == pytest.approx(_gaussian_quad(lambda x: min(x, cap), mu, sd, (cap,)), rel=1e-10, abs=1e-14)
    assert m2 == pytest.approx(_gaussian_quad(lambda x: min(x, cap) ** 2, mu, sd, (cap,)), rel=1e-10, abs=1e-14)
    assert g == pytest.approx(norm.cdf(cap, mu, sd), rel=1e-12)


@pytest.mark.parametrize("name", paper_case_names())
def test_eqlin_is_pem_on_every_linear_case(name):
    """The linear gear with bilateral contact: the coefficients are the twin's, one iteration,
    and the numbers pem's to 1e-9 of each channel's scale (the mean marched on the dense state
    against the engine's structured kernel: the same tableau, rounding apart). A mean's scale is
    its peak plus the peak standard deviation, as for the golden numbers (tests/golden.py): the
    mean of a wing's third-mode acceleration from rest is a small difference of large terms."""
    case = load_case(name, {"duration": 1.0})
    chans = ["z1.disp", "z2.acc", "wingL.3.acc", "tyre.force", "strut.force", "runway.contact.disp", "wingL.root_moment"]
    e = eqlin_statistics(case, channels=chans)
    p = pem_statistics(case, channels=chans)
    assert e.attrs["iterations"] == 1 and e.attrs["method"] == "eqlin"
    var_scale = np.abs(p.var).max(axis=1, keepdims=True)
    mean_scale = np.abs(p.mean).max(axis=1, keepdims=True) + np.sqrt(var_scale)
    assert np.max(np.abs(e.var - p.var) / var_scale) < 1e-9
    assert np.max(np.abs(e.mean - p.mean) / mean_scale) < 1e-9
    assert np.all(e.probability["liftoff"] <= 1.0) and "topout" not in e.probability


# ---------------------------------------------------------------------------- the quarter car

QUARTER_CAR = {
    "wing": {"n_modes": 0},
    "runway": {"n_modes": 0, "coupling": "frozen"},
    "aero": {"lift": False},
    "profile": {"mean": {"slope": 0.0, "amplitude": 0.0}, "psd": {"A_r": 2e-5}},
    "duration": 8.0,
}


def _stationary_closure(case, strut, k_stop):
    """The stationary Gaussian-closure fixed point of the quarter car, by its own spectral solver:
    the 2-DOF frequency response with the strut's equivalent stiffness and damping, variances by
    quadrature over frequency, the closure's mean from ``E[G](mu, sd_s) = W_s`` and its
    coefficients from quadrature of the gas law written out here."""
    ac = case.aircraft
    model = build_model(case)
    M1, M2 = model.vehicle_mass[0, 0], model.vehicle_mass[1, 1]
    Kt, Ct, V = ac.tyre_stiffness, ac.tyre_damping, case.motion.speed
    A_r, k_r = case.profile.psd.A_r, case.profile.psd.k_r
    W_s = model.strut_load
    spec = case.gear

    # frequencies (rad/s) up to where the road's PSD is exp(-40) of its peak; the integrands are
    # smooth (the modes' damping ratios exceed 0.05), so Simpson on 400001 points is exact to 1e-10
    w = np.linspace(0.0, V * math.sqrt(40.0 / k_r), 400001)
    S = A_r * np.exp(-k_r * (w / V) ** 2) / V  # the road's two-sided PSD in frequency

    def spectral(k, c):
        # z1, z2 per unit road height e^{i w t}: the 2-DOF receptance solved by Cramer's rule
        a11 = -M1 * w * w + k + 1j * w * c
        a12 = -(k + 1j * w * c)
        a22 = -M2 * w * w + k + 1j * w * c + Kt + 1j * w * Ct
        f2 = Kt + 1j * w * Ct
        det = a11 * a22 - a12 * a12
        z1, z2 = -a12 * f2 / det, a11 * f2 / det
        ds = np.abs(z2 - z1) ** 2
        parts = {"s": ds, "v": w * w * ds, "z1": np.abs(z1) ** 2, "z2": np.abs(z2) ** 2, "a1": w**4 * np.abs(z1) ** 2}
        return {x: 2 * integrate.simpson(f * S, x=w) for x, f in parts.items()}

    mu, sd_s, sd_v = strut.s_g, 1e-3, 0.05
    for _ in range(200):
        h = 1e-7
        k = _gaussian_quad(
            lambda s: (_spring(spec, s + h, k_stop) - _spring(spec, s - h, k_stop)) / (2 * h), mu, sd_s, (0.0, spec.stroke)
        )
        c = spec.linear_damping + 2 * spec.orifice_damping * sd_v * math.sqrt(2 / math.pi)
        var = spectral(k, c)
        new_sd_s, new_sd_v = math.sqrt(var["s"]), math.sqrt(var["v"])
        mu = optimize.brentq(
            lambda m: _gaussian_quad(lambda s: _spring(spec, s, k_stop), m, new_sd_s, (0.0, spec.stroke)) - W_s, 0.1, 0.3, xtol=1e-15
        )
        if abs(new_sd_s - sd_s) < 1e-10 * sd_s and abs(new_sd_v - sd_v) < 1e-10 * sd_v:
            break
        sd_s, sd_v = new_sd_s, new_sd_v
    return mu, var


def test_quarter_car_reaches_the_independent_stationary_closure():
    case = load_case("taxi-60-oleo", QUARTER_CAR)
    model = build_model(case)
    e = eqlin_statistics(case, channels=["z1.disp", "z2.disp", "z1.acc", "strut.force"], cov_pairs=["z1.disp:z2.disp"], rtol=1e-9)
    mu, var = _stationary_closure(case, model.oleo, model.oleo.k_stop)
    late = e.t > e.t[-1] - 1.0
    var_s = e.var[0] + e.var[1] - 2 * e.cov["z1.disp|z2.disp"]
    assert np.mean(var_s[late]) == pytest.approx(var["s"], rel=1e-3)
    assert np.mean(e.var[0][late]) == pytest.approx(var["z1"], rel=1e-3)
    assert np.mean(e.var[1][late]) == pytest.approx(var["z2"], rel=1e-3)
    assert np.mean(e.var[2][late]) == pytest.approx(var["a1"], rel=1e-3)
    # the closure's mean shift: on a rough runway the strut rides higher (the gas spring is
    # convex, so E[G(s)] exceeds G(E[s]) and less closure carries the weight), by 0.6 mm here
    shift = np.mean((e.mean[1] - e.mean[0])[late])
    assert shift == pytest.approx(mu - model.oleo.s_g, rel=1e-3)
    assert shift < -1e-4
    assert np.mean(e.mean[1][late]) == pytest.approx(0.0, abs=1e-3 * abs(shift))  # the tyre carries the weight as at rest


# ---------------------------------------------------------------------------- against the judge


@pytest.mark.parametrize(
    "name, over, contact",
    [
        ("taxi-60-oleo", {"duration": 3.0}, "linear"),
        ("landing-1.2", {"duration": 2.0}, "unilateral"),
    ],
)
def test_eqlin_is_far_closer_to_the_monte_carlo_than_the_linear_form(name, over, contact):
    """A measurement, held loosely: the time-averaged variance error of eqlin stays within a few
    per cent of the Monte Carlo (standard error of the average about 1 %), the linear twin's is
    several times larger; lift-off probabilities follow the ensemble's fractions."""
    case = load_case(name, over)
    chans = ["z1.disp", "z1.acc", "strut.force"]
    e = eqlin_statistics(case, channels=chans, contact=contact)
    lin = analytic_statistics(case, "pem", channels=chans)
    mc = run_ensemble(make_plan(case, n=2000, seed=3, channels=chans, contact=contact), workers=2, progress=False)
    late = mc.t > 0.5
    for j in range(len(chans)):
        err_e = abs(np.mean(e.var[j, late]) / np.mean(mc.var[j, late]) - 1)
        err_l = abs(np.mean(lin.var[j, late]) / np.mean(mc.var[j, late]) - 1)
        assert err_e < 0.06 and err_l > 2 * err_e, (chans[j], err_e, err_l)
    if contact == "unilateral":
        assert np.max(np.abs(e.probability["liftoff"] - mc.liftoff_fraction)) < 0.15


def test_refusals_are_one_line():
    with pytest.raises(MCSimError, match='profile.psd.kind = "iso8608": method = "eqlin"'):
        eqlin_statistics(load_case("taxi-60-oleo", {"duration": 1.0, "profile": {"psd": {"kind": "iso8608"}}}))
    with pytest.raises(MCSimError, match="residual_flexibility"):
        eqlin_statistics(load_case("taxi-60", {"duration": 1.0, "runway": {"residual_flexibility": True}}))
    with pytest.raises(MCSimError, match="contact = 'sticky'"):
        eqlin_statistics(load_case("taxi-60", {"duration": 1.0}), contact="sticky")
    with pytest.raises(MCSimError, match="did not settle in 1 iterations"):
        eqlin_statistics(load_case("taxi-60-oleo", {"duration": 1.0}), max_iterations=1)


def test_result_file_holds_the_probabilities_and_the_iterations(tmp_path):
    from mcsim.analytic import AnalyticResult

    e = eqlin_statistics(load_case("landing-1.2-oleo", {"duration": 0.5}), channels=["z1.disp"], contact="unilateral")
    path = str(tmp_path / "e.h5")
    e.to_hdf5(path)
    back = AnalyticResult.from_hdf5(path)
    assert set(back.probability) == {"liftoff", "topout", "bottoming"}
    assert back.probability["topout"][0] == 1.0  # hanging on the top-out stop at touchdown
    assert back.attrs["iterations"] == len(back.attrs["iteration_changes"]) >= 2
    assert back.attrs["iteration_changes"][-1] <= 1e-6
    assert dataclasses.is_dataclass(back)


def test_a_slow_closure_reports_each_iteration_and_keeps_its_numbers(monkeypatch):
    """A long landing's closure takes minutes (about 40 s an iteration): ``notify`` hears once
    when the twin's statistics are done and then each iteration's change, the ones the result
    records; the numbers are those of a run without it. Fast iterations say nothing."""
    import mcsim.analytic.eqlin as eqlin_module

    case = load_case("landing-1.2-oleo", {"duration": 0.5})
    quiet = eqlin_statistics(case, channels=["z1.disp", "tyre.force"], contact="unilateral")
    heard: list[str] = []
    monkeypatch.setattr(eqlin_module, "NOTE_AFTER_S", 0.0)  # every iteration counts as slow
    e = eqlin_statistics(case, channels=["z1.disp", "tyre.force"], contact="unilateral", notify=heard.append)
    changes = e.attrs["iteration_changes"]
    assert len(heard) == 1 + len(changes) >= 3
    assert heard[0].startswith("eqlin: the linear twin's statistics took") and "rtol = 1e-06" in heard[0]
    for k, (text, change) in enumerate(zip(heard[1:], changes), start=1):
        assert text.startswith(f"eqlin: iteration {k}: change {change:.3g} of the peaks (rtol 1e-06; ")
    for a in ("mean", "var"):
        assert np.array_equal(getattr(e, a), getattr(quiet, a))
    monkeypatch.setattr(eqlin_module, "NOTE_AFTER_S", 1e9)
    heard.clear()
    eqlin_statistics(case, channels=["z1.disp"], contact="unilateral", notify=heard.append)
    assert heard == []


def test_the_commands_print_a_slow_closure_s_progress_as_notes(capsys, tmp_path, monkeypatch):
    """``mcsim analytic --method eqlin`` prints a slow closure's progress as ``mcsim: note:``
    lines on standard error while it runs (validate passes the same through)."""
    import mcsim.analytic.eqlin as eqlin_module

    monkeypatch.setattr(eqlin_module, "NOTE_AFTER_S", 0.0)
    toml = tmp_path / "short.toml"
    toml.write_text('base = "landing-1.2"\nduration = 0.5\n')
    out = str(tmp_path / "e.h5")
    args = ("--method", "eqlin", "--contact", "unilateral", "-o", out, "--channels", "z1.disp")
    code, text, err = run_cli(capsys, "analytic", str(toml), *args)
    assert code == 0, err
    notes = [line for line in err.splitlines() if line.startswith("mcsim: note: eqlin: ")]
    assert len(notes) >= 3 and notes[1].startswith("mcsim: note: eqlin: iteration 1: change ")
    iterations = int(text.split(" closure iterations")[0].split()[-1])
    assert len(notes) == 1 + iterations


# ---------------------------------------------------------------------------- the command line


def test_analytic_eqlin_and_its_refusals(capsys, tmp_path):
    toml = tmp_path / "short.toml"
    toml.write_text('base = "landing-1.2"\nduration = 0.5\n')
    out = tmp_path / "e.h5"
    code, text, err = run_cli(
        capsys, "analytic", str(toml), "--method", "eqlin", "--contact", "unilateral", "-o", str(out), "--channels", "z1.*"
    )
    assert code == 0, err
    assert "closure iterations" in text and out.exists()
    code, _, err = run_cli(capsys, "analytic", str(toml), "--method", "pem", "--contact", "unilateral", "-o", str(tmp_path / "p.h5"))
    assert code == 2 and 'method = "pem" is linear (bilateral contact); accepted method = "eqlin"' in err
    assert not (tmp_path / "p.h5").exists() and err.count("\n") == 1
    code, _, err = run_cli(capsys, "analytic", str(toml), "--method", "eqlin", "--contact", "glued", "-o", str(tmp_path / "q.h5"))
    assert code == 2 and "contact = 'glued': accepted one of linear, unilateral" in err
    # an oleo case's linear closed form says it is the twin's
    oleo = tmp_path / "oleo.toml"
    oleo.write_text('base = "taxi-60-oleo"\nduration = 0.5\n')
    code, text, _ = run_cli(capsys, "analytic", str(oleo), "--method", "pem", "-o", str(tmp_path / "t.h5"), "--channels", "z1.disp")
    assert code == 0 and "(its linear twin)" in text


def test_validate_measures_how_far_each_form_is(capsys, tmp_path):
    toml = tmp_path / "short.toml"
    toml.write_text('base = "landing-1.2"\nduration = 1.0\n')
    code, text, err = run_cli(
        capsys,
        "validate",
        str(toml),
        "--n",
        "160",
        "--contact",
        "unilateral",
        "--channels",
        "z1.acc,tyre.force",
        "-o",
        str(tmp_path / "v"),
    )
    assert code == 0, err
    assert "eqlin:" in text and "variance off by" in text
    import json

    summary = json.load(open(tmp_path / "v" / "summary.json"))
    assert summary["contact"] == "unilateral" and summary["methods"] == ["pem", "eqlin"]
    rows = {(r["channel"], r["method"], r["statistic"]): r for r in summary["results"]}
    for key, r in rows.items():
        lo, hi = r["rel_error_ci"]
        assert lo <= r["rel_error"] <= hi and r["max_rel_error_ci"][0] <= r["max_rel_error"] <= r["max_rel_error_ci"][1], key
    # the bilateral linear form misses the lift-off the unilateral ensemble has: its mean tyre
    # force is several standard deviations off, eqlin's is not
    assert abs(rows[("tyre.force", "pem", "mean")]["max_rel_error"]) > 3 * abs(rows[("tyre.force", "eqlin", "mean")]["max_rel_error"])
    report = open(tmp_path / "v" / "report.md").read()
    assert "**How far.**" in report and "| tyre.force | eqlin | var |" in report


@pytest.mark.parametrize("name", ["taxi-60-oleo", "takeoff-2.0-oleo", "landing-1.2-oleo"])
def test_every_oleo_variant_runs_in_monte_carlo_and_eqlin(name):
    case = load_case(name, {"duration": 0.6})
    chans = ["z1.disp", "strut.force", "tyre.force"]
    mc = run_ensemble(make_plan(case, n=64, seed=2, channels=chans), workers=2, progress=False)
    e = eqlin_statistics(case, channels=chans)
    assert mc.n_realizations == 64 and e.attrs["iterations"] >= 2
    assert np.all(np.isfinite(e.var)) and set(e.probability) == {"liftoff", "topout", "bottoming"}
    # the strut force's mean: eqlin within a few standard errors of the ensemble's, late on
    i = chans.index("strut.force")
    late = mc.t > 0.3
    se = np.sqrt(mc.var[i, late] / 64)
    assert np.max(np.abs(e.mean[i, late] - mc.mean[i, late]) / se) < 6


def test_eqlin_numbers_do_not_depend_on_the_thread_count(monkeypatch):
    """The closure's node sums go through pem's fixed node shares: 1 and 3 threads give the
    same bits on an oleo case, with blocks small enough that each share sums several."""
    import mcsim.analytic.pem as pem_module

    monkeypatch.setattr(pem_module, "_NODE_BLOCK", 24)
    case = load_case("taxi-60-oleo", {"duration": 2.0})
    one, three = (eqlin_statistics(case, channels=["z1.disp", "tyre.force"], workers=w) for w in (1, 3))
    assert one.attrs["wavenumber_nodes"] > 4 * 24
    assert np.array_equal(one.var, three.var) and np.array_equal(one.mean, three.mean)
