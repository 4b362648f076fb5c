"""Stop requests from signals, honoured between blocks.

Raising an exception straight from a signal handler can land anywhere: inside a finaliser or a
callback that swallows it (the run then goes on and exits 0). So while a run is folding blocks,
the CLI's SIGINT and SIGTERM handlers only *record* the request here, and the driver acts on it
at the next block boundary: it writes the checkpoint and stops with
:class:`~mcsim.support.errors.RunInterrupted`. A second signal before that stops at once.
"""

from __future__ import annotations

import contextlib

__all__ = ["cooperative", "active", "request", "requested"]


class _State:
    depth: int = 0  # nested cooperative blocks
    requested: str | None = None  # the signal whose stop is pending


_state = _State()


@contextlib.contextmanager
def cooperative():
    """While active, :func:`request` records a stop instead of the handler raising."""
    _state.depth += 1
    try:
        yield
    finally:
        _state.depth -= 1
        if _state.depth == 0:
            _state.requested = None


def active() -> bool:
    return _state.depth > 0


def request(signal_name: str) -> bool:
    """Record a stop; False if one was already recorded (the caller should stop at once)."""
    first = _state.requested is None
    _state.requested = _state.requested or signal_name
    return first


def requested() -> str | None:
    """The signal whose stop is pending, or None."""
    return _state.requested
