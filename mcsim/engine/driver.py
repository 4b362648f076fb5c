"""The driver: schedule blocks on an executor, fold their chunk moments strictly in index order,
checkpoint every few blocks, and resume from a checkpoint to the numbers of an uninterrupted
run, bit for bit."""

from __future__ import annotations

import sys
import time

from ..ensemble.stats import CHUNK, EnsembleMoments
from ..support import interrupts
from ..support.errors import MCSimError, RunInterrupted
from .checkpoint import CheckpointBackend, HDF5Checkpoint
from .executors import executor
from .preparation import prepare, worker_inputs
from .worker import BlockResult

__all__ = ["run_ensemble"]


class _Progress:
    def __init__(self, total: int, enabled: bool):
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, unit="real", dynamic_ncols=True, smoothing=0.1, file=sys.stderr)
            except ImportError:  # pragma: no cover
                self.bar = None

    def update(self, k):
        if self.bar is not None:
            self.bar.update(k)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def run_ensemble(
    plan,
    *,
    workers: int | None = None,
    dask: str | None = None,
    checkpoint: str | CheckpointBackend | None = None,
    resume: bool = False,
    checkpoint_every: float = 30.0,
    progress: bool | None = None,
    stop_after_blocks: int | None = None,
    notify=None,
):
    """Run the ensemble of ``plan`` and return its :class:`~mcsim.ensemble.results.EnsembleResult`.

    Parameters
    ----------
    workers : int, optional
        Threads in this process (default: all cores). Ignored with ``dask``.
    dask : str, optional
        ``"local:K"`` starts a local cluster of K worker processes; otherwise the address of an
        existing scheduler.
    checkpoint : str or CheckpointBackend, optional
        Where the fold is kept (a path is an :class:`HDF5Checkpoint`), rewritten at most every
        ``checkpoint_every`` s.
    resume : bool
        Continue from ``checkpoint`` (verified in full) instead of starting afresh.
    progress : bool, optional
        Progress bar on standard error; default only when it is a terminal.
    stop_after_blocks : int, optional
        Stop (with a checkpoint) after this many blocks and return None: used to test resumption.
    notify : callable, optional
        ``notify(text)`` once, after the first block, when the run is estimated to take more than
        a minute and no progress bar shows it (the CLI prints it as ``mcsim: note:``).
    """
    from ..ensemble.results import EnsembleResult

    backend: CheckpointBackend | None
    if checkpoint is None or isinstance(checkpoint, CheckpointBackend):
        backend = checkpoint
    else:
        backend = HDF5Checkpoint(checkpoint)  # a path
    prep = prepare(plan, warn=False)
    n_ch = prep.inputs.n_series  # the channels, then any crossing series
    acc = EnsembleMoments(
        n_out=prep.inputs.t.size,
        n_ch=n_ch,
        pairs=prep.inputs.pairs,
        pairs2=prep.inputs.pairs2,
        coarse=prep.inputs.coarse,
        n_total=plan.n,
        n_trajectories=plan.trajectories,
        n_batches=plan.batches,
    )
    earlier = {"steps_total": 0, "wall_time": 0.0}  # work of the runs this one resumes
    if resume:
        if backend is None or not backend.exists():
            raise MCSimError(f"resume: no {backend.describe() if backend else 'checkpoint'} to continue from")
        earlier = backend.read(plan, acc)
    chunks_per_block = plan.block // CHUNK
    if acc.chunks_done % chunks_per_block and acc.chunks_done != -(-plan.n // CHUNK):
        raise MCSimError(f"{backend.describe() if backend else 'checkpoint'} is not at a block boundary; delete it to start afresh")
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

    def progress_so_far() -> dict:
        return {"steps_total": earlier["steps_total"] + steps_total, "wall_time": earlier["wall_time"] + time.perf_counter() - t0}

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

    runner = None
    interrupted = False
    consistent = True

    def stop_now(signal_name: str | None):
        where = None
        if backend is not None and consistent:
            backend.write(plan, acc, progress_so_far())
            where = backend.describe()
        done = min(plan.n, acc.chunks_done * CHUNK) if where else 0
        return RunInterrupted(done=done, total=plan.n, checkpoint=where, signal_name=signal_name or "SIGINT")

    try:
        with interrupts.cooperative():
            runner = executor(plan, worker_inputs(plan), workers=workers, dask=dask)
            # a bounded window of blocks in flight; results fold strictly in block order
            futures = {b: runner.submit(b) for b in blocks[: runner.window]}
            upcoming = iter(blocks[runner.window :])
            while next_block < plan.n_blocks:
                res = futures.pop(next_block).result()
                consistent = False  # a fold interrupted half-way must not be checkpointed
                fold(res)
                consistent = True
                next_block += 1
                done_blocks += 1
                if done_blocks == 1 and notify is not None and not progress:
                    elapsed = time.perf_counter() - t0
                    left = elapsed * (plan.n_blocks - next_block) / max(1, runner.window // 2)  # window = 2 x workers
                    if left > 60.0:
                        notify(f"about {_duration(left)} to go ({plan.n_blocks - next_block} blocks; the first took {elapsed:.3g} s)")
                if interrupts.requested() and next_block < plan.n_blocks:
                    raise stop_now(interrupts.requested())
                b = next(upcoming, None)
                if b is not None:
                    futures[b] = runner.submit(b)
                stop = stop_after_blocks is not None and done_blocks >= stop_after_blocks and next_block < plan.n_blocks
                if backend is not None and (stop or time.perf_counter() - last_ckpt > checkpoint_every):
                    backend.write(plan, acc, progress_so_far())
                    last_ckpt = time.perf_counter()
                if stop:
                    interrupted = True
                    break
    except KeyboardInterrupt as exc:  # a library caller's Ctrl-C, or a second signal
        raise stop_now(getattr(exc, "signal_name", "SIGINT")) from None
    finally:
        bar.close()
        if runner is not None:
            runner.close()
    if interrupted:
        return None
    total = progress_so_far()
    return EnsembleResult.from_moments(plan, prep, acc, wall_time=total["wall_time"], steps=int(total["steps_total"]))
