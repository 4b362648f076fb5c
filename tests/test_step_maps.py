"""The composed Runge-Kutta step maps and the batched pseudo-excitation method (issue 5's speed)."""

import math

import numpy as np
import pytest

from mcsim import MCSimError, load_case
from mcsim.analytic import analytic_statistics
from mcsim.analytic.pem import pem_statistics
from mcsim.case.psd import psd_model
from mcsim.kernels.step_maps import pseudo_inputs, segment_maps, segment_points
from mcsim.kernels.tableaus import FIXED_METHODS, RK4, RK6

NO_EXTRA = np.zeros((1, 1, 1, 1))  # no residual pairs


def test_segment_points_share_equal_stage_times():
    offs, point = segment_points(RK6.c, 16)
    assert offs.size == 65 and offs[0] == 0.0 and offs[-1] == 16.0  # 4 new times per step
    assert np.allclose(offs[point], np.arange(16)[:, None] + RK6.c[None, :], atol=1e-12)
    offs4, point4 = segment_points(RK4.c, 2)
    assert np.allclose(offs4, [0.0, 0.5, 1.0, 1.5, 2.0]) and point4.tolist() == [[0, 1, 1, 2], [2, 3, 3, 4]]


@pytest.mark.parametrize("strut", [False, True])
@pytest.mark.parametrize("tab", [RK4, RK6])
def test_segment_maps_reproduce_a_direct_runge_kutta_integration(tab, strut):
    """A small system with a moving rank-one contact, integrated stage by stage in NumPy; with
    ``strut``, also a time-varying rank-one stiffness and damping along ``u_s`` (statistical
    linearisation's coefficients)."""
    rng = np.random.default_rng(3)
    n, stride, n_seg, dt = 3, 5, 4, 0.01
    Minv = np.diag([1.0, 0.5, 2.0])
    K0 = np.array([[40.0, -10, 0], [-10, 30, -5], [0, -5, 20]])
    C0 = 0.1 * K0 / 10
    kt, ct = 25.0, 0.7
    MK0, MC0 = Minv @ K0, Minv @ C0

    def bvec(t):  # a contact vector that changes with time, and its rate
        return np.array([1.0, -np.sin(2 + 3 * t), 0.5 * np.cos(t)]), np.array([0.0, -3 * np.cos(2 + 3 * t), -0.5 * np.sin(t)])

    def u(t):
        return np.sin(17 * t) + 0.3 * np.cos(5 * t)

    us = np.array([-1.0, 1.0, 0.0])

    def dk_dc(t):
        return (8.0 * np.cos(4 * t), 0.3 + 0.2 * np.sin(9 * t)) if strut else (0.0, 0.0)

    def f(t, y):
        b, db = bvec(t)
        MK = MK0 + np.outer(Minv @ b, kt * b + ct * db) + dk_dc(t)[0] * np.outer(Minv @ us, us)
        MC = MC0 + ct * np.outer(Minv @ b, b) + dk_dc(t)[1] * np.outer(Minv @ us, us)
        return np.concatenate([y[n:], -MK @ y[:n] - MC @ y[n:] + Minv @ b * u(t)])

    offs, point = segment_points(tab.c, stride)
    st = (np.arange(n_seg)[:, None, None] * stride + np.arange(stride)[None, :, None] + tab.c[None, None, :]) * dt
    bs = np.array([[[bvec(t)[0] for t in row] for row in seg] for seg in st])
    dbs = np.array([[[bvec(t)[1] for t in row] for row in seg] for seg in st])
    mb = bs @ Minv.T
    R, G = segment_maps(
        tab.A,
        tab.b,
        dt,
        point,
        offs.size,
        MK0,
        MC0,
        np.full(st.shape, kt),
        np.full(st.shape, ct),
        mb,
        bs,
        dbs,
        np.zeros((1, 1, 1, 1)),
        False,
        Minv @ us,
        us,
        np.vectorize(lambda t: dk_dc(t)[0])(st) if strut else np.zeros((1, 1, 1)),
        np.vectorize(lambda t: dk_dc(t)[1])(st) if strut else np.zeros((1, 1, 1)),
        strut,
    )
    y0 = rng.standard_normal(2 * n)
    y, ym = y0.copy(), y0.copy()
    for k in range(n_seg):
        for m in range(stride):  # the tableau, stage by stage
            t = (k * stride + m) * dt
            ks = []
            for i in range(tab.stages):
                ks.append(f(t + tab.c[i] * dt, y + dt * sum(tab.A[i, j] * ks[j] for j in range(i))))
            y = y + dt * sum(tab.b[i] * ks[i] for i in range(tab.stages))
        ym = R[k] @ ym + G[k] @ u((k * stride + offs) * dt)
        assert np.allclose(ym, y, rtol=1e-12, atol=1e-13 * np.abs(y).max())


