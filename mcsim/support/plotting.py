"""Figures: the one place the library touches matplotlib.

The library never switches matplotlib's backend (that belongs to the application: the ``mcsim``
command selects the non-interactive one, and headless matplotlib falls back to it by itself).
Figures are written atomically, as every other output file.
"""

from __future__ import annotations

import contextvars
import multiprocessing
import os
import threading
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

from .io import atomic_path

__all__ = ["pyplot", "save_png", "save_png_over", "draw_all"]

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


def save_png_over(fig, path: str, still, key) -> None:
    """Write ``fig`` as :func:`save_png` does (at the figure's own dpi), drawing afresh only what
    changed: a figure drawn again for many channels keeps ``still`` (artists that look the same
    for each, e.g. the shared time axes; ``key`` says what their look depends on) with the
    figure's and the axes' backgrounds as a copy of the pixels, made once per ``key``, and each
    save draws the other artists over that copy in the order a full draw takes them (per axes
    by z-order, then the figure's own). Nothing drawn afresh may overlap a still part of another
    axes; then the pixels are those of a full draw."""
    import matplotlib as mpl

    canvas = fig.canvas
    rc = mpl.rcParams
    own_colours = rc["savefig.facecolor"] == rc["savefig.edgecolor"] == "auto"
    dressed = not own_colours or rc["savefig.transparent"] or rc["savefig.bbox"] is not None
    if dressed or not all(hasattr(canvas, m) for m in ("copy_from_bbox", "restore_region", "buffer_rgba")):
        # savefig would dress or crop the canvas (a user's rc settings), or the canvas keeps no
        # pixels (not Agg): the full draw
        save_png(fig, path, dpi=fig.dpi, close=False)
        return
    for ax in fig.axes:
        ax.get_xlim()  # brings the autoscaled limits up to date, as a full draw does first
    still = set(still)
    moving = []
    for ax in fig.axes:
        skip = still | {ax.patch, ax.title, ax._left_title, ax._right_title}
        moving += sorted((a for a in ax.get_children() if a not in skip), key=lambda a: a.get_zorder())
    moving += sorted((a for a in fig.get_children() if a is not fig.patch and a not in fig.axes), key=lambda a: a.get_zorder())
    cached = getattr(fig, "_mcsim_still", None)
    if cached is None or cached[0] != key:
        shown = [a for a in moving if a.get_visible()]
        for a in shown:
            a.set_visible(False)
        try:
            canvas.draw()
            cached = (key, canvas.copy_from_bbox(fig.bbox))
        finally:
            for a in shown:
                a.set_visible(True)
        fig._mcsim_still = cached
    canvas.restore_region(cached[1])
    renderer = canvas.get_renderer()
    for a in moving:
        if a.get_visible():
            a.draw(renderer)
    from matplotlib.image import imsave

    with atomic_path(path) as tmp:
        imsave(tmp, canvas.buffer_rgba(), format="png", origin="upper", dpi=fig.dpi, pil_kwargs={"compress_level": 3})


def _draw(i: int) -> None:
    # a fresh context: a figure drawn in a worker is written where it was asked, never left
    # staged in an Outputs of the parent's (the worker's copy would be lost with it)
    assert _TASKS is not None
    contextvars.Context().run(_TASKS[i])


def draw_all(tasks: list[Callable[[], None]], workers: int | None = None) -> None:
    """Run figure-drawing ``tasks`` (each writes its own file), on up to ``workers`` forked
    processes (default: the cores): matplotlib holds the interpreter lock while it draws, so
    threads would take turns. Each figure is drawn alone from the same numbers, so the files
    do not depend on the count. Where processes cannot be forked, or where another thread is
    alive (a notebook's kernel, a Dask client, a caller's pool), one after the other: a fork
    copies only the calling thread, so a lock another thread holds at that moment (the
    allocator's, logging's, a library's) stays locked in the child for ever."""
    global _TASKS
    count = min(len(tasks), workers or os.cpu_count() or 1)
    if count <= 1 or "fork" not in multiprocessing.get_all_start_methods() or threading.active_count() > 1:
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
