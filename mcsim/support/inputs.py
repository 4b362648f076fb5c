"""Reading an input file once, bounded by what it yields.

Every file a command reads (a case, a PSD table, a reference) is read here: a regular file or a
pipe (``--reference <(make-table)``) is read once, in full, up to a limit counted on the bytes
that actually arrive, not on the size the file system reports (a pipe and ``/dev/zero`` report
0); a character or block device, a socket or a folder is refused in one line; a FIFO without a
writer reads as empty instead of blocking. Callers parse the bytes from memory, so that sniffing
a file's kind never consumes a pipe.
"""

from __future__ import annotations

import os
import stat

from .errors import MCSimError

__all__ = ["read_input", "MiB"]

MiB = 2**20
_CHUNK = 4 * MiB


def read_input(path, what: str, limit: int) -> bytes:
    """The bytes of ``path`` (``what`` names it in refusals), at most ``limit`` of them."""
    shown = os.fspath(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise MCSimError(f"{what} '{shown}' does not exist") from None
    except OSError as exc:
        raise MCSimError(f"{what} '{shown}' cannot be read: {exc.strerror or exc}") from None
    mode = st.st_mode
    if stat.S_ISDIR(mode):
        raise MCSimError(f"{what} '{shown}' is a folder; accepted a file")
    if not (stat.S_ISREG(mode) or stat.S_ISFIFO(mode)):
        kind = "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file"
        raise MCSimError(f"{what} '{shown}' is {kind}; accepted a regular file or a pipe")
    try:
        # non-blocking open: a FIFO nobody writes to opens at once (and then reads as empty)
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise MCSimError(f"{what} '{shown}' cannot be read: {exc.strerror or exc}") from None
    try:
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        parts, total = [], 0
        while True:
            block = os.read(fd, min(_CHUNK, limit + 1 - total))
            if not block:
                break
            parts.append(block)
            total += len(block)
            if total > limit:
                raise MCSimError(f"{what} '{shown}' yields more than {limit / MiB:g} MiB; accepted a smaller file")
    except OSError as exc:
        raise MCSimError(f"{what} '{shown}' cannot be read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    return b"".join(parts)
