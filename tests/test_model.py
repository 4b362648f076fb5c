"""The assembled model against independent references (conventions §2, §3, §5)."""

import numpy as np
import pytest
import scipy.linalg
from conftest import undamped
from scipy.integrate import quad, solve_ivp

from mcsim import build_model, load_case, output_map


def frozen(extra=None, base="taxi-60"):
    over = {"runway": {"coupling": "frozen"}}
    for k, v in (extra or {}).items():
        over.setdefault(k, {}).update(v)
    return build_model(load_case(base, over))


def test_frozen_matrices_definiteness():
    m = frozen({"runway": {"n_modes": 12}})
    mats = m.matrices(0.0)
    for name, X in (("M", mats.M), ("C", mats.C), ("K", mats.K)):
        assert np.allclose(X, X.T, rtol=0, atol=1e-12 * np.abs(X).max()), name
    assert np.linalg.eigvalsh(mats.M).min() > 0
    for X in (mats.C, mats.K):
        ev = np.linalg.eigvalsh(X)
        assert ev.min() > -1e-12 * ev.max()
    assert np.linalg.eigvalsh(mats.K).min() > 0  # the foundation holds the runway: no rigid mode


def test_moving_coupling_adds_convective_stiffness(taxi60):
    mats = taxi60.matrices(5.0)
    asym = mats.K - mats.K.T
    b, db = taxi60.contact_vector(5.0)
    assert np.allclose(asym, taxi60.tyre_damping * (np.outer(b, db) - np.outer(db, b)))
    assert np.abs(db).max() > 0


def test_structured_acceleration_equals_dense(taxi60):
    rng = np.random.default_rng(3)
    for t in (0.0, 2.7, 19.0):
        q, qd = rng.normal(size=(taxi60.n, 5)), rng.normal(size=(taxi60.n, 5))
        h, hd = 0.01 * rng.normal(size=5), 0.1 * rng.normal(size=5)
        mats = taxi60.matrices(t)
        F = np.stack([taxi60.deterministic_force(t, h[j], hd[j]) for j in range(5)], axis=1)
        dense = np.linalg.solve(mats.M, F - mats.C @ qd - mats.K @ q)
        assert np.allclose(taxi60.acceleration(t, q, qd, h, hd), dense, rtol=1e-10, atol=1e-12 * np.abs(dense).max())


def test_static_solution_equals_dense_solve():
    m = build_model(load_case("taxi-60", {"runway": {"n_modes": 40}}))
    q0 = m.static_solution(0.0)
    dense = np.linalg.solve(m.elastic_stiffness(0.0), m.deterministic_force(0.0))
    assert np.allclose(q0, dense, rtol=1e-10, atol=1e-14)


def test_runway_bowl_matches_infinite_beam_on_winkler_foundation():
    """Static deflection under the wheel -> P beta / (2 k_f), beta = (k_f / (4 EI))^(1/4)
    (Hetenyi), as the runway modes go to thousands (conventions §3)."""
    over = {"runway": {"n_modes": 6000}, "aero": {"lift": False}}
    m = build_model(load_case("taxi-60", over))
    q0 = m.static_solution(0.0)
    contact = output_map(m, 0.0, ["runway.contact.disp"]).disp @ q0
    rw = m.case.runway
    beta = (rw.foundation_stiffness / (4 * rw.bending_stiffness)) ** 0.25
    ref = -m.gear_load * beta / (2 * rw.foundation_stiffness)
    # modal truncation leaves a tail of order (beta L / (n pi))^3 ~ 1e-3 of the bowl
    assert contact[0] == pytest.approx(ref, rel=3e-3)
    # the aircraft rides down with the runway: the tyre carries exactly its static load
    assert output_map(m, 0.0, ["tyre.force"]).disp @ q0 == pytest.approx(0.0, abs=1e-6 * m.gear_load)
    # and with the paper's three modes the runway is almost rigid
    m3 = build_model(load_case("taxi-60", {"aero": {"lift": False}}))
    c3 = output_map(m3, 0.0, ["runway.contact.disp"]).disp @ m3.static_solution(0.0)
    assert abs(c3[0]) < 0.01 * abs(ref)


