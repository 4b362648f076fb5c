"""Units as the tool's files write them, read back: ``m``, ``m/s``, ``m/s^2``, ``N``, ``N m``,
``s``, their products and squares (``m^2``, ``(m/s)^2``, ``m N``), with the usual prefixes and
``g`` (standard gravity), so that a user's file or option in ``mm`` or ``kN`` is converted to
the SI unit of its channel, and anything else is refused by name.

A unit is parsed into a factor and the powers of metre, second and newton: ``mm/s^2`` is
``1e-3`` times ``m s^-2``; ``(kN m)^2`` is ``1e6`` times ``N^2 m^2``.
"""

from __future__ import annotations

import math
import re

__all__ = ["parse_unit", "unit_factor", "STANDARD_GRAVITY"]

STANDARD_GRAVITY = 9.80665  # m/s^2

# symbol -> (factor, (m, s, N) powers)
_SYMBOLS = {
    "m": (1.0, (1, 0, 0)),
    "mm": (1e-3, (1, 0, 0)),
    "cm": (1e-2, (1, 0, 0)),
    "km": (1e3, (1, 0, 0)),
    "um": (1e-6, (1, 0, 0)),
    "µm": (1e-6, (1, 0, 0)),
    "s": (1.0, (0, 1, 0)),
    "ms": (1e-3, (0, 1, 0)),
    "min": (60.0, (0, 1, 0)),
    "h": (3600.0, (0, 1, 0)),
    "N": (1.0, (0, 0, 1)),
    "kN": (1e3, (0, 0, 1)),
    "MN": (1e6, (0, 0, 1)),
    "g": (STANDARD_GRAVITY, (1, -2, 0)),
    "1": (1.0, (0, 0, 0)),
}
_TOKEN = re.compile(r"\s*(\(|\)|/|\*|\^\s*[-+]?\d+|[A-Za-zµ]+|1)\s*")


def parse_unit(text: str) -> tuple[float, tuple[int, int, int]] | None:
    """``(factor, (m, s, N) powers)`` of a unit string, or None if it is not one this reads."""
    if not isinstance(text, str) or not text.strip():
        return None
    pos, tokens = 0, []
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m:
            return None
        tokens.append(m.group(1).replace(" ", ""))
        pos = m.end()

    def term(i):  # a symbol or a parenthesised product, with an optional exponent
        if i >= len(tokens):
            return None, i
        if tokens[i] == "(":
            value, i = product(i + 1)
            if value is None or i >= len(tokens) or tokens[i] != ")":
                return None, i
            i += 1
        elif tokens[i] in _SYMBOLS:
            value, i = _SYMBOLS[tokens[i]], i + 1
        else:
            return None, i
        if i < len(tokens) and tokens[i].startswith("^"):
            k = int(tokens[i][1:])
            value, i = (value[0] ** k, tuple(p * k for p in value[1])), i + 1
        return value, i

    def product(i):
        value, i = term(i)
        if value is None:
            return None, i
        while i < len(tokens) and tokens[i] != ")":
            divide = tokens[i] == "/"
            if tokens[i] in ("/", "*"):
                i += 1
            other, i = term(i)
            if other is None:
                return None, i
            sign = -1 if divide else 1
            value = (value[0] * other[0] ** sign, tuple(a + sign * b for a, b in zip(value[1], other[1])))
        return value, i

    value, i = product(0)
    if value is None or i != len(tokens) or not math.isfinite(value[0]) or value[0] <= 0:
        return None
    return value


def unit_factor(given: str, expected: str) -> float | None:
    """The factor that takes a value in ``given`` to ``expected`` (the same dimension), or None
    where ``given`` is not a unit of that dimension."""
    a, b = parse_unit(given), parse_unit(expected)
    if a is None or b is None or a[1] != b[1]:
        return None
    return a[0] / b[0]
