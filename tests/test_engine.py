"""Monte Carlo engine (issue 4): steppers, statistics against exact references, reproducibility,
checkpoints, parallel drivers, contact, refusals."""

import dataclasses
import functools
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from reference import deterministic, random_response

from mcsim import MCSimError, load_case, output_map
from mcsim.engine import make_plan, prepare, run_ensemble
from mcsim.ensemble.results import EnsembleResult
from mcsim.kernels.tableaus import DOPRI54, FIXED_METHODS, RK4, ButcherTableau, max_stable_step
from mcsim.support.status import Status

Z = 5.0


# ---------------------------------------------------------------------------- steppers


def _rooted_trees(order):
    """Rooted trees with ``order`` nodes, as canonical nested tuples of children (Butcher)."""
    trees = {()}
    for _ in range(order - 1):

        def grow(t):
            yield tuple(sorted(t + ((),)))
            for i, c in enumerate(t):
                for g in grow(c):
                    yield tuple(sorted(t[:i] + (g,) + t[i + 1 :]))

        trees = {g for t in trees for g in grow(t)}
    return sorted(trees)


def _order_residuals(A, b, order):
    """``b . Phi(t) - 1 / gamma(t)`` for every rooted tree with ``order`` nodes."""

    def phi(t):  # the stage vector of a subtree: prod over children of A @ phi(child)
        v = np.ones(len(b))
        for c in t:
            v = v * (A @ phi(c))
        return v

    def gamma(t):
        return (1 + sum(_size(c) for c in t)) * np.prod([gamma(c) for c in t])

    return [float(b @ phi(t) - 1.0 / gamma(t)) for t in _rooted_trees(order)]


def _size(t):
    return 1 + sum(_size(c) for c in t)


def test_tableaus_satisfy_their_order_conditions_and_no_more():
    """Butcher's order conditions, tree by tree (1, 1, 2, 4, 9, 20 trees of orders 1-6): every
    method meets all of its order and fails some of the next; dopri54's embedded weights are of
    order 4."""
    assert [len(_rooted_trees(k)) for k in range(1, 7)] == [1, 1, 2, 4, 9, 20]
    for tab in list(FIXED_METHODS.values()) + [DOPRI54]:
        for k in range(1, tab.order + 1):
            assert np.max(np.abs(_order_residuals(tab.A, tab.b, k))) < 1e-14, (tab.name, k)
        assert np.max(np.abs(_order_residuals(tab.A, tab.b, tab.order + 1))) > 1e-6, tab.name
    for k in range(1, 5):
        assert np.max(np.abs(_order_residuals(DOPRI54.A, DOPRI54.b_low, k))) < 1e-14
    assert np.max(np.abs(_order_residuals(DOPRI54.A, DOPRI54.b_low, 5))) > 1e-6
    with pytest.raises(ValueError):
        ButcherTableau(name="bad", order=1, A=[[0, 0], [0.5, 0]], b=[0.5, 0.6], c=[0, 0.5])
    # RK4's stability limits: 2 sqrt 2 on the imaginary axis, 2.7853 on the negative real axis
    assert max_stable_step(RK4, [1j]) == pytest.approx(2 * np.sqrt(2), rel=1e-9)
    assert max_stable_step(RK4, [-1.0]) == pytest.approx(2.785293563, rel=1e-8)


def _deterministic_case(dt, duration=1.0):
    return load_case("landing-1.2", {"dt": dt, "duration": duration, "profile": {"psd": {"A_r": 0.0}}})


@pytest.mark.parametrize(
    "method, order, dts, tol",
    [
        ("rk4", 4, (5e-4, 2.5e-4, 1.25e-4), 0.2),  # asymptotic range: |lambda| dt <= 0.21 (strut mode)
        ("rk3", 3, (5e-4, 2.5e-4, 1.25e-4), 0.2),
        # errors reach the reference's 1e-13 below this range, where RK6 is still slightly
        # pre-asymptotic (pairwise slopes 6.3, 6.2)
        ("rk6", 6, (1e-3, 5e-4, 2.5e-4), 0.3),
    ],
)
def test_observed_order(method, order, dts, tol):
    """Error of the touchdown transient (smooth input) against DOP853 at 1e-13, halving dt."""
    t_ref, ref = _touchdown_reference(ORDER_CHANNELS)
    errs = []
    dts = np.array(dts)
    for dt in dts:
        case = _deterministic_case(dt)
        # the reference's system: the case but for its step, and no residual table (the one
        # part of the model tabulated at dt)
        assert dataclasses.replace(case, dt=REFERENCE_DT) == _deterministic_case(REFERENCE_DT)
        assert not case.runway.residual_flexibility
        plan = make_plan(case, n=2, seed=0, method=method, channels=list(ORDER_CHANNELS))
        res = run_ensemble(plan, workers=1, progress=False)
        assert np.array_equal(res.t, t_ref)
        errs.append(np.max(np.abs(res.mean - ref) / np.abs(ref).max(axis=1, keepdims=True)))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(slope - order) < tol, (errs, slope)


ORDER_CHANNELS = ("z1.disp", "z2.disp", "z2.vel", "wingL.1.disp")
REFERENCE_DT = 5e-4


