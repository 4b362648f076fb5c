"""Residual flexibility of the truncated runway modes (``runway.residual_flexibility``).

References: Hetenyi's static deflection of the infinite beam on a Winkler foundation, direct
quadrature of the moving-load Fourier integral, the modal series summed to 200 000 modes, the
series impedance of tyre and residual spring solved exactly in the frequency domain, and runs of
the model with thousands of retained modes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from mcsim import load_case
from mcsim.engine import make_plan, run_ensemble
from mcsim.model.coupled import build_model
from mcsim.model.receptance import fit_residual_pairs, quasi_static_residual_error, residual_note, stationary_variances
from mcsim.model.residual import (
    full_compliance,
    infinite_beam_compliance,
    moving_harmonic_receptance,
    retained_compliance,
    retained_receptance,
)

FLAT = {"aero": {"lift": False}, "profile": {"mean": {"slope": 0.0, "amplitude": 0.0}}}
SMOOTH = {**FLAT, "profile": {**FLAT["profile"], "psd": {"A_r": 0.0}}}  # no roughness: the mean


def _runway(case):
    sp = case.runway
    cf = 2.0 * sp.foundation_damping_ratio * math.sqrt(sp.foundation_stiffness * sp.mass_per_length)
    return sp, sp.bending_stiffness, sp.mass_per_length, sp.foundation_stiffness, cf


def test_infinite_beam_compliance_against_hetenyi_and_the_fourier_integral():
    sp, EI, m, kf, cf = _runway(load_case("taxi-60"))
    lam = (kf / (4.0 * EI)) ** 0.25
    assert infinite_beam_compliance(sp, 0.0) == pytest.approx(lam / (2.0 * kf), rel=1e-12)
    # composite Gauss-Legendre on [0, 200] rad/m (20 panels per rad/m, 30 points each), the
    # tail beyond by 1 / (E I k^4); the integrand is Re[exp(i k s) / d(k)] (d(-k) = conj d(k))
    xg, wg = np.polynomial.legendre.leggauss(30)
    edges = np.linspace(0.0, 200.0, 4001)
    lo, hi = edges[:-1, None], edges[1:, None]
    k = ((hi - lo) / 2 * xg + (lo + hi) / 2).ravel()
    wk = ((hi - lo) / 2 * wg).ravel()
    for kmh in (40.0, 60.0, 80.0, 300.0):
        V = kmh / 3.6
        g = 1.0 / (EI * k**4 + kf - m * k * k * V * V + 1j * cf * V * k)
        for s in (0.0, 0.7, -0.7, 2.5):
            tail = quad(lambda q: 1.0 / (EI * q**4), 200.0, np.inf, weight="cos", wvar=s)[0] if s else 1.0 / (3 * EI * 200.0**3)
            ref = (np.sum(wk * (g * np.exp(1j * k * s)).real) + tail) / math.pi
            got = float(infinite_beam_compliance(sp, V, s))
            assert got == pytest.approx(ref, rel=1e-7), (kmh, s)
        # the slope by a central difference
        d = float(infinite_beam_compliance(sp, V, 0.3, derivative=True))
        fd = (infinite_beam_compliance(sp, V, 0.3 + 1e-5) - infinite_beam_compliance(sp, V, 0.3 - 1e-5)) / 2e-5
        assert d == pytest.approx(float(fd), rel=1e-6)
    # the dynamic amplification of the moving load (the figures of issue 13)
    amp = [infinite_beam_compliance(sp, v / 3.6) / infinite_beam_compliance(sp, 0.0) - 1 for v in (40, 60, 80)]
    np.testing.assert_allclose(amp, [0.0023, 0.0052, 0.0093], atol=1e-4)


def test_finite_beam_by_images_equals_the_modal_series():
    """The closed form (images of the infinite beam) against the sine series itself, summed to
    200 000 modes plus its tail, in mid-runway and within a metre of either end."""
    case = load_case("taxi-60", {"runway": {"length": 300.0}, "duration": 5.0})
    sp, EI, m, kf, cf = _runway(case)
    N = 200_000
    tail = sp.length**3 / (EI * math.pi**4) / (3.0 * N**3)  # sum_{j>N} (2/L) sin^2 / (EI k^4), sin^2 ~ 1/2
    for x in (150.0, 0.6, sp.length - 0.9, 3.0):
        for V in (0.0, 60 / 3.6):
            ref = float(retained_compliance(sp, N, x, V)) + tail
            assert float(full_compliance(sp, x, V)) == pytest.approx(ref, rel=2e-7), (x, V)
    d = float(full_compliance(sp, 0.6, 10.0, derivative=True))
    fd = float(full_compliance(sp, 0.6 + 1e-5, 10.0) - full_compliance(sp, 0.6 - 1e-5, 10.0)) / 2e-5
    assert d == pytest.approx(fd, rel=1e-6)
    # in mid-runway it is the infinite beam; near a support the image holds it up (stiffer)
    assert full_compliance(sp, 150.0, 0.0) == pytest.approx(float(infinite_beam_compliance(sp, 0.0)), rel=1e-12)
    assert full_compliance(sp, 0.6, 0.0) < 0.85 * infinite_beam_compliance(sp, 0.0)


def test_reduced_tyre_against_the_exact_series_impedance():
    """The tyre (K_us, C_us) in series with the residual spring 1/R has the impedance
    ``(K_us + i w C_us) / (1 + R (K_us + i w C_us))``, exactly; the model's reduced coefficients
    keep its first order in ``tau = C_us R / (1 + K_us R)``. Frozen taxi-60 at 30 modes: tyre
    force and contact deflection per unit road height, the whole model solved both ways in the
    frequency domain; the impedance misses by ``w^2 tau C_us / ((1 + K_us R) K_us)`` (derived in
    mcsim.model.residual), 1e-7 at the body modes and 1e-4 at the wheel hop."""
    case = load_case("taxi-60", {"runway": {"n_modes": 30, "coupling": "frozen", "residual_flexibility": True}})
    m = build_model(case)
    R, Rd = m.residual_compliance(0.0)
    assert Rd == 0.0 and R > 0.0
    kt, ct = m.tyre_stiffness, m.tyre_damping
    tau = ct * R / (1.0 + kt * R)
    free = m.contact_free_matrices()
    b, _ = m.contact_vector(0.0)
    psi = -b[m.runway_slice]
    red = m.matrices(0.0)
    ke, ce = m.tyre_coefficients(0.0)
    for w in (0.5, 5.0, 30.0, 145.0, 300.0):
        Z0 = -(w**2) * free.M + 1j * w * free.C + free.K
        kap = (kt + 1j * w * ct) / (1.0 + R * (kt + 1j * w * ct))  # exact series impedance
        # full: Z0 Q = -b kap (b.Q - H) with H = 1
        Q = np.linalg.solve(Z0 + kap * np.outer(b, b), kap * b)
        F_full = kap * (b @ Q - 1.0)
        w_full = psi @ Q[m.runway_slice] + R * F_full
        Zr = -(w**2) * red.M + 1j * w * red.C + red.K
        Qr = np.linalg.solve(Zr, (ke + 1j * w * ce) * b)
        F_red = (ke + 1j * w * ce) * (b @ Qr - 1.0)
        w_red = psi @ Qr[m.runway_slice] + R * F_red
        bound = 1.5 * w**2 * tau * ct / ((1.0 + kt * R) * kt) + 1e-12
        assert abs(F_red / F_full - 1.0) < bound, (w, abs(F_red / F_full - 1.0), bound)
        assert abs(w_red / w_full - 1.0) < bound, w
        assert bound < 1e-3  # the reduction is a small correction where the tyre acts
        # the residual spring matters: the rigid-runway tyre misses by far more
        Q0 = np.linalg.solve(Z0 + (kt + 1j * w * ct) * np.outer(b, b), (kt + 1j * w * ct) * b)
        assert abs((kt + 1j * w * ct) * (b @ Q0 - 1.0) / F_full - 1.0) > 50 * bound


@pytest.mark.parametrize("kmh", [40.0, 60.0, 80.0])
def test_thirty_modes_with_residual_deflect_like_the_infinite_beam(kmh):
    """Lift off, flat mean, no roughness: the contact deflection under the gear load after the
    start-up transient, n_p = 30 with residual flexibility and n_p = 0 (the whole runway as the
    residual), against the infinite beam's moving-load steady state (target 0.1 %)."""
    W = None
    for n_p in (30, 0):
        case = load_case(
            "taxi-60",
            {**SMOOTH, "duration": 3.0, "motion": {"speed_kmh": kmh}, "runway": {"n_modes": n_p, "residual_flexibility": True}},
        )
        m = build_model(case)
        W = m.gear_load
        r = run_ensemble(make_plan(case, n=2, seed=1, channels=["runway.contact.disp"]), progress=False)
        late = r.t >= 1.5
        ref = -W * full_compliance(case.runway, case.contact_position(r.t[late]), kmh / 3.6)
        assert np.max(np.abs(r.mean[0, late] / ref - 1.0)) < 1e-5, n_p
        assert float(-ref[-1]) == pytest.approx(W * float(infinite_beam_compliance(case.runway, kmh / 3.6)), rel=1e-12)
    # without it 30 modes hold only a few percent of the bowl
    case = load_case("taxi-60", {**SMOOTH, "duration": 3.0, "motion": {"speed_kmh": kmh}, "runway": {"n_modes": 30}})
    r = run_ensemble(make_plan(case, n=2, seed=1, channels=["runway.contact.disp"]), progress=False)
    assert abs(r.mean[0, -1]) < 0.1 * W * float(infinite_beam_compliance(case.runway, kmh / 3.6))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["taxi-60", "landing-1.2"])