def test_static_lift_deflection_matches_beam_theory():
    """Wing tip deflection and root moment under lift against the cantilever's exact static
    solution (the stores add no static load: gravity is referenced out)."""
    # frozen: under moving coupling the tyre damper also sees the convective rate V psi'.r of
    # the runway under the wheel, so the tyre force at rest is not exactly the lift
    case = load_case("taxi-60", {"wing": {"n_modes": 8}, "runway": {"moving_weight": False, "coupling": "frozen"}})
    m = build_model(case)
    q0 = m.static_solution(0.0)
    w = case.wing_left
    L, EI = w.semi_span, w.root_stiffness
    V = case.forward_speed(0.0)
    L0 = m.lift_constant(L)
    load = lambda s: L0 * V**2 * np.sqrt(1 - s / L)
    tip_exact = quad(lambda s: load(s) * s**2 * (3 * L - s) / (6 * EI), 0, L)[0]
    moment_exact = quad(lambda s: load(s) * s, 0, L)[0]
    out = output_map(m, 0.0, ["wingL.tip.disp", "wingL.root_moment", "tyre.force", "strut.force"])
    tip, moment, tyre, strut = out.disp @ q0
    assert tip == pytest.approx(tip_exact, rel=1e-4)
    assert moment == pytest.approx(moment_exact, rel=2e-2)  # mode displacement: slow in n_w
    total_lift = m.lift_vector[0] * V**2
    # lift unloads strut and tyre by exactly the lift (both forces positive when unloading)
    assert tyre == pytest.approx(total_lift, rel=1e-9)
    assert strut == pytest.approx(total_lift, rel=1e-9)


def test_eigenvalues_solve_the_quadratic_problem(taxi60):
    lam = taxi60.frozen_eigenvalues()
    m = frozen()
    mats = m.matrices(0.0)
    n = m.n
    # second method: the quadratic pencil lambda^2 M + lambda C + K as a generalised problem
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-mats.K, -mats.C]])
    B = np.block([[np.eye(n), np.zeros((n, n))], [np.zeros((n, n)), mats.M]])
    ref = scipy.linalg.eigvals(A, B)
    ref = ref[np.lexsort((ref.real, ref.imag))]
    # near-coincident runway and wing modes make the badly scaled pencil the less accurate of
    # the two (its residuals reach 1e-9): agreement to 1e-6, and each of ours is backward stable
    assert np.allclose(lam, ref, rtol=1e-6)
    scale = np.linalg.norm(mats.M, 2), np.linalg.norm(mats.C, 2), np.linalg.norm(mats.K, 2)
    for z in lam:
        Q = z * z * mats.M + z * mats.C + mats.K
        sigma_min = np.linalg.svd(Q, compute_uv=False)[-1]
        assert sigma_min < 1e-13 * (abs(z) ** 2 * scale[0] + abs(z) * scale[1] + scale[2])
    assert np.all(lam.real < 0)
    # the strut mode quoted in conventions §7 (alpha about 424 1/s)
    assert np.min(lam.real) == pytest.approx(-423.6, abs=0.5)


def _free_run(m, t_end, q0, qd0, with_power=False, stiffness_rate=True):
    n = m.n
    b_of = m.contact_vector

    def rhs(t, y):
        q, qd = y[:n], y[n : 2 * n]
        acc = m.acceleration(t, q, qd)
        out = [qd, acc]
        if with_power:
            b, db = b_of(t)
            delta, delta_dot = b @ q, b @ qd + db @ q
            kt, ct = m.tyre_coefficients(t)  # with residual flexibility they vary along the run
            mats_C0 = m.matrices(t).C - ct * np.outer(b, b)
            power = kt * delta * (db @ q) - qd @ mats_C0 @ qd - ct * delta_dot * (b @ qd)
            if stiffness_rate:  # d/dt of 1/2 K(t) delta^2 at fixed delta
                h = 1e-6
                kdot = (m.tyre_coefficients(t + h)[0] - m.tyre_coefficients(t - h)[0]) / (2 * h)
                power += 0.5 * kdot * delta * delta
            out.append([power])
        return np.concatenate(out)

    y0 = np.concatenate([q0, qd0] + ([[0.0]] if with_power else []))
    return solve_ivp(rhs, (0.0, t_end), y0, method="DOP853", rtol=1e-11, atol=1e-14, dense_output=False)


