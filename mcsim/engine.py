"""Monte Carlo ensembles: plan, block worker, ordered reduction, checkpoints, parallel drivers.

* :class:`RunPlan` is the complete, picklable description of a run (the resolved case as TOML,
  seed, count, method, contact, channels, output grid). A worker needs nothing else: it rebuilds
  the model once per process (:func:`prepare`, cached) and integrates blocks of realisations.
* :func:`run_block` draws the block's runway traces (realisation ``k`` from its own stream
  ``SeedSequence([k, seed])``), integrates them in one Numba kernel call and returns the moments
  of each canonical chunk (:mod:`mcsim.stats`).
* :func:`run_ensemble` schedules blocks on threads (default: all cores) or on a Dask cluster,
  folds chunk moments strictly in index order, and writes a checksummed checkpoint every few
  blocks (atomic rename, the ``chunks_done`` counter written last). ``resume=True`` verifies the
  checkpoint in full and continues: the result equals an uninterrupted run bit for bit.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import sys
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from . import kernels
from .channels import parse_pairs, physical_outputs, select_channels
from .config import Case, case_to_toml, loads_case
from .errors import MCSimError
from .model import AircraftRunwayModel, build_model
from .profiles import case_sampler
from .stats import CHUNK, EnsembleMoments, chunk_moments
from .tableaus import ADAPTIVE_METHODS, FIXED_METHODS, max_stable_step

__all__ = ["RunPlan", "make_plan", "prepare", "run_block", "run_ensemble", "default_channels",
           "MCSimWarning", "CONTACTS", "METHODS"]

CONTACTS = ("linear", "unilateral")
METHODS = tuple(FIXED_METHODS) + tuple(ADAPTIVE_METHODS)
DEFAULT_OUTPUT_DT = 0.01  # s
_INPUT_RESOLUTION = 0.63  # warn beyond omega_in dt: fewer than 10 steps per shortest input period


class MCSimWarning(UserWarning):
    """A run that will proceed but whose numbers the user should doubt."""


@dataclass(frozen=True)
class RunPlan:
    """Everything a run needs; equal plans give bitwise-equal results."""

    case_toml: str
    n: int
    seed: int
    block: int = 64
    method: str = "rk4"
    contact: str = "linear"
    channels: tuple = ()
    output_dt: float = DEFAULT_OUTPUT_DT
    cov_pairs: tuple = ()
    cov2_pairs: tuple = ()
    cov2_dt: float = 0.0
    trajectories: int = 0
    rtol: float = 1e-7
    atol: float = 1e-10
    max_steps: int = 2_000_000

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @property
    def n_blocks(self) -> int:
        return -(-self.n // self.block)

    def block_indices(self, b: int) -> np.ndarray:
        return np.arange(b * self.block, min(self.n, (b + 1) * self.block))


def default_channels(model: AircraftRunwayModel) -> list[str]:
    """Every vehicle coordinate's disp, vel, acc; the first three runway modes'; all physical outputs."""
    out = []
    keep = set(model.coordinates[: model.n_vehicle]) | set(model.coordinates[model.n_vehicle:][:3])
    for c in model.coordinates:
        if c in keep:
            out += [f"{c}.disp", f"{c}.vel", f"{c}.acc"]
    return out + physical_outputs(model)


def _check_int(name, value, lo, hint=""):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise MCSimError(f"{name} = {value!r}: accepted an integer >= {lo}{hint}")
    return int(value)


def make_plan(case: Case, *, n: int, seed: int, block: int = 64, method: str = "rk4",
              contact: str = "linear", channels=None, output_dt: float | None = None,
              cov_pairs=(), cov2_pairs=(), cov2_dt: float = 0.0, trajectories: int = 0,
              rtol: float = 1e-7, atol: float = 1e-10, max_steps: int = 2_000_000) -> RunPlan:
    """Validate a run's settings and resolve its defaults into a :class:`RunPlan`.

    ``channels`` may hold exact names or shell patterns (``wingL.*``); ``block`` is rounded up
    to a whole number of ``CHUNK`` realisations.
    """
    n = _check_int("n", n, 2, " (variances need two realisations)")
    from .roughness import check_seed

    seed = check_seed(seed)
    block = _check_int("block", block, 1)
    block = -(-block // CHUNK) * CHUNK
    if method not in METHODS:
        raise MCSimError(f"method = {method!r}: accepted one of {', '.join(METHODS)}")
    if contact not in CONTACTS:
        raise MCSimError(f"contact = {contact!r}: accepted one of {', '.join(CONTACTS)}")
    trajectories = _check_int("trajectories", trajectories, 0)
    model = _model(case_to_toml(case))
    chosen = select_channels(model, channels) if channels else default_channels(model)
    output_dt = DEFAULT_OUTPUT_DT if output_dt is None else output_dt
    if not (math.isfinite(output_dt) and output_dt > 0):
        raise MCSimError(f"output_dt = {output_dt!r}: accepted a number > 0 (s)")
    for name, v in (("rtol", rtol), ("atol", atol)):
        if not (math.isfinite(v) and v > 0):
            raise MCSimError(f"{name} = {v!r}: accepted a number > 0")
    if cov2_pairs and not (math.isfinite(cov2_dt) and cov2_dt > 0):
        raise MCSimError(f"cov2_dt = {cov2_dt!r}: accepted a number > 0 (s) when two-time pairs are asked")
    plan = RunPlan(case_toml=case_to_toml(case), n=n, seed=seed, block=block, method=method,
                   contact=contact, channels=tuple(chosen), output_dt=float(output_dt),
                   cov_pairs=parse_pairs(cov_pairs, chosen, "covariance"),
                   cov2_pairs=parse_pairs(cov2_pairs, chosen, "two-time covariance"),
                   cov2_dt=float(cov2_dt), trajectories=min(trajectories, n), rtol=float(rtol),
                   atol=float(atol), max_steps=_check_int("max_steps", max_steps, 1))
    prepare(plan)  # the stability guard and warnings fire here, before any work
    return plan


# ------------------------------------------------------------------------------------------
# per-process preparation (cached: each Dask worker or thread reuses it)


@functools.lru_cache(maxsize=8)
def _model(case_toml: str) -> AircraftRunwayModel:
    return build_model(loads_case(case_toml))


_DENSE_EIGEN_LIMIT = 400  # coordinates; beyond, a dense eigen-decomposition takes seconds to minutes


@functools.lru_cache(maxsize=8)
def _eigenvalues(case_toml: str) -> np.ndarray:
    """Eigenvalues that decide the fixed-step stability limit (frozen system at x_ref).

    Up to ``_DENSE_EIGEN_LIMIT`` coordinates: all of them. Beyond: the 16 of largest magnitude
    of the full system (ARPACK on the structured O(n) operator) together with all eigenvalues of
    the same model truncated to 40 runway modes, which holds the vehicle's lightly damped modes
    near the imaginary axis.
    """
    import dataclasses

    from scipy.sparse.linalg import LinearOperator, eigs

    from .model import frozen_variant

    model = _model(case_toml)
    if model.n <= _DENSE_EIGEN_LIMIT:
        return model.frozen_eigenvalues()
    frozen = frozen_variant(model)
    n = model.n
    base = frozen.acceleration(0.0, np.zeros(n), np.zeros(n))  # the constant loads

    def matvec(x):
        x = np.asarray(x).ravel()
        return np.concatenate([x[n:], frozen.acceleration(0.0, x[:n], x[n:]) - base])

    op = LinearOperator((2 * n, 2 * n), matvec=matvec, dtype=float)
    big = eigs(op, k=16, which="LM", return_eigenvectors=False, tol=1e-8)
    case = model.case
    reduced = dataclasses.replace(case, runway=dataclasses.replace(case.runway, n_modes=40,
                                                                   x_ref=model.x_ref))
    small = build_model(reduced).frozen_eigenvalues()
    return np.concatenate([big, small])


def kernel_arrays(model: AircraftRunwayModel, contact: str) -> dict:
    """The model in the kernels' layout (see :mod:`mcsim.kernels`)."""
    Minv = model.vehicle_mass_inv
    case = model.case
    mp = model.mean_profile
    poly = mp._poly
    m = case.motion
    ac = case.aircraft
    scal = np.zeros(15)
    scal[:13] = [model.tyre_stiffness, model.tyre_damping, model.moving_load, model.gear_load,
                 ac.strut_stiffness, ac.strut_damping, model.x_ref, m.a0, m.speed, m.acceleration,
                 case.profile.mean.amplitude, mp._k, float(mp.height(m.a0))]
    return dict(
        MC=np.ascontiguousarray(Minv @ model.vehicle_damping),
        MK=np.ascontiguousarray(Minv @ model.vehicle_stiffness),
        mz2=np.ascontiguousarray(Minv[:, model.Z2]),
        ml=Minv @ model.lift_vector,
        rc=model.runway_damping / model.runway_mass,
        rk=model.runway_stiffness / model.runway_mass,
        rinv=1.0 / model.runway_mass,
        kw=model.runway.wavenumber.copy(),
        scal=scal,
        flags=np.array([1 if model.frozen else 0, 1 if contact == "unilateral" else 0], dtype=np.int64),
        hp=np.asarray(poly, dtype=float),
        hdp=np.asarray(mp._dpoly, dtype=float),
    )