def test_residual_variance_against_three_thousand_modes(name):
    """Paired runs (common seeds, N = 200, the first 6 s) against n_p = 3000 with residual
    flexibility (modes beyond 3000 are above 2800 rad/s: static for any force the tyre makes).
    What docs/model.md states: the tyre force within 1 % on taxi-60 at any n_p (16 % off at the
    paper's three modes without), within 5 % on landing-1.2; the mean bowl exact; the contact
    deflection's variance low by a few percent on taxi-60 below 300 modes and by about half on
    landing-1.2 below 30 (the truncated modes answer the wheel-hop content dynamically), within
    3 % at 1000 modes."""
    from mcsim.validation.converge import residual_study

    res = residual_study(load_case(name), n=200, duration=6.0)
    rows = {(r["n_p"], r["residual"]): r for r in res["rows"] if not r["pairs"]}
    # the target, met by five residual pairs on the paper's three modes: both variances
    # within 1 % of 3000 modes at every output from 1 s (paired, common seeds)
    paired = next(r for r in res["rows"] if r["pairs"])
    for ch in ("tyre.force", "runway.contact.disp"):
        assert abs(paired[ch]["mean_rel"]) < 0.01 and abs(paired[ch]["max_rel"]) < 0.015, (ch, paired[ch])
    assert abs(paired["contact_mean_rel"]) < 1e-3
    tyre_band = 0.01 if name == "taxi-60" else 0.05
    for key, r in rows.items():
        if key[1]:
            assert abs(r["contact_mean_rel"]) < 1e-3, key
            assert abs(r["tyre.force"]["max_rel"]) < tyre_band, (key, r["tyre.force"])
    bare = rows[3, False]
    assert bare["contact_mean_rel"] < -0.99 and abs(bare["tyre.force"]["mean_rel"]) > 0.05
    assert abs(rows[3000, False]["contact_mean_rel"] + 0.0064) < 1e-3  # 3000 modes alone: the bowl 0.64 % short
    contact = {k: r["runway.contact.disp"]["mean_rel"] for k, r in rows.items() if k[1]}
    # the stationary frequency-domain estimate predicts these shortfalls: both are measured
    # against 3000 modes with the (quasi-static) residual, so the estimate's difference to it
    case = load_case(name)
    speeds = np.linspace(case.forward_speed(1.0), case.forward_speed(6.0), 4)

    def estimate(n_p):
        m = build_model(load_case(name, {"runway": {"n_modes": n_p, "residual_flexibility": True}}))
        return np.mean(quasi_static_residual_error(m, speeds)["runway.contact.disp"])

    big = estimate(3000)
    for n_p in (3, 30, 300):
        predicted = estimate(n_p) - big
        band = 0.006 if name == "taxi-60" else 0.03
        assert abs(contact[n_p, True] - predicted) < band, (n_p, contact[n_p, True], predicted)
    assert abs(contact[1000, True]) < 0.03
    if name == "taxi-60":
        assert -0.05 < contact[30, True] < 0 and -0.05 < contact[3, True] < 0
    else:
        assert -0.6 < contact[30, True] < -0.3


