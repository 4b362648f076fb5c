"""Closed forms (issue 5, in part) against independent numerical references and the engine."""

import math

import h5py
import numpy as np
import pytest
from reference import deterministic
from scipy.integrate import quad
from scipy.special import erfc

from mcsim import MCSimError, build_model, load_case, output_map
from mcsim.analytic import analytic_statistics, causal_block, covariance, mean, modal_system, phi, variance
from mcsim.engine import make_plan, run_ensemble

FROZEN_QC = {"wing": {"n_modes": 0}, "runway": {"n_modes": 0, "coupling": "frozen"}, "duration": 5.0}
FROZEN = {"runway": {"coupling": "frozen"}, "duration": 5.0}
CHANS = ["z1.disp", "z2.vel", "z2.acc", "tyre.force", "strut.force"]


def _spectral_quadrature(ms, psd, a, b, t1, t2):
    """int S(w) Y_a(w, t1) Y_b(-w, t2) dw by adaptive quadrature of the transient frequency
    responses (paper eq. 21): independent of the Faddeeva-function algebra."""
    V, lam = ms.speed, ms.lam

    def Y(c, w, t):
        s = 1j * w
        N = ms.g + ms.e * s
        return (ms.C_modal[c] * N * (np.exp(s * t) - np.exp(lam * t)) / (s - lam)).sum() + (ms.D[c] + ms.E[c] * s) * np.exp(s * t)

    S = lambda w: psd.A_r / V * np.exp(-psd.k_r * (w / V) ** 2)  # noqa: E731
    lim = 12 * V / math.sqrt(psd.k_r)
    return quad(lambda w: S(w) * (Y(a, w, t1) * Y(b, -w, t2)).real, -lim, lim, limit=4000, epsabs=0, epsrel=1e-11, points=[0.0])[0]


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
def test_phi_functions_are_stable():
    z = np.array([0.0, 1e-9, 0.3 - 0.2j, -0.999, -1.001, -40.0, -424.0 * 20, 3.0j, -5 + 80j])
    for k in range(5):
        got = phi(k, z)
        # reference: the defining integral phi_k(z) = int_0^1 e^{(1-u) z} u^{k-1} / (k-1)! du (k >= 1)
        for zi, gi in zip(z, got):
            if k == 0:
                ref = np.exp(zi)
            else:
                f = lambda u, part: (
                    (np.exp((1 - u) * zi) * u ** (k - 1) / math.factorial(k - 1)).real
                    if part == 0
                    else (np.exp((1 - u) * zi) * u ** (k - 1) / math.factorial(k - 1)).imag
                )
                ref = (
                    quad(f, 0, 1, args=(0,), epsabs=1e-300, epsrel=1e-12, limit=400)[0]
                    + 1j * quad(f, 0, 1, args=(1,), epsabs=1e-300, epsrel=1e-12, limit=400)[0]
                )
            assert abs(gi - ref) <= 1e-10 * max(abs(ref), 1e-300) + 1e-300, (k, zi, gi, ref)


@pytest.mark.parametrize("over", [FROZEN_QC, FROZEN])
def test_exact_variance_and_two_time_covariance_against_quadrature(over):
    case = load_case("taxi-40", over)
    ms = modal_system(build_model(case), CHANS + (["wingL.1.disp", "runway.2.acc"] if "wing" not in over else []))
    assert ms.reconstruction_error < 1e-12
    psd = case.profile.psd
    t = np.array([0.05, 0.7, 2.5, 5.0])
    var = variance(ms, psd, t)
    for a in range(len(ms.channels)):
        for i, ti in enumerate(t):
            ref = _spectral_quadrature(ms, psd, a, a, ti, ti)
            assert var[a, i] == pytest.approx(ref, rel=1e-6), (ms.channels[a], ti)
    for (a, b), (t1, t2) in [((0, 3), (1.0, 3.5)), ((3, 1), (4.2, 0.3)), ((2, 2), (2.0, 2.01))]:
        c = covariance(ms, psd, a, b, np.array([t1]), np.array([t2]))[0]
        ref = _spectral_quadrature(ms, psd, a, b, t1, t2)
        assert abs(c.imag) < 1e-9 * abs(ref)
        assert c.real == pytest.approx(ref, rel=1e-6)


