"""Per-realisation result codes, with the message each one carries (as diffrax's ``RESULTS``).

The kernels write the plain integers ``STATUS_*``; result files store them per realisation
(``status`` dataset) and :class:`Status` turns them back into words.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["Status", "STATUS_OK", "STATUS_NONFINITE", "STATUS_MAX_STEPS"]


class Status(IntEnum):
    """What became of one realisation."""

    OK = 0
    NONFINITE = 1
    MAX_STEPS = 2

    @property
    def message(self) -> str:
        """One line saying what the code means."""
        return _MESSAGES[self]


_MESSAGES = {
    Status.OK: "integrated to the end of the run",
    Status.NONFINITE: "the state or an output became non-finite (the integration diverged)",
    Status.MAX_STEPS: "the adaptive stepper reached max_steps before the end of the run",
}

# the kernels' constants (Numba reads module globals as compile-time integers)
STATUS_OK = int(Status.OK)
STATUS_NONFINITE = int(Status.NONFINITE)
STATUS_MAX_STEPS = int(Status.MAX_STEPS)