@functools.lru_cache(maxsize=1)
def _touchdown_reference(chans):
    """The touchdown transient by DOP853 at 1e-13 on the output grid every step of
    :func:`test_observed_order` shares: the ODE does not depend on the step, so one reference
    serves the three methods and their nine steps (it takes about 5 s)."""
    plan = make_plan(_deterministic_case(REFERENCE_DT), n=2, seed=0, channels=list(chans))
    prep = prepare(plan)
    q, qd, qdd = deterministic(prep.model, prep.t, rtol=1e-13, atol=1e-15)
    ref = np.stack([output_map(prep.model, t, list(chans))(q[:, i], qd[:, i], qdd[:, i]) for i, t in enumerate(prep.t)], axis=1)
    return prep.t, ref


def test_stability_guard_refuses_and_names_the_limit():
    with pytest.raises(MCSimError, match=r"dt = 0.008 s is beyond the stability limit of rk4.*accepted dt <= 0.0065"):
        make_plan(load_case("taxi-60", {"dt": 8e-3}), n=4, seed=0)
    with pytest.raises(MCSimError, match="heun2"):
        make_plan(load_case("taxi-60", {"dt": 2e-3}), n=4, seed=0, method="heun2")


def test_input_band_warning():
    from mcsim.engine import MCSimWarning

    with pytest.warns(MCSimWarning, match="under-resolves the road input"):
        make_plan(load_case("takeoff-2.0", {"dt": 2e-3, "duration": 30.0}), n=4, seed=0)


# ---------------------------------------------------------------------------- against exact results

QUARTER_CAR = {
    "wing": {"n_modes": 0},
    "runway": {"n_modes": 0, "coupling": "frozen"},
    "aero": {"lift": False},
    "profile": {"mean": {"slope": 0.0, "amplitude": 0.0}},
    "duration": 5.0,
}


def _check_against_exact(case, n, every, cov2=()):
    plan = make_plan(case, n=n, seed=3, cov2_pairs=cov2, cov2_dt=0.5, cov_pairs=("z1.disp:z2.disp",))
    res = run_ensemble(plan, workers=2, progress=False)
    prep = prepare(plan)
    sel = np.arange(every, prep.t.size, every)
    te = prep.t[sel]
    chans = list(plan.channels)
    var = random_response(prep.model, prep.sampler, te, chans)
    N = res.n_realizations
    assert N == n and res.n_failed == 0
    # variance: chi-square with N-1 degrees of freedom, SE = var sqrt(2 / (N - 1))
    live = var.max(axis=1) > 0  # a rigid runway's contact deflection is identically zero
    assert np.all(res.var[~live][:, sel] == 0.0)
    var, mc_var = var[live], res.var[live][:, sel]
    z_var = (mc_var - var) / (var * np.sqrt(2.0 / (N - 1)))
    assert np.max(np.abs(z_var)) < Z, np.max(np.abs(z_var))
    # mean: the deterministic response, SE = sqrt(var / N)
    q, qd, qdd = deterministic(prep.model, te)
    mean_ref = np.stack(
        [output_map(prep.model, t, chans)(q[:, i], qd[:, i], qdd[:, i], *prep.model.mean_input(t)) for i, t in enumerate(te)], axis=1
    )[live]
    z_mean = (res.mean[live][:, sel] - mean_ref) / np.sqrt(var / N)
    assert np.max(np.abs(z_mean)) < Z, np.max(np.abs(z_mean))
    # the 95 % intervals cover the exact values about 95 % of the time
    inside = (res.var_lo[live][:, sel] <= var) & (var <= res.var_hi[live][:, sel])
    assert inside.mean() > 0.85
    return plan, res, prep


def test_quarter_car_mean_and_variance_match_exact():
    case = load_case("taxi-60", QUARTER_CAR)
    plan, res, prep = _check_against_exact(case, 2000, 25, cov2=("z1.disp:z2.disp",))
    # the two-time covariance K(t1, t2) of z1 and z2 against the exact closed form
    from mcsim.analytic import covariance, modal_system

    t2 = res.cov2_t
    assert np.allclose(t2, prep.t[prep.coarse]) and len(t2) >= 10
    K = res.cov2["z1.disp|z2.disp"]
    ms = modal_system(prep.model, ["z1.disp", "z2.disp"])
    T1, T2 = np.meshgrid(t2, t2, indexing="ij")
    exact = covariance(ms, case.profile.psd, 0, 1, T1.ravel(), T2.ravel()).real.reshape(K.shape)
    v1 = covariance(ms, case.profile.psd, 0, 0, T1.ravel(), T1.ravel()).real.reshape(K.shape)
    v2 = covariance(ms, case.profile.psd, 1, 1, T2.ravel(), T2.ravel()).real.reshape(K.shape)
    N = res.n_realizations
    se = np.sqrt(np.clip(v1 * v2 + exact**2, 0, None) / N)  # SE of a Gaussian sample covariance
    live = (T1 > 0) & (T2 > 0)
    assert np.max(np.abs(K - exact)[live] / se[live]) < Z
    # and its equal-time diagonal is the equal-time covariance of the same fold
    assert np.allclose(np.diag(K), res.cov["z1.disp|z2.disp"][prep.coarse], rtol=1e-10, atol=1e-30)


def test_taxi60_moving_coupling_mean_and_variance_match_exact():
    case = load_case("taxi-60", {"duration": 3.0})
    _check_against_exact(case, 2000, 30)


# ---------------------------------------------------------------------------- reproducibility


def _small(**kw):
    case = load_case("taxi-60", {"duration": 1.5})
    return make_plan(
        case,
        n=kw.pop("n", 80),
        seed=kw.pop("seed", 11),
        cov_pairs=("z1.disp:tyre.force",),
        cov2_pairs=("z2.disp:z2.disp",),
        cov2_dt=0.25,
        trajectories=3,
        **kw,
    )