def test_mean_closed_form_against_ode():
    case = load_case(
        "taxi-80", {"runway": {"coupling": "frozen"}, "duration": 6.0, "profile": {"mean": {"polynomial": [0.0, 1e-7, -2e-10]}}}
    )
    model = build_model(case)
    chans = CHANS + ["wingL.1.disp", "wingL.root_moment", "runway.1.disp"]
    ms = modal_system(model, chans)
    t = np.linspace(0.0, 6.0, 13)
    mu = mean(ms, case, t)
    q, qd, qdd = deterministic(model, t, rtol=1e-13, atol=1e-16)
    ref = np.stack(
        [output_map(model, ti, chans)(q[:, i], qd[:, i], qdd[:, i], *model.mean_input(ti)) for i, ti in enumerate(t)], axis=1
    )
    rel = np.abs(mu - ref).max(axis=1) / np.abs(ref).max(axis=1)
    assert rel.max() < 1e-6, dict(zip(chans, rel))


def test_published_factor_is_the_dropped_erfc():
    """At tau = 0 the paper's factor equals the exact block divided by erfc(alpha theta / sqrt 2)."""
    lam = np.array([-0.4534 + 8.636j, -0.058 + 12.29j, -48.8 + 0j, -8.67 + 216.5j])
    theta = math.sqrt(2 * 0.102) / (40 / 3.6)
    ex = causal_block(lam, np.zeros(1), 1.0, theta)[:, 0]
    pub = causal_block(lam, np.zeros(1), 1.0, theta, method="published")[:, 0]
    from scipy.special import wofz

    erfc_c = np.exp(-((-lam * theta / math.sqrt(2)) ** 2)) * wofz(1j * (-lam * theta / math.sqrt(2)))
    assert np.allclose(pub / ex, 1 / erfc_c, rtol=1e-10)
    assert abs(1 / erfc(48.8 * theta / math.sqrt(2)) - (pub / ex)[2].real) < 1e-9 * 21


def test_published_form_error_is_detected():
    case = load_case("taxi-60", FROZEN)
    ms = modal_system(build_model(case), ["tyre.force", "z1.disp"])
    t = np.array([4.0])
    ex = variance(ms, case.profile.psd, t)
    pub = variance(ms, case.profile.psd, t, method="published")
    assert np.all(np.abs(pub / ex) > 1e6)  # the strut mode's factor dominates


def test_monte_carlo_agrees_with_exact():
    case = load_case("taxi-60", {"runway": {"coupling": "frozen"}, "duration": 3.0})
    plan = make_plan(case, n=2000, seed=21)
    mc = run_ensemble(plan, workers=2, progress=False)
    an = analytic_statistics(case, "exact", channels=list(plan.channels))
    assert an.channels == mc.channels and np.allclose(an.t, mc.t)
    sel = np.arange(20, mc.t.size, 20)
    N = mc.n_realizations
    live = an.var.max(axis=1) > 0
    z_var = (mc.var[live][:, sel] - an.var[live][:, sel]) / (an.var[live][:, sel] * math.sqrt(2 / (N - 1)))
    z_mean = (mc.mean[live][:, sel] - an.mean[live][:, sel]) / np.sqrt(an.var[live][:, sel] / N)
    assert np.abs(z_var).max() < 5 and np.abs(z_mean).max() < 5


@pytest.mark.parametrize(
    "name, over, fragment",
    [
        ("taxi-60", {}, "coupling"),
        ("takeoff-1.8", {"runway": {"coupling": "frozen"}}, "accelerates"),
        ("taxi-60", {"runway": {"coupling": "frozen"}, "profile": {"psd": {"kind": "iso8608"}}}, "Gaussian PSD"),
        (
            "taxi-60",
            {"runway": {"coupling": "frozen"}, "profile": {"modulation": {"shape": "touchdown", "end": 200.0, "factor": 2.0}}},
            "modulated",
        ),
    ],
)
def test_refusals(name, over, fragment):
    with pytest.raises(MCSimError, match=fragment):
        analytic_statistics(load_case(name, over), "exact", channels=["z1.disp"])


