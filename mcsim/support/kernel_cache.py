"""Where Numba keeps the compiled kernels: a user cache folder, never the installed package.

Numba's default writes its cache beside the sources, into ``site-packages/mcsim/__pycache__``.
pip does not know those files: replacing the installed package by an editable one (the README's
two commands in order) then leaves a folder that shadows the new install as a namespace package
(``cannot import name '__version__' from 'mcsim' (unknown location)``). So, unless the user set
``NUMBA_CACHE_DIR``, the cache goes to ``$XDG_CACHE_HOME/mcsim/numba`` (``~/.cache/mcsim/numba``).
Numba keys each entry by the full source path, so several installations never share entries.
"""

from __future__ import annotations

import os
import sys

__all__ = ["kernel_cache_dir"]


def kernel_cache_dir() -> str:
    """The folder Numba caches this process's compiled functions in."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "mcsim", "numba")


def _configure() -> None:
    path = kernel_cache_dir()
    os.environ.setdefault("NUMBA_CACHE_DIR", path)
    numba = sys.modules.get("numba")
    if numba is not None and not numba.config.CACHE_DIR:  # imported before mcsim: config already read
        numba.config.CACHE_DIR = path


_configure()