def _equal(a: EnsembleResult, b: EnsembleResult):
    for name in ("mean", "var", "mean_lo", "var_hi", "status", "liftoff_fraction", "trajectories"):
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
        else:
            assert np.array_equal(x, y, equal_nan=True), name
    for k in a.cov:
        assert np.array_equal(a.cov[k], b.cov[k])
    for k in a.cov2:
        assert np.array_equal(a.cov2[k], b.cov2[k])
    assert a.n_realizations == b.n_realizations


@pytest.fixture(scope="module")
def reference_run():
    return run_ensemble(_small(block=64), workers=2, progress=False)


@pytest.mark.parametrize("block, workers", [(16, 1), (48, 2), (32, 2), (128, 1)])
def test_bitwise_identical_across_blocks_and_threads(reference_run, block, workers):
    _equal(reference_run, run_ensemble(_small(block=block), workers=workers, progress=False))


def test_moments_folded_inside_the_maps_equal_the_stored_outputs_moments(monkeypatch):
    """A plain maps run folds each chunk's moments as the kernel makes each output and never
    stores them; the stored path (which covariances, trajectories, criteria and a twin take)
    gives the same bits, whatever the block size, the thread count, or a run where only the
    blocks holding trajectories take it."""
    import mcsim.engine.worker as worker

    case = load_case("taxi-60", {"duration": 1.5})
    plain = [run_ensemble(make_plan(case, n=72, seed=3, block=b), workers=w, progress=False) for b, w in ((16, 1), (64, 2))]
    mixed = run_ensemble(make_plan(case, n=72, seed=3, block=16, trajectories=20), workers=2, progress=False)
    monkeypatch.setattr(worker, "_folded_block", lambda plan, idx, prep: None)
    stored = run_ensemble(make_plan(case, n=72, seed=3, block=32), workers=2, progress=False)
    assert plain[0].attrs["propagation"] == "maps"
    for res in (*plain, mixed):
        for name in ("mean", "var", "mean_lo", "var_hi", "status", "liftoff_fraction"):
            assert np.array_equal(getattr(res, name), getattr(stored, name)), name
    stored_traj = run_ensemble(make_plan(case, n=72, seed=3, block=16, trajectories=20), workers=1, progress=False)
    assert np.array_equal(mixed.trajectories, stored_traj.trajectories)


