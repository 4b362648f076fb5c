"""Online ensemble statistics whose memory does not grow with the number of realisations.

Realisations are grouped in canonical *chunks* of ``CHUNK`` consecutive indices. Each chunk's
moments are computed with two passes over its (at most ``CHUNK``) realisations, and chunks are
folded into the running total strictly in index order with Chan's pairwise rule. The grouping
and the order depend only on the realisation indices, so the statistics are bitwise identical
whatever the block size (a whole number of chunks), thread count, worker count or resume point.

Stored per output time and channel: count, mean and the sum of squared deviations ``M2``;
optionally the co-moments of chosen channel cov_rows at equal times, and of chosen cov_rows at all
cov_rows of times of a coarse grid (the two-time covariance ``K(t1, t2)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..kernels import block_moments_kernel, chan_merge_kernel, chunk_comoments_kernel
from ..model.oleo import BOTTOMING, TOP_OUT
from ..support.intervals import mean_interval, variance_interval  # noqa: F401  (re-exported: results use them from here)
from .control import ControlChunk, ControlFold

__all__ = ["CHUNK", "ChunkMoments", "block_moments", "assemble_chunks", "EnsembleMoments", "mean_interval", "variance_interval"]

CHUNK = 16


@dataclass
class ChunkMoments:
    """Moments of one chunk (or of a fold of chunks)."""

    count: int
    mean: np.ndarray  # (n_out, n_ch)
    m2: np.ndarray  # (n_out, n_ch)
    co: np.ndarray  # (n_pairs, n_out): sum (x_a - mean_a)(x_b - mean_b)
    co2: np.ndarray  # (n_pairs2, n_c, n_c): at coarse times t_i (a) and t_j (b)
    liftoff: np.ndarray  # (n_out,) realisations in lift-off at each output
    lifted: int  # realisations that lifted off at some time
    stops: np.ndarray  # (2, n_out) realisations at an oleo strut's top-out and bottoming stop at each output
    stopped: np.ndarray  # (2,) realisations that reached each stop at some time
    control: ControlChunk | None = None  # beside a control twin (mcsim.ensemble.control)
    exceed: np.ndarray | None = None  # (n_crit, n_out) realisations beyond each criterion at each output
    exceeded: np.ndarray | None = None  # (n_crit,) ... at some output (mcsim.ensemble.exceedance)


def _stop_counts(bits: np.ndarray) -> np.ndarray:
    """Counts of the top-out and bottoming bits over the last axis."""
    return np.stack([np.sum((bits & TOP_OUT) != 0, axis=-1), np.sum((bits & BOTTOMING) != 0, axis=-1)]).astype(np.int64)


def block_moments(
    Y: np.ndarray,
    ok: np.ndarray,
    liftoff: np.ndarray,
    lifted: np.ndarray,
    cov_rows: np.ndarray,
    cov2_rows: np.ndarray,
    coarse: np.ndarray,
    stops: np.ndarray,
    stopped: np.ndarray,
) -> tuple[list[ChunkMoments], np.ndarray]:
    """Two-pass moments of the successful realisations of each chunk of a block's outputs, and
    the block's non-finite check: ``(chunks, finite)``.

    ``Y`` is ``(n_out, n_ch, B)``, ``ok`` the integrator's success mask; a realisation with a
    non-finite output anywhere (``finite`` False) enters no chunk. ``cov_rows`` and
    ``cov2_rows`` are ``(k, 2)`` channel-index pairs, ``coarse`` output indices of the two-time
    grid; ``stops`` (n_out, B) and ``stopped`` (B,) hold the stop bits (:mod:`mcsim.model.oleo`).
    """
    n_out, n_ch, B = Y.shape
    n_chunks = -(-B // CHUNK)
    okb = np.array(ok, dtype=np.bool_)
    count = np.empty(n_chunks, dtype=np.int64)
    mean = np.empty((n_chunks, n_out, n_ch))
    m2 = np.empty((n_chunks, n_out, n_ch))
    bad = np.empty(B, dtype=np.int8)
    block_moments_kernel(Y, okb, CHUNK, count, mean, m2, bad)
    finite = bad == 0
    if np.any(okb & ~finite):  # rare: the sums again without them, in the same order
        okb &= finite
        block_moments_kernel(Y, okb, CHUNK, count, mean, m2, bad)

    def comoments(k, a, b, co, co2):
        if count[k] and (len(cov_rows) or len(cov2_rows)):
            chunk_comoments_kernel(Y, a, b, okb, mean[k], cov_rows, cov2_rows, coarse, co, co2)

    chunks = assemble_chunks(
        count, mean, m2, okb, liftoff, lifted, stops, stopped, len(cov_rows), len(cov2_rows), len(coarse), comoments
    )
    return chunks, finite


def assemble_chunks(count, mean, m2, ok, liftoff, lifted, stops, stopped, n_pairs=0, n_pairs2=0, n_coarse=0, comoments=None):
    """The :class:`ChunkMoments` of a block from its chunks' ``count``, ``mean``, ``m2`` (made
    by :func:`block_moments`, or folded by the composed maps as they ran) and its flags;
    ``comoments(k, a, b, co, co2)`` fills chunk ``k``'s co-moments where any are asked for."""
    n_out = mean.shape[1]
    B = ok.size
    chunks = []
    for k in range(count.size):
        a, b = k * CHUNK, min((k + 1) * CHUNK, B)
        co = np.zeros((n_pairs, n_out))
        co2 = np.zeros((n_pairs2, n_coarse, n_coarse))
        if comoments is not None:
            comoments(k, a, b, co, co2)
        sel = ok[a:b]
        chunks.append(
            ChunkMoments(
                count=int(count[k]),
                mean=mean[k],
                m2=m2[k],
                co=co,
                co2=co2,
                liftoff=liftoff[:, a:b][:, sel].sum(axis=1).astype(np.int64),
                lifted=int(lifted[a:b][sel].sum()),
                stops=_stop_counts(stops[:, a:b][:, sel]),
                stopped=_stop_counts(stopped[a:b][sel]),
            )
        )
    return chunks


