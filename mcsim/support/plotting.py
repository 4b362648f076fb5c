"""Figures: the one place the library touches matplotlib.

The library never switches matplotlib's backend (that belongs to the application: the ``mcsim``
command selects the non-interactive one, and headless matplotlib falls back to it by itself).
Figures are written atomically, as every other output file.
"""

from __future__ import annotations

import contextvars
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

from .io import atomic_path

__all__ = ["pyplot", "save_png", "draw_all"]

_TASKS: list[Callable[[], None]] | None = None  # the figures a forked worker draws, by index


def pyplot():
    """``matplotlib.pyplot``, imported on first use (the library does not load it otherwise)."""
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: str, dpi: int = 100, *, close: bool = True) -> None:
    """Write ``fig`` to ``path`` as PNG atomically and close it (unless it is drawn again)."""
    with atomic_path(path) as tmp:
        # zlib level 3 instead of PIL's 6: 25 ms instead of 42 ms a 720 x 720 figure (a sixth of
        # drawing one), for files 1-2 % larger
        fig.savefig(tmp, format="png", dpi=dpi, pil_kwargs={"compress_level": 3})
    if close:
        pyplot().close(fig)


def _draw(i: int) -> None:
    # a fresh context: a figure drawn in a worker is written where it was asked, never left
    # staged in an Outputs of the parent's (the worker's copy would be lost with it)
    assert _TASKS is not None
    contextvars.Context().run(_TASKS[i])


def draw_all(tasks: list[Callable[[], None]], workers: int | None = None) -> None:
    """Run figure-drawing ``tasks`` (each writes its own file), on up to ``workers`` forked
    processes (default: the cores): matplotlib holds the interpreter lock while it draws, so
    threads would take turns. Each figure is drawn alone from the same numbers, so the files
    do not depend on the count. Where processes cannot be forked, one after the other."""
    global _TASKS
    count = min(len(tasks), workers or os.cpu_count() or 1)
    if count <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        for task in tasks:
            task()
        return
    pyplot()  # imported once, before the fork, not once per worker
    _TASKS = tasks
    try:
        with ProcessPoolExecutor(count, mp_context=multiprocessing.get_context("fork")) as pool:
            list(pool.map(_draw, range(len(tasks))))
    finally:
        _TASKS = None
