"""One BLAS thread count for every number the tool computes.

The last bits of an eigen-decomposition or a matrix product follow the number of BLAS threads
(about 1e-13 of a channel's peak for the model's eigenvectors), and that number follows the
machine's cores and ``OMP_NUM_THREADS`` / ``OPENBLAS_NUM_THREADS``. So that the same case and seed
give the same datasets bit for bit on any machine and under any such setting, the model's linear
algebra runs on :data:`BLAS_THREADS` threads: the ``mcsim`` command pins it for the whole process,
and the library's entry points (model building, run preparation, the analytical methods) pin it
for their duration. Two is the count the project's recorded numbers were computed with.
"""

from __future__ import annotations

import contextlib
import functools

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

__all__ = ["BLAS_THREADS", "pinned_blas", "with_pinned_blas", "pin_process", "blas_threads"]

BLAS_THREADS = 2


@contextlib.contextmanager
def pinned_blas():
    """Run the block with :data:`BLAS_THREADS` BLAS threads (then restore the caller's)."""
    with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
        yield


def with_pinned_blas(func):
    """Decorator form of :func:`pinned_blas`."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with pinned_blas():
            return func(*args, **kwargs)

    return wrapper


_process_pin: list = []


def pin_process() -> None:
    """Pin the whole process (the CLI: an application may; a library may not)."""
    if _process_pin:
        return
    np.linalg.eigh(np.eye(2))  # load the BLAS first, so that the limit reaches it
    _process_pin.append(threadpool_limits(limits=BLAS_THREADS, user_api="blas"))


def blas_threads() -> str:
    """The BLAS libraries and their thread counts as the pinned blocks see them."""
    np.linalg.eigh(np.eye(2))
    with pinned_blas():
        return ",".join(sorted({f"{i['internal_api']}:{i['num_threads']}" for i in threadpool_info() if i.get("user_api") == "blas"}))