def _flat_view(a: np.ndarray) -> np.ndarray:
    """``a`` as a flat view: updated in place, so never a copy (the fold's arrays are contiguous)."""
    if not a.flags.c_contiguous:
        raise ValueError("the fold's moments must be C-contiguous arrays")
    return a.reshape(-1)


def _merge(mean: np.ndarray, m2: np.ndarray, na: int, ch: ChunkMoments, keep_delta: bool = False):
    """Chan's pairwise rule in place: ``(mean, m2)`` of ``na`` realisations merged with chunk
    ``ch``; returns ``(delta, w)``, ``delta`` (computed before ``mean`` moves) for the
    co-moments if ``keep_delta``, else None."""
    nb = ch.count
    n = na + nb
    w = na * nb / n
    delta = np.empty_like(mean) if keep_delta else np.empty((0, 0))
    # one fused pass (the fold runs on the driver's thread, beside the workers): the NumPy
    # expressions' numbers, a tenth of their time over 40 channels x 2001 times
    chan_merge_kernel(
        _flat_view(mean),
        _flat_view(m2),
        np.ascontiguousarray(ch.mean).reshape(-1),
        np.ascontiguousarray(ch.m2).reshape(-1),
        w,
        nb / n,
        delta.reshape(-1),
    )
    return (delta if keep_delta else None), w