def test_cli_layout_matches_the_simulator(tmp_path, capsys):
    from mcsim.cli.commands import main

    toml = tmp_path / "f.toml"
    toml.write_text('base = "taxi-40"\nduration = 2.0\n[runway]\ncoupling = "frozen"\n')
    out = tmp_path / "a.h5"
    with pytest.raises(SystemExit) as ex:
        main(["analytic", str(toml), "-o", str(out)])
    assert ex.value.code == 0
    with h5py.File(out, "r") as f:
        n_ch, n_t = len(f["channels"]), len(f["t"])
        assert f["mean"].shape == (n_ch, n_t) and f["var"].shape == (n_ch, n_t)
        assert f.attrs["method"] == "exact" and f.attrs["schema"] == "mcsim.analytic/1"
        chans = [c.decode() for c in f["channels"][...]]
    from mcsim.model.channels import default_channels

    assert chans == default_channels(build_model(load_case(str(toml))))
    bad = tmp_path / "b.h5"
    with pytest.raises(SystemExit) as ex:
        main(["analytic", "taxi-60", "-o", str(bad)])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and "coupling" in err and err.count("\n") == 1 and not bad.exists()


def test_published_error_table_against_scipy_erfc():
    """The table's factor 1/erfc(alpha theta / sqrt 2) for the real (overdamped) modes, against
    scipy's real erfc (cephes, not the Faddeeva route the table takes), from the model's own
    eigenvalues; and the published / exact column is the ratio of the two variances it prints."""
    from scipy.special import erfc

    from mcsim.validation.published_error import table

    text = table(("taxi-40",))
    case = load_case("taxi-40", {"runway": {"coupling": "frozen"}})
    theta = math.sqrt(2 * case.profile.psd.k_r) / case.motion.speed
    lam = build_model(case).frozen_eigenvalues()
    real = sorted(-z.real for z in lam if abs(z.imag) < 1e-9)
    rows = {line.split("|")[1].strip(): line for line in text.splitlines() if line.startswith("| ") and " + 0i " in line}
    assert len(real) == 2 and len(rows) == 2
    for alpha in real:
        line = rows[f"{alpha:.4g} + 0i"]
        printed = float(line.split("|")[3].split(" at ")[0])
        assert printed == pytest.approx(1.0 / erfc(alpha * theta / math.sqrt(2)), rel=1e-3)
    # the strut mode's factor is of the order of 1e65: the published variance is off the scale
    assert printed > 1e60
    for line in text.splitlines():
        if line.startswith("| tyre.force |"):
            assert float(line.split("|")[3]) > 1e50


@pytest.mark.parametrize(
    "runway", [{}, {"n_modes": 30, "residual_flexibility": True}, {"residual_flexibility": True, "residual_pairs": 3}]
)
def test_pem_equals_exact_on_frozen_constant_speed(runway):
    case = load_case("taxi-60", {"runway": {"coupling": "frozen", **runway}, "duration": 3.0})
    pairs = [("z1.disp", "tyre.force"), ("wingL.1.disp", "z2.acc")]
    pem = analytic_statistics(case, "pem", cov_pairs=pairs)
    ex = analytic_statistics(case, "exact", channels=pem.channels, cov_pairs=pairs)
    for k in ex.cov:
        assert np.max(np.abs(pem.cov[k] - ex.cov[k])) < 1e-4 * np.max(np.abs(ex.cov[k])), k
    rel = np.abs(pem.var - ex.var).max(axis=1) / np.abs(ex.var).max(axis=1)
    assert rel.max() < 1e-4, dict(zip(pem.channels, rel))
    relm = np.abs(pem.mean - ex.mean).max(axis=1) / np.abs(ex.mean).max(axis=1)
    assert relm.max() < 1e-4
    assert pem.attrs["wavenumber_nodes"] > 64