def runway_propagator(tab, dt: float, rk: np.ndarray, rc: np.ndarray):
    """The tableau applied to each runway mode ``z' = A_j z + e u`` (``A_j = [[0, 1], [-k_j, -c_j]]``,
    ``e = [0, 1]``): stage states ``z_i = M_i z_n + sum_{l<i} W_il u_l`` and the step
    ``z_{n+1} = P z_n + sum_i Q_i u_i``. Returns ``(M (s,np,2,2), W (s,s,np,2), P (np,2,2), Q (s,np,2))``.
    """
    s, n_p = tab.stages, rk.size
    Aj = np.zeros((n_p, 2, 2))
    Aj[:, 0, 1] = 1.0
    Aj[:, 1, 0] = -rk
    Aj[:, 1, 1] = -rc
    e = np.array([0.0, 1.0])
    M = np.zeros((s, n_p, 2, 2))
    W = np.zeros((s, s, n_p, 2))
    kM = np.zeros((s, n_p, 2, 2))     # stage derivative k_i = kM_i z_n + sum_l kW_il u_l + e u_i
    kW = np.zeros((s, s, n_p, 2))
    eye = np.broadcast_to(np.eye(2), (n_p, 2, 2))
    for i in range(s):
        M[i] = eye + dt * np.einsum("l,ljab->jab", tab.A[i, :i], kM[:i]) if i else eye
        for l in range(i):
            W[i, l] = dt * (np.einsum("m,mjb->jb", tab.A[i, l + 1:i], kW[l + 1:i, l]) + tab.A[i, l] * e)
        kM[i] = Aj @ M[i]
        for l in range(i):
            kW[i, l] = np.einsum("jab,jb->ja", Aj, W[i, l])
    P = eye + dt * np.einsum("i,ijab->jab", tab.b, kM)
    Q = np.zeros((s, n_p, 2))
    for l in range(s):
        Q[l] = dt * (np.einsum("i,ijb->jb", tab.b[l + 1:], kW[l + 1:, l]) + tab.b[l] * e)
    return M, W, P, Q