def test_moving_harmonic_receptance_against_adaptive_quadrature():
    """The closed form (residues at the roots of a quartic in k) against adaptive quadrature of
    its Fourier integral, at standstill, taxi and touchdown speeds, below, at and above the
    foundation's frequency (217 rad/s); at omega = 0 it is the constant moving load's value."""
    sp, EI, m, kf, cf = _runway(load_case("taxi-60"))
    for V in (0.0, 60 / 3.6, 215 / 3.6):
        assert complex(moving_harmonic_receptance(sp, V, 0.0)) == pytest.approx(float(infinite_beam_compliance(sp, V)), rel=1e-13)
        for w in (10.0, 145.0, 217.0, 700.0):

            def part(f, V=V, w=w):
                e = lambda k: w - V * k  # noqa: E731
                g = lambda k: f(1.0 / (EI * k**4 + kf - m * e(k) ** 2 + 1j * cf * e(k)))  # noqa: E731
                return sum(
                    quad(g, a, b, epsabs=0.0, epsrel=1e-12, limit=500)[0] for a, b in ((-np.inf, -50.0), (-50.0, 50.0), (50.0, np.inf))
                )

            ref = (part(np.real) + 1j * part(np.imag)) / (2.0 * math.pi)
            assert abs(complex(moving_harmonic_receptance(sp, V, w)) / ref - 1.0) < 1e-10, (V, w)