def test_a_nonfinite_realisation_sends_its_folded_block_to_the_stored_path(monkeypatch):
    """The fold checks its chunks' m2 once per block instead of every value: one realisation
    whose runway trace holds a NaN must still be found (its block then takes the stored path),
    flagged non-finite and left out, with the numbers of a run that stores every block."""
    import mcsim.engine.worker as worker

    road, bad = worker._road, 37

    def poisoned(prep, plan, indices):
        traces = road(prep, plan, indices)
        hit = np.flatnonzero(indices == bad)
        if hit.size:
            traces.height[traces.height.shape[0] // 2, hit[0]] = np.nan
        return traces

    folded_calls = []
    folded_block = worker._folded_block

    def counted(plan, idx, prep):
        out = folded_block(plan, idx, prep)
        folded_calls.append((int(idx[0]), out is not None))
        return out

    monkeypatch.setattr(worker, "_road", poisoned)
    monkeypatch.setattr(worker, "_folded_block", counted)
    plan = make_plan(load_case("taxi-60", {"duration": 1.5}), n=72, seed=3, block=16)
    folded = run_ensemble(plan, workers=2, progress=False)
    assert (0, True) in folded_calls and (bad - bad % 16, False) in folded_calls  # folded, but not the bad block
    monkeypatch.setattr(worker, "_folded_block", lambda plan, idx, prep: None)
    stored = run_ensemble(plan, workers=2, progress=False)
    assert folded.status[bad] == Status.NONFINITE and np.count_nonzero(folded.status == Status.OK) == plan.n - 1
    for name in ("mean", "var", "mean_lo", "var_hi", "status", "liftoff_fraction"):
        assert np.array_equal(getattr(folded, name), getattr(stored, name)), name


def _same_block(a, b) -> None:
    assert a.block == b.block and np.array_equal(a.status, b.status) and np.array_equal(a.steps, b.steps)
    assert len(a.chunks) == len(b.chunks) and a.trajectories.shape == b.trajectories.shape
    for x, y in zip(a.chunks, b.chunks, strict=True):
        assert x.count == y.count and x.lifted == y.lifted and np.array_equal(x.liftoff, y.liftoff)
        for name in ("mean", "m2"):
            u, v = getattr(x, name), getattr(y, name)
            assert np.array_equal(u, v) and np.array_equal(np.signbit(u), np.signbit(v)), name


def test_blocks_folded_in_one_kernel_call_are_each_blocks_own(monkeypatch):
    """Where the composed maps fold the moments, a thread runs several consecutive blocks in one
    kernel call (wider passes); each block's result is the one it gets alone, bit for bit,
    wherever the group starts, with a short last block, and where a non-finite output sends
    the blocks to the stored path. The threads' executor hands every block its own future."""
    from concurrent.futures import CancelledError

    import mcsim.engine.preparation as engine
    from mcsim.engine.executors import ThreadBlocks
    from mcsim.engine.worker import fold_group, run_block, run_blocks, worker_inputs

    case = load_case("taxi-60", {"duration": 1.5})
    plan = make_plan(case, n=72, seed=3, block=16)  # blocks of 16, 16, 16, 16 and 8
    inp = worker_inputs(plan)
    assert fold_group(plan, inp) == 16 and fold_group(_small(block=16), worker_inputs(_small(block=16))) == 1
    alone = [run_block(plan, b, inp) for b in range(plan.n_blocks)]
    for group in ([0, 1, 2, 3, 4], [2, 3, 4], [1, 2]):
        for got, want in zip(run_blocks(plan, group, inp), [alone[b] for b in group], strict=True):
            _same_block(got, want)
    with pytest.raises(ValueError, match="not consecutive"):
        run_blocks(plan, [0, 2], inp)
    runner = ThreadBlocks(plan, inp, workers=2)
    assert runner.group == 16 and runner.window == 64
    futures = [runner.submit(b) for b in range(plan.n_blocks)]
    for b, fut in enumerate(futures):
        _same_block(fut.result(), alone[b])
    runner.close()
    # a cancelled call cancels each of its blocks
    runner = ThreadBlocks(dataclasses.replace(plan, block=16), inp, workers=1)
    runner.group = 2
    gate = runner.pool.submit(time.sleep, 0.5)  # holds the one thread while the groups queue
    queued = [runner.submit(b) for b in range(4)]
    runner.close()
    assert gate.done() and all(f.cancelled() for f in queued)
    with pytest.raises(CancelledError):
        queued[1].result()

    monkeypatch.setattr(engine, "max_stable_step", lambda tab, lam: np.inf)
    engine._prepared.cache_clear()
    try:
        with pytest.warns(engine.MCSimWarning, match="under-resolves"):
            bad = make_plan(load_case("taxi-60", {"duration": 4.0, "dt": 2e-2}), n=40, seed=1, block=16)
        bad_inp = worker_inputs(bad)
        grouped = run_blocks(bad, [0, 1, 2], bad_inp)
        for b, got in enumerate(grouped):
            _same_block(got, run_block(bad, b, bad_inp))
            assert np.all(got.status == Status.NONFINITE) and all(c.count == 0 for c in got.chunks)
    finally:
        engine._prepared.cache_clear()


def test_time_to_go_counts_the_blocks_a_kernel_call_makes(monkeypatch):
    """The note after the first block: the blocks left at the pace of the first kernel calls,
    which made ``workers x fold_group`` blocks at once (one each on the stored path). A clock
    that reads 0 s when the run starts and 100 s after: 4 blocks left take 100 x 4 / 2 = 200 s
    on the stored path (said), and 100 x 4 / 32 = 12.5 s folded in calls of 16 (not said)."""
    import mcsim.engine.driver as driver

    class Clock:
        calls = 0

        @classmethod
        def perf_counter(cls):
            cls.calls += 1
            return 0.0 if cls.calls == 1 else 100.0

    case = load_case("taxi-60", {"duration": 1.5})
    stored = make_plan(case, n=72, seed=3, block=16, cov_pairs=("z1.disp:tyre.force",))
    folded = make_plan(case, n=72, seed=3, block=16)
    for plan, said in ((stored, ["about 3 min to go (4 blocks; the first took 100 s)"]), (folded, [])):
        notes: list[str] = []
        Clock.calls = 0
        monkeypatch.setattr(driver, "time", Clock)
        run_ensemble(plan, workers=2, progress=False, notify=notes.append)
        monkeypatch.undo()
        assert notes == said


def test_resumed_run_equals_uninterrupted(tmp_path, reference_run):
    ckpt = str(tmp_path / "run.ckpt")
    plan = _small(block=16)
    assert run_ensemble(plan, workers=2, checkpoint=ckpt, stop_after_blocks=2, progress=False) is None
    with h5py.File(ckpt, "r") as f:
        assert f.attrs["committed_chunks"] == 2
    resumed = run_ensemble(plan, workers=2, checkpoint=ckpt, resume=True, progress=False)
    _equal(reference_run, resumed)
    # a checkpoint of another run, or a corrupted one, is refused
    with pytest.raises(MCSimError, match="different run"):
        run_ensemble(_small(block=16, seed=12), checkpoint=ckpt, resume=True, progress=False)
    with h5py.File(ckpt, "r+") as f:
        f["mean"][0, 0] += 1.0
    with pytest.raises(MCSimError, match="checksum|cannot be read"):
        run_ensemble(plan, checkpoint=ckpt, resume=True, progress=False)


def test_memory_checkpoint_resumes_to_the_uninterrupted_result(reference_run):
    """The checkpoint interface with the in-memory backend: stop, resume, same bits; and the
    same refusals as the file (another plan, a tampered state)."""
    from mcsim.engine import MemoryCheckpoint

    plan = _small(block=16)
    store = MemoryCheckpoint()
    with pytest.raises(MCSimError, match="no memory checkpoint to continue from"):
        run_ensemble(plan, checkpoint=store, resume=True, progress=False)
    assert run_ensemble(plan, workers=2, checkpoint=store, stop_after_blocks=3, progress=False) is None
    assert store.exists()
    _equal(reference_run, run_ensemble(plan, workers=1, checkpoint=store, resume=True, progress=False))
    with pytest.raises(MCSimError, match="different run"):
        run_ensemble(_small(block=16, seed=12), checkpoint=store, resume=True, progress=False)
    store._stored[1]["mean"][0, 0] += 1.0
    with pytest.raises(MCSimError, match="checksum"):
        run_ensemble(plan, checkpoint=store, resume=True, progress=False)


def test_killed_process_resumes_to_identical_result(tmp_path):
    """SIGKILL a real `mcsim run` once it has committed a checkpoint; --resume finishes it."""
    out = tmp_path / "run.h5"
    cmd = [
        sys.executable,
        "-m",
        "mcsim",
        "run",
        "taxi-60",
        "--n",
        "1200",
        "--seed",
        "5",
        "-o",
        str(out),
        "--block",
        "16",
        "--workers",
        "1",
        "--checkpoint-every",
        "0",
        "-q",
        "--channels",
        "z1.*,tyre.force",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = str(out) + ".ckpt"
    deadline = time.time() + 120
    committed = 0
    while time.time() < deadline and proc.poll() is None:
        if os.path.exists(ckpt):
            try:
                with h5py.File(ckpt, "r") as f:
                    committed = int(f.attrs.get("committed_chunks", 0))
            except OSError:
                committed = 0
            if committed >= 4:
                break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists() and os.path.exists(ckpt)
    done = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert not os.path.exists(ckpt)
    plan = make_plan(load_case("taxi-60"), n=1200, seed=5, block=16, channels=["z1.*", "tyre.force"])
    whole = run_ensemble(plan, workers=2, progress=False)
    _equal(whole, EnsembleResult.from_hdf5(str(out)))


def test_dask_local_cluster_equals_threads(reference_run):
    pytest.importorskip("distributed")
    res = run_ensemble(_small(block=32), dask="local:2", progress=False)
    _equal(reference_run, res)


# ---------------------------------------------------------------------------- statuses and contact


def test_nonfinite_realisations_are_never_success(monkeypatch):
    """With the stability guard switched off, an unstable dt diverges: every realisation is
    flagged non-finite and none enters the statistics."""
    import mcsim.engine.preparation as engine

    monkeypatch.setattr(engine, "max_stable_step", lambda tab, lam: np.inf)
    engine._prepared.cache_clear()
    case = load_case("taxi-60", {"duration": 4.0, "dt": 2e-2})  # |R| ~ 140 a step: overflow
    from mcsim.engine import MCSimWarning

    with pytest.warns(MCSimWarning, match="under-resolves"):
        plan = make_plan(case, n=32, seed=1)
    res = run_ensemble(plan, workers=1, progress=False)
    engine._prepared.cache_clear()
    assert res.n_realizations == 0 and np.all(res.status == Status.NONFINITE)
    assert res.failures() == {Status.NONFINITE: 32} and "diverged" in Status.NONFINITE.message
    assert np.all(np.isnan(res.var))


def test_block_moments_are_each_chunks_sequential_two_pass_sums():
    """The moments of every chunk of a block in one pass, against the plain definition in
    NumPy: per time and channel the sum in realisation order (``cumsum`` adds one at a time),
    bit for bit; a realisation with a non-finite output anywhere, or not ok, enters no chunk;
    a last chunk shorter than the rest, and a chunk with nothing left, are kept as such."""
    from mcsim.ensemble.stats import CHUNK, block_moments

    rng = np.random.default_rng(11)
    n_out, n_ch, B = 9, 6, 3 * CHUNK + 5
    Y = rng.standard_normal((n_out, n_ch, B)) * np.logspace(-3, 6, n_ch)[None, :, None] + 1e3
    ok = np.ones(B, dtype=bool)
    ok[[2, 17]] = False
    ok[2 * CHUNK : 3 * CHUNK] = False  # a chunk with nothing
    Y[4, 1, 20] = np.nan
    Y[7, 5, 3 * CHUNK + 2] = -np.inf
    Y[1, 2, 2] = np.nan  # not ok anyway
    flags = np.zeros((n_out, B), dtype=np.int8)
    pairs = np.array([[0, 3], [5, 5]], dtype=np.int64)
    coarse = np.array([0, 4, 8], dtype=np.int64)
    chunks, finite = block_moments(Y, ok, flags, np.zeros(B, np.int8), pairs, pairs[:1], coarse, flags, np.zeros(B, np.int8))
    assert np.array_equal(finite, np.all(np.isfinite(Y), axis=(0, 1)))
    assert len(chunks) == 4
    for k, ch in enumerate(chunks):
        sel = np.arange(k * CHUNK, min(B, (k + 1) * CHUNK))
        sel = sel[ok[sel] & finite[sel]]
        assert ch.count == sel.size
        if sel.size == 0:
            assert not np.any(ch.mean) and not np.any(ch.m2) and not np.any(ch.co)
            continue
        y = Y[:, :, sel]
        mean = np.cumsum(y, axis=2)[..., -1] / sel.size
        dev = y - mean[..., None]
        assert np.array_equal(ch.mean, mean) and np.array_equal(ch.m2, np.cumsum(dev * dev, axis=2)[..., -1])
        co = np.stack([np.cumsum(dev[:, a] * dev[:, b], axis=1)[:, -1] for a, b in pairs])
        assert np.array_equal(ch.co, co)
        co2 = np.cumsum(dev[coarse, 0][:, None, :] * dev[coarse, 3][None, :, :], axis=2)[..., -1]
        assert np.array_equal(ch.co2[0], co2)


def test_full_chunks_moments_keep_the_realisation_order_bit_for_bit():
    """Full chunks with every realisation ok take the fold's fast path (four channels' chains
    side by side, the rest alone): each channel's sums are still in realisation order, bit for
    bit, on data whose sums change with the order of their terms."""
    from mcsim.ensemble.stats import CHUNK, block_moments

    rng = np.random.default_rng(12)
    n_out, n_ch, B = 5, 7, 3 * CHUNK
    Y = rng.standard_normal((n_out, n_ch, B)) * np.exp(rng.uniform(-20, 20, (n_out, n_ch, B)))
    ok = np.ones(B, dtype=bool)
    flags = np.zeros((n_out, B), dtype=np.int8)
    none = np.zeros((0, 2), dtype=np.int64)
    chunks, finite = block_moments(Y, ok, flags, np.zeros(B, np.int8), none, none, np.zeros(0, np.int64), flags, np.zeros(B, np.int8))
    assert finite.all() and len(chunks) == 3
    order_matters = False
    for k, ch in enumerate(chunks):
        y = Y[:, :, k * CHUNK : (k + 1) * CHUNK]
        mean = np.cumsum(y, axis=2)[..., -1] / CHUNK
        dev = y - mean[..., None]
        assert np.array_equal(ch.mean, mean) and np.array_equal(ch.m2, np.cumsum(dev * dev, axis=2)[..., -1])
        order_matters |= not np.array_equal(np.cumsum(y[..., ::-1], axis=2)[..., -1] / CHUNK, mean)
    assert order_matters  # a fold that summed in another order would fail above


def test_fused_chan_merge_is_the_numpy_rule_bit_for_bit():
    """The fold's merge runs in one Numba pass; its numbers are the NumPy expressions of Chan's
    rule entry by entry (no contraction), over magnitudes from 1e-8 to 1e8, a first chunk
    (na = 0), NaN and infinities, and the delta the co-moments read."""
    from mcsim.ensemble.stats import ChunkMoments, _merge

    rng = np.random.default_rng(23)
    for trial in range(12):
        shape = (37, 5)
        mean = rng.standard_normal(shape) * 10.0 ** rng.uniform(-8, 8, shape)
        m2 = np.abs(rng.standard_normal(shape)) * 10.0 ** rng.uniform(-8, 8, shape)
        na, nb = (0 if trial == 0 else int(rng.integers(1, 10**6))), int(rng.integers(1, 17))
        c_mean, c_m2 = rng.standard_normal(shape) * 1e3, np.abs(rng.standard_normal(shape))
        if trial % 3 == 0:
            c_mean[3, 4], c_m2[7, 1], c_mean[9, 0] = np.nan, np.inf, -np.inf
        z = np.zeros(0)
        ch = ChunkMoments(count=nb, mean=c_mean, m2=c_m2, co=z, co2=z, liftoff=z, lifted=0, stops=z, stopped=z)
        n = na + nb
        delta = c_mean - mean
        want_m2 = m2 + (c_m2 + delta * delta * (na * nb / n))
        want_mean = mean + delta * (nb / n)
        got_delta, w = _merge(mean, m2, na, ch, keep_delta=True)
        assert w == na * nb / n
        for got, want in ((got_delta, delta), (mean, want_mean), (m2, want_m2)):
            assert np.array_equal(got, want, equal_nan=True)
        assert _merge(mean.copy(), m2.copy(), na, ch)[0] is None


@pytest.mark.parametrize("runway", [{}, {"n_modes": 30, "residual_flexibility": True}])
def test_adaptive_max_steps_status_and_agreement_with_rk4(runway):
    case = load_case("landing-0.9", {"duration": 1.0, "runway": runway})
    chans = ["z1.disp", "z2.vel", "tyre.force", "wingL.1.disp"]
    fixed = run_ensemble(make_plan(case, n=32, seed=2, channels=chans), workers=2, progress=False)
    adapt = run_ensemble(make_plan(case, n=32, seed=2, channels=chans, method="dopri54", rtol=1e-8), workers=2, progress=False)
    assert adapt.n_failed == 0
    scale = np.abs(fixed.mean).max(axis=1, keepdims=True)
    assert np.max(np.abs(adapt.mean - fixed.mean) / scale) < 1e-5
    vscale = fixed.var.max(axis=1, keepdims=True)
    assert np.max(np.abs(adapt.var - fixed.var) / vscale) < 1e-4
    capped = run_ensemble(make_plan(case, n=16, seed=2, channels=chans, method="dopri54", max_steps=50), workers=1, progress=False)
    assert np.all(capped.status == Status.MAX_STEPS) and capped.n_realizations == 0
    assert capped.failures() == {Status.MAX_STEPS: 16} and capped.summary()["failures"] == {"MAX_STEPS": 16}


def test_unilateral_contact_lifts_off_and_never_pulls():
    # a rough runway at landing: the tyre leaves the ground in some realisations
    case = load_case("landing-1.2", {"duration": 2.0, "profile": {"psd": {"A_r": 2e-4}}})
    chans = ["tyre.force", "z2.disp"]
    uni = run_ensemble(make_plan(case, n=64, seed=4, channels=chans, contact="unilateral", trajectories=64), workers=2, progress=False)
    lin = run_ensemble(make_plan(case, n=64, seed=4, channels=chans, trajectories=64), workers=2, progress=False)
    from mcsim import build_model

    W = build_model(case).gear_load
    i = uni.channel("tyre.force")
    assert np.all(uni.trajectories[:, i] <= W * (1 + 1e-12))  # total tyre load >= 0
    assert np.any(lin.trajectories[:, i] > W * 1.01)  # the linear tyre pulls
    assert 0 < uni.lifted_fraction <= 1 and lin.lifted_fraction > 0
    assert np.any(uni.liftoff_fraction > 0)
    # in lift-off the unilateral force is capped at exactly the static load, and it changes the
    # statistics materially (not by rounding): the linear force variance is larger
    assert np.any(uni.trajectories[:, i] == W)
    assert np.max(lin.var[i] - uni.var[i]) > 1e-2 * np.max(lin.var[i])
    # a smooth taxi run never lifts off: both contacts give the same numbers, bit for bit by
    # the same (stage) kernel, to rounding by the maps linear contact takes by default
    taxi = load_case("taxi-40", {"duration": 1.0})
    a = run_ensemble(make_plan(taxi, n=32, seed=1, contact="unilateral"), workers=1, progress=False)
    b = run_ensemble(make_plan(taxi, n=32, seed=1, propagation="stages"), workers=1, progress=False)
    assert a.lifted_fraction == 0 and np.array_equal(a.var, b.var)
    m = run_ensemble(make_plan(taxi, n=32, seed=1), workers=1, progress=False)
    assert m.attrs["propagation"] == "maps" and a.attrs["propagation"] == "stages"
    np.testing.assert_allclose(m.var, a.var, rtol=1e-9, atol=1e-12 * np.abs(a.var).max())


# ---------------------------------------------------------------------------- files and refusals


def test_result_file_layout(tmp_path):
    from mcsim.cli.commands import main

    out = tmp_path / "r.h5"
    with pytest.raises(SystemExit) as ex:
        main(
            [
                "run",
                "taxi-40",
                "--n",
                "40",
                "--seed",
                "2",
                "-o",
                str(out),
                "-q",
                "--output-dt",
                "0.05",
                "--cov",
                "z1.disp:z2.disp",
                "--cov2",
                "z1.disp:z1.disp",
                "--cov2-dt",
                "1.0",
                "--trajectories",
                "2",
            ]
        )
    assert ex.value.code == 0
    with h5py.File(out, "r") as f:
        n_ch = len(f["channels"])
        n_t = len(f["t"])
        for name in ("mean", "var", "mean_lo", "mean_hi", "var_lo", "var_hi"):
            assert f[name].shape == (n_ch, n_t)
        assert f["n_realizations"][()] == 40 and f["status"].shape == (40,)
        assert f["trajectories"].shape == (2, n_ch, n_t)
        assert f["cov/z1.disp|z2.disp"].shape == (n_t,) and f["cov2/t"].shape[0] == f["cov2/z1.disp|z1.disp"].shape[0]
        assert f.attrs["schema"] == "mcsim.ensemble/1" and f.attrs["seed"] == 2
        assert 'base = "taxi-40"' in f.attrs["case_toml"] and "numpy_version" in f.attrs
        assert f["t"][1] - f["t"][0] == pytest.approx(0.05)
    r = EnsembleResult.from_hdf5(str(out))
    i = r.channel("z1.disp")
    assert np.all(r.mean_lo[i, 1:] < r.mean[i, 1:]) and np.all(r.mean[i, 1:] < r.mean_hi[i, 1:])
    assert np.all(r.var_lo[i, 1:] < r.var[i, 1:]) and np.all(r.var[i, 1:] < r.var_hi[i, 1:])
    assert not os.path.exists(str(out) + ".ckpt")


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["taxi-60", "--n", "1"], "n = 1"),
        (["taxi-60", "--n", "10", "--contact", "glued"], "contact"),
        (["taxi-60", "--n", "10", "--method", "euler"], "method"),
        (["nowhere.toml", "--n", "10"], "does not exist"),
        (["taxi-60", "--n", "10", "--channels", "z9.disp"], "matches no channel"),
        (["taxi-60", "--n", "10", "--block", "0"], "block"),
    ],
)
def test_run_refusals(tmp_path, capsys, args, fragment):
    from mcsim.cli.commands import main

    out = tmp_path / "r.h5"
    with pytest.raises(SystemExit) as ex:
        main(["run"] + args + ["-o", str(out), "-q"])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and fragment in err and err.count("\n") == 1
    assert os.listdir(tmp_path) == []


