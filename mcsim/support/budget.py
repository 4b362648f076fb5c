"""Budgets: what a command will allocate, write and integrate, estimated before it starts.

Every command estimates its memory, its output size and its step count before allocating, and
refuses in one line, giving the estimate and the limit, when it cannot finish: the limits are
the machine's available memory and the free space of the output's disk, or a documented ceiling
(:data:`CEILINGS`; ``docs/reliability.md``).
"""

from __future__ import annotations

import math
import os
import shutil

from .errors import MCSimError

__all__ = [
    "CEILINGS",
    "available_memory",
    "free_disk",
    "file_size_limit",
    "check_memory",
    "check_disk",
    "check_steps",
    "format_bytes",
]

# documented ceilings: beyond them a run cannot finish on any single machine in a working day
CEILINGS = {
    "steps_per_realisation": 10**8,  # integration steps of one realisation (duration / dt)
    "output_times": 10**7,  # points of the output grid
    "profile_points": 10**9,  # points of one sampled profile trace
}

_MEMORY_SHARE = 0.8  # of the available memory a command may plan to use


def format_bytes(n: float) -> str:
    """``n`` bytes in a human unit (binary prefixes)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024.0
    return f"{n:.3g} PiB"  # pragma: no cover


def available_memory() -> int:
    """Bytes of memory available to a new allocation (Linux ``MemAvailable``; else physical)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:  # pragma: no cover - not Linux
        pass
    try:  # pragma: no cover
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return 2**63


def free_disk(path: str) -> int:
    """Free bytes on the disk that holds ``path`` (or its folder)."""
    folder = os.path.dirname(os.path.abspath(path)) if not os.path.isdir(path) else path
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return 2**63


def check_memory(what: str, nbytes: float) -> None:
    """Refuse when ``nbytes`` exceeds the share of available memory a command may use."""
    limit = _MEMORY_SHARE * available_memory()
    if nbytes > limit:
        raise MCSimError(
            f"{what} needs about {format_bytes(nbytes)} of memory; this machine has "
            f"{format_bytes(limit / _MEMORY_SHARE)} available (limit {format_bytes(limit)}); accepted a smaller request"
        )


def file_size_limit() -> float:
    """The process's file-size limit in bytes (``ulimit -f``), or infinity."""
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    except (ImportError, OSError, ValueError):  # pragma: no cover - not POSIX
        return math.inf
    return math.inf if soft == resource.RLIM_INFINITY else float(soft)


def check_disk(what: str, path: str, nbytes: float) -> None:
    """Refuse when an output of about ``nbytes`` does not fit on the disk of ``path`` or under
    the process's file-size limit."""
    free = free_disk(path)
    if nbytes > free:
        raise MCSimError(
            f"{what} '{path}' would take about {format_bytes(nbytes)}; its disk has {format_bytes(free)} free; "
            "accepted a smaller request"
        )
    limit = file_size_limit()
    if nbytes > limit:
        raise MCSimError(
            f"{what} '{path}' would take about {format_bytes(nbytes)}; the file-size limit (ulimit -f) is "
            f"{format_bytes(limit)}; accepted a smaller request or a higher limit"
        )


def check_steps(name: str, value, steps: float, ceiling_key: str, hint: str) -> None:
    """Refuse a count beyond a documented ceiling, naming the parameter that set it."""
    limit = CEILINGS[ceiling_key]
    if steps > limit:
        raise MCSimError(
            f"{name} = {value!r} gives {steps:.3g} {ceiling_key.replace('_', ' ')}; accepted at most {limit:.0e} ({hint})"
        )
