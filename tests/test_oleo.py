"""The oleo-pneumatic strut (docs/model.md, "The oleo-pneumatic strut"): its force law and stops
against the formula written out here, the built-in design against the paper's K_s, Monte Carlo
trajectories against an independent DOP853 integration over the same runway trace, and the
engine's guarantees (every tableau and dopri54, unilateral contact, crossings, resume, Dask)."""

import dataclasses
import math

import h5py
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from mcsim import CaseError, build_model, load_case, output_map
from mcsim.engine import integrate, make_plan, prepare, run_ensemble, worker_inputs
from mcsim.ensemble.results import EnsembleResult
from mcsim.model.oleo import BOTTOMING, TOP_OUT, OleoStrut, strut_force

DESIGN = load_case("taxi-60-oleo").gear


def own_force(spec, s, v, k_stop):
    """The strut's force written out from the issue's formula, stops as docs/model.md states them."""
    A, V0, p0, n, pa = spec.piston_area, spec.gas_volume, spec.inflation_pressure, spec.polytropic_exponent, spec.atmospheric_pressure
    sg = np.clip(s, 0.0, spec.stroke)
    gas = A * (p0 * (V0 / (V0 - A * sg)) ** n - pa)
    stops = k_stop * (np.minimum(s, 0.0) + np.maximum(s - spec.stroke, 0.0))
    cq = np.where(v >= 0.0, spec.orifice_damping, spec.extension_damping)
    return gas + stops + cq * v * np.abs(v) + spec.linear_damping * v


def test_force_law_its_gradients_and_stops_equal_the_formula():
    strut = OleoStrut(dataclasses.replace(DESIGN, orifice_damping_extension=3e6), 1.4e6)
    rng = np.random.default_rng(1)
    s = np.concatenate([rng.uniform(-0.05, 0.35, 400), [0.0, DESIGN.stroke]])
    v = rng.normal(0.0, 0.5, s.size)
    F, k, c = strut.force(s, v)
    np.testing.assert_allclose(F, own_force(strut.spec, s, v, strut.k_stop), rtol=1e-13, atol=1e-6)
    h = 1e-7
    inner = (np.abs(s) > 2 * h) & (np.abs(s - DESIGN.stroke) > 2 * h) & (np.abs(v) > 2 * h)
    dFds = (own_force(strut.spec, s + h, v, strut.k_stop) - own_force(strut.spec, s - h, v, strut.k_stop)) / (2 * h)
    dFdv = (own_force(strut.spec, s, v + h, strut.k_stop) - own_force(strut.spec, s, v - h, strut.k_stop)) / (2 * h)
    np.testing.assert_allclose(k[inner], dFds[inner], rtol=1e-6)
    np.testing.assert_allclose(c[inner], dFdv[inner], rtol=1e-6)
    codes = [strut_force(x, 0.0, *strut.parameters)[3] for x in (-1e-3, 0.0, 0.1, DESIGN.stroke, DESIGN.stroke + 1e-3)]
    assert codes == [TOP_OUT, 0, 0, 0, BOTTOMING]
    # the stops' default stiffness continues the gas spring's at the stroke
    below = strut_force(DESIGN.stroke * (1 - 1e-12), 0.0, *strut.parameters)[1]
    assert strut.k_stop == pytest.approx(below, rel=1e-9)
    # the closure under a load carries it
    assert strut.force(strut.closure_under(1.0e6))[0] == pytest.approx(1.0e6, rel=1e-12)


def test_the_kernels_gas_table_equals_the_law_to_rounding_level():
    """The kernels read the gas force from a cubic Hermite table (mcsim.model.oleo.GAS_TABLE_NODES);
    against the formula over the whole stroke, both stops and either damper sign: below 1e-10
    of the force (4.9e-11 measured, near the stroke where the gas spring is steepest)."""
    from mcsim.model.oleo import gas_force_from_table

    strut = OleoStrut(dataclasses.replace(DESIGN, orifice_damping_extension=3e6), 1.4e6)
    gas, slope = strut.gas_table()
    law = np.array(strut.parameters)
    rng = np.random.default_rng(4)
    s = np.concatenate([rng.uniform(-0.01, DESIGN.stroke + 0.01, 20000), np.linspace(0.0, DESIGN.stroke, 101)])
    v = rng.normal(0.0, 0.5, s.size)
    F_law = own_force(strut.spec, s, v, strut.k_stop)
    got = np.array([gas_force_from_table(a, b, law, gas, slope) for a, b in zip(s, v)])
    assert np.max(np.abs(got[:, 0] - F_law) / np.abs(F_law)) < 1e-10
    codes = got[:, 1].astype(int)
    assert np.array_equal(codes, np.where(s < 0, TOP_OUT, np.where(s > DESIGN.stroke, BOTTOMING, 0)))