def test_unwritable_output_and_unstable_dt_leave_nothing(tmp_path, capsys):
    from mcsim.cli.commands import main

    bad = tmp_path / "case.toml"
    bad.write_text('base = "taxi-60"\ndt = 0.01\n')
    with pytest.raises(SystemExit) as ex:
        main(["run", str(bad), "--n", "10", "-o", str(tmp_path / "r.h5"), "-q"])
    assert ex.value.code == 2 and "stability limit" in capsys.readouterr().err
    with pytest.raises(SystemExit) as ex:
        main(["run", "taxi-60", "--n", "10", "-o", str(tmp_path / "no" / "r.h5"), "-q"])
    assert ex.value.code == 2 and "does not exist" in capsys.readouterr().err
    assert os.listdir(tmp_path) == ["case.toml"]


def test_builtin_dt_variances_within_half_percent_of_quarter_step():
    """The built-in dt (1/1600 s) against dt/4 on taxi-60 as built in, same realisations: every
    default channel's variance history within 0.5 % of its peak (wing mode 3, the lightest
    damped, is the limit: RK4's numerical damping grows like (omega dt)^5)."""
    case = load_case("taxi-60")
    fine = load_case("taxi-60", {"dt": case.dt / 4})
    a = run_ensemble(make_plan(case, n=96, seed=9), workers=2, progress=False)
    b = run_ensemble(make_plan(fine, n=96, seed=9), workers=2, progress=False)
    assert a.channels == b.channels and np.allclose(a.t, b.t)
    rel = np.abs(a.var - b.var).max(axis=1) / b.var.max(axis=1)
    assert rel.max() < 5e-3, dict(zip(a.channels, rel))
    # and the study is not vacuous: a 4x coarser step misses by far more
    coarse = run_ensemble(make_plan(load_case("taxi-60", {"dt": 4 * case.dt}), n=96, seed=9), workers=2, progress=False)
    assert (np.abs(coarse.var - b.var).max(axis=1) / b.var.max(axis=1)).max() > 2e-2


