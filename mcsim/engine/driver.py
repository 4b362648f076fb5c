"""The driver: schedule blocks on an executor, fold their chunk moments strictly in index order,
checkpoint every few blocks, and resume from a checkpoint to the numbers of an uninterrupted
run, bit for bit."""

from __future__ import annotations

import sys
import time

from ..ensemble.control import control_key
from ..ensemble.results import EnsembleResult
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
    control_reference=None,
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
    control_reference : ControlReference, optional
        The control twin's exact variance, for a plan with ``control_variate = "twin"``
        (:func:`mcsim.analytic.control_reference`); required there, refused elsewhere.
    """
    _check_control_reference(plan, control_reference)
    backend = checkpoint if checkpoint is None or isinstance(checkpoint, CheckpointBackend) else HDF5Checkpoint(checkpoint)
    prep = prepare(plan, warn=False)
    acc = _moments(plan, prep)
    earlier = {"steps_total": 0, "wall_time": 0.0}  # work of the runs this one resumes
    if resume:
        if backend is None or not backend.exists():
            raise MCSimError(f"resume: no {backend.describe() if backend else 'checkpoint'} to continue from")
        earlier = backend.read(plan, acc)
    chunks_per_block = plan.block // CHUNK
    if acc.chunks_done % chunks_per_block and acc.chunks_done != -(-plan.n // CHUNK):
        raise MCSimError(f"{backend.describe() if backend else 'checkpoint'} is not at a block boundary; delete it to start afresh")
    progress = sys.stderr.isatty() if progress is None else progress
    run = _Run(plan, acc, backend, earlier, _Progress(plan.n, progress))
    try:
        with interrupts.cooperative():
            finished = run.blocks(
                first=acc.chunks_done // chunks_per_block,
                runner=executor(plan, worker_inputs(plan), workers=workers, dask=dask),
                checkpoint_every=checkpoint_every,
                stop_after_blocks=stop_after_blocks,
                notify=None if progress else notify,
            )
    except KeyboardInterrupt as exc:  # a library caller's Ctrl-C, or a second signal
        raise run.interrupted(getattr(exc, "signal_name", "SIGINT")) from None
    finally:
        run.bar.close()
    if not finished:
        return None
    total = run.so_far()
    return EnsembleResult.from_moments(
        plan, prep, acc, wall_time=total["wall_time"], steps=int(total["steps_total"]), control=control_reference
    )


def _check_control_reference(plan, reference) -> None:
    if plan.control_variate != "twin":
        if reference is not None:
            raise MCSimError("control_reference: this plan follows no control twin (control_variate = 'off')")
        return
    if reference is None:
        raise MCSimError(
            "control_reference: the plan follows a control twin; pass the twin's exact variance "
            "(mcsim.analytic.control_reference(plan)), or plan with control_variate = 'off'"
        )
    t = prepare(plan, warn=False).inputs.t
    if reference.var.shape != (t.size, len(plan.channels)) or reference.key != control_key(plan):
        raise MCSimError("control_reference: computed for another plan; accepted the one of this plan")


def _moments(plan, prep) -> EnsembleMoments:
    """The empty fold of ``plan``'s statistics: the channels, then any crossing series."""
    return EnsembleMoments(
        n_out=prep.inputs.t.size,
        n_ch=prep.inputs.n_series,
        cov_rows=prep.inputs.cov_rows,
        cov2_rows=prep.inputs.cov2_rows,
        coarse=prep.inputs.coarse,
        n_total=plan.n,
        n_trajectories=plan.trajectories,
        n_batches=plan.batches,
        n_control=len(plan.channels) if plan.control_variate == "twin" else 0,
        n_exceed=len(plan.exceedances),
    )


class _Run:
    """One run's fold of block results, strictly in block order, with its checkpoints."""

    def __init__(self, plan, acc: EnsembleMoments, backend: CheckpointBackend | None, earlier: dict, bar: _Progress):
        self.plan, self.acc, self.backend, self.earlier, self.bar = plan, acc, backend, earlier, bar
        self.t0 = time.perf_counter()
        self.steps_total = 0
        self.consistent = True  # a fold interrupted half-way must not be checkpointed
        bar.update(min(plan.n, (acc.chunks_done // (plan.block // CHUNK)) * plan.block))

    def so_far(self) -> dict:
        return {
            "steps_total": self.earlier["steps_total"] + self.steps_total,
            "wall_time": self.earlier["wall_time"] + time.perf_counter() - self.t0,
        }

    def fold(self, res: BlockResult) -> None:
        self.consistent = False
        for ch in res.chunks:
            self.acc.fold(ch)
        idx = self.plan.block_indices(res.block)
        self.acc.status[idx] = res.status
        keep = idx[idx < self.plan.trajectories]
        if len(keep):
            self.acc.trajectories[keep] = res.trajectories
        self.steps_total += int(res.steps.sum())
        self.bar.update(len(idx))
        self.consistent = True

    def checkpoint(self) -> None:
        if self.backend is not None:
            self.backend.write(self.plan, self.acc, self.so_far())

    def interrupted(self, signal_name: str | None) -> RunInterrupted:
        """Checkpoint what is folded (when consistent) and say how far the run got."""
        where = None
        if self.backend is not None and self.consistent:
            self.checkpoint()
            where = self.backend.describe()
        done = min(self.plan.n, self.acc.chunks_done * CHUNK) if where else 0
        return RunInterrupted(done=done, total=self.plan.n, checkpoint=where, signal_name=signal_name or "SIGINT")

    def blocks(self, *, first: int, runner, checkpoint_every: float, stop_after_blocks, notify) -> bool:
        """Run blocks ``first..`` on ``runner`` and fold them in order; False when stopped early
        (``stop_after_blocks``), with a checkpoint."""
        plan = self.plan
        blocks = list(range(first, plan.n_blocks))
        last_ckpt = time.perf_counter()
        done_blocks, next_block = 0, first
        try:
            # a bounded window of blocks in flight; results fold strictly in block order
            futures = {b: runner.submit(b) for b in blocks[: runner.window]}
            upcoming = iter(blocks[runner.window :])
            while next_block < plan.n_blocks:
                self.fold(futures.pop(next_block).result())
                next_block += 1
                done_blocks += 1
                if done_blocks == 1 and notify is not None:
                    self._estimate(notify, next_block, runner.workers * runner.group)
                if interrupts.requested() and next_block < plan.n_blocks:
                    raise self.interrupted(interrupts.requested())
                b = next(upcoming, None)
                if b is not None:
                    futures[b] = runner.submit(b)
                stop = stop_after_blocks is not None and done_blocks >= stop_after_blocks and next_block < plan.n_blocks
                if stop or time.perf_counter() - last_ckpt > checkpoint_every:
                    self.checkpoint()
                    last_ckpt = time.perf_counter()
                if stop:
                    return False
        finally:
            runner.close()
        return True

    def _estimate(self, notify, next_block: int, parallel: int) -> None:
        """Once, after the first block (of the first kernel call, which made ``parallel`` /
        workers of them): the time to go, when it is more than a minute."""
        elapsed = time.perf_counter() - self.t0
        left = elapsed * (self.plan.n_blocks - next_block) / max(1, parallel)
        if left > 60.0:
            notify(f"about {_duration(left)} to go ({self.plan.n_blocks - next_block} blocks; the first took {elapsed:.3g} s)")