def test_retained_receptance_tends_to_the_infinite_beam():
    """The stationary receptance of the first modes is a Riemann sum of the infinite beam's
    integral with step pi / L that leaves out k = 0: with 20 000 modes (k up to 45 rad/m) it
    misses the tail ``1 / (3 pi E I k^3)`` and that one term, ``G(0, omega) / 2L``; with 0 modes
    it is zero."""
    sp, EI, m, kf, cf = _runway(load_case("taxi-60"))
    N = 20_000
    kmax = N * math.pi / sp.length
    omega = np.array([0.0, 50.0, 145.0, 180.0, 300.0])
    for V in (0.0, 60 / 3.6):
        full = moving_harmonic_receptance(sp, V, omega)
        j0 = 1.0 / (kf - m * omega**2 + 1j * cf * omega) / (2.0 * sp.length)
        tail = 1.0 / (3.0 * math.pi * EI * kmax**3)
        got = retained_receptance(sp, N, V, omega) + j0 + tail
        np.testing.assert_allclose(got, full, rtol=2e-5)
        assert np.max(np.abs(retained_receptance(sp, N, V, omega) / full - 1.0)) > 1e-4  # the two terms matter
    assert np.all(retained_receptance(sp, 0, 10.0, omega) == 0.0)


def test_quasi_static_error_estimate_warns_a_run(recwarn):
    """A landing with three modes and the residual: the estimate reports the contact deflection's
    variance about half low near touchdown (what the Monte Carlo study finds), ``make_plan``
    and pem warn with it; without roughness or without the residual there is nothing to say."""
    from mcsim.analytic import analytic_statistics
    from mcsim.support.errors import MCSimWarning

    case = load_case("landing-1.2", {"duration": 1.0, "runway": {"residual_flexibility": True}})
    m = build_model(case)
    est = quasi_static_residual_error(m)
    assert est["speeds"][-1] == pytest.approx(215 / 3.6) and len(est["speeds"]) == 8
    worst, at = est["worst"]["runway.contact.disp"]
    assert -0.5 < worst < -0.45 and at > 58.0  # flat near touchdown: the worst of 8 speeds
    with pytest.warns(MCSimWarning, match=r"runway.contact.disp is -47\.\d % off at 5\d\.\d+ m/s"):
        make_plan(case, n=2, seed=1)
    with pytest.warns(MCSimWarning, match="quasi-static"):
        analytic_statistics(case, "pem", channels=["tyre.force"])
    assert residual_note(build_model(load_case("landing-1.2", {"duration": 1.0}))) is None
    smooth = load_case("landing-1.2", {**SMOOTH, "duration": 1.0, "runway": {"residual_flexibility": True}})
    assert residual_note(build_model(smooth)) is None
    # more retained modes take the dynamic part in: the estimate falls with n_p
    more = build_model(load_case("taxi-60", {"runway": {"n_modes": 1000, "residual_flexibility": True}}))
    few = build_model(load_case("taxi-60", {"runway": {"residual_flexibility": True}}))
    e_more = quasi_static_residual_error(more)["runway.contact.disp"][0]
    e_few = quasi_static_residual_error(few)["runway.contact.disp"][0]
    assert -0.03 < e_few < -0.015 and -0.002 < e_more < 0.0