@pytest.mark.parametrize("method", sorted(FIXED_METHODS))
def test_segment_maps_are_the_plain_entry_by_entry_kernel_bit_for_bit(method):
    """The production kernel (padded rows, the first stage's shortcut, its loop layout) gives
    the numbers of the plain kernel in tests/reference_kernels.py, signs of zeros included, with
    zeros and negative zeros in the matrices, residual pairs and a strut; a NaN in a matrix takes
    the general path (the shortcut would miss it), and the plain kernel propagates it too."""
    from reference_kernels import segment_maps_plain

    tab = FIXED_METHODS[method]
    rng = np.random.default_rng(11)
    n, stride, n_seg, dt = 5, 3, 2, 0.004
    MK0 = rng.standard_normal((n, n)) * 50
    MC0 = rng.standard_normal((n, n))
    # zeros and negative zeros in the row of a coordinate the tyre does not load (mb = 0): the
    # stage matrices keep them there, for the first stage's shortcut to read
    MK0[4, 1], MC0[4, 3], MK0[4, 3], MC0[4, 0] = 0.0, 0.0, -0.0, -0.0
    offs, point = segment_points(tab.c, stride)
    shape = (n_seg, stride, tab.stages)
    mb, b, db, xv = (rng.standard_normal(shape + (n,)) for _ in range(4))
    mb[..., 4] = 0.0
    args = [tab.A, tab.b, dt, point, offs.size, MK0, MC0, 1e3 * (1 + rng.random(shape)), rng.random(shape), mb, b, db, xv, True]
    args += [rng.standard_normal(n), rng.standard_normal(n), 10 * rng.standard_normal(shape), rng.standard_normal(shape), True]
    for variant in ("all", "plain", "nan"):
        a = list(args)
        if variant == "plain":
            a[13], a[18] = False, False  # no residual pairs, no strut
        if variant == "nan":
            a[5] = MK0.copy()
            a[5][2, 2] = np.nan
        R, G = segment_maps(*a)
        R0, G0 = segment_maps_plain(*a)
        for x, y in ((R, R0), (G, G0)):
            assert np.array_equal(x, y, equal_nan=True) and np.array_equal(np.signbit(x), np.signbit(y))
        assert (variant == "nan") == bool(np.isnan(R).any())
        if variant == "all":
            zeros = G0 == 0.0
            assert zeros.any() and not zeros.all()  # the signs compared are there to compare