@pytest.mark.parametrize(
    "over",
    [
        {},
        {"runway": {"n_modes": 40}},
        {"runway": {"n_modes": 40, "coupling": "frozen"}},
        {"runway": {"n_modes": 0}},
        {"runway": {"n_modes": 30, "residual_flexibility": True}},  # tyre coefficients vary along the run
        {"runway": {"n_modes": 0, "residual_flexibility": True}},  # a flexible runway without modal states
        {"runway": {"residual_flexibility": True, "residual_pairs": 3}},  # pairs, numerators varying with the speed
        {"runway": {"coupling": "frozen", "residual_flexibility": True, "residual_pairs": 2}},  # their rate weight when frozen
    ],
)
@pytest.mark.parametrize("method", ["rk4", "rk3"])
def test_structured_runway_recursion_equals_generic_rk(over, method):
    """The production kernel (runway advanced by its exact per-mode RK recursion) against the
    generic tableau driver: the same scheme, so equal to rounding, lift-off flags included."""
    from reference_kernels import integrate_fixed

    from mcsim import kernels
    from mcsim.engine import integrate, worker_inputs

    case = load_case("landing-1.2", {**over, "duration": 1.0})
    B = 16
    plan = make_plan(case, n=B, seed=1, block=B, contact="unilateral", method=method)
    inp = worker_inputs(plan)
    Y1, rec1, _ = integrate(plan, np.arange(B), inp)
    Y1, st1, l1 = Y1.copy(), rec1.status.copy(), rec1.lifted.copy()
    h, hs = inp.sampler.sample(np.arange(B), 1)
    road = kernels.RoadTraces(np.ascontiguousarray(h.T), np.ascontiguousarray(hs.T), float(inp.sampler.x[0]), float(inp.sampler.dx))
    tab = FIXED_METHODS[method]
    rec = kernels.recording(np.empty_like(Y1))
    integrate_fixed(
        kernels.Tableau(tab.A, tab.b, tab.c),
        inp.model,
        road,
        inp.q0,
        inp.qd0,
        inp.grid.dt,
        inp.grid.n_steps,
        inp.grid.stride,
        inp.program,
        rec,
    )
    Y2, st2, l2 = rec.Y, rec.status, rec.lifted
    scale = np.abs(Y2).max(axis=(0, 2))
    rel = np.abs(Y1 - Y2).max(axis=(0, 2)) / np.where(scale > 0, scale, 1.0)
    assert rel.max() < 1e-12
    assert np.array_equal(l1, l2) and l1.sum() > 0 and np.array_equal(st1, st2)