def test_undamped_free_run_conserves_energy():
    over = undamped({"runway": {"coupling": "frozen", "moving_weight": False}, "aero": {"lift": False}})
    m = build_model(load_case("taxi-60", over))
    rng = np.random.default_rng(7)
    q0 = 1e-3 * rng.normal(size=m.n)
    qd0 = 1e-2 * rng.normal(size=m.n)
    sol = _free_run(m, 2.0, q0, qd0)
    E = np.array([m.energy(t, y[: m.n], y[m.n :]) for t, y in zip(sol.t, sol.y.T)])
    assert np.max(np.abs(E / E[0] - 1)) < 1e-8
    # and with damping energy decays
    md = build_model(load_case("taxi-60", {"runway": {"coupling": "frozen", "moving_weight": False}, "aero": {"lift": False}}))
    sold = _free_run(md, 2.0, q0, qd0)
    Ed = np.array([md.energy(t, y[: md.n], y[md.n :]) for t, y in zip(sold.t, sold.y.T)])
    assert np.all(np.diff(Ed) <= 1e-12 * Ed[0])


@pytest.mark.parametrize("residual", [False, True])
def test_moving_coupling_power_balance(residual):
    """E(t) - E(0) = int [K delta (db/dt . q) - q'^T C0 q' - C delta' (b . q') + K' delta^2 / 2] dt:
    the moving contact's time-varying stiffness and the convective damper term, in one balance.
    With residual flexibility ``K``, ``C`` are the tyre's series coefficients, varying as the
    truncated modes' compliance does under the moving wheel: ``1/2 K delta^2`` is then the
    energy of tyre and residual spring in series, and ``K'`` does work."""
    runway = {"n_modes": 8, "moving_weight": False, "residual_flexibility": residual}
    over = {"runway": runway, "aero": {"lift": False}, "motion": {"speed_kmh": 200.0}}
    m = build_model(load_case("taxi-60", over))
    rng = np.random.default_rng(11)
    q0, qd0 = 1e-3 * rng.normal(size=m.n), 1e-2 * rng.normal(size=m.n)
    sol = _free_run(m, 1.0, q0, qd0, with_power=True)
    n = m.n
    E = np.array([m.energy(t, y[:n], y[n : 2 * n]) for t, y in zip(sol.t, sol.y.T)])
    work = sol.y[-1]
    assert np.max(np.abs(E - E[0] - work)) < 1e-7 * E[0]
    # the convective term matters at this speed: dropping it breaks the balance
    assert np.max(np.abs(work)) > 1e-3 * E[0]
    if residual:  # and so does the varying series stiffness
        bare = _free_run(m, 1.0, q0, qd0, with_power=True, stiffness_rate=False)
        Eb = np.array([m.energy(t, y[:n], y[n : 2 * n]) for t, y in zip(bare.t, bare.y.T)])
        assert np.max(np.abs(Eb - Eb[0] - bare.y[-1])) > 100 * np.max(np.abs(E - E[0] - work))


def test_rigid_wings_equal_heavier_fuselage():
    """n_w = 0 carries the wings' mass on z1; with no wing damping it is exactly a fuselage of
    mass M_s + m_wings, checked against a quarter car assembled here by hand."""
    over = {"wing": {"n_modes": 0, "damping_rate": 0.0}, "runway": {"coupling": "frozen", "n_modes": 0}}
    m = build_model(load_case("taxi-60", over))
    ac = m.case.aircraft
    wings = sum(w.root_mass * w.semi_span + sum(s.mass for s in w.stores) for _, w in m.case.wings)
    Mq = np.diag([ac.sprung_mass + wings, ac.unsprung_mass])
    Kq = np.array([[ac.strut_stiffness, -ac.strut_stiffness], [-ac.strut_stiffness, ac.strut_stiffness + ac.tyre_stiffness]])
    Cq = np.array([[ac.strut_damping, -ac.strut_damping], [-ac.strut_damping, ac.strut_damping + ac.tyre_damping]])
    mats = m.matrices(0.0)
    assert np.allclose(mats.M, Mq) and np.allclose(mats.K, Kq) and np.allclose(mats.C, Cq)
    # and very stiff flexible wings tend to the rigid ones
    stiff = build_model(
        load_case(
            "taxi-60", {"wing": {"root_stiffness": 7.174e12, "damping_rate": 0.0}, "runway": {"coupling": "frozen", "n_modes": 0}}
        )
    )
    lam_stiff = stiff.frozen_eigenvalues()
    lam_rigid = m.frozen_eigenvalues()
    slow = lam_stiff[np.abs(lam_stiff) < 1000]
    assert np.allclose(np.sort_complex(slow), np.sort_complex(lam_rigid), rtol=1e-4)