def test_rational_residual_meets_the_variance_target_where_the_quasi_static_one_fails():
    """What a dynamic residual needs (docs/model.md): at the touchdown speed with the paper's
    three modes the quasi-static residual puts the contact deflection's variance 47 % low;
    three pole pairs with general numerators (and no instantaneous response: sum b1 = 0) bring
    it within 0.3 %, the tyre force within 0.1 %; oscillators read at their own displacement
    (constant numerators) need more (two pairs: still over 5 % off). Over a landing's speeds
    (10 to 215 km/h) five pairs with shared poles and numerators per speed hold both within the
    issue's 1 % (four: 1.2 %). The static compliance stays exact by construction."""
    m = build_model(load_case("landing-1.2", {"runway": {"residual_flexibility": True}}))
    V = 215 / 3.6
    assert quasi_static_residual_error(m, [V])["runway.contact.disp"][0] < -0.45
    fit = fit_residual_pairs(m, [V], 3)
    assert abs(fit["runway.contact.disp"][0]) < 3e-3 and abs(fit["tyre.force"][0]) < 1e-3
    b1 = fit["numerators"][0][:, 1]
    assert abs(np.sum(b1)) < 1e-12 * np.max(np.abs(b1))
    assert np.all(fit["poles"][:, 1] > 0.0)  # stable pairs
    oscillators = fit_residual_pairs(m, [V], 2, numerators="positive")
    assert abs(oscillators["runway.contact.disp"][0]) > 0.05
    landing = fit_residual_pairs(m, np.linspace(10.0, 215.0, 6) / 3.6, 5)
    assert np.max(np.abs(landing["runway.contact.disp"])) < 1e-2
    assert np.max(np.abs(landing["tyre.force"])) < 2e-3


def test_modes_command_reports_the_residual_compliance(tmp_path, capsys):
    from mcsim.cli.commands import main

    case = tmp_path / "res.toml"
    case.write_text('base = "taxi-60"\n[runway]\nn_modes = 0\nresidual_flexibility = true\n')
    with pytest.raises(SystemExit) as exit_info:
        main(["modes", str(case)])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    m = build_model(load_case(str(case)))
    bowl = 1e3 * m.gear_load * float(full_compliance(m.case.runway, m.case.motion.a0, 60 / 3.6))
    assert f"{bowl:.4f} mm under W_g" in out and "the tyre in series" in out
    est = quasi_static_residual_error(m)
    assert (
        f"({3.6 * est['speeds'][0]:6.1f} km/h): {100 * est['tyre.force'][0]:+7.2f} %  {100 * est['runway.contact.disp'][0]:+7.2f} %"
        in out
    )