def test_builtin_design_has_the_papers_stiffness_at_the_static_closure():
    model = build_model(load_case("landing-1.2-oleo"))  # touchdown: the closure under the weight
    paper = load_case("landing-1.2").aircraft
    assert model.oleo.s_g == pytest.approx(0.25, rel=1e-6)
    k_g = model.oleo.force(model.oleo.s_g)[1]
    assert k_g == pytest.approx(paper.strut_stiffness, rel=1e-6)
    assert model.oleo.force(model.oleo.s_g)[0] == pytest.approx(model.strut_load, rel=1e-12)
    # taxi: lift at 60 km/h unloads the strut a little; the twin takes the stiffness there
    taxi = build_model(load_case("taxi-60-oleo"))
    assert 0.24 < taxi.strut_closure < taxi.oleo.s_g
    assert taxi.strut_stiffness == pytest.approx(taxi.oleo.force(taxi.strut_closure)[1], rel=1e-12)
    # the damping's source: its statistical linearisation at taxi-60's strut-velocity standard
    # deviation (0.0586 m/s by pem, docs/model.md) is the paper's C_s
    sigma_v = 0.0586
    c_eq = DESIGN.linear_damping + 2 * DESIGN.orifice_damping * sigma_v * math.sqrt(2 / math.pi)
    assert c_eq == pytest.approx(paper.strut_damping, rel=2e-3)


def test_static_state_is_the_oleo_equilibrium():
    """At rest under the loads of t = 0 the strut's force balances as the linear gear's does (the
    only acceleration left is the tyre damper's response to the mean profile's slope at speed,
    the same for both: docs/model.md, initial states)."""
    for name in ("taxi-60-oleo", "takeoff-2.0-oleo"):
        model = build_model(load_case(name))
        q0, qd0 = model.initial_state()
        acc = model.acceleration(0.0, q0, qd0, *model.mean_input(0.0))
        linear = build_model(load_case(name[: -len("-oleo")]))
        acc_lin = linear.acceleration(0.0, *linear.initial_state(), *linear.mean_input(0.0))
        assert np.max(np.abs(acc - acc_lin)) < 1e-9 * model.case.aircraft.gravity
        s = model.oleo.s_g + q0[model.Z2] - q0[model.Z1]
        assert s == pytest.approx(model.strut_closure, rel=1e-9)


@pytest.mark.parametrize(
    "over, match",
    [
        ({"stroke": 0.4}, r"gear.stroke = 0.4 m reaches the gas volume's end"),
        ({"inflation_pressure": 1.4e7}, r"preload at full extension.*holds the static load"),
        ({"inflation_pressure": 1.5e5}, r"carries at most .* within its stroke"),
        ({"gas_volume": 0.03}, r"gear.stroke = 0.3 m reaches the gas volume.s end"),
        ({"polytropic_exponent": 2.0}, r"'gear.polytropic_exponent' = 2.0: accepted a finite number in \[1, 1.67\]"),
        ({"orifice_damping": -1.0}, r"gear.orifice_damping"),
        ({"model": "spring"}, r"gear.model"),
        ({"piston_area": "big"}, r"gear.piston_area"),
    ],
)
def test_bad_designs_are_refused_in_one_sentence(over, match):
    with pytest.raises(CaseError, match=match) as ex:
        build_model(load_case("taxi-60-oleo", {"gear": over}))
    assert "\n" not in str(ex.value)


def test_lift_that_tops_out_the_strut_at_rest_is_refused():
    with pytest.raises(CaseError, match="lift at the initial speed unloads the strut"):
        build_model(load_case("taxi-60-oleo", {"motion": {"speed_kmh": 1400.0}, "duration": 1.0}))