@dataclass
class EnsembleMoments:
    """The running fold of chunk moments, plus what is kept per realisation (status) and the
    first trajectories."""

    n_out: int
    n_ch: int
    cov_rows: np.ndarray  # (k, 2) channel rows of the equal-time covariances
    cov2_rows: np.ndarray  # and of the two-time ones
    coarse: np.ndarray
    n_total: int
    n_trajectories: int = 0
    n_batches: int = 0  # independent sub-ensembles: chunk c folds into batch c mod n_batches
    n_control: int = 0  # channels a control twin follows (0: none)
    n_exceed: int = 0  # exceedance criteria counted (0: none)
    count: int = 0
    chunks_done: int = 0
    mean: np.ndarray = field(init=False)
    m2: np.ndarray = field(init=False)
    co: np.ndarray = field(init=False)
    co2: np.ndarray = field(init=False)
    liftoff: np.ndarray = field(init=False)
    stops: np.ndarray = field(init=False)
    stopped: np.ndarray = field(init=False)
    lifted: int = 0
    status: np.ndarray = field(init=False)
    trajectories: np.ndarray = field(init=False)
    batch_count: np.ndarray = field(init=False)  # (K,)
    batch_mean: np.ndarray = field(init=False)  # (K, n_out, n_ch)
    batch_m2: np.ndarray = field(init=False)  # (K, n_out, n_ch)
    control: ControlFold = field(init=False)
    exceed: np.ndarray = field(init=False)
    exceeded: np.ndarray = field(init=False)

    def __post_init__(self):
        self.exceed = np.zeros((self.n_exceed, self.n_out), dtype=np.int64)
        self.exceeded = np.zeros(self.n_exceed, dtype=np.int64)
        self.control = ControlFold(self.n_out if self.n_control else 0, self.n_control, self.n_batches if self.n_control else 0)
        self.mean = np.zeros((self.n_out, self.n_ch))
        self.m2 = np.zeros((self.n_out, self.n_ch))
        self.co = np.zeros((len(self.cov_rows), self.n_out))
        self.co2 = np.zeros((len(self.cov2_rows), len(self.coarse), len(self.coarse)))
        self.liftoff = np.zeros(self.n_out, dtype=np.int64)
        self.stops = np.zeros((2, self.n_out), dtype=np.int64)
        self.stopped = np.zeros(2, dtype=np.int64)
        self.status = np.full(self.n_total, -1, dtype=np.int8)  # -1: not yet run
        self.trajectories = np.full((self.n_trajectories, self.n_ch, self.n_out), np.nan)
        self.batch_count = np.zeros(self.n_batches, dtype=np.int64)
        self.batch_mean = np.zeros((self.n_batches, self.n_out, self.n_ch))
        self.batch_m2 = np.zeros((self.n_batches, self.n_out, self.n_ch))

    def fold(self, ch: ChunkMoments) -> None:
        """Chan's rule: merge the next chunk (in index order) into the total, and into its batch
        (chunk c -> batch c mod K) by the same rule."""
        if self.n_batches and ch.count:
            k = self.chunks_done % self.n_batches
            _merge(self.batch_mean[k], self.batch_m2[k], int(self.batch_count[k]), ch)
            self.batch_count[k] += ch.count
        if self.n_control:
            assert ch.control is not None  # a run with a control twin reduces every chunk with it
            self.control.fold(ch.control, self.chunks_done % self.n_batches if self.n_batches else None)
        if self.n_exceed:
            self.exceed += ch.exceed
            self.exceeded += ch.exceeded
        self.chunks_done += 1
        self.lifted += ch.lifted
        self.liftoff += ch.liftoff
        self.stops += ch.stops
        self.stopped += ch.stopped
        if ch.count == 0:
            return
        delta, w = _merge(self.mean, self.m2, self.count, ch, keep_delta=bool(len(self.cov_rows) or len(self.cov2_rows)))
        if len(self.cov_rows):
            da = delta[:, self.cov_rows[:, 0]].T
            db = delta[:, self.cov_rows[:, 1]].T
            self.co += ch.co + da * db * w
        if len(self.cov2_rows):
            dc = delta[self.coarse]
            for k, (a, b) in enumerate(self.cov2_rows):
                self.co2[k] += ch.co2[k] + np.outer(dc[:, a], dc[:, b]) * w
        self.count += ch.count

    # -- derived ----------------------------------------------------------------------------

    @property
    def var(self) -> np.ndarray:
        """Unbiased sample variance ``M2 / (n - 1)`` (n_out, n_ch)."""
        return self.m2 / (self.count - 1) if self.count > 1 else np.full_like(self.m2, np.nan)

    @property
    def batch_var(self) -> np.ndarray:
        """Unbiased variance of each batch, (K, n_out, n_ch) (NaN where a batch has < 2 members)."""
        denom = (self.batch_count - 1).astype(float)[:, None, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(denom > 0, self.batch_m2 / np.where(denom > 0, denom, 1.0), np.nan)

    @property
    def cov(self) -> np.ndarray:
        return self.co / (self.count - 1) if self.count > 1 else np.full_like(self.co, np.nan)

    @property
    def cov2(self) -> np.ndarray:
        return self.co2 / (self.count - 1) if self.count > 1 else np.full_like(self.co2, np.nan)

    # -- checkpoint state -------------------------------------------------------------------

    ARRAYS: tuple[str, ...] = (
        "mean",
        "m2",
        "co",
        "co2",
        "liftoff",
        "stops",
        "stopped",
        "status",
        "trajectories",
        "batch_count",
        "batch_mean",
        "batch_m2",
    )
    ARRAYS += tuple(f"control_{k}" for k in ControlFold.ARRAYS)  # empty without a control twin
    ARRAYS += ("exceed", "exceeded")  # empty without exceedance criteria
    SCALARS: tuple[str, ...] = ("count", "chunks_done", "lifted", "control_count")

    def _holder(self, k: str):
        """``(object, attribute)`` holding state entry ``k``."""
        return (self.control, k[len("control_") :]) if k.startswith("control_") else (self, k)

    def state(self) -> dict:
        out = {k: getattr(*self._holder(k)) for k in self.ARRAYS}
        out.update({k: int(getattr(*self._holder(k))) for k in self.SCALARS})
        return out

    def load_state(self, state: dict) -> None:
        for k in self.ARRAYS:
            obj, name = self._holder(k)
            arr = np.asarray(state[k])
            if arr.shape != getattr(obj, name).shape:
                raise ValueError(f"checkpoint array {k} has shape {arr.shape}, expected {getattr(obj, name).shape}")
            setattr(obj, name, arr.astype(getattr(obj, name).dtype, copy=True))
        for k in self.SCALARS:
            obj, name = self._holder(k)
            setattr(obj, name, int(state[k]))
