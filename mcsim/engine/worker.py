"""The block worker: draw a block's runway traces, integrate them in one kernel call, reduce
them to the moments of their canonical chunks (:mod:`mcsim.ensemble.stats`)."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from .. import kernels
from ..ensemble.control import control_chunk
from ..ensemble.exceedance import exceedance_counts
from ..ensemble.stats import CHUNK, assemble_chunks, block_moments
from ..kernels.tableaus import ADAPTIVE_METHODS, FIXED_METHODS
from ..support.status import STATUS_NONFINITE, STATUS_OK
from .preparation import WorkerInputs, worker_inputs

__all__ = ["BlockResult", "integrate", "run_block", "run_blocks", "fold_group"]

FOLD_WIDTH = 256  # realisations per pass of the composed maps' kernel where it folds the moments


@dataclass
class BlockResult:
    block: int
    chunks: list
    status: np.ndarray
    trajectories: np.ndarray  # (k, n_ch, n_out) for the block's indices below plan.trajectories
    steps: np.ndarray  # steps taken per realisation (adaptive) or the fixed count


_local = threading.local()


def _buffer(shape, name: str = "Y") -> np.ndarray:
    """A per-thread output buffer, reused across blocks (a fresh one costs its page faults)."""
    buf = getattr(_local, name, None)
    if buf is None or buf.shape != shape:
        buf = np.empty(shape)
        setattr(_local, name, buf)
    return buf


_NO_SUMS = kernels.chunk_sums(0, 0, 0, 1)  # the composed maps fold no moments


def _road(prep, plan, indices):
    """The block's runway traces in the kernels' layout."""
    h, hs = prep.sampler.sample(indices, plan.seed)
    return kernels.RoadTraces(np.ascontiguousarray(h.T), np.ascontiguousarray(hs.T), float(prep.sampler.x[0]), float(prep.sampler.dx))


def _folds(plan, prep) -> bool:
    """Whether the composed maps fold ``plan``'s moments as they run: nothing but the moments
    reads the outputs (no covariances, control twin or criteria)."""
    reads_outputs = plan.exceedances or prep.control is not None or len(prep.cov_rows) or len(prep.cov2_rows)
    return prep.composed is not None and not reads_outputs


def fold_group(plan, prep) -> int:
    """Consecutive blocks of ``plan`` one kernel call takes (:func:`run_blocks`): enough for a
    pass of about :data:`FOLD_WIDTH` realisations where the composed maps fold the moments
    (the passes' set-up is then spread over more realisations: 8-12 % less time per
    realisation on taxi-60 than blocks of 64), else 1."""
    return max(1, FOLD_WIDTH // plan.block) if _folds(plan, prep) else 1


def _folded_block(plan, idx, prep):
    """The chunks of realisations ``idx`` (whole chunks, consecutive) by the composed maps with
    their moments folded as each output is made, the outputs never stored: ``(chunks,
    recording, steps)``, or None where anything else reads the outputs (covariances, a control
    twin, criteria, trajectories) or one is not finite (its block then takes the stored path,
    which leaves it out: the same numbers)."""
    if not _folds(plan, prep) or np.any(idx < plan.trajectories):
        return None
    road = _road(prep, plan, idx)
    if not np.array_equal(prep.composed.trace_grid, [road.x0, road.dx, float(road.height.shape[0])]):
        return None  # the stored path says why
    B, n_out = len(idx), prep.t.size
    rec = kernels.recording(_buffer((1, prep.n_series, B), "slab"), n_out)
    sums = getattr(_local, "sums", None)
    if sums is None or sums.ok.size != B or sums.mean.shape != (-(-B // CHUNK), n_out, prep.n_series):
        sums = _local.sums = kernels.chunk_sums(n_out, prep.n_series, B, CHUNK)
    kernels.integrate_composed(prep.composed, road, prep.model.gear_load, rec, sums)
    # every realisation is summed, so a non-finite output leaves a NaN in its chunk's m2 (a
    # finite block whose m2 overflows takes the stored path too, which gives the same numbers)
    if not np.isfinite(sums.m2).all():
        return None
    ok = rec.status == STATUS_OK
    chunks = assemble_chunks(sums.count, sums.mean.copy(), sums.m2.copy(), ok, rec.liftoff, rec.lifted, rec.stops, rec.stopped)
    return chunks, rec, np.full(B, prep.grid.n_steps, dtype=np.int64)


def integrate(plan, indices: np.ndarray, inputs: WorkerInputs | None = None, *, check_finite: bool = True):
    """Integrate realisations ``indices``: ``(Y (n_out, n_ch, B), recording, steps)``; with
    ``check_finite`` False the caller owns the non-finite check (:func:`run_block` folds it into
    the moments' pass)."""
    prep = inputs if inputs is not None else worker_inputs(plan)
    road = _road(prep, plan, indices)
    B = len(indices)
    n_out = prep.t.size
    Y = _buffer((n_out, prep.n_series, B))
    if plan.method not in FIXED_METHODS:
        Y.fill(np.nan)  # an adaptive run that stops early leaves later outputs unset
    rec = kernels.recording(Y)
    grid = prep.grid
    if prep.composed is not None:
        if not np.array_equal(prep.composed.trace_grid, [road.x0, road.dx, float(road.height.shape[0])]):
            raise ValueError("the composed maps were built for another trace grid (use propagation='stages' with other traces)")
        kernels.integrate_composed(prep.composed, road, prep.model.gear_load, rec, _NO_SUMS)
        steps = np.full(B, grid.n_steps, dtype=np.int64)
    elif plan.method in FIXED_METHODS:
        tab = FIXED_METHODS[plan.method]
        kernels.integrate_fixed_structured(
            kernels.Tableau(tab.A, tab.b, tab.c),
            prep.model,
            road,
            prep.q0,
            prep.qd0,
            grid.dt,
            grid.n_steps,
            grid.stride,
            prep.runway_recursion,
            prep.program,
            rec,
            prep.crossings,
        )
        steps = np.full(B, grid.n_steps, dtype=np.int64)
    else:
        tab = ADAPTIVE_METHODS[plan.method]
        steps = np.zeros(B, dtype=np.int64)
        atol = np.full(prep.n_state, plan.atol)
        kernels.integrate_adaptive(
            kernels.Tableau(tab.A, tab.b, tab.c),
            tab.error_weights,
            bool(tab.fsal),
            prep.model,
            road,
            prep.q0,
            prep.qd0,
            prep.t,
            plan.rtol,
            atol,
            prep.first_step,
            plan.max_steps,
            prep.program,
            rec,
            steps,
        )
    if check_finite:  # a state that stayed finite can still carry non-finite outputs
        bad = np.empty(B, dtype=np.int8)
        kernels.nonfinite_realisations(Y, bad)
        rec.status[(rec.status == STATUS_OK) & (bad != 0)] = STATUS_NONFINITE
    if prep.control is not None:  # the control twin on the same traces, by its maps
        twin = kernels.recording(_buffer((n_out, prep.control.center.shape[1] + 1, B), "X"))
        kernels.integrate_composed(prep.control.maps, road, prep.control.gear_load, twin, _NO_SUMS)
        _local.twin = twin.Y
    return Y, rec, steps


def twin_outputs() -> np.ndarray:
    """The control twin's outputs of this thread's last :func:`integrate` ``(n_out, n_ch + 1, B)``."""
    return _local.twin


def run_blocks(plan, blocks, inputs: WorkerInputs | None = None) -> list:
    """Consecutive blocks ``blocks`` of ``plan``: in one call of the composed maps' kernel where
    it folds their moments (wider passes over the realisations cost less per realisation),
    else one after the other. Each :class:`BlockResult` holds the numbers :func:`run_block`
    gives that block alone, bit for bit: a realisation's arithmetic does not depend on the
    others in its pass, and its chunk's moments only on that chunk's."""
    prep = inputs if inputs is not None else worker_inputs(plan)
    blocks = [int(b) for b in blocks]
    if blocks != list(range(blocks[0], blocks[0] + len(blocks))):
        raise ValueError(f"run_blocks: blocks {blocks} are not consecutive")
    idx = np.arange(blocks[0] * plan.block, min(plan.n, (blocks[-1] + 1) * plan.block))
    folded = _folded_block(plan, idx, prep) if len(blocks) > 1 else None
    if folded is None:  # one block, another path, or a non-finite output: each on its own
        return [run_block(plan, b, prep) for b in blocks]
    chunks, rec, steps = folded
    per = plan.block // CHUNK
    empty = np.zeros((0, prep.n_series, prep.t.size))
    out = []
    for j, b in enumerate(blocks):
        a, z = j * plan.block, min(idx.size, (j + 1) * plan.block)
        mine = chunks[j * per : (j + 1) * per]
        out.append(BlockResult(block=b, chunks=mine, status=rec.status[a:z].copy(), trajectories=empty, steps=steps[a:z]))
    return out


def run_block(plan, b: int, inputs: WorkerInputs | None = None) -> BlockResult:
    """Integrate block ``b`` of ``plan`` and reduce it to the moments of its chunks."""
    prep = inputs if inputs is not None else worker_inputs(plan)
    idx = plan.block_indices(b)
    folded = _folded_block(plan, idx, prep)
    if folded is not None:
        chunks, rec, steps = folded
        empty = np.zeros((0, prep.n_series, prep.t.size))
        return BlockResult(block=b, chunks=chunks, status=rec.status, trajectories=empty, steps=steps)
    Y, rec, steps = integrate(plan, idx, prep, check_finite=False)
    status = rec.status
    chunks, finite = block_moments(
        Y, status == STATUS_OK, rec.liftoff, rec.lifted, prep.cov_rows, prep.cov2_rows, prep.coarse, rec.stops, rec.stopped
    )
    # a state that stayed finite can still carry non-finite outputs: never report NaN as success
    status[(status == STATUS_OK) & ~finite] = STATUS_NONFINITE
    ok = status == STATUS_OK
    twin = prep.control
    X = twin_outputs() if twin is not None else None
    rows = [plan.channels.index(c) for c, _, _ in plan.exceedances]
    for ch, a in zip(chunks, range(0, len(idx), CHUNK), strict=True):
        z = min(a + CHUNK, len(idx))
        if twin is not None:
            ch.control = control_chunk(Y, X, a, z, ok, twin.center)
        if plan.exceedances:
            ch.exceed, ch.exceeded = exceedance_counts(Y, a, z, ok, rows, plan.exceedances)
    keep = idx < plan.trajectories
    traj = np.ascontiguousarray(np.transpose(Y[:, :, keep], (2, 1, 0)))
    return BlockResult(block=b, chunks=chunks, status=status, trajectories=traj, steps=steps)