def test_the_linear_gear_section_is_omitted_and_oleo_round_trips(tmp_path):
    from mcsim import case_to_toml

    assert "[gear]" not in case_to_toml(load_case("taxi-60"))
    text = case_to_toml(load_case("taxi-60-oleo"))
    assert "[gear]" in text
    path = tmp_path / "c.toml"
    path.write_text(text)
    assert load_case(path).gear == load_case("taxi-60-oleo").gear


def test_the_model_refuses_what_the_strut_cannot_give():
    from mcsim import MCSimError

    model = build_model(load_case("taxi-60-oleo"))
    with pytest.raises(MCSimError, match="energy: defined for the linear gear"):
        model.energy(0.0, np.zeros(model.n), np.zeros(model.n))
    with pytest.raises(MCSimError, match="maps"):
        make_plan(load_case("taxi-60-oleo"), n=4, seed=1, propagation="maps")


# ---------------------------------------------------------------------------- an independent integration


def _independent(case, trace, t_eval):
    """DOP853 on the paper's linear gear at the twin's constants plus the strut's force beyond the
    twin, written out here (:func:`own_force`), over ``trace`` (the runway the kernel read)."""
    oleo_model = build_model(case)
    K, C, s_g, W_s = oleo_model.strut_stiffness, oleo_model.strut_damping, oleo_model.oleo.s_g, oleo_model.strut_load
    k_stop = oleo_model.oleo.k_stop
    twin = dataclasses.replace(
        case,
        gear=dataclasses.replace(case.gear, model="linear"),
        aircraft=dataclasses.replace(case.aircraft, strut_stiffness=K, strut_damping=C),
    )
    m = build_model(twin)
    n, nv, Z1, Z2 = m.n, m.n_vehicle, m.Z1, m.Z2
    Minv = np.linalg.inv(m.vehicle_mass)
    u = np.zeros(nv)
    u[Z1], u[Z2] = 1.0, -1.0
    push = Minv @ u
    q0, qd0 = oleo_model.initial_state()

    def rhs(t, y):
        q, qd = y[:n], y[n:]
        x = case.contact_position(t)
        hm, hmd = m.mean_input(t)
        h = hm + trace(x)
        hd = hmd + case.forward_speed(t) * trace.derivative()(x)
        acc = m.acceleration(t, q, qd, h, hd)
        s, v = s_g + q[Z2] - q[Z1], qd[Z2] - qd[Z1]
        extra = own_force(case.gear, s, v, k_stop) - W_s - (K * (s - s_g) + C * v)
        acc[:nv] += push * extra
        return np.concatenate([qd, acc])

    def road(t):
        hm, hmd = m.mean_input(t)
        x = case.contact_position(t)
        return hm + trace(x), hmd + case.forward_speed(t) * trace.derivative()(x)

    sol = solve_ivp(rhs, (0.0, t_eval[-1]), np.concatenate([q0, qd0]), method="DOP853", t_eval=t_eval, rtol=1e-10, atol=1e-13)
    acc = np.stack([rhs(t, y)[n:] for t, y in zip(sol.t, sol.y.T)], axis=1)
    return m, sol.y[:n], sol.y[n:], acc, road