@pytest.mark.parametrize(
    "over",
    [
        {"duration": 3.0},  # moving coupling
        {
            "duration": 3.0,
            "profile": {"modulation": {"shape": "patch", "start": 120.0, "end": 135.0, "factor": 3.0, "taper": 5.0}},
        },  # a rough patch
        {"duration": 3.0, "runway": {"n_modes": 30, "residual_flexibility": True}},
        {"duration": 3.0, "motion": {"speed_kmh": 215.0}, "runway": {"residual_flexibility": True, "residual_pairs": 4}},
    ],
)
def test_pem_agrees_with_monte_carlo_where_no_closed_form_exists(over):
    case = load_case("taxi-60", over)
    pem = analytic_statistics(case, "pem")
    mc = run_ensemble(make_plan(case, n=2000, seed=5, channels=pem.channels), workers=2, progress=False)
    sel = np.arange(15, mc.t.size, 15)
    N = mc.n_realizations
    live = pem.var.max(axis=1) > 0
    z = (mc.var[live][:, sel] - pem.var[live][:, sel]) / (pem.var[live][:, sel] * math.sqrt(2 / (N - 1)))
    assert np.abs(z).max() < 5
    zm = (mc.mean[live][:, sel] - pem.mean[live][:, sel]) / np.sqrt(pem.var[live][:, sel] / N)
    assert np.abs(zm).max() < 5


def test_published_local_speed_mapping():
    """Variable speed (eq. 3): at every time the constant-speed published formula at V(t)."""
    case = load_case("takeoff-2.0", {"runway": {"coupling": "frozen"}, "motion": {"speed_kmh": 50.0}, "duration": 6.0})
    chans = ["z1.disp", "wingL.1.disp", "tyre.force"]
    pv = analytic_statistics(case, "published", channels=chans)
    assert pv.attrs["speed_mapping"] == "local (eq. 3)"
    for k in (100, 400, 600):
        V = case.forward_speed(pv.t[k])
        const = load_case(
            "takeoff-2.0",
            {
                "runway": {"coupling": "frozen", "x_ref": case.resolved_x_ref},
                "motion": {"speed_kmh": V * 3.6, "acceleration": 0.0},
                "duration": 6.0,
            },
        )
        pc = analytic_statistics(const, "published", channels=chans)
        assert np.allclose(pv.var[:, k], pc.var[:, k], rtol=1e-12)
    # the mean comes from the deterministic model: against the ODE reference
    q, qd, qdd = deterministic(build_model(case), pv.t[::100])
    model = build_model(case)
    ref = np.stack(
        [output_map(model, t, chans)(q[:, i], qd[:, i], qdd[:, i], *model.mean_input(t)) for i, t in enumerate(pv.t[::100])], axis=1
    )
    assert np.max(np.abs(pv.mean[:, ::100] - ref) / np.abs(ref).max(axis=1, keepdims=True)) < 1e-5
    with pytest.raises(MCSimError, match="stands still"):
        analytic_statistics(load_case("takeoff-2.0", {"runway": {"coupling": "frozen"}}), "published", channels=["z1.disp"])
    with pytest.raises(MCSimError, match="pem"):
        analytic_statistics(case, "exact", channels=["z1.disp"])
    from mcsim.validation.validate import applicable_methods

    assert applicable_methods(case) == ["published", "pem"]