def _moving_harmonic_receptance(spec, V, omega):
    """The infinite beam's deflection under a harmonic force ``exp(i w t)`` moving at ``V``, at
    the force (m/N): ``(1/2pi) int dk / (E I k^4 + k_f - m (w - V k)^2 + i c_f (w - V k))`` by
    composite Gauss-Legendre on [-100, 100] rad/m (the tail is below 1e-6 of the value)."""
    EI, m, kf = spec.bending_stiffness, spec.mass_per_length, spec.foundation_stiffness
    cf = 2.0 * spec.foundation_damping_ratio * math.sqrt(kf * m)
    xg, wg = np.polynomial.legendre.leggauss(20)
    edges = np.linspace(-100.0, 100.0, 4001)
    lo, hi = edges[:-1, None], edges[1:, None]
    k = ((hi - lo) / 2 * xg + (lo + hi) / 2).ravel()
    wk = ((hi - lo) / 2 * wg).ravel()
    omega = np.asarray(omega, dtype=float)
    stiff, Vk = EI * k**4 + kf, V * k
    out = np.empty(omega.size, dtype=complex)
    for a, w in enumerate(omega):  # 1 / (re + i im) = (re - i im) / (re^2 + im^2): real sums, 2.5x faster
        e = w - Vk
        re, im = stiff - m * e * e, cf * e
        g = wk / (re * re + im * im)
        out[a] = (g @ re - 1j * (g @ im)) / (2.0 * math.pi)
    return out


@pytest.mark.parametrize(
    "kmh, tyre, contact",
    [(60.0, 0.002, -0.022), pytest.param(215.0, 0.013, -0.474, marks=pytest.mark.slow)],  # the take-off speed: 21 s more
)
def test_stationary_variances_against_the_frequency_domain_and_the_exact_receptance(kmh, tyre, contact):
    """n_p = 0 with residual flexibility at constant speed, mid-runway: the system is time-
    invariant, so its stationary variances follow from the frequency domain: the vehicle's
    receptance at the gear, the tyre in series with the runway's receptance, the road's PSD
    ``Phi(w / V) / V``. With the quasi-static compliance ``R`` (what the model holds) they must
    equal pem's at the end of the run; with the exact receptance of the infinite beam under a
    moving harmonic force they show what the quasi-static residual leaves out (the figures of
    docs/model.md: at 60 km/h tyre force +0.2 %, contact deflection -2.2 %, at the touchdown
    speed +1.3 % and -47 %; the Monte Carlo study against 3000 modes found +0.2 % and -2.4 % on
    taxi-60, +1.7 % and -47 % on landing-1.2)."""
    from mcsim.analytic import analytic_statistics

    case = load_case("taxi-60", {"motion": {"speed_kmh": kmh}, "runway": {"n_modes": 0, "residual_flexibility": True}})
    m = build_model(case)
    V = case.forward_speed(0.0)
    R, _ = m.residual_compliance(case.duration)
    pem = analytic_statistics(case, "pem", channels=["tyre.force", "runway.contact.disp"])
    mats = m.contact_free_matrices()
    kt, ct = m.tyre_stiffness, m.tyre_damping
    psd = case.profile.psd
    omega = np.linspace(0.0, 700.0, 7001)[1:]
    dw = omega[1] - omega[0]
    road = psd.A_r * np.exp(-psd.k_r * (omega / V) ** 2) / V  # two-sided PSD of h_c(t), rad/s
    z2 = np.eye(m.n)[m.Z2]
    gear = np.array([np.linalg.solve(-(w**2) * mats.M + 1j * w * mats.C + mats.K, z2)[m.Z2] for w in omega])
    kap = kt + 1j * omega * ct

    def variances(H):
        F = -kap / (1.0 + kap * (gear + H))  # tyre force per unit road height
        return 2.0 * dw * np.sum(np.abs(F) ** 2 * road), 2.0 * dw * np.sum(np.abs(H * F) ** 2 * road)

    quasi = variances(np.full(omega.size, R))
    exact = variances(_moving_harmonic_receptance(case.runway, V, omega))
    # the library's stationary response (mcsim.model.receptance) on its own grid, and its estimate
    lib = stationary_variances(m, V, lambda w: np.full(w.size, R))
    np.testing.assert_allclose(lib, quasi, rtol=2e-3)
    est = quasi_static_residual_error(m)
    assert est["tyre.force"][0] == pytest.approx(quasi[0] / exact[0] - 1, abs=3e-4)
    assert est["runway.contact.disp"][0] == pytest.approx(quasi[1] / exact[1] - 1, abs=1e-3)
    for c, v in enumerate(quasi):
        assert pem.var[c, -1] == pytest.approx(v, rel=2e-3), pem.channels[c]
    assert quasi[0] / exact[0] - 1 == pytest.approx(tyre, abs=0.001)
    assert quasi[1] / exact[1] - 1 == pytest.approx(contact, abs=0.003)