def _kernel_error(case, chans, seed=7, references=None):
    """Largest difference per channel, relative to its peak, of the kernel's RK6 from DOP853 at
    1e-10 over the exported trace (its Hermite interpolant, as the kernel reads it).

    ``references``: a dict kept across calls on cases that differ only in ``dt``, whose traces
    and output times are then the same (asserted), so DOP853 runs once per realisation."""
    plan = make_plan(case, n=2, seed=seed, method="rk6", channels=chans)
    inp = worker_inputs(plan)
    Y = integrate(plan, np.arange(2), inp)[0]
    prep = prepare(plan)
    h, hs = inp.sampler.sample(np.arange(2), seed)
    references = {} if references is None else references
    worst = np.zeros(len(chans))
    for j in range(2):
        if j not in references:
            m, q, qd, qdd, road = _independent(case, CubicHermiteSpline(inp.sampler.x, h[j], hs[j]), prep.t)
            ref = np.stack([output_map(m, t, chans)(q[:, i], qd[:, i], qdd[:, i], *road(t)) for i, t in enumerate(prep.t)], axis=1)
            # strut.force (up on the fuselage, from static: -(F - W_s)) is the twin's linear force
            # less the strut's force beyond it
            oleo = prep.model.oleo
            s, v = oleo.s_g + q[m.Z2] - q[m.Z1], qd[m.Z2] - qd[m.Z1]
            K, C = prep.model.strut_stiffness, prep.model.strut_damping
            ref[chans.index("strut.force")] -= (
                own_force(case.gear, s, v, oleo.k_stop) - prep.model.strut_load - (K * (s - oleo.s_g) + C * v)
            )
            references[j] = (h[j], hs[j], prep.t, dataclasses.replace(case, dt=0.0), ref, v)
        h_ref, hs_ref, t_ref, case_ref, ref, v = references[j]
        assert np.array_equal(h_ref, h[j]) and np.array_equal(hs_ref, hs[j]) and np.array_equal(t_ref, prep.t)
        assert dataclasses.replace(case, dt=0.0) == case_ref  # the reference's case, but for the step
        got = Y[:, :, j].T
        worst = np.maximum(worst, np.max(np.abs(got - ref), axis=1) / np.abs(ref).max(axis=1))
        assert np.max(np.abs(v)) > 0.05  # the orifice worked: s'|s'| is not small
    return worst


@pytest.mark.parametrize(
    "name, duration",
    [("taxi-60-oleo", 1.0), pytest.param("landing-1.2-oleo", 0.3, marks=pytest.mark.slow)],  # the landing: 70 s of DOP853
)
def test_trajectories_equal_an_independent_integration_over_the_same_trace(name, duration):
    """Equal to the integrator's error: small, and falling as the step is halved (the orifice's
    ``s'|s'|`` has a jump in its second derivative at ``s' = 0``, so RK6 shows about third order
    here; on the linear gear the same comparison reaches the reference's own 3e-9)."""
    chans = ["z1.disp", "z2.disp", "z1.vel", "z2.acc", "strut.force", "tyre.force"]
    rough = {"duration": duration, "profile": {"psd": {"A_r": 4e-5}}}  # rough: the orifice works
    references: dict = {}  # DOP853 once: the step is not the reference's
    coarse = _kernel_error(load_case(name, rough), chans, references=references)
    fine = _kernel_error(load_case(name, {**rough, "dt": load_case(name).dt / 2}), chans, references=references)
    assert np.all(coarse < 1e-4) and np.all(fine < 2e-6), (coarse, fine)
    assert np.all((fine < coarse / 4) | (fine < 1e-8)), (coarse, fine)


# ---------------------------------------------------------------------------- the engine's guarantees

# a rough runway and a stroke 1 cm beyond the static closure: the strut bottoms in most
# realisations, the tyre lifts off in some
ROUGH_TAXI = {"duration": 0.5, "gear": {"stroke": 0.26}, "profile": {"psd": {"A_r": 3e-4}}}
# at touchdown the strut hangs on its top-out stop
ROUGH_LANDING = {"duration": 0.5, "gear": {"stroke": 0.255}, "profile": {"psd": {"A_r": 2e-3}}}


def _rough_plan(**kw):
    return make_plan(
        load_case("taxi-60-oleo", ROUGH_TAXI),
        n=kw.pop("n", 96),
        seed=kw.pop("seed", 5),
        channels=["z1.disp", "z1.vel", "strut.force", "tyre.force"],
        contact="unilateral",
        cov_pairs=("z1.disp:strut.force",),
        crossings=[("z1.disp", 0.02)],
        rate_dt=0.05,
        trajectories=2,
        **kw,
    )


def _same(a, b):
    for name in (
        "mean",
        "var",
        "mean_lo",
        "var_hi",
        "status",
        "liftoff_fraction",
        "stop_fraction",
        "stopped_fraction",
        "trajectories",
    ):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert np.array_equal(a.cov["z1.disp|strut.force"], b.cov["z1.disp|strut.force"])
    assert np.array_equal(a.crossings.mean, b.crossings.mean) and np.array_equal(a.crossings.var, b.crossings.var)
    assert a.crossings.mean[:, :, -1].max() > 0 and a.n_realizations == b.n_realizations