def test_large_model_stability_limit_matches_dense():
    """Beyond 400 coordinates the guard uses ARPACK plus a 40-mode reduced model; its limit must
    equal the one from all eigenvalues."""
    from mcsim import case_to_toml
    from mcsim.engine import DENSE_EIGEN_LIMIT, model_of, stability_eigenvalues

    toml = case_to_toml(load_case("taxi-60", {"runway": {"n_modes": 600}}))
    assert model_of(toml).n > DENSE_EIGEN_LIMIT
    dense = model_of(toml).frozen_eigenvalues()
    for method in ("rk4", "rk3"):
        tab = FIXED_METHODS[method]
        assert max_stable_step(tab, stability_eigenvalues(toml)) == pytest.approx(max_stable_step(tab, dense), rel=1e-6)


def test_batches_are_bitwise_reproducible_resumable_and_sum_to_the_total(tmp_path):
    """Batch statistics (chunk c folds into batch c mod K) follow the same fixed order as the
    totals: equal across block sizes, threads and a resume, and their pooled mean and variance
    are the ensemble's."""
    case = load_case("taxi-60", {"duration": 0.5})
    ref = run_ensemble(make_plan(case, n=320, seed=3, block=64, batches=10), workers=2, progress=False)
    other = run_ensemble(make_plan(case, n=320, seed=3, block=16, batches=10), workers=1, progress=False)
    ckpt = str(tmp_path / "b.ckpt")
    plan = make_plan(case, n=320, seed=3, block=32, batches=10)
    assert run_ensemble(plan, checkpoint=ckpt, stop_after_blocks=3, progress=False) is None
    resumed = run_ensemble(plan, checkpoint=ckpt, resume=True, progress=False)
    for res in (other, resumed):
        for name in ("batch_count", "batch_mean", "batch_var", "mean", "var"):
            assert np.array_equal(getattr(ref, name), getattr(res, name)), name
    assert list(ref.batch_count) == [32] * 10
    w = ref.batch_count[:, None, None].astype(float)
    pooled_mean = (w * ref.batch_mean).sum(0) / w.sum()
    pooled_m2 = ((w - 1) * ref.batch_var + w * (ref.batch_mean - pooled_mean) ** 2).sum(0)
    assert np.allclose(pooled_mean, ref.mean, rtol=1e-12, atol=1e-14)
    scale = ref.var.max(axis=1, keepdims=True)  # at t = 0 the variances are 1e-38: rounding of the pooling
    assert np.all(np.abs(pooled_m2 / (w.sum() - 1) - ref.var) <= 1e-10 * scale)
    plain = run_ensemble(make_plan(case, n=320, seed=3, block=64), progress=False)
    assert np.array_equal(plain.var, ref.var) and plain.batch_mean is None  # batches change nothing else
    with pytest.raises(MCSimError, match="batches = 1"):
        make_plan(case, n=320, seed=3, batches=1)
