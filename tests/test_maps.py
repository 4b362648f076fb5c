"""The composed-map propagation (issue 12): the tableau's solution to rounding against the stage
kernel on every kind of case and tableau, the engine's guarantees, the choice of path, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from mcsim import load_case
from mcsim.engine import MemoryCheckpoint, make_plan, run_ensemble
from mcsim.engine.composed_maps import MAPS_MAX_STATE, choose_propagation
from mcsim.support.errors import MCSimError


def _pair(case, **kw):
    common = dict(n=32, seed=7, trajectories=32, **kw)
    stages = run_ensemble(make_plan(case, propagation="stages", **common), workers=2, progress=False)
    maps = run_ensemble(make_plan(case, propagation="maps", **common), workers=2, progress=False)
    assert stages.attrs["propagation"] == "stages" and maps.attrs["propagation"] == "maps"
    return stages, maps


@pytest.mark.parametrize(
    "name, overrides, method",
    [
        ("taxi-60", {"duration": 2.0}, "rk4"),  # moving coupling, moving load, lift, mean profile
        ("takeoff-2.0", {"duration": 3.0}, "rk4"),  # accelerating
        ("landing-1.2", {"duration": 2.0}, "rk4"),  # sink velocity, braking
        ("taxi-40", {"duration": 1.0}, "rk6"),  # seven stages, four distinct times per step
        ("taxi-40", {"duration": 0.5, "dt": 1.25e-4}, "heun2"),
        ("takeoff-iso", {"duration": 2.0}, "rk3"),
        ("landing-1.2", {"duration": 2.0, "runway": {"n_modes": 30, "residual_flexibility": True}}, "rk4"),
        ("takeoff-2.0", {"duration": 2.0, "runway": {"n_modes": 0, "residual_flexibility": True}}, "rk4"),
        ("landing-1.2", {"duration": 2.0, "runway": {"residual_flexibility": True, "residual_pairs": 3}}, "rk4"),
    ],
)
def test_maps_give_the_stage_kernels_solution_to_rounding(name, overrides, method):
    """Every channel of every realisation at every output time, relative to the channel's
    largest value: the maps reproduce the tableau's solution (the stage kernel), so the
    discretisation and its bias are the same; only rounding differs."""
    if name == "takeoff-iso":
        case = load_case("takeoff-2.0", {**overrides, "profile": {"psd": {"kind": "iso8608", "road_class": "C"}}})
    else:
        case = load_case(name, overrides)
    stages, maps = _pair(case, method=method)
    scale = np.abs(stages.trajectories).max(axis=(0, 2))
    err = np.abs(maps.trajectories - stages.trajectories).max(axis=(0, 2)) / np.maximum(scale, 1e-300)
    worst = int(np.argmax(err))
    assert err[worst] < 1e-10, f"{stages.channels[worst]}: {err[worst]:.3g}"
    np.testing.assert_array_equal(maps.liftoff_fraction, stages.liftoff_fraction)


def test_time_invariant_cases_get_the_exact_solution():
    """Frozen coupling at constant speed: the maps are the matrix exponential, not the tableau.
    Against RK4 at a quarter step, the exact maps miss by that run's own error (RK4 at dt/4,
    256 times smaller than RK4 at dt), channel by channel; RK4 at the case's dt misses by its own."""
    frozen = {"duration": 2.0, "runway": {"coupling": "frozen"}}
    case = load_case("taxi-60", frozen)
    fine = load_case("taxi-60", {**frozen, "dt": case.dt / 4})
    kw = dict(n=32, seed=7, trajectories=32)
    exact = run_ensemble(make_plan(case, propagation="maps", **kw), progress=False)
    rk4 = run_ensemble(make_plan(case, propagation="stages", **kw), progress=False)
    ref = run_ensemble(make_plan(fine, propagation="stages", **kw), progress=False)
    assert exact.attrs["maps"] == "exact"
    scale = np.abs(ref.trajectories).max(axis=(0, 2))
    e_rk4 = np.abs(rk4.trajectories - ref.trajectories).max(axis=(0, 2)) / scale
    e_exact = np.abs(exact.trajectories - ref.trajectories).max(axis=(0, 2)) / scale
    ratio = e_exact / e_rk4
    # (where RK4 itself is within 1e-9 of the peak, the exact maps are too: the shared mean's
    # tableau error and rounding are all that is left)
    assert np.all((ratio < 1 / 50) | (e_exact < 1e-9)), dict(zip(exact.channels, ratio))
    assert np.median(ratio) < 1 / 100
    # moving coupling is not time-invariant: the tableau's maps there
    moving = run_ensemble(make_plan(load_case("taxi-60", {"duration": 0.5}), n=16, seed=1), progress=False)
    assert moving.attrs["maps"] == "tableau"