def test_residual_pairs_in_the_time_domain_equal_their_rational_receptance(tmp_path, capsys):
    """n_p = 0 with four residual pairs at the touchdown speed, mid-runway: pem integrates the
    model's pairs in the time domain; the frequency domain with the pairs' own rational
    receptance ``D + sum (b0 + b1 s) / d(s)`` must give pem's stationary variances (the
    realisation's signs, weights and the proper numerators), and the truncated modes' exact
    receptance must give them within the fit's error: where the quasi-static residual is 47 %
    low on the contact deflection, the pairs are within 0.5 %."""
    from mcsim.analytic import analytic_statistics

    V = 215 / 3.6
    case = load_case(
        "taxi-60", {"motion": {"speed_kmh": 215.0}, "runway": {"n_modes": 0, "residual_flexibility": True, "residual_pairs": 4}}
    )
    m = build_model(case)
    assert m.n_runway == 4 and m.coordinates[-4:] == ["residual.1", "residual.2", "residual.3", "residual.4"]
    T = case.duration
    D = m.residual_compliance(T)[0]
    b0, _, b1, _ = m.residual_pairs.at(T)
    w, z = m.residual_pairs.omega, m.residual_pairs.zeta
    assert abs(np.sum(b1)) < 1e-12 * np.max(np.abs(b1))  # proper: no instantaneous deflection
    assert D + np.sum(b0 / w**2) == pytest.approx(float(full_compliance(case.runway, case.contact_position(T), V)), rel=1e-9)

    def rational(om):
        s = 1j * om[:, None]
        return D + np.sum((b0 + b1 * s) / (s * s + 2 * z * w * s + w * w), axis=1)

    pem = analytic_statistics(case, "pem", channels=["tyre.force", "runway.contact.disp"])
    fitted = stationary_variances(m, V, rational)
    exact = stationary_variances(m, V, lambda om: moving_harmonic_receptance(case.runway, V, om))
    for c in range(2):
        assert pem.var[c, -1] == pytest.approx(fitted[c], rel=3e-3), pem.channels[c]
    assert pem.var[0, -1] / exact[0] - 1 == pytest.approx(0.0, abs=1e-3)
    assert pem.var[1, -1] / exact[1] - 1 == pytest.approx(0.0, abs=5e-3)
    # mcsim modes names the pairs and estimates them against the exact receptance
    from mcsim.cli.commands import main

    toml = tmp_path / "pairs.toml"
    toml.write_text(
        'base = "taxi-60"\n[motion]\nspeed_kmh = 215.0\n[runway]\nn_modes = 0\nresidual_flexibility = true\nresidual_pairs = 4\n'
    )
    with pytest.raises(SystemExit) as exit_info:
        main(["modes", str(toml)])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert f"residual pair 1: omega {w[0]:12.6f} rad/s" in out and "it with 4 residual pairs" in out
    est = residual_note(build_model(load_case(str(toml))))
    assert est is None  # within 1 %: no warning


