"""``mcsim bench``: the engine's speed against baselines measured in the same process.

* **engine**: :func:`mcsim.engine.run_ensemble` on taxi-60 as built in (profiles, integration,
  statistics; all cores), realisations per second.
* **(a) solve_ivp**: scipy's RK45 at ``rtol = 1e-6`` on the NumPy model, one realisation at a
  time, with the same runway trace and Hermite interpolation.
* **(b) numpy RK4**: the same fixed-step RK4 written with NumPy array operations over a whole
  block (the structured NumPy right-hand side of :class:`~mcsim.model.coupled.AircraftRunwayModel`).
* **(d) diffrax** (where installed: the ``peers`` extra): JAX, ``jax.vmap`` over a block of 256,
  a fixed-step classical RK4 at the case's step (:func:`diffrax_rk4_rate`).
* **paths**: the composed maps (:mod:`mcsim.engine.composed_maps`) against the stage kernel on every
  built-in case and on frozen taxi-60, realisations per second in the same process, steady state
  and with the maps' one-off preparation.
* **(c) NumPy exact LTI**: frozen taxi-60 propagated cell by cell by the exact matrix exponential
  of an augmented generator, in NumPy with BLAS products over a block (:func:`numpy_exact_lti_rate`).
* **n_p scaling**: the engine's cost per realisation as the runway modes go 3, 30, 300, 1000, by
  the path it chooses and by the stage kernel.
* **residual flexibility**: the engine (the path it chooses, and the stage kernel) and ``pem``
  on taxi-60 and landing-1.2 (first 4 s) at n_p = 3 without, and at n_p = 3 and 30 with
  ``runway.residual_flexibility``, as ratios to the first (:func:`residual_cost`).
* **pem** (``--pem``): wall time of ``method = "pem"`` (default channels) on every built-in case
  and on taxi-60 and landing-1.2 with an ISO 8608 class C road,
  and the batched step-map propagation against per-node kernel runs of the same tableau and
  nodes (:mod:`analytic.pem`) on taxi-60, in the same process.

The baselines are slow, so they integrate a shortened run (``--baseline-duration``) and their
rate is converted to full-length realisations (cost grows linearly with the simulated time);
the same conversion is applied to the engine's own short run, which is reported beside them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from typing import ClassVar  # module-level: the dataclass machinery of diffrax's solvers looks it up here

import numpy as np

from ..case.config import load_case
from ..engine import make_plan, run_ensemble, worker_inputs
from ..roughness.sampler import hermite_evaluate
from ..support.errors import MCSimError


def _engine_rate(case, n, workers, block=64, propagation="auto"):
    plan = make_plan(case, n=n, seed=1, block=block, propagation=propagation)
    run_ensemble(make_plan(case, n=min(n, 2 * block), seed=2, block=block, propagation=propagation), workers=workers, progress=False)
    t0 = time.perf_counter()
    run_ensemble(plan, workers=workers, progress=False)
    return n / (time.perf_counter() - t0)


def _traces(case, indices):
    plan = make_plan(case, n=max(2, len(indices)), seed=1)
    inp = worker_inputs(plan)
    h, hs = inp.sampler.sample(indices, 1)
    return inp, h, hs


def solve_ivp_rate(case, count=2, rtol=1e-6):
    """Realisations per second of RK45 one realisation at a time (for ``case``'s duration)."""
    from scipy.integrate import solve_ivp

    from ..model.coupled import build_model

    model = build_model(case)
    inp, h, hs = _traces(case, np.arange(count))
    n = model.n
    q0, qd0 = model.initial_state()
    x0, dx = inp.sampler.x[0], inp.sampler.dx
    t0 = time.perf_counter()
    for k in range(count):

        def rhs(t, y, k=k):
            x = case.contact_position(t)
            hm, hmd = model.mean_input(t)
            hr, hrp = hermite_evaluate(x0, dx, h[k], hs[k], x)
            return np.concatenate([y[n:], model.acceleration(t, y[:n], y[n:], hm + hr, hmd + case.forward_speed(t) * hrp)])

        solve_ivp(rhs, (0.0, case.duration), np.concatenate([q0, qd0]), method="RK45", rtol=rtol)
    return count / (time.perf_counter() - t0)


def numpy_rk4_rate(case, block=256):
    """Realisations per second of a NumPy-vectorised fixed-step RK4 over a block."""
    from ..model.coupled import build_model

    model = build_model(case)
    inp, h, hs = _traces(case, np.arange(block))
    n = model.n
    q0, qd0 = model.initial_state()
    x0, dx = inp.sampler.x[0], inp.sampler.dx
    dt, steps = inp.grid.dt, inp.grid.n_steps
    y = np.tile(np.concatenate([q0, qd0])[:, None], (1, block))

    def f(t, y):
        x = case.contact_position(t)
        hm, hmd = model.mean_input(t)
        hr, hrp = hermite_evaluate(x0, dx, h, hs, x)
        return np.concatenate([y[n:], model.acceleration(t, y[:n], y[n:], hm + hr, hmd + case.forward_speed(t) * hrp)])

    t0 = time.perf_counter()
    for i in range(steps):
        t = i * dt
        k1 = f(t, y)
        k2 = f(t + dt / 2, y + dt / 2 * k1)
        k3 = f(t + dt / 2, y + dt / 2 * k2)
        k4 = f(t + dt, y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return block / (time.perf_counter() - t0)


def numpy_exact_lti_rate(case, block=512, channels=None, stats: bool = False):
    """Realisations per second of a straightforward exact propagation written in NumPy, for a
    frozen, constant-speed ``case`` (a linear time-invariant system): over each profile cell the
    road input is a cubic in time, so one matrix exponential of an augmented generator (Van
    Loan) gives ``x_{i+1} = Phi x_i + Gamma P d_i`` exactly, ``d_i`` the cell's Hermite values.
    A block of realisations per BLAS product, the default channels at every cell end folded
    into sums and sums of squares (the random part from rest, as the engine's maps do).
    ``stats``: also return the channels' variance at the last cell end and its time."""
    from math import factorial

    from scipy.linalg import expm

    from ..model.channels import default_channels, output_map
    from ..model.coupled import build_model

    model = build_model(case)
    if not model.frozen or case.motion.acceleration != 0.0:
        raise ValueError("the exact-LTI baseline needs frozen coupling at constant speed")
    inp, h, hs = _traces(case, np.arange(block))
    V, dx = case.forward_speed(0.0), inp.sampler.dx
    ss = model.state_space(0.0)
    A, b = ss.A, ss.tyre_input
    N = A.shape[0]
    Tc = dx / V  # one cell in time
    S = np.diag(np.ones(3), -1)  # w = [1, tau, tau^2/2, tau^3/6], w' = S w
    aug = np.zeros((N + 4, N + 4))
    aug[:N, :N], aug[:N, N] = A, b
    aug[N:, N:] = S.T
    E = expm(aug * Tc)
    Phi, Gamma = E[:N, :N], E[:N, N:]
    # u = kt h + ct h_dot as coefficients of tau^m / m! from the cell's (h_i, s_i, h_i+1, s_i+1)
    a = V / dx
    basis = np.array([[1, 0, -3, 2], [0, dx, -2 * dx, dx], [0, 0, 3, -2], [0, 0, -dx, dx]], dtype=float)  # in s^m
    coef = np.zeros((4, 4))  # rows: tau^m / m!, columns: d
    for m in range(4):
        coef[m] += ss.tyre_stiffness * basis[:, m] * a**m * factorial(m)
        if m < 3:
            coef[m] += ss.tyre_damping * basis[:, m + 1] * (m + 1) * a ** (m + 1) * factorial(m)
    G = Gamma @ coef
    rows = output_map(model, 0.0, channels or default_channels(model)).state_space(ss)
    C = rows.C
    Dh = np.outer(rows.D, [1.0, 0.0, 0.0, 0.0]) + np.outer(rows.E, [0.0, 1.0, 0.0, 0.0]) * V  # at a cell end: h_i, h'_i
    n_cells = int(round(case.duration * V / dx))
    H, HS = np.ascontiguousarray(h.T), np.ascontiguousarray(hs.T)
    X = np.zeros((N, block))
    s1 = np.zeros((n_cells, C.shape[0]))
    s2 = np.zeros_like(s1)
    t0 = time.perf_counter()
    for i in range(n_cells):
        d = np.vstack([H[i], HS[i], H[i + 1], HS[i + 1]])
        X = Phi @ X + G @ d
        Y = C @ X + Dh @ np.vstack([H[i + 1], HS[i + 1], H[i + 1], HS[i + 1]])
        s1[i] = Y.sum(axis=1)
        s2[i] = (Y * Y).sum(axis=1)
    rate = block / (time.perf_counter() - t0)
    if stats:
        var = (s2[-1] - s1[-1] ** 2 / block) / (block - 1)
        return rate, var, n_cells * Tc
    return rate


def diffrax_rk4_rate(case, block=256, states: bool = False):
    """Realisations per second of diffrax (JAX) with ``jax.vmap`` over a block and a fixed-step
    classical RK4 at the case's step, or None when diffrax is not installed (``pip install
    'mcsim[peers]'``). The dense model (contact-free matrices plus the rank-one tyre at the moving
    contact) and the Hermite trace reading written in ``jax.numpy``; the random part from rest,
    states saved at the output times (no channels or statistics: less work than the engine
    does). Compilation is done before the clock starts. ``states``: also return the states
    ``(block, n_out, 2n)``."""
    try:
        import diffrax
        import jax
        import jax.numpy as jnp
    except ImportError:
        return None
    jax.config.update("jax_enable_x64", True)
    from ..model.coupled import build_model

    model = build_model(case)
    inp, h, hs = _traces(case, np.arange(block))
    n = model.n
    free = model.contact_free_state_space().A
    lower = jnp.asarray(free[n:])  # [-M^-1 K0, -M^-1 C0]
    Minv = jnp.asarray(model.mass_inv)
    k = jnp.asarray(model.runway.wavenumber)
    r0, r1 = model.runway_slice.start, model.runway_slice.stop
    if model.residual is not None:
        raise ValueError("the diffrax peer integrates the paper's model (runway.residual_flexibility = false)")
    kt, ct = model.tyre_stiffness, model.tyre_damping
    m = case.motion
    x0, dx, nx = float(inp.sampler.x[0]), float(inp.sampler.dx), int(inp.sampler.n)
    frozen, x_ref = bool(model.frozen), float(model.x_ref)

    def rhs(t, y, args):
        tr, ts = args
        q, qd = y[:n], y[n:]
        x = m.a0 + m.speed * t + 0.5 * m.acceleration * t * t
        V = m.speed + m.acceleration * t
        xs = x_ref if frozen else x
        psi = jnp.sin(k * xs)
        dpsi = 0.0 * psi if frozen else V * k * jnp.cos(k * xs)
        b = jnp.zeros(n).at[1].set(1.0).at[r0:r1].set(-psi)
        db = jnp.zeros(n).at[r0:r1].set(-dpsi)
        u = (x - x0) / dx
        i0 = jnp.clip(jnp.floor(u).astype(int), 0, nx - 2)
        sl = u - i0
        s2, s3 = sl * sl, sl * sl * sl
        h0, h1, g0, g1 = tr[i0], tr[i0 + 1], ts[i0], ts[i0 + 1]
        hr = (2 * s3 - 3 * s2 + 1) * h0 + (s3 - 2 * s2 + sl) * dx * g0 + (-2 * s3 + 3 * s2) * h1 + (s3 - s2) * dx * g1
        hp = (6 * s2 - 6 * sl) / dx * h0 + (3 * s2 - 4 * sl + 1) * g0 + (-6 * s2 + 6 * sl) / dx * h1 + (3 * s2 - 2 * sl) * g1
        F = kt * (b @ q - hr) + ct * (b @ qd + db @ q - V * hp)
        return jnp.concatenate([qd, lower @ y - Minv @ b * F])

    class RK4(diffrax.AbstractERK):
        tableau: ClassVar[diffrax.ButcherTableau] = diffrax.ButcherTableau(
            c=np.array([0.5, 0.5, 1.0]),
            b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.zeros(4),
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
        )
        interpolation_cls: ClassVar = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

        def order(self, terms):
            return 4

    t_out = jnp.asarray(inp.grid.t)
    dt, steps = inp.grid.dt, inp.grid.n_steps

    def one(tr, ts):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(rhs),
            RK4(),
            t0=0.0,
            t1=float(inp.grid.t[-1]),
            dt0=dt,
            y0=jnp.zeros(2 * n),
            args=(tr, ts),
            saveat=diffrax.SaveAt(ts=t_out),
            stepsize_controller=diffrax.ConstantStepSize(),
            max_steps=steps + 16,
        )
        return sol.ys

    run = jax.jit(jax.vmap(one))
    H, HS = jnp.asarray(h), jnp.asarray(hs)
    run(H, HS).block_until_ready()  # compile
    t0 = time.perf_counter()
    ys = run(H, HS).block_until_ready()
    rate = block / (time.perf_counter() - t0)
    return (rate, np.asarray(ys)) if states else rate


def matrix_product_rate(workers=None, size: int = 1024, rounds: int = 5) -> float:
    """The machine's matrix-product rate (flop/s): NumPy's BLAS ``dgemm`` of two ``size``-square
    matrices on ``workers`` threads (default: the cores), best of ``rounds``."""
    from threadpoolctl import threadpool_limits

    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((size, size)), rng.standard_normal((size, size))
    best = np.inf
    with threadpool_limits(limits=workers or os.cpu_count() or 1, user_api="blas"):
        a @ b
        for _ in range(rounds):
            t0 = time.perf_counter()
            a @ b
            best = min(best, time.perf_counter() - t0)
    return 2.0 * size**3 / best


def map_flops(case) -> float:
    """Floating-point operations of one realisation of ``case`` by the composed maps, the
    products only: per output interval ``R x`` and ``M d`` and the output rows ``C x``, ``D d``
    (the maps skip zero weights, so their non-zeros count)."""
    inp = worker_inputs(make_plan(case, n=2, seed=1, propagation="maps"))
    m = inp.composed
    return 2.0 * float(np.count_nonzero(m.R) + np.count_nonzero(m.M) + m.ncols.sum() * m.C.shape[0] + np.count_nonzero(m.D))


def preparation_seconds(names=None, workers=None) -> dict:
    """Preparation of each case's plan before its first realisation (model, stability guard,
    sampler, deterministic response, maps), as a fresh process pays it: every cache cleared
    (the kernels stay compiled)."""
    from ..case.builtin import builtin_case_names
    from ..engine import preparation
    from ..kernels.step_maps import forget_kept_maps
    from ..model.wing import _cached_wing_modes

    make_plan(load_case("taxi-40", {"duration": 0.5}), n=2, seed=1)  # kernels loaded
    out = {}
    for name in names or builtin_case_names():
        preparation._prepared.cache_clear()
        preparation.model_of.cache_clear()
        preparation.stability_eigenvalues.cache_clear()
        _cached_wing_modes.cache_clear()
        forget_kept_maps()  # landings of other sink speeds compose the same maps
        t0 = time.perf_counter()
        make_plan(load_case(name), n=64, seed=1)
        out[name] = time.perf_counter() - t0
    return out


def block_profile(case_name: str = "taxi-60", block: int = 64, rounds: int = 7) -> dict:
    """Where a block's time goes on one thread (ms, best of ``rounds``): the runway traces (the
    draws, and their transform), the map kernel with its outputs stored, the moments' pass over
    them, the whole block as a plain run makes it (the moments folded in the kernel), and a block
    of the kernel calls a thread makes (``fold_group`` blocks at once, up to 4; per block)."""
    from ..engine import worker
    from ..ensemble.stats import block_moments

    plan = make_plan(load_case(case_name), n=8 * block, seed=1, block=block)
    inp = worker_inputs(plan)
    idx = plan.block_indices(1)
    worker.run_block(plan, 0, inp)

    def best(f) -> float:
        out = np.inf
        for _ in range(rounds):
            t0 = time.perf_counter()
            f()
            out = min(out, time.perf_counter() - t0)
        return 1e3 * out

    z = np.empty((len(idx), 2, inp.sampler.n_fft // 2 + 1))
    draws = best(lambda: [inp.sampler.standard_normals(int(k), plan.seed) for k in idx])
    for j, k in enumerate(idx):
        z[j] = inp.sampler.standard_normals(int(k), plan.seed)
    transform = best(lambda: inp.sampler.homogeneous(z))
    traces = best(lambda: inp.sampler.sample(idx, plan.seed))
    stored = best(lambda: worker.integrate(plan, idx, inp, check_finite=False))
    Y, rec, _ = worker.integrate(plan, idx, inp, check_finite=False)
    ok = rec.status == 0
    flags = (rec.liftoff, rec.lifted, inp.cov_rows, inp.cov2_rows, inp.coarse, rec.stops, rec.stopped)
    moments = best(lambda: block_moments(Y, ok, *flags))
    whole = best(lambda: worker.run_block(plan, 2, inp))
    group = worker.fold_group(plan, inp)
    calls = list(range(4, 4 + min(group, 4)))  # the blocks a thread runs in one kernel call
    grouped = best(lambda: worker.run_blocks(plan, calls, inp)) / len(calls)
    return {
        "case": case_name,
        "block": block,
        "fft_length": inp.sampler.n_fft,
        "draws_ms": draws,
        "transform_ms": transform,
        "traces_ms": traces,
        "map_kernel_ms": stored - traces,
        "stored_moments_ms": moments,
        "block_ms": whole,
        "fold_group": group,
        "grouped_block_ms": grouped,
    }


def path_rates(case, n: int, workers=None, block=64) -> dict:
    """The engine's realisations per second by each propagation on ``case``, in this process:
    ``{"maps", "stages", "maps_with_preparation", "preparation_s"}``; steady state (kernels
    compiled, the plan's maps built) unless stated."""
    from ..engine import preparation
    from ..kernels.step_maps import forget_kept_maps

    out = {}
    for how in ("stages", "maps"):
        run_ensemble(make_plan(case, n=2 * block, seed=2, block=block, propagation=how), workers=workers, progress=False)
        preparation._prepared.cache_clear()  # the preparation once more, timed
        forget_kept_maps()
        t0 = time.perf_counter()
        plan = make_plan(case, n=n, seed=1, block=block, propagation=how)
        t1 = time.perf_counter()
        run_ensemble(plan, workers=workers, progress=False)
        t2 = time.perf_counter()
        out[how] = n / (t2 - t1)
        out[f"{how}_with_preparation"] = n / (t2 - t0)
        out[f"{how}_preparation_s"] = t1 - t0
    return out


def oleo_rates(n: int = 512, workers=None, duration: float = 5.0, rounds: int = 3) -> dict:
    """The stage kernel's realisations per second on taxi-60 with the oleo strut and with the
    paper's linear gear (same step, contact, channels), interleaved in this process, best of
    ``rounds``: the cost of the strut's force law and its stop bookkeeping."""
    cases = {gear: load_case(name, {"duration": duration}) for gear, name in (("linear", "taxi-60"), ("oleo", "taxi-60-oleo"))}
    best = dict.fromkeys(cases, 0.0)
    for case in cases.values():  # compile and prepare
        run_ensemble(make_plan(case, n=64, seed=2, propagation="stages"), workers=workers, progress=False)
    for _ in range(rounds):
        for gear, case in cases.items():
            plan = make_plan(case, n=n, seed=1, propagation="stages")
            t0 = time.perf_counter()
            run_ensemble(plan, workers=workers, progress=False)
            best[gear] = max(best[gear], n / (time.perf_counter() - t0))
    return {"linear": best["linear"], "oleo": best["oleo"], "oleo_vs_linear": best["oleo"] / best["linear"], "duration": duration}


def np_scaling(base, modes=(3, 30, 300, 1000), n=256, duration=2.0, workers=None):
    """Engine seconds per realisation (for ``duration`` of simulated time) per runway mode count,
    by the path it chooses and by the stage kernel: ``{n_p: (auto, stages, chosen path)}``."""
    out = {}
    for n_p in modes:
        case = load_case(base, {"runway": {"n_modes": n_p}, "duration": duration})
        auto = make_plan(case, n=2, seed=1).propagation
        out[n_p] = (1.0 / _engine_rate(case, n, workers), 1.0 / _engine_rate(case, n, workers, propagation="stages"), auto)
    return out


def residual_cost(
    cases=("taxi-60", "landing-1.2"),
    variants=((3, False), (3, True), (30, True), (3, True, 4), (3, True, 5)),
    n=1000,
    duration=4.0,
    workers=None,
):
    """Cost of residual flexibility: per case and ``(n_p, residual[, pairs])``, realisations
    per second of the engine by the path it chooses and by the stage kernel, and the seconds of
    ``pem`` (default channels), all on the first ``duration`` seconds (the pairs' fit, kept per
    case, is paid once before the timings)."""
    from ..analytic.pem import pem_statistics

    out: dict = {}
    for name in cases:
        rows = {}
        for n_p, residual, *more in variants:
            pairs = more[0] if more else 0
            runway = {"n_modes": n_p, "residual_flexibility": residual, "residual_pairs": pairs}
            case = load_case(name, {"duration": duration, "runway": runway})
            pem_statistics(load_case(name, {"duration": 0.2, "runway": runway}))
            make_plan(case, n=2, seed=1)  # the pairs' fit for this motion, outside the timings
            t0 = time.perf_counter()
            pem_statistics(case)
            label = f"{n_p}{'+residual' if residual else ''}{f'+{pairs} pairs' if pairs else ''}"
            rows[label] = {
                "path": make_plan(case, n=2, seed=1).propagation,
                "engine_rate": _engine_rate(case, n, workers),
                "stages_rate": _engine_rate(case, n, workers, propagation="stages"),
                "pem_s": time.perf_counter() - t0,
            }
        base = next(iter(rows.values()))
        for r in rows.values():
            r["engine_cost_ratio"] = base["engine_rate"] / r["engine_rate"]
            r["stages_cost_ratio"] = base["stages_rate"] / r["stages_rate"]
            r["pem_cost_ratio"] = r["pem_s"] / base["pem_s"]
        out[name] = rows
    return out


def memory_study(base="taxi-60", counts=(1000, 100000), duration=1.0):
    """Peak resident memory (MiB) of ``mcsim run`` at each count, each in a fresh process."""
    import tempfile

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in counts:
            toml = os.path.join(tmp, "case.toml")
            with open(toml, "w") as fh:
                fh.write(f'base = "{base}"\nduration = {duration}\n')
            # the child's own peak: VmHWM belongs to the process image (reset by exec), while
            # ru_maxrss carries the parent's resident size at fork over into the child
            code = (
                "import resource, sys\nfrom mcsim.cli.commands import main\n"
                "try:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
                "try:\n    hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]\n"
                "except OSError:\n    hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
                "print(hwm)"
            )
            proc = subprocess.run(
                [sys.executable, "-c", code, "run", toml, "--n", str(n), "-o", os.path.join(tmp, f"r{n}.h5"), "-q"],
                capture_output=True,
                text=True,
            )
            if proc.returncode != 0:
                raise RuntimeError(proc.stderr)
            out[n] = int(proc.stdout.strip().splitlines()[-1]) / 1024.0
    return out


def pem_study(cases=None, baseline_duration=20.0) -> dict:
    """Seconds and wavenumber nodes of ``method = "pem"`` per built-in case, and the speed of
    the batched maps over per-node runs (same nodes, same tableau) on taxi-60 cut to
    ``baseline_duration`` seconds."""
    from mcsim.analytic.pem import pem_statistics

    from ..case.builtin import paper_case_names

    pem_statistics(load_case("taxi-60", {"duration": 0.2}))  # compile the kernels first
    out = {"pem_seconds": {}, "pem_nodes": {}}
    iso = {"profile": {"psd": {"kind": "iso8608", "road_class": "C"}}}
    runs = [(name, {}) for name in (cases or paper_case_names())]
    if cases is None:  # the Gauss-Legendre quadrature of the ISO 8608 roads, short and long
        runs += [(f"{name}/iso-C", iso) for name in ("taxi-60", "landing-1.2")]
    for label, over in runs:
        t0 = time.perf_counter()
        res = pem_statistics(load_case(label.split("/")[0], over))
        out["pem_seconds"][label] = time.perf_counter() - t0
        out["pem_nodes"][label] = res.attrs["wavenumber_nodes"]
    short = load_case("taxi-60", {"duration": baseline_duration})
    seconds = {}
    for how in ("maps", "runs"):
        t0 = time.perf_counter()
        pem_statistics(short, propagation=how)
        seconds[how] = time.perf_counter() - t0
    out["pem_baseline_duration"] = baseline_duration
    out["pem_maps_speedup_vs_runs"] = seconds["runs"] / seconds["maps"]
    return out


def run_bench(
    *, n=2000, baseline_duration=1.0, workers=None, scaling=True, memory=False, pem=False, paths=True, paths_n=1000, residual=True
) -> dict:
    """All benchmark figures as a dictionary (see the module docstring)."""
    full = load_case("taxi-60")
    short = load_case("taxi-60", {"duration": baseline_duration})
    scale = baseline_duration / full.duration
    res = {
        "case": "taxi-60",
        "duration": full.duration,
        "dt": full.dt,
        "cores": os.cpu_count(),
        "baseline_duration": baseline_duration,
    }
    res["engine_rate"] = _engine_rate(full, n, workers)
    res["matrix_product_rate"] = matrix_product_rate(workers)
    res["map_flops_per_realisation"] = map_flops(full)
    res["engine_matrix_fraction"] = res["engine_rate"] * res["map_flops_per_realisation"] / res["matrix_product_rate"]
    res["preparation_s"] = preparation_seconds(workers=workers)
    res["block_profile"] = block_profile()
    res["engine_rate_short"] = _engine_rate(short, n, workers) * scale
    res["solve_ivp_rate"] = solve_ivp_rate(short) * scale
    res["numpy_rk4_rate"] = numpy_rk4_rate(short) * scale
    peer = diffrax_rk4_rate(short)
    if peer is not None:
        import diffrax

        res["diffrax_rk4_rate"] = peer * scale
        res["diffrax_version"] = diffrax.__version__
        res["speedup_vs_diffrax"] = res["engine_rate"] / res["diffrax_rk4_rate"]
    res["speedup_vs_solve_ivp"] = res["engine_rate"] / res["solve_ivp_rate"]
    res["speedup_vs_numpy_rk4"] = res["engine_rate"] / res["numpy_rk4_rate"]
    if paths:
        from ..case.builtin import paper_case_names

        res["paths_n"] = paths_n
        res["paths"] = {name: path_rates(load_case(name), paths_n, workers) for name in paper_case_names()}
        frozen = load_case("taxi-60", {"runway": {"coupling": "frozen"}})
        res["paths"]["taxi-60/frozen"] = path_rates(frozen, paths_n, workers)
        res["numpy_exact_lti_rate"] = numpy_exact_lti_rate(frozen)
    res["oleo_stages"] = oleo_rates(workers=workers)
    if scaling:
        cost = np_scaling("taxi-60", workers=workers)
        res["cost_per_realisation_s"] = {str(k): v[0] for k, v in cost.items()}
        res["cost_ratio_vs_np3"] = {str(k): v[0] / cost[3][0] for k, v in cost.items()}
        res["cost_path"] = {str(k): v[2] for k, v in cost.items()}
        res["cost_per_realisation_stages_s"] = {str(k): v[1] for k, v in cost.items()}
        res["cost_ratio_stages_vs_np3"] = {str(k): v[1] / cost[3][1] for k, v in cost.items()}
    if residual:
        res["residual_cost"] = residual_cost(workers=workers)
    if memory:
        mem = memory_study()
        res["peak_rss_mib"] = {str(k): v for k, v in mem.items()}
    if pem:
        res.update(pem_study())
    return res


def format_table(res: dict) -> str:
    lines = [
        f"mcsim bench: {res['case']}, {res['duration']:g} s at dt = {res['dt']:g} s, "
        f"{res['cores']} cores (baselines on {res['baseline_duration']:g} s, scaled to full runs)",
        f"  engine (all cores)         {res['engine_rate']:10.1f} realisations/s",
        f"    its map products at {res['engine_rate'] * res['map_flops_per_realisation'] / 1e9:.2f} GFLOP/s: "
        f"{100 * res['engine_matrix_fraction']:.0f} % of this machine's matrix-product rate "
        f"({res['matrix_product_rate'] / 1e9:.1f} GFLOP/s, dgemm 1024^2)",
        "  preparation before the first realisation (fresh caches): "
        + ", ".join(f"{k} {v:.2f} s" for k, v in res["preparation_s"].items()),
        "  a block of {block} on one thread (ms): traces {traces_ms:.1f} (draws {draws_ms:.1f}, transform of "
        "length {fft_length} {transform_ms:.1f}), map kernel {map_kernel_ms:.1f}, moments of stored outputs "
        "{stored_moments_ms:.1f}; the whole block, moments folded in the kernel: {block_ms:.1f}; "
        "per block in a thread's calls of {fold_group} blocks: {grouped_block_ms:.1f}".format(**res["block_profile"]),
        f"  engine, short run          {res['engine_rate_short']:10.1f} realisations/s",
        f"  (a) solve_ivp RK45 1e-6    {res['solve_ivp_rate']:10.4f} realisations/s   "
        f"engine is {res['speedup_vs_solve_ivp']:9.0f} x faster",
        f"  (b) numpy RK4, block 256   {res['numpy_rk4_rate']:10.3f} realisations/s   "
        f"engine is {res['speedup_vs_numpy_rk4']:9.1f} x faster",
    ]
    if "diffrax_rk4_rate" in res:
        lines.append(
            f"  (d) diffrax {res['diffrax_version']} RK4, vmap 256 {res['diffrax_rk4_rate']:10.3f} realisations/s   "
            f"engine is {res['speedup_vs_diffrax']:9.1f} x faster"
        )
    else:
        lines.append("  (d) diffrax: not installed (pip install 'mcsim[peers]')")
    if "paths" in res:
        lines.append(f"  composed maps against the stage kernel, N = {res['paths_n']} (realisations/s; same process):")
        for k, v in res["paths"].items():
            lines.append(
                f"    {k:<16} maps {v['maps']:7.0f}  stages {v['stages']:6.0f}  {v['maps'] / v['stages']:5.2f} x"
                f"   with the maps' preparation ({v['maps_preparation_s']:.2f} s): {v['maps_with_preparation'] / v['stages']:5.2f} x"
            )
        frozen = res["paths"]["taxi-60/frozen"]["maps"]
        lines.append(
            f"  (c) NumPy exact-LTI cell propagation, frozen taxi-60, block 512: {res['numpy_exact_lti_rate']:7.0f} realisations/s"
            f"   maps are {frozen / res['numpy_exact_lti_rate']:.2f} x faster"
        )
    if "oleo_stages" in res:
        o = res["oleo_stages"]
        lines.append(
            f"  stage kernel with the oleo strut, taxi-60-oleo ({o['duration']:g} s runs): {o['oleo']:7.0f} realisations/s, "
            f"linear gear {o['linear']:7.0f}: {o['oleo_vs_linear']:.2f} x"
        )
    if "cost_ratio_vs_np3" in res:
        lines.append("  cost per realisation (2 s runs) by runway modes n_p (the chosen path; the stage kernel):")
        for k, v in res["cost_ratio_vs_np3"].items():
            st = res.get("cost_ratio_stages_vs_np3", {}).get(k)
            path = res.get("cost_path", {}).get(k, "")
            lines.append(
                f"    n_p = {k:>5}: {1e3 * res['cost_per_realisation_s'][k]:9.3f} ms   {v:6.2f} x n_p = 3 ({path})"
                + (f";  stages {1e3 * res['cost_per_realisation_stages_s'][k]:9.3f} ms {st:6.2f} x" if st is not None else "")
            )
    if "residual_cost" in res:
        lines += residual_cost_lines(res["residual_cost"])
    if "peak_rss_mib" in res:
        lines.append(
            "  peak memory of `mcsim run` (1 s runs): " + ", ".join(f"N = {k}: {v:.0f} MiB" for k, v in res["peak_rss_mib"].items())
        )
    if "pem_seconds" in res:
        lines.append('  method = "pem" (default channels), wall time and wavenumber nodes:')
        for k, v in res["pem_seconds"].items():
            lines.append(f"    {k:<18} {v:7.1f} s   {res['pem_nodes'][k]:6d} nodes")
        lines.append(
            f"  pem step maps vs per-node runs ({res['pem_baseline_duration']:g} s taxi-60): "
            f"{res['pem_maps_speedup_vs_runs']:.1f} x faster"
        )
    return "\n".join(lines)


def residual_cost_lines(cost: dict) -> list[str]:
    """The table of :func:`residual_cost`, one line per case and variant."""
    lines = ["  residual flexibility (first 4 s; cost against n_p = 3 without it, same process):"]
    for name, rows in cost.items():
        for k, r in rows.items():
            lines.append(
                f"    {name:<12} n_p = {k:<19} engine {r['engine_rate']:7.0f}/s {r['engine_cost_ratio']:5.2f} x ({r['path']})"
                f"   stages {r['stages_rate']:6.0f}/s {r['stages_cost_ratio']:5.2f} x"
                f"   pem {r['pem_s']:6.2f} s {r['pem_cost_ratio']:5.2f} x"
            )
    return lines


def record_results(res: dict, prefix: str, folder: str) -> str:
    """Write ``res`` with the machine and date as ``folder/PREFIX-DATE.json``, or as
    ``PREFIX-DATEb.json``, ``c``, ... when that day already has one (an earlier measurement is
    never written over); returns the path (the benchmarks/ scripts keep what they measured this way)."""
    import datetime
    import platform
    import tempfile

    res["machine"] = {
        "processor": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }
    res["date"] = datetime.date.today().isoformat()
    os.makedirs(folder, exist_ok=True)
    text = json.dumps(res, indent=2)
    fd, tmp = tempfile.mkstemp(prefix=f".{prefix}-", suffix=".part", dir=folder)
    try:
        with os.fdopen(fd, "w") as fh:  # written whole first: a full disk leaves no partial result
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        for suffix in ["", *"bcdefghijklmnopqrstuvwxyz"]:
            out = os.path.join(folder, f"{prefix}-{res['date']}{suffix}.json")
            try:
                os.link(tmp, out)  # exclusive: two benchmarks at once take two names
                return out
            except FileExistsError:
                continue
            except OSError:  # a file system without hard links: an exclusive open instead
                try:
                    with open(out, "x") as fh:
                        fh.write(text)
                    return out
                except FileExistsError:
                    continue
        raise MCSimError(f"results folder {folder}: {prefix} already has 26 results dated {res['date']}")
    finally:
        os.remove(tmp)


def main_json(res: dict) -> str:
    return json.dumps(res, indent=2)