def channel_program(model: AircraftRunwayModel, names) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Channel names as (type, index, weights) for :func:`mcsim.kernels.record`."""
    from .channels import output_map

    coord = {c: i for i, c in enumerate(model.coordinates)}
    types, idx, rows = [], [], []
    for name in names:
        head, _, suffix = name.rpartition(".")
        if head in coord and suffix in ("disp", "vel", "acc"):
            types.append({"disp": kernels.CH_DISP, "vel": kernels.CH_VEL, "acc": kernels.CH_ACC}[suffix])
            idx.append(coord[head])
        elif name == "tyre.force":
            types.append(kernels.CH_TYRE)
            idx.append(0)
        elif name == "strut.force":
            types.append(kernels.CH_STRUT)
            idx.append(0)
        elif name == "runway.contact.disp":
            types.append(kernels.CH_CONTACT)
            idx.append(0)
        else:  # tip deflections and root moments: fixed weights on the vehicle coordinates
            row = output_map(model, 0.0, [name]).disp[0, : model.n_vehicle]
            types.append(kernels.CH_WEIGHTED)
            idx.append(len(rows))
            rows.append(row)
    W = np.array(rows) if rows else np.zeros((0, model.n_vehicle))
    return np.array(types, dtype=np.int64), np.array(idx, dtype=np.int64), W.reshape(-1, model.n_vehicle)


@dataclass
class Prepared:
    """The driver's preparation: the model, the workers' inputs (whose fields it exposes as its
    own) and the warnings to issue."""

    model: AircraftRunwayModel
    inputs: "WorkerInputs"
    warnings: list = field(default_factory=list)

    def __getattr__(self, name):
        if name == "inputs":  # not yet set (unpickling)
            raise AttributeError(name)
        return getattr(self.inputs, name)


@functools.lru_cache(maxsize=8)
def _prepared(plan_json: str) -> Prepared:
    plan = RunPlan(**{k: (tuple(tuple(x) if isinstance(x, list) else x for x in v)
                          if isinstance(v, list) else v) for k, v in json.loads(plan_json).items()})
    model = _model(plan.case_toml)
    case = model.case
    T = case.duration
    stride = max(1, int(round(plan.output_dt / case.dt)))
    n_steps = stride * int(math.ceil(T / (stride * case.dt) - 1e-9))
    dt = T / n_steps
    notes = []
    if plan.method in FIXED_METHODS:
        limit = max_stable_step(FIXED_METHODS[plan.method], _eigenvalues(plan.case_toml))
        if dt > limit:
            lam = _eigenvalues(plan.case_toml)
            raise MCSimError(
                f"dt = {case.dt:g} s is beyond the stability limit of {plan.method} for this case's "
                f"fastest eigenvalue (|lambda| = {np.abs(lam).max():.6g} 1/s); accepted dt <= {limit:.6g} s")
    # the contact stretch the traces must cover
    x_lo, x_hi = case.contact_range()
    sampler = case_sampler(case, x_start=x_lo, x_end=x_hi)
    if sampler.n < 2:
        sampler = case_sampler(case, x_start=x_lo, x_end=x_lo + sampler.dx)
    v_max = max(abs(case.forward_speed(0.0)), abs(case.forward_speed(T)))   # V is linear in t
    omega_in = v_max * sampler.band
    if plan.method in FIXED_METHODS and sampler.psd.variance > 0 and omega_in * dt > _INPUT_RESOLUTION:
        notes.append(f"dt = {dt:.4g} s under-resolves the road input: at {v_max:.4g} m/s the band "
                     f"carrying 99.9% of the roughness reaches {omega_in:.4g} rad/s (omega dt = "
                     f"{omega_in * dt:.2f} > {_INPUT_RESOLUTION}); take dt <= {_INPUT_RESOLUTION / omega_in:.3g} s")
    q0, qd0 = model.initial_state()
    names = list(plan.channels)
    pairs = np.array([[names.index(a), names.index(b)] for a, b in plan.cov_pairs], dtype=np.int64).reshape(-1, 2)
    pairs2 = np.array([[names.index(a), names.index(b)] for a, b in plan.cov2_pairs], dtype=np.int64).reshape(-1, 2)
    t = np.linspace(0.0, T, n_steps // stride + 1)
    if plan.cov2_pairs:
        every = max(1, int(round(plan.cov2_dt / (stride * dt))))
        coarse = np.arange(0, t.size, every, dtype=np.int64)
    else:
        coarse = np.zeros(0, dtype=np.int64)
    arrays = kernel_arrays(model, plan.contact)
    if plan.method in FIXED_METHODS:
        propagator = runway_propagator(FIXED_METHODS[plan.method], dt, arrays["rk"], arrays["rc"])
    else:
        propagator = ()
    inputs = WorkerInputs(arrays=arrays, program=channel_program(model, names), sampler=sampler,
                          t=t, dt=dt, n_steps=n_steps, stride=stride, q0=q0, qd0=qd0, pairs=pairs,
                          pairs2=pairs2, coarse=coarse, n=model.n, h0=case.dt, propagator=propagator)
    return Prepared(model=model, inputs=inputs, warnings=notes)


@dataclass(frozen=True)
class WorkerInputs:
    """What a worker needs beyond the plan: plain arrays and the profile sampler, computed once
    by the driver. Workers never rebuild the model, so no LAPACK result (whose last bits depend
    on the BLAS thread count) can differ between processes."""

    arrays: dict
    program: tuple
    sampler: object
    t: np.ndarray
    dt: float
    n_steps: int
    stride: int
    q0: np.ndarray
    qd0: np.ndarray
    pairs: np.ndarray
    pairs2: np.ndarray
    coarse: np.ndarray
    n: int
    h0: float
    propagator: tuple


def worker_inputs(plan: RunPlan) -> WorkerInputs:
    """The worker-side inputs of ``plan`` (cached in the driver)."""
    return _prepared(plan.to_json()).inputs


def prepare(plan: RunPlan, *, warn: bool = True) -> Prepared:
    """The driver-side preparation of ``plan`` (model, arrays, sampler, grids), cached; its
    warnings are issued when ``warn`` (:func:`make_plan` issues them once per plan)."""
    prep = _prepared(plan.to_json())
    if warn:
        for note in prep.warnings:
            warnings.warn(note, MCSimWarning, stacklevel=2)
    return prep


# ------------------------------------------------------------------------------------------
# the block worker


@dataclass
class BlockResult:
    block: int
    chunks: list
    status: np.ndarray
    trajectories: np.ndarray   # (k, n_ch, n_out) for the block's indices below plan.trajectories
    steps: np.ndarray          # steps taken per realisation (adaptive) or the fixed count


_local = threading.local()


def _buffer(shape) -> np.ndarray:
    """A per-thread output buffer, reused across blocks (a fresh one costs its page faults)."""
    buf = getattr(_local, "Y", None)
    if buf is None or buf.shape != shape:
        buf = _local.Y = np.empty(shape)
    return buf


def integrate(plan: RunPlan, indices: np.ndarray, inputs: WorkerInputs | None = None):
    """Integrate realisations ``indices``: ``(Y (n_out, n_ch, B), status, lifted, liftoff, steps)``."""
    prep = inputs if inputs is not None else worker_inputs(plan)
    seed = plan.seed
    h, hs = prep.sampler.sample(indices, seed)
    TR = np.ascontiguousarray(h.T)
    TS = np.ascontiguousarray(hs.T)
    B = len(indices)
    ty, ix, W = prep.program
    n_out = prep.t.size
    Y = _buffer((n_out, len(ty), B))
    if plan.method not in FIXED_METHODS:
        Y.fill(np.nan)  # an adaptive run that stops early leaves later outputs unset
    status = np.zeros(B, dtype=np.int8)
    lifted = np.zeros(B, dtype=np.int8)
    liftoff = np.zeros((n_out, B), dtype=np.int8)
    a = prep.arrays
    sc = a["scal"].copy()
    sc[13], sc[14] = prep.sampler.x[0], prep.sampler.dx
    common = (a["MC"], a["MK"], a["mz2"], a["ml"], a["rc"], a["rk"], a["rinv"], a["kw"], sc,
              a["flags"], a["hp"], a["hdp"], TR, TS, prep.q0, prep.qd0)
    if plan.method in FIXED_METHODS:
        tab = FIXED_METHODS[plan.method]
        RM, RW, RP, RQ = prep.propagator
        kernels.integrate_fixed_structured(tab.A, tab.b, tab.c, *common, prep.dt, prep.n_steps,
                                           prep.stride, RM, RW, RP, RQ, ty, ix, W, Y, status,
                                           lifted, liftoff)
        steps = np.full(B, prep.n_steps, dtype=np.int64)
    else:
        tab = ADAPTIVE_METHODS[plan.method]
        steps = np.zeros(B, dtype=np.int64)
        atol = np.full(2 * prep.n, plan.atol)
        kernels.integrate_adaptive(tab.A, tab.b, tab.error_weights, tab.c, 1 if tab.fsal else 0,
                                   *common, prep.t, plan.rtol, atol, prep.h0,
                                   plan.max_steps, ty, ix, W, Y, status, lifted, liftoff, steps)
    # a state that stayed finite can still carry non-finite outputs: never report NaN as success
    bad = ~np.all(np.isfinite(Y), axis=(0, 1))
    status[(status == 0) & bad] = kernels.STATUS_NONFINITE
    return Y, status, lifted, liftoff, steps


def run_block(plan: RunPlan, b: int, inputs: WorkerInputs | None = None) -> BlockResult:
    """Integrate block ``b`` of ``plan`` and reduce it to the moments of its chunks."""
    prep = inputs if inputs is not None else worker_inputs(plan)
    idx = plan.block_indices(b)
    Y, status, lifted, liftoff, steps = integrate(plan, idx, prep)
    ok = status == kernels.STATUS_OK
    chunks = []
    for a in range(0, len(idx), CHUNK):
        chunks.append(chunk_moments(Y, a, min(a + CHUNK, len(idx)), ok, liftoff, lifted,
                                    prep.pairs, prep.pairs2, prep.coarse))
    keep = idx < plan.trajectories
    traj = np.ascontiguousarray(np.transpose(Y[:, :, keep], (2, 1, 0)))
    return BlockResult(block=b, chunks=chunks, status=status, trajectories=traj, steps=steps)


# ------------------------------------------------------------------------------------------
# checkpoints


def _payload_digest(arrays: dict, plan_json: str) -> str:
    h = hashlib.sha256(plan_json.encode())
    for k in sorted(arrays):
        v = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(v.dtype).encode())
        h.update(str(v.shape).encode())
        h.update(v.tobytes())
    return h.hexdigest()


def write_checkpoint(path: str, plan: RunPlan, acc: EnsembleMoments) -> None:
    """Atomically replace the checkpoint with the fold's state; the commit marker goes last."""
    import h5py

    from .io import atomic_path

    state = acc.state()
    arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
    scalars = {k: v for k, v in state.items() if not isinstance(v, np.ndarray)}
    digest = _payload_digest({**arrays, **{k: np.int64(v) for k, v in scalars.items()}}, plan.to_json())
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = "mcsim.checkpoint/1"
            f.attrs["plan"] = plan.to_json()
            for k, v in arrays.items():
                f.create_dataset(k, data=v, fletcher32=True, chunks=True if v.size else None)
            for k, v in scalars.items():
                f.attrs[k] = v
            f.attrs["sha256"] = digest
            f.attrs["committed_chunks"] = scalars["chunks_done"]  # commit marker, written last
            f.flush()