def test_touchdown_initial_state_unloads_strut_and_tyre():
    m = build_model(load_case("landing-0.9"))
    q0, qd0 = m.initial_state()
    out = output_map(m, 0.0, ["tyre.force", "strut.force", "runway.contact.disp"])
    tyre, strut, contact = out.disp @ q0
    # dynamic forces equal the static loads: the total tyre and strut loads are zero
    assert tyre == pytest.approx(m.gear_load, rel=1e-12)
    assert strut == pytest.approx(m.strut_load, rel=1e-12)
    assert contact == 0.0
    assert qd0[0] == qd0[1] == -0.9
    assert not np.any(q0[2:]) and not np.any(qd0[2:])
    # no net force on the runway at touchdown: F_t - W_g = 0
    acc = m.acceleration(0.0, q0, qd0 * 0)
    assert np.allclose(acc[m.runway_slice], 0.0, atol=1e-12)


def test_mean_input_is_measured_from_start():
    m = build_model(load_case("takeoff-2.0"))
    h, hd = m.mean_input(np.array([0.0, 10.0]))
    assert h[0] == 0.0 and hd[0] == 0.0  # at rest at t = 0
    x = m.case.contact_position(10.0)
    a0 = m.case.motion.a0
    k = 2 * np.pi / (100 * np.pi)
    expect = 0.001 * (x - a0) + 0.05 * (np.sin(k * x) - np.sin(k * a0))
    assert h[1] == pytest.approx(expect, rel=1e-12)
    assert hd[1] == pytest.approx(m.case.forward_speed(10.0) * (0.001 + 0.05 * k * np.cos(k * x)), rel=1e-12)


def test_channel_map_covers_every_coordinate(taxi60):
    from mcsim import channel_names

    names = channel_names(taxi60)
    assert names[:3] == ["z1.disp", "z1.vel", "z1.acc"]
    assert "runway.3.acc" in names and "wingR.3.vel" in names
    for phys in (
        "tyre.force",
        "strut.force",
        "wingL.tip.disp",
        "wingR.tip.disp",
        "wingL.root_moment",
        "wingR.root_moment",
        "runway.contact.disp",
    ):
        assert phys in names
    omap = output_map(taxi60, 1.0)
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.normal(size=(3, taxi60.n))
    y = omap(q, qd, qdd, 0.01, 0.3)
    i = names.index("wingL.2.vel")
    assert y[i] == qd[3]
    psi, dpsi = taxi60.contact(1.0)
    delta = q[1] - psi @ q[8:] - 0.01
    delta_dot = qd[1] - psi @ qd[8:] - dpsi @ q[8:] - 0.3
    assert y[names.index("tyre.force")] == pytest.approx(taxi60.tyre_stiffness * delta + taxi60.tyre_damping * delta_dot, rel=1e-12)


def test_the_model_is_immutable_once_built_and_its_frozen_variant_is_built_from_the_frozen_case():
    """No method changes a built model; frozen_variant equals building the frozen case itself
    (its residual table truncated at the case's sine modes, its pairs refitted), and leaves the
    moving model as it was."""
    import dataclasses

    from mcsim.model.coupled import frozen_variant

    case = load_case("taxi-60", {"duration": 1.0, "runway": {"residual_flexibility": True, "residual_pairs": 2}})
    model = build_model(case)
    R, pairs = model.residual.R.copy(), model.residual_pairs
    with pytest.raises(AttributeError, match="immutable"):
        model.n = 3
    with pytest.raises(AttributeError, match="immutable"):
        model.residual = None
    frozen = frozen_variant(model)
    runway = dataclasses.replace(case.runway, coupling="frozen", x_ref=model.x_ref)
    direct = build_model(dataclasses.replace(case, runway=runway))
    assert frozen.frozen and frozen.coordinates == direct.coordinates == model.coordinates
    np.testing.assert_array_equal(frozen.residual.R, direct.residual.R)
    np.testing.assert_array_equal(frozen.residual_pairs.poles, direct.residual_pairs.poles)
    np.testing.assert_array_equal(frozen.matrices(0.0).K, direct.matrices(0.0).K)
    np.testing.assert_array_equal(frozen.frozen_eigenvalues(), direct.frozen_eigenvalues())
    assert model.residual_pairs is pairs and np.array_equal(model.residual.R, R) and not model.frozen
    w = model.contact_weights(0.3)
    assert w.drive.shape == w.disp.shape == (model.n_runway,) and np.all(w.drive[-2:] == 1.0)