def test_the_first_stage_shortcut_is_apply_A_of_the_identity():
    """``A I`` written directly is what the general product gives, signs of zeros included (its
    -0 for a zero entry would be absorbed later, so the plain-kernel test cannot see it); a
    non-finite entry is refused, since the general product turns its zero terms into NaN."""
    from mcsim.kernels.step_maps import _apply_A, _apply_A_to_identity

    rng = np.random.default_rng(2)
    n = 6
    MK, MC = rng.standard_normal((n, n)), rng.standard_normal((n, n))
    MK[1, 2], MK[3, 0], MC[2, 5], MC[0, 0] = 0.0, -0.0, 0.0, -0.0
    want, got = np.empty((2 * n, 2 * n)), np.full((2 * n, 2 * n), 7.0)
    _apply_A(MK, MC, np.eye(2 * n), want)
    assert _apply_A_to_identity(MK, MC, got)
    assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
    MK[4, 4] = np.inf
    untouched = np.full((2 * n, 2 * n), 7.0)
    assert not _apply_A_to_identity(MK, MC, untouched) and np.all(untouched == 7.0)


def test_pseudo_inputs_against_direct_exponentials():
    x = np.array([100.0, 100.37, 777.7, 1188.0])
    groups = np.array([[0.0021, 0.0047, 3000], [0.5, 0.013, 7], [3.0, 0.002, 130]])  # uniform runs
    W = np.concatenate([W0 + dW * np.arange(int(n)) for W0, dW, n in groups])
    J = W.size
    root = np.random.default_rng(0).random(J)
    out = np.empty((2 * x.size, J), dtype=complex)
    pseudo_inputs(x, groups, root, out)
    ref = root * np.exp(1j * np.outer(x, W))
    # the phase W x itself carries ~ |W x| ulp in any evaluation
    assert np.abs(out[0::2] - ref).max() < 64 * np.finfo(float).eps * (W.max() * x.max())
    assert np.allclose(out[1::2], 1j * W * ref, rtol=0, atol=1e-10 * W.max())


CASE = {
    "duration": 3.0,
    "motion": {"speed_kmh": 50.0},
    "profile": {"modulation": {"shape": "patch", "start": 110.0, "end": 125.0, "factor": 2.0, "taper": 5.0}},
}


@pytest.mark.parametrize("psd, tol", [({}, 1e-5), ({"psd": {"kind": "iso8608", "road_class": "B"}}, 1e-4)])
def test_batched_maps_equal_per_node_runs(psd, tol):
    """Moving coupling, accelerating, a rough patch: the two integrations of the same tableau and
    nodes agree to the per-node runs' trace interpolation (cubic Hermite on a grid of
    pi / (8 W_max); the ISO road carries more of its variance near W_max)."""
    case = load_case("takeoff-2.0", {**CASE, "profile": {**CASE["profile"], **psd}})
    kw = dict(cov_pairs=[("z1.disp", "tyre.force")], cov2_pairs=[("wingL.1.disp", "z2.acc")], cov2_dt=0.5)
    maps = pem_statistics(case, propagation="maps", **kw)
    runs = pem_statistics(case, propagation="runs", **kw)
    assert maps.attrs["propagation"] == "maps" and runs.attrs["propagation"] == "runs"
    assert maps.attrs["wavenumber_nodes"] == runs.attrs["wavenumber_nodes"]
    rel = np.abs(maps.var - runs.var).max(axis=1) / np.abs(runs.var).max(axis=1)
    assert rel.max() < tol, dict(zip(maps.channels, rel))
    for k in runs.cov:
        assert np.abs(maps.cov[k] - runs.cov[k]).max() < tol * np.abs(runs.cov[k]).max()
    for k in runs.cov2:
        assert np.abs(maps.cov2[k] - runs.cov2[k]).max() < tol * np.abs(runs.cov2[k]).max()
    assert np.array_equal(maps.mean, runs.mean)