def read_checkpoint(path: str, plan: RunPlan, acc: EnsembleMoments) -> None:
    """Load and fully verify a checkpoint into ``acc``; refuse one of another run."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("schema") != "mcsim.checkpoint/1" or "committed_chunks" not in f.attrs:
                raise MCSimError(f"checkpoint '{path}' is incomplete or not an mcsim checkpoint")
            if f.attrs["plan"] != plan.to_json():
                raise MCSimError(f"checkpoint '{path}' belongs to a different run (case, n, seed, block, "
                                 "method, contact, channels or grid differ); accepted: the same command")
            arrays = {k: f[k][...] for k in EnsembleMoments.ARRAYS}
            scalars = {k: int(f.attrs[k]) for k in EnsembleMoments.SCALARS}
            digest = f.attrs["sha256"]
            committed = int(f.attrs["committed_chunks"])
    except OSError as exc:
        raise MCSimError(f"checkpoint '{path}' cannot be read ({' '.join(str(exc).split())}); "
                         "delete it to start afresh") from None
    if committed != scalars["chunks_done"] or \
            _payload_digest({**arrays, **{k: np.int64(v) for k, v in scalars.items()}}, plan.to_json()) != digest:
        raise MCSimError(f"checkpoint '{path}' fails its checksum; delete it to start afresh")
    acc.load_state({**arrays, **scalars})


# ------------------------------------------------------------------------------------------
# the driver


def _dask_client(address: str):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise MCSimError("--dask needs the 'distributed' package: pip install 'mcsim[dask]'") from None
    if address.startswith("local:"):
        try:
            k = int(address.split(":", 1)[1])
        except ValueError:
            k = 0
        if k < 1:
            raise MCSimError(f"dask = {address!r}: accepted local:K with K >= 1, or a scheduler address")
        cluster = LocalCluster(n_workers=k, threads_per_worker=1, processes=True, dashboard_address=None)
        return Client(cluster), cluster
    return Client(address), None


class _Progress:
    def __init__(self, total: int, enabled: bool):
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, unit="real", dynamic_ncols=True, smoothing=0.1,
                                file=sys.stderr)
            except ImportError:  # pragma: no cover
                self.bar = None

    def update(self, k):
        if self.bar is not None:
            self.bar.update(k)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_ensemble(plan: RunPlan, *, workers: int | None = None, dask: str | None = None,
                 checkpoint: str | None = None, resume: bool = False, checkpoint_every: float = 30.0,
                 progress: bool | None = None, stop_after_blocks: int | None = None):
    """Run the ensemble of ``plan`` and return its :class:`~mcsim.results.EnsembleResult`.

    Parameters
    ----------
    workers : int, optional
        Threads in this process (default: all cores). Ignored with ``dask``.
    dask : str, optional
        ``"local:K"`` starts a local cluster of K worker processes; otherwise the address of an
        existing scheduler.
    checkpoint : str, optional
        Path of the checkpoint file, rewritten atomically at most every ``checkpoint_every`` s.
    resume : bool
        Continue from ``checkpoint`` (verified in full) instead of starting afresh.
    progress : bool, optional
        Progress bar on standard error; default only when it is a terminal.
    stop_after_blocks : int, optional
        Stop (with a checkpoint) after this many blocks: used to test resumption.
    """
    from .results import EnsembleResult

    prep = prepare(plan, warn=False)
    n_ch = len(plan.channels)
    acc = EnsembleMoments(n_out=prep.t.size, n_ch=n_ch, pairs=prep.pairs, pairs2=prep.pairs2,
                          coarse=prep.coarse, n_total=plan.n, n_trajectories=plan.trajectories)
    if resume:
        if not checkpoint or not os.path.exists(checkpoint):
            raise MCSimError(f"resume: no checkpoint '{checkpoint}' to continue from")
        read_checkpoint(checkpoint, plan, acc)
    chunks_per_block = plan.block // CHUNK
    if acc.chunks_done % chunks_per_block and acc.chunks_done != -(-plan.n // CHUNK):
        raise MCSimError(f"checkpoint '{checkpoint}' is not at a block boundary; delete it to start afresh")
    first = acc.chunks_done // chunks_per_block
    blocks = list(range(first, plan.n_blocks))
    progress = sys.stderr.isatty() if progress is None else progress
    bar = _Progress(plan.n, progress)
    bar.update(min(plan.n, first * plan.block))
    t0 = time.perf_counter()
    last_ckpt = time.perf_counter()
    done_blocks = 0
    next_block = first
    steps_total = 0

    def fold(res: BlockResult):
        nonlocal steps_total
        for ch in res.chunks:
            acc.fold(ch)
        idx = plan.block_indices(res.block)
        acc.status[idx] = res.status
        keep = idx[idx < plan.trajectories]
        if len(keep):
            acc.trajectories[keep] = res.trajectories
        steps_total += int(res.steps.sum())
        bar.update(len(idx))

    client = cluster = pool = None
    interrupted = False
    consistent = True
    try:
        inputs = worker_inputs(plan)
        if dask:
            client, cluster = _dask_client(dask)
            shared = client.scatter(inputs, broadcast=True)
            submit = lambda b: client.submit(run_block, plan, b, shared, pure=False)  # noqa: E731
            window = max(4, 2 * len(client.scheduler_info().get("workers", {})))
        else:
            workers = (os.cpu_count() or 1) if workers is None else _check_int("workers", workers, 1)
            pool = ThreadPoolExecutor(max_workers=workers)
            submit = lambda b: pool.submit(run_block, plan, b, inputs)  # noqa: E731
            window = 2 * workers
        # a bounded window of blocks in flight; results fold strictly in block order
        futures = {b: submit(b) for b in blocks[:window]}
        upcoming = iter(blocks[window:])
        while next_block < plan.n_blocks:
            res = futures.pop(next_block).result()
            consistent = False  # a fold interrupted half-way must not be checkpointed
            fold(res)
            consistent = True
            next_block += 1
            done_blocks += 1
            b = next(upcoming, None)
            if b is not None:
                futures[b] = submit(b)
            stop = stop_after_blocks is not None and done_blocks >= stop_after_blocks \
                and next_block < plan.n_blocks
            if checkpoint and (stop or time.perf_counter() - last_ckpt > checkpoint_every):
                write_checkpoint(checkpoint, plan, acc)
                last_ckpt = time.perf_counter()
            if stop:
                interrupted = True
                for f in futures.values():
                    f.cancel()
                break
    except KeyboardInterrupt:
        if checkpoint and consistent:
            write_checkpoint(checkpoint, plan, acc)
        raise
    finally:
        bar.close()
        if client is not None:
            client.close()
            if cluster is not None:
                cluster.close()
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    wall = time.perf_counter() - t0
    if interrupted:
        return None
    return EnsembleResult.from_moments(plan, prep, acc, wall_time=wall, steps=steps_total)
