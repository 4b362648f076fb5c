"""Figures: the one place the library touches matplotlib.

The library never switches matplotlib's backend (that belongs to the application: the ``mcsim``
command selects the non-interactive one, and headless matplotlib falls back to it by itself).
Figures are written atomically, as every other output file.
"""

from __future__ import annotations

from .io import atomic_path

__all__ = ["pyplot", "save_png"]


def pyplot():
    """``matplotlib.pyplot``, imported on first use (the library does not load it otherwise)."""
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: str, dpi: int = 100) -> None:
    """Write ``fig`` to ``path`` as PNG atomically and close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    pyplot().close(fig)