def test_first_node_level_is_the_travelled_stretch_and_one_halving_confirms_it():
    case = load_case("taxi-60", {"duration": 6.0})
    chans = ["z1.disp", "tyre.force", "wingL.3.acc"]
    res = pem_statistics(case, channels=chans)
    psd = psd_model(case.profile.psd)
    W_max = psd.band(1.0 - 1e-10)
    D = case.contact_position(case.duration) - case.contact_position(0.0)
    level = max(64, math.ceil(W_max * (D + psd.correlation_reach(1e-16)) / (2 * math.pi)))
    assert res.attrs["wavenumber_nodes"] == 2 * level + 1
    assert len(res.attrs["quadrature_changes"]) == 1 and res.attrs["quadrature_changes"][0] < 1e-8
    # from twice that spacing the trapezoid aliases (Poisson summation): the driver must refine
    coarse = pem_statistics(case, channels=chans, first_level=-(-level // 2))
    first, *_, last = coarse.attrs["quadrature_changes"]
    assert first > 1e-3 and last < 1e-8
    assert np.allclose(coarse.var, res.var, rtol=1e-6, atol=0)


def test_node_budget_and_tolerance_are_enforced():
    case = load_case("taxi-60", {"duration": 1.0})
    with pytest.raises(MCSimError, match="max_nodes"):
        pem_statistics(case, channels=["z1.disp"], max_nodes=100)
    with pytest.raises(MCSimError, match="did not reach rtol"):
        pem_statistics(case, channels=["z1.disp"], rtol=1e-300, max_nodes=600)
    with pytest.raises(MCSimError, match="propagation"):
        pem_statistics(case, channels=["z1.disp"], propagation="fast")
    with pytest.raises(MCSimError, match="integrator"):
        pem_statistics(case, channels=["z1.disp"], integrator="euler")


def test_large_runway_mode_counts_take_the_per_node_runs():
    """Above MAPS_MAX_STATE states "auto" takes the per-node runs, and they give the statistics
    of the step maps (forced here) to the runs' Hermite interpolation of the inputs."""
    case = load_case("taxi-60", {"duration": 0.5, "runway": {"n_modes": 90}})
    chans = ["z1.disp", "tyre.force", "runway.contact.disp"]
    res = analytic_statistics(case, "pem", channels=chans)
    assert res.attrs["propagation"] == "runs"
    maps = pem_statistics(case, channels=chans, propagation="maps")
    assert maps.attrs["propagation"] == "maps"
    peak = maps.var.max(axis=1, keepdims=True)
    assert np.max(np.abs(res.var - maps.var) / peak) < 1e-5
    assert np.array_equal(res.mean, maps.mean)


def test_non_finite_statistics_are_refused(monkeypatch):
    import mcsim.analytic.pem as pem

    real = pem.deterministic_response  # the mean's kernel run (pem computes it beside the nodes)
    monkeypatch.setattr(pem, "deterministic_response", lambda plan: real(plan) * np.nan)
    with pytest.raises(MCSimError, match="not finite"):
        pem.pem_statistics(load_case("taxi-60", {"duration": 0.3}), channels=["z1.disp"])


@pytest.mark.parametrize("method", sorted(FIXED_METHODS))
def test_runway_maps_equal_the_numpy_reference_step_map(method):
    """The kernel's per-mode runway recursion is the plain NumPy composition of the tableau's
    stages for z' = [[0, 1], [-k, -c]] z + [0, 1] u."""
    from mcsim.kernels.step_maps import runway_recursion, step_map_reference

    tab = FIXED_METHODS[method]
    rk, rc, dt = np.array([4e4, 9.0, 2.5e6]), np.array([3.0, 0.1, 40.0]), 6.25e-4
    _, _, P, Q = runway_recursion(tab, dt, rk, rc)
    for j in range(rk.size):
        A = np.array([[0.0, 1.0], [-rk[j], -rc[j]]])
        R, g = step_map_reference(tab, lambda t, A=A: A, lambda t: np.array([0.0, 1.0]), 0.0, dt)
        assert np.max(np.abs(R - P[j])) <= 1e-15 * np.max(np.abs(R))
        assert np.max(np.abs(g.T - Q[:, j])) <= 1e-15 * max(np.max(np.abs(g)), dt)
    # not vacuous: a different step gives a different map
    R2, _ = step_map_reference(tab, lambda t: np.array([[0.0, 1.0], [-rk[0], -rc[0]]]), lambda t: np.array([0.0, 1.0]), 0.0, 2 * dt)
    assert np.max(np.abs(R2 - P[0])) > 1e-3


def test_interval_maps_kept_for_equal_inputs_only(monkeypatch):
    """The last maps are reused only for equal inputs, handed out as copies: for the same model
    object, tableau and grid (plans of one case), without a digest; inside keeping_maps() also
    for an equal system of another model (a case and its load-free random part: validate's
    Monte Carlo and its bias pem), by a digest of every input. Any changed input recomputes."""
    import dataclasses

    from mcsim.analytic.pem import random_part
    from mcsim.engine import make_plan, worker_inputs
    from mcsim.kernels import step_maps
    from mcsim.model.coupled import build_model

    case = load_case("taxi-60", {"duration": 1.0})
    model = build_model(case)
    grid = worker_inputs(make_plan(case, n=16, seed=0)).grid
    calls, digests = [], []
    real, real_key = step_maps.segment_maps_into, step_maps._maps_key
    monkeypatch.setattr(step_maps, "segment_maps_into", lambda *a: calls.append(1) or real(*a))
    monkeypatch.setattr(step_maps, "_maps_key", lambda *a: digests.append(1) or real_key(*a))
    step_maps.forget_kept_maps()
    R, G, _ = step_maps.interval_maps(model, RK4, grid)
    assert calls and not digests  # outside keeping_maps(): no digest
    calls.clear()
    first = R.copy()
    R[0, 0, 0] += 1.0  # what a caller does to its copy stays there
    R1, G1, _ = step_maps.interval_maps(model, RK4, grid, workers=2)  # the same model: found
    assert not calls and not digests and np.array_equal(R1, first) and np.array_equal(G1, G)
    other = build_model(random_part(case, model.x_ref))
    step_maps.interval_maps(other, RK4, grid)  # an equal system, but no digest to find it by
    assert calls and not digests
    calls.clear()
    with step_maps.keeping_maps():
        R, G, _ = step_maps.interval_maps(model, RK4, grid)
        assert calls and digests
    calls.clear()
    R2, G2, _ = step_maps.interval_maps(other, RK4, grid)  # after the block too, by the digest
    assert not calls and np.array_equal(R2, first) and np.array_equal(G2, G)
    tyre = 1.01 * case.aircraft.tyre_stiffness
    stiffer = dataclasses.replace(case, aircraft=dataclasses.replace(case.aircraft, tyre_stiffness=tyre))
    with step_maps.keeping_maps():
        R3, _, _ = step_maps.interval_maps(build_model(stiffer), RK4, grid)
    assert calls and not np.array_equal(R3, R2)
    calls.clear()
    step_maps.interval_maps(model, RK6, grid)
    assert calls  # another tableau
    # and the kept maps are the computed ones
    fresh = step_maps.interval_maps(model, RK4, grid)
    step_maps.forget_kept_maps()
    assert all(np.array_equal(a, b) for a, b in zip(fresh, step_maps.interval_maps(model, RK4, grid)))
    # a statistical linearisation's maps never repeat: neither kept nor looked up
    calls.clear()
    shape = (grid.n_steps // grid.stride, grid.stride, RK4.stages)
    lin = (np.ones(shape), np.zeros(shape), np.zeros(shape), np.zeros(model.n))
    kept = list(step_maps._maps_kept)
    step_maps.interval_maps(model, RK4, grid, linearised=lin)
    assert calls and len(step_maps._maps_kept) == len(kept) and all(a is b for a, b in zip(step_maps._maps_kept, kept))
    # maps beyond the size limit are not kept
    monkeypatch.setattr(step_maps, "_KEEP_BYTES", fresh[0].nbytes)
    step_maps.forget_kept_maps()
    step_maps.interval_maps(model, RK4, grid)
    assert not step_maps._maps_kept
