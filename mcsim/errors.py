"""Errors that reach the user as one line of text.

Every error raised for bad input derives from :class:`MCSimError`. The CLI prints its message on
one line and exits with status 2; the library raises it like any ``ValueError``.
"""


class MCSimError(ValueError):
    """Base class for errors caused by user input; the message is one self-contained line."""

    exit_code = 2


class CaseError(MCSimError):
    """A case (built-in name, TOML file or override) is malformed or out of range."""


def check_int(name: str, value, lo: int, hint: str = "") -> int:
    """``value`` as an int ``>= lo``, or a one-line :class:`MCSimError` naming ``name``."""
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < lo:
        raise MCSimError(f"{name} = {value!r}: accepted an integer >= {lo}{hint}")
    return int(value)
