"""Where blocks run: threads in this process, or a Dask cluster. Both take ``run_block`` calls
and hand back futures; the driver folds their results in block order, so the numbers do not
depend on the executor."""

from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor

from ..support.errors import MCSimError, check_int
from .worker import fold_group, run_block, run_blocks

__all__ = ["ThreadBlocks", "DaskBlocks", "executor", "MAX_WORKERS", "check_dask_address"]

MAX_WORKERS = 1024  # threads in one process
DASK_CONNECT_TIMEOUT = 10.0  # s


def check_dask_address(address) -> str:
    """``local:K`` (K >= 1) or a scheduler address (``tcp://host:port``, ``host:port``); else one line."""
    accepted = "local:K with K >= 1, or a scheduler address such as tcp://host:8786"
    if not isinstance(address, str) or not address.strip():
        raise MCSimError(f"dask = {address!r}: accepted {accepted}")
    if address.startswith("local:"):
        k = address.split(":", 1)[1]
        if not k.isdigit() or not 1 <= int(k) <= MAX_WORKERS:
            raise MCSimError(f"dask = {address!r}: accepted local:K with 1 <= K <= {MAX_WORKERS}, or a scheduler address")
        return address
    rest = address.split("://", 1)[1] if "://" in address else address
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536 or any(c.isspace() for c in address):
        raise MCSimError(f"dask = {address!r}: accepted {accepted}")
    return address


class ThreadBlocks:
    """Blocks on ``workers`` threads (the kernels release the GIL). Where the composed maps fold
    the moments, a thread takes :func:`~mcsim.engine.worker.fold_group` consecutive blocks in
    one kernel call and hands each block its own result (the same bits as alone)."""

    def __init__(self, plan, inputs, workers: int | None = None):
        workers = (os.cpu_count() or 1) if workers is None else check_int("workers", workers, 1, hi=MAX_WORKERS)
        self.plan, self.inputs = plan, inputs
        self.pool = ThreadPoolExecutor(max_workers=workers)
        self.workers = workers
        self.group = fold_group(plan, inputs)
        self.window = 2 * workers * self.group  # two kernel calls in flight per thread
        self._pending: dict[int, Future] = {}  # blocks of groups already submitted

    def submit(self, b: int):
        if self.group == 1:
            return self.pool.submit(run_block, self.plan, b, self.inputs)
        mine = self._pending.pop(b, None)
        if mine is not None:
            return mine
        group = list(range(b, min(b + self.group, self.plan.n_blocks)))
        parts: list[Future] = [Future() for _ in group]
        self.pool.submit(run_blocks, self.plan, group, self.inputs).add_done_callback(lambda whole: _hand_out(whole, parts))
        self._pending.update(zip(group[1:], parts[1:]))
        return parts[0]

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
        self._pending.clear()


def _hand_out(whole: Future, parts: list) -> None:
    """Each block's future of a group's call: its result, or the call's error or cancellation."""
    if whole.cancelled():
        for part in parts:
            part.cancel()
    elif whole.exception() is not None:
        for part in parts:
            part.set_exception(whole.exception())
    else:
        for part, result in zip(parts, whole.result(), strict=True):
            part.set_result(result)


class DaskBlocks:
    """Blocks on a Dask cluster: ``"local:K"`` starts K local worker processes; otherwise the
    address of a running scheduler. The inputs are scattered once to every worker."""

    def __init__(self, plan, inputs, address: str):
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise MCSimError("--dask needs the 'distributed' package: pip install 'mcsim[dask]'") from None
        self.cluster = None
        address = check_dask_address(address)
        self._environ = dict(os.environ)  # a LocalCluster sets OPENBLAS_NUM_THREADS=1 and more in this process
        if address.startswith("local:"):
            k = int(address.split(":", 1)[1])
            self.cluster = LocalCluster(n_workers=k, threads_per_worker=1, processes=True, dashboard_address=None)
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(address, timeout=DASK_CONNECT_TIMEOUT)
            except (OSError, TimeoutError, ValueError, TypeError) as exc:
                reason = " ".join(str(exc).split())[:200] or type(exc).__name__
                raise MCSimError(
                    f"dask = {address!r}: no scheduler answered within {DASK_CONNECT_TIMEOUT:g} s ({reason}); "
                    "accepted the address of a running scheduler, or local:K"
                ) from None
        self.plan = plan
        self.shared = self.client.scatter(inputs, broadcast=True)
        self.window = max(4, 2 * len(self.client.scheduler_info().get("workers", {})))
        self.workers, self.group = self.window // 2, 1

    def submit(self, b: int):
        return self.client.submit(run_block, self.plan, b, self.shared, pure=False)

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        # give the caller's process its environment back (processes it starts later would
        # otherwise inherit one BLAS thread, and their LAPACK results other last bits)
        for key in set(os.environ) - set(self._environ):
            del os.environ[key]
        os.environ.update(self._environ)


def executor(plan, inputs, *, workers: int | None = None, dask: str | None = None):
    """The executor a run asked for."""
    return DaskBlocks(plan, inputs, dask) if dask else ThreadBlocks(plan, inputs, workers)