@pytest.fixture(scope="module")
def rough_run():
    return run_ensemble(_rough_plan(block=32), workers=2, progress=False)


def test_stops_are_counted_per_time_and_per_realisation(rough_run, tmp_path):
    r = rough_run
    assert r.n_realizations == 96 and r.stop_fraction.shape == (2, r.t.size)
    assert 0.0 < r.stopped_fraction[1] <= 1.0 and r.stop_fraction[1, 0] == 0.0 and r.stopped_fraction[0] == 0.0
    # at any one time fewer are at the stop than have ever reached it
    assert 0.0 < r.stop_fraction[1].max() < r.stopped_fraction[1]
    assert 0.0 < r.lifted_fraction < 1.0  # and the tyre leaves the runway in some
    landing = run_ensemble(make_plan(load_case("landing-1.2-oleo", ROUGH_LANDING), n=16, seed=5), workers=2, progress=False)
    assert landing.stop_fraction[0, 0] == 1.0 and landing.stopped_fraction[0] == 1.0 and landing.stop_fraction[0, -1] < 1.0
    # the strut force is that of the law: beyond the stroke it exceeds the gas spring's reach
    path = tmp_path / "r.h5"
    r.to_hdf5(str(path))
    with h5py.File(path, "r") as f:
        assert f["bottoming_fraction"].attrs["units"] == "1" and f.attrs["bottoming_reached_fraction"] == r.stopped_fraction[1]
    back = EnsembleResult.from_hdf5(str(path))
    assert np.array_equal(back.stop_fraction, r.stop_fraction) and np.array_equal(back.stopped_fraction, r.stopped_fraction)
    # the paper's gear has no stops to count: no datasets
    lin = run_ensemble(make_plan(load_case("taxi-60", {"duration": 0.2}), n=16, seed=1), workers=1, progress=False)
    lin.to_hdf5(str(tmp_path / "l.h5"))
    with h5py.File(tmp_path / "l.h5", "r") as f:
        assert "topout_fraction" not in f and "topout_reached_fraction" not in f.attrs


@pytest.mark.parametrize("block, workers", [(16, 1), (48, 2)])
def test_bitwise_across_blocks_and_threads(rough_run, block, workers):
    _same(rough_run, run_ensemble(_rough_plan(block=block), workers=workers, progress=False))


def test_resume_gives_the_same_bits(rough_run, tmp_path):
    ckpt = str(tmp_path / "run.ckpt")
    plan = _rough_plan(block=16)
    assert run_ensemble(plan, workers=2, checkpoint=ckpt, stop_after_blocks=2, progress=False) is None
    _same(rough_run, run_ensemble(plan, workers=1, checkpoint=ckpt, resume=True, progress=False))


def test_dask_workers_give_the_same_bits(rough_run):
    pytest.importorskip("distributed")
    _same(rough_run, run_ensemble(_rough_plan(block=32), dask="local:2", progress=False))


@pytest.mark.parametrize("method", ["heun2", "rk3", "rk4", "rk6", "dopri54"])
def test_every_tableau_runs_the_strut_and_agrees(method):
    """Each tableau (at a step inside its stability region) on the rough landing, against RK6 at a
    quarter of the step: the same realisations, to each method's error."""
    case = load_case("landing-1.2-oleo", {**ROUGH_LANDING, "duration": 0.2, "dt": 2.5e-5})
    chans = ["z1.disp", "strut.force"]
    got = run_ensemble(make_plan(case, n=8, seed=2, method=method, channels=chans, trajectories=8), workers=1, progress=False)
    fine = dataclasses.replace(case, dt=case.dt / 4)
    ref = run_ensemble(make_plan(fine, n=8, seed=2, method="rk6", channels=chans, trajectories=8), workers=1, progress=False)
    assert got.n_realizations == 8 and got.stopped_fraction[0] == 1.0  # from the top-out stop
    tol = {"heun2": 2e-3, "rk3": 1e-4}.get(method, 2e-5)
    err = np.abs(got.trajectories - ref.trajectories).max(axis=(0, 2)) / np.abs(ref.trajectories).max(axis=(0, 2))
    assert np.all(err < tol), err
