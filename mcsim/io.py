"""Files: atomic output and provenance shared by every result file of the project.

A file is written under a temporary name in its destination folder, flushed and fsync'd, then
moved into place with ``os.replace``: a reader never sees half a file, and a failed or
interrupted run leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import platform
import shutil
import tempfile

from .errors import MCSimError

__all__ = ["atomic_path", "atomic_directory", "provenance", "check_writable"]


def check_writable(path: str, what: str = "output") -> str:
    """Refuse an output path whose folder does not exist or cannot be written, before any work."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path)) or "."
    if os.path.isdir(path):
        raise MCSimError(f"{what} '{path}' is a directory; accepted a file path")
    if not os.path.isdir(folder):
        raise MCSimError(f"{what} '{path}': folder '{folder}' does not exist")
    if not os.access(folder, os.W_OK):
        raise MCSimError(f"{what} '{path}': folder '{folder}' is not writable")
    return path


@contextlib.contextmanager
def atomic_path(path: str):
    """Yield a temporary path beside ``path``; on success fsync it and move it to ``path``."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".part", dir=folder)
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


@contextlib.contextmanager
def atomic_directory(path: str):
    """Yield a temporary folder beside ``path``; on success move it to ``path`` (which must not
    exist or be empty)."""
    path = os.fspath(path)
    if os.path.exists(path) and (not os.path.isdir(path) or os.listdir(path)):
        raise MCSimError(f"output folder '{path}' exists and is not empty; accepted a new or empty folder")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent) or not os.access(parent, os.W_OK):
        raise MCSimError(f"output folder '{path}': parent '{parent}' does not exist or is not writable")
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(path)}.", suffix=".part", dir=parent)
    try:
        yield tmp
        if os.path.isdir(path):
            os.rmdir(path)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            shutil.rmtree(tmp)


def provenance() -> dict:
    """Versions and time for the attributes of a result file."""
    import h5py
    import numpy
    import scipy

    from ._version import __version__

    return {
        "mcsim_version": __version__,
        "numpy_version": numpy.__version__,
        "scipy_version": scipy.__version__,
        "h5py_version": h5py.__version__,
        "python_version": platform.python_version(),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