def test_residual_pairs_keep_the_bowl_and_the_dense_forms():
    """With residual pairs on a braking landing (numerators varying with the speed): the O(n_p)
    acceleration equals the dense ``M^-1 (F - C q' - K q)``; the static solution solves the
    dense statics and puts each pair at its static deflection ``(F_t - W) / omega^2``; the
    static compliance at the contact stays the truncated modes' ``R``; and without roughness
    the mean contact deflection is the infinite beam's moving-load bowl after the start-up."""
    case = load_case("landing-1.2", {"duration": 2.0, "runway": {"residual_flexibility": True, "residual_pairs": 3}})
    m = build_model(case)
    plain = build_model(load_case("landing-1.2", {"duration": 2.0, "runway": {"residual_flexibility": True}}))
    rng = np.random.default_rng(4)
    for t in (0.0, 0.7, 1.9):
        q, qd = rng.normal(size=m.n) * 1e-3, rng.normal(size=m.n) * 1e-2
        mats = m.matrices(t)
        dense = np.linalg.solve(mats.M, m.deterministic_force(t, 2e-3, 1e-2) - mats.C @ qd - mats.K @ q)
        np.testing.assert_allclose(m.acceleration(t, q, qd, 2e-3, 1e-2), dense, rtol=1e-9, atol=1e-9 * np.abs(dense).max())
        assert m.truncated_compliance(t) == pytest.approx(plain.residual_compliance(t)[0], rel=1e-12)
    q0, _ = m.initial_state()  # landing: touchdown, pairs at rest
    assert np.all(q0[-3:] == 0.0)
    sq = m.static_solution(0.5)
    np.testing.assert_allclose(
        m.elastic_stiffness(0.5) @ sq, m.deterministic_force(0.5), atol=1e-9 * np.abs(m.deterministic_force(0.5)).max()
    )
    tyre = m.tyre_coefficients(0.5)[0] * (m.contact_vector(0.5)[0] @ sq + m.road_depression(0.5)[0])
    np.testing.assert_allclose(
        sq[-3:], (tyre - m.moving_load) / m.residual_pairs.omega**2, rtol=1e-6
    )  # tyre: a difference of large terms
    flat = load_case(
        "taxi-60", {**SMOOTH, "duration": 3.0, "runway": {"n_modes": 30, "residual_flexibility": True, "residual_pairs": 2}}
    )
    r = run_ensemble(make_plan(flat, n=2, seed=1, channels=["runway.contact.disp"]), progress=False)
    late = r.t >= 1.5
    ref = -build_model(flat).gear_load * full_compliance(flat.runway, flat.contact_position(r.t[late]), 60 / 3.6)
    assert np.max(np.abs(r.mean[0, late] / ref - 1.0)) < 1e-5


def test_residual_pairs_need_residual_flexibility():
    from mcsim.support.errors import CaseError

    with pytest.raises(CaseError, match=r"case key 'runway.residual_pairs' = 2: accepted 0 unless runway.residual_flexibility = true"):
        load_case("taxi-60", {"runway": {"residual_pairs": 2}})
    with pytest.raises(CaseError, match=r"runway.residual_pairs"):
        load_case("taxi-60", {"runway": {"residual_flexibility": True, "residual_pairs": 7}})


def test_residual_pairs_refuse_what_they_cannot_hold(monkeypatch):
    """No energy for the pairs (they are a fitted realisation), and a fit whose pairs would take
    more than the whole residual compliance (a negative series spring) is refused in one line."""
    from mcsim.model import receptance
    from mcsim.support.errors import MCSimError

    case = load_case("taxi-60", {"duration": 1.0, "runway": {"residual_flexibility": True, "residual_pairs": 1}})
    m = build_model(case)
    with pytest.raises(MCSimError, match="energy: not defined with runway.residual_pairs"):
        m.energy(0.0, np.zeros(m.n), np.zeros(m.n))
    monkeypatch.setattr(receptance.ResidualPairs, "static", lambda self, t: (np.ones(np.shape(t)), np.zeros(np.shape(t))))
    with pytest.raises(MCSimError, match=r"^runway.residual_pairs: the fitted pairs take more than the whole residual compliance"):
        build_model(case)
