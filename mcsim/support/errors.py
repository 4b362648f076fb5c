"""Errors that reach the user as one line of text.

Every error raised for bad input derives from :class:`MCSimError`. The CLI prints its message on
one line and exits with status 2; the library raises it like any ``ValueError``.
"""

import math
import numbers


class MCSimError(ValueError):
    """Base class for errors caused by user input; the message is one self-contained line."""

    exit_code = 2


class MCSimWarning(UserWarning):
    """A run that will proceed but whose numbers the user should doubt (or know more about)."""


class CaseError(MCSimError):
    """A case (built-in name, TOML file or override) is malformed or out of range."""


def check_int(name: str, value, lo: int, hint: str = "", hi: int | None = None) -> int:
    """``value`` as an int ``>= lo`` (and ``<= hi``), or a one-line :class:`MCSimError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < lo or (hi is not None and int(value) > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise MCSimError(f"{name} = {value!r}: accepted an integer {rng}{hint}")
    return int(value)


class OutputError(MCSimError):
    """Writing an output failed (a full disk, a file-size limit); nothing was replaced."""

    exit_code = 1


class RunFailure(MCSimError):
    """The work ran but its result cannot be trusted (every realisation failed, non-finite
    statistics); the message says what and where the evidence was written."""

    exit_code = 1


class RunInterrupted(Exception):
    """A run stopped by SIGINT or SIGTERM after saving its checkpoint (when it has one).

    Not a ``KeyboardInterrupt``: it carries what was saved up to the CLI, which a framework's
    interrupt handling (click turns ``KeyboardInterrupt`` into ``Abort``) would drop."""

    def __init__(self, *, done: int, total: int, checkpoint: str | None, signal_name: str = "SIGINT"):
        super().__init__(done, total, checkpoint, signal_name)
        self.done, self.total, self.checkpoint, self.signal_name = done, total, checkpoint, signal_name

    def __str__(self) -> str:
        if self.checkpoint is None:
            return f"interrupted ({self.signal_name}) with no checkpoint; nothing was written"
        return f"interrupted ({self.signal_name}); {self.done} of {self.total} realisations are saved in the {self.checkpoint}"


class Terminated(KeyboardInterrupt):
    """Raised in the main thread by the CLI's SIGTERM handler, so a run checkpoints as on SIGINT."""

    signal_name = "SIGTERM"


def check_float(
    name: str, value, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False, hi_open: bool = False, unit: str = ""
) -> float:
    """``value`` as a finite float in the given range, or a one-line :class:`MCSimError`."""
    lo_txt = "" if lo is None else (f" > {lo:g}" if lo_open else f" >= {lo:g}")
    hi_txt = "" if hi is None else (f" < {hi:g}" if hi_open else f" <= {hi:g}")
    accepted = f"a finite number{lo_txt}{' and' if lo_txt and hi_txt else ''}{hi_txt}{f' ({unit})' if unit else ''}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise MCSimError(f"{name} = {value!r}: accepted {accepted}")
    v = float(value)
    below = lo is not None and (v <= lo if lo_open else v < lo)
    above = hi is not None and (v >= hi if hi_open else v > hi)
    if not math.isfinite(v) or below or above:
        raise MCSimError(f"{name} = {value!r}: accepted {accepted}")
    return v