def test_lift_off_of_the_linear_tyre_is_flagged_at_the_outputs():
    case = load_case("landing-1.2", {"duration": 2.0, "profile": {"psd": {"A_r": 2e-4}}})
    stages, maps = _pair(case, channels=["tyre.force"])
    assert maps.lifted_fraction > 0
    np.testing.assert_array_equal(maps.liftoff_fraction, stages.liftoff_fraction)
    # the stage kernel also looks between the outputs (every stage): never fewer realisations
    assert stages.lifted_fraction >= maps.lifted_fraction


@pytest.fixture(scope="module")
def reference():
    case = load_case("takeoff-2.0", {"duration": 2.0})
    return run_ensemble(make_plan(case, n=96, seed=2, block=64, cov_pairs=["z1.disp:tyre.force"], trajectories=3), progress=False)


@pytest.mark.parametrize("block, workers", [(16, 1), (32, 2), (96, 2)])
def test_maps_are_bitwise_identical_across_blocks_and_threads(reference, block, workers):
    case = load_case("takeoff-2.0", {"duration": 2.0})
    res = run_ensemble(
        make_plan(case, n=96, seed=2, block=block, cov_pairs=["z1.disp:tyre.force"], trajectories=3), workers=workers, progress=False
    )
    assert res.attrs["propagation"] == "maps"
    for name in ("mean", "var", "trajectories", "liftoff_fraction"):
        assert np.array_equal(getattr(res, name), getattr(reference, name)), name
    assert np.array_equal(res.cov["z1.disp|tyre.force"], reference.cov["z1.disp|tyre.force"])


def test_maps_resume_to_the_uninterrupted_result(reference):
    case = load_case("takeoff-2.0", {"duration": 2.0})
    plan = make_plan(case, n=96, seed=2, block=16, cov_pairs=["z1.disp:tyre.force"], trajectories=3)
    store = MemoryCheckpoint()
    assert run_ensemble(plan, checkpoint=store, stop_after_blocks=2, progress=False) is None
    res = run_ensemble(plan, checkpoint=store, resume=True, progress=False)
    assert np.array_equal(res.var, reference.var) and np.array_equal(res.trajectories, reference.trajectories)


def test_maps_on_dask_workers_equal_threads(reference):
    pytest.importorskip("distributed")
    case = load_case("takeoff-2.0", {"duration": 2.0})
    res = run_ensemble(
        make_plan(case, n=96, seed=2, block=32, cov_pairs=["z1.disp:tyre.force"], trajectories=3), dask="local:2", progress=False
    )
    assert np.array_equal(res.var, reference.var)


def test_the_path_is_chosen_where_maps_apply_and_refused_where_they_do_not():
    case = load_case("taxi-60", {"duration": 1.0})
    assert make_plan(case, n=16, seed=0).propagation == "maps"
    assert make_plan(case, n=16, seed=0, contact="unilateral").propagation == "stages"
    assert make_plan(case, n=16, seed=0, method="dopri54").propagation == "stages"
    assert make_plan(case, n=16, seed=0, crossings=[("z1.disp", 0.01)]).propagation == "stages"
    assert choose_propagation("auto", method_fixed=True, contact="linear", crossings=(), n_state=MAPS_MAX_STATE + 2)[0] == "stages"
    # n_p = 30 over a 40 s landing: the maps would take more than the cap, so the stage kernel
    path, why = choose_propagation(
        "auto", method_fixed=True, contact="linear", crossings=(), n_state=76, n_intervals=4000, n_channels=40
    )
    assert path == "stages" and "MB" in why
    big = load_case("taxi-60", {"duration": 0.2, "dt": 1e-4, "runway": {"n_modes": 100}})
    assert make_plan(big, n=16, seed=0).propagation == "stages"  # 216 states: dense maps cost more
    for kw, fragment in (({"contact": "unilateral"}, "unilateral contact"), ({"method": "dopri54"}, "adaptive")):
        with pytest.raises(MCSimError, match=fragment):
            make_plan(case, n=16, seed=0, propagation="maps", **kw)
    with pytest.raises(MCSimError, match="propagation"):
        make_plan(case, n=16, seed=0, propagation="fast")


def test_the_benchmarks_exact_lti_baseline_does_the_same_work():
    """The NumPy baseline of ``mcsim bench`` (exact matrix exponential per profile cell) gives the
    same variances as the engine on the same traces: it is a real propagation, not a stand-in.
    The differences are RK4's error and the last cell ending up to one cell before T."""
    from mcsim.cli.bench import numpy_exact_lti_rate

    case = load_case("taxi-60", {"duration": 2.0, "runway": {"coupling": "frozen"}})
    channels = ["z1.disp", "z2.disp", "wingL.1.disp", "tyre.force"]
    rate, var, t_end = numpy_exact_lti_rate(case, block=64, channels=channels, stats=True)
    assert rate > 0 and case.duration - t_end < 0.01
    res = run_ensemble(make_plan(case, n=64, seed=1, channels=channels), progress=False)
    k = int(np.argmin(np.abs(res.t - t_end)))
    np.testing.assert_allclose(var, res.var[:, k], rtol=3e-2)


