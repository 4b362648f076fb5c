"""Where Numba keeps the compiled kernels: a user cache folder per kernel source, never the
installed package.

Numba's default writes its cache beside the sources, into ``site-packages/mcsim/__pycache__``.
pip does not know those files: replacing the installed package by an editable one (the README's
two commands in order) then leaves a folder that shadows the new install as a namespace package
(``cannot import name '__version__' from 'mcsim' (unknown location)``). So the cache goes to
``$NUMBA_CACHE_DIR``, or ``$XDG_CACHE_HOME/mcsim/numba`` (``~/.cache/mcsim/numba``), in a folder
named by a digest of the kernels' sources: Numba's cache index pickles the named tuples a kernel
takes, and an index written by another version of them (a field or a class renamed) fails to
unpickle instead of being recompiled, so each version of the sources gets a fresh folder.

A folder that cannot be created or written (``NUMBA_CACHE_DIR`` naming a regular file, a
read-only home) would make Numba fall back to the package folder; the cache then goes to a
per-user folder under the system's temporary folder instead, and where even that fails caching
is still kept out of the package (``NUMBA_CACHE_DIR`` names a folder Numba cannot write, and it
compiles without caching).
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile

__all__ = ["kernel_cache_dir", "kernel_source_digest"]

_PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def kernel_source_digest(package: str = _PACKAGE) -> str:
    """SHA-256 (first 16 hex digits) of every module of ``package`` that compiles a kernel or
    defines the named tuples kernels take, path and content."""
    h = hashlib.sha256()
    for dirpath, dirnames, files in os.walk(package):
        dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
        for name in sorted(files):
            if not name.endswith(".py"):
                continue
            with open(os.path.join(dirpath, name), "rb") as fh:
                text = fh.read()
            if b"njit" in text or b"NamedTuple" in text:
                h.update(os.path.relpath(os.path.join(dirpath, name), package).encode() + b"\0" + text + b"\0")
    return h.hexdigest()[:16]


def _base() -> str:
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        head, leaf = os.path.split(user.rstrip(os.sep))
        return head if leaf.startswith("kernels-") else user  # a parent mcsim process chose it
    home = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(home, "mcsim", "numba")


def _usable(folder: str) -> bool:
    """``folder`` exists (or was made) as a writable folder outside the package."""
    real = os.path.realpath(folder)
    if real == _PACKAGE or real.startswith(_PACKAGE + os.sep):
        return False
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return False
    return os.path.isdir(folder) and os.access(folder, os.W_OK | os.X_OK)


def kernel_cache_dir() -> str:
    """The folder Numba caches this process's compiled functions in (module docstring)."""
    leaf = f"kernels-{kernel_source_digest()}"
    first = os.path.join(_base(), leaf)
    if _usable(first):
        return first
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    fallback = os.path.join(tempfile.gettempdir(), f"mcsim-numba-{uid}", leaf)
    if _usable(fallback):
        return fallback
    return first  # not writable: Numba compiles without caching, never into the package


def _configure() -> None:
    path = kernel_cache_dir()
    os.environ["NUMBA_CACHE_DIR"] = path
    numba = sys.modules.get("numba")
    if numba is not None:  # imported before mcsim: its config is already read
        numba.config.CACHE_DIR = path


_configure()