def test_two_time_covariance_pem_against_exact(tmp_path):
    case = load_case("taxi-60", {"runway": {"coupling": "frozen"}, "duration": 3.0})
    chans = ["z1.disp", "tyre.force", "wingL.1.disp"]
    pairs = [("z1.disp", "tyre.force"), ("wingL.1.disp", "wingL.1.disp")]
    pem = analytic_statistics(case, "pem", channels=chans, cov2_pairs=pairs, cov2_dt=0.25)
    ex = analytic_statistics(case, "exact", channels=chans, cov2_pairs=pairs, cov2_dt=0.25)
    assert np.allclose(pem.cov2_t, ex.cov2_t) and len(ex.cov2_t) == 13
    for k in ex.cov2:
        assert np.max(np.abs(pem.cov2[k] - ex.cov2[k])) < 1e-4 * np.max(np.abs(ex.cov2[k])), k
    # symmetric where it must be, and it round-trips through the file
    K = ex.cov2["wingL.1.disp|wingL.1.disp"]
    assert np.allclose(K, K.T, rtol=1e-10, atol=1e-14 * np.abs(K).max())
    path = tmp_path / "a.h5"
    ex.to_hdf5(str(path))
    from mcsim.analytic import AnalyticResult

    back = AnalyticResult.from_hdf5(str(path))
    assert np.array_equal(back.cov2["z1.disp|tyre.force"], ex.cov2["z1.disp|tyre.force"])


def test_cli_covariances_match_the_simulator_layout(tmp_path, capsys):
    """`mcsim analytic --cov/--cov2` write the groups `mcsim run` writes, under the same keys."""
    from mcsim.cli.commands import main

    toml = tmp_path / "f.toml"
    toml.write_text('base = "taxi-40"\nduration = 2.0\n[runway]\ncoupling = "frozen"\n')
    out, mc = tmp_path / "a.h5", tmp_path / "m.h5"
    pair = ["--cov", "z1.disp:tyre.force", "--cov2", "z1.disp:z1.disp", "--cov2-dt", "0.5"]
    for args in (
        ["analytic", str(toml), "-o", str(out), "--channels", "z1.disp,tyre.force"],
        ["run", str(toml), "--n", "32", "-o", str(mc), "-q", "--channels", "z1.disp,tyre.force"],
    ):
        with pytest.raises(SystemExit) as ex:
            main(args + pair)
        assert ex.value.code == 0
    with h5py.File(out, "r") as fa, h5py.File(mc, "r") as fm:
        assert set(fa["cov"]) == set(fm["cov"]) == {"z1.disp|tyre.force"}
        assert set(fa["cov2"]) == set(fm["cov2"]) and np.allclose(fa["cov2/t"][...], fm["cov2/t"][...])
        K = fa["cov2/z1.disp|z1.disp"][...]
        assert np.allclose(np.diag(K), fa["var"][0][::50], rtol=1e-10)  # K(t, t) is the variance
    bad = tmp_path / "b.h5"
    for extra in (["--cov", "z1.disp:nope"], ["--cov2", "z1.disp:z1.disp", "--cov2-dt", "-1"], ["--output-dt", "0"]):
        with pytest.raises(SystemExit) as ex:
            main(["analytic", str(toml), "-o", str(bad)] + extra)
        err = capsys.readouterr().err
        assert ex.value.code == 2 and err.count("\n") == 1 and not bad.exists(), err


def test_pem_numbers_do_not_depend_on_the_thread_count(monkeypatch):
    """pem's nodes are summed in fixed shares whatever the threads: 1, 2 and 3 threads give the
    same bits, for variances, covariances and two-time covariances, with blocks small enough
    that each share sums several and the threads take several rounds."""
    import mcsim.analytic.pem as pem_module
    from mcsim.analytic import pem_statistics

    monkeypatch.setattr(pem_module, "_NODE_BLOCK", 24)
    case = load_case("taxi-60", {"duration": 3.0})
    runs = {
        w: pem_statistics(
            case, channels=["z1.disp", "tyre.force"], cov_pairs=["z1.disp:tyre.force"], cov2_pairs=["z1.disp:z1.disp"], workers=w
        )
        for w in (1, 2, 3)
    }
    assert runs[2].attrs["wavenumber_nodes"] > 8 * 24  # more blocks than shares and threads
    for w in (1, 3):
        assert np.array_equal(runs[w].var, runs[2].var)
        assert all(np.array_equal(runs[w].cov[k], runs[2].cov[k]) for k in runs[2].cov)
        assert all(np.array_equal(runs[w].cov2[k], runs[2].cov2[k]) for k in runs[2].cov2)