def test_the_benchmarks_diffrax_peer_integrates_the_same_system():
    """Where diffrax is installed (the ``peers`` extra), its vmapped RK4 at the engine's step on
    the same traces gives the engine's states to rounding (on the input-linear case, the random
    part the peer integrates: no lift, no moving weight, a flat mean): the peer does the same work."""
    pytest.importorskip("diffrax")
    from mcsim import build_model
    from mcsim.cli.bench import diffrax_rk4_rate

    flat = {"aero": {"lift": False}, "runway": {"moving_weight": False}, "profile": {"mean": {"slope": 0.0, "amplitude": 0.0}}}
    case = load_case("taxi-60", {"duration": 0.5, **flat})
    rate, ys = diffrax_rk4_rate(case, block=16, states=True)
    assert rate > 0
    channels = ["z1.disp", "z2.vel", "wingL.1.disp", "runway.1.disp"]
    res = run_ensemble(make_plan(case, n=16, seed=1, channels=channels, trajectories=16, propagation="stages"), progress=False)
    n = build_model(case).n
    for k, col in enumerate([0, n + 1, 2, n - 3]):
        want = res.trajectories[:, k, :]
        assert np.abs(ys[:, :, col] - want).max() < 1e-12 * np.abs(want).max(), channels[k]


def test_maps_refuse_traces_on_another_grid():
    """The maps index the sampler's trace grid; traces of another grid (as pem's per-node runs
    bring) are refused instead of read at the wrong points."""
    import dataclasses

    from mcsim.engine import integrate, worker_inputs
    from mcsim.roughness.profiles import case_sampler

    case = load_case("taxi-60", {"duration": 0.5})
    plan = make_plan(case, n=16, seed=0)
    inp = worker_inputs(plan)
    assert inp.composed is not None
    x = inp.sampler.x
    other = case_sampler(case, x_start=float(x[0]), x_end=float(x[-1]) + 5.0)  # a longer grid
    with pytest.raises(ValueError, match="another trace grid"):
        integrate(plan, np.arange(16), dataclasses.replace(inp, sampler=other))


def test_input_maps_are_the_einsum_bit_for_bit():
    """The sparse product M = G H of the preparation gives np.einsum's numbers (signs of zeros
    included) with H a quarter full, and with an infinity in G, where a skipped zero of H would
    have hidden the NaN that 0 x inf makes."""
    from mcsim.kernels import input_maps

    rng = np.random.default_rng(5)
    G = rng.standard_normal((7, 6, 9)) * np.exp(rng.uniform(-20, 20, (7, 6, 9)))
    H = rng.standard_normal((7, 9, 8)) * (rng.random((7, 9, 8)) < 0.25)
    H[0, :, 0] = -0.0
    for g in (G, np.where(np.arange(9) == 4, np.inf, G)):
        ref = np.einsum("kNp,kpq->kNq", g, H)
        got = input_maps(g, H)
        assert np.array_equal(got, ref, equal_nan=True) and np.array_equal(np.signbit(got), np.signbit(ref))
    assert np.isnan(ref).any() and (H == 0).mean() > 0.5  # both paths tried


def test_window_rows_are_np_add_at_bit_for_bit():
    """The trace-window rows of the preparation are the scatter np.add.at made (the slopes a
    width further, a negative zero turned +0 as 0 + -0 gives, NaN kept), in the shapes the
    preparation asks for; a point whose cell leaves its window raises instead of wrapping."""
    from mcsim.engine.composed_maps import _scatter

    def add_at(i0, first, width, weights):
        out = np.zeros(weights.shape[:-1] + (2 * width,))
        j, idx = i0 - first, np.indices(i0.shape)
        for a, (col, off) in enumerate(((0, 0), (width, 0), (0, 1), (width, 1))):
            np.add.at(out, (*idx, col + j + off), weights[..., a])
        return out

    rng = np.random.default_rng(8)
    i0 = rng.integers(3, 9, (5, 7))
    first = i0.min(axis=1)[:, None] - rng.integers(0, 2, (5, 1))
    width = int((i0 - first).max()) + 2
    w = rng.standard_normal((5, 7, 4))
    w[0, 0], w[1, 2, 3] = -0.0, np.nan
    for args in ((i0, first, width, w), (i0[:, 0], first[:, 0], width, w[:, 0])):
        got, ref = _scatter(*args), add_at(*args)
        assert got.shape == ref.shape and np.array_equal(got.view(np.uint64), ref.view(np.uint64))
    with pytest.raises(IndexError):
        _scatter(i0, first + 1, width, w)
