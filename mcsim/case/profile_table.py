"""A profile table: a distance and an elevation column in a CSV (``#`` comments, units in the
header or given), read under the reliability rules of every input file. It serves a case's
measured mean profile (``[profile.mean] table``) and ``mcsim profile-import``
(:mod:`mcsim.roughness.measured`)."""

from __future__ import annotations

import csv
import math
import re

import numpy as np

from ..support.errors import MCSimError
from ..support.inputs import read_input
from ..support.units import unit_factor

__all__ = ["read_profile_csv", "read_mean_table", "MAX_PROFILE_BYTES", "SPACING_TOLERANCE"]

MAX_PROFILE_BYTES = 256 * 1024 * 1024
SPACING_TOLERANCE = 0.01  # of a spacing: how far a position may lie off the equally spaced grid (rounded digits)
_UNIT = re.compile(r"^\s*([^(\[]*?)\s*[(\[]\s*([^)\]]+?)\s*[)\]]\s*$")


def _fail(path: str, why: str) -> MCSimError:
    return MCSimError(f"profile '{path}': {why}")


def read_profile_csv(path: str, *, x_unit: str | None = None, h_unit: str | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """``(x (m), h (m), {"x_unit", "h_unit", "columns"})`` of a profile CSV (module docstring);
    positions increasing and each within :data:`SPACING_TOLERANCE` of a spacing of the equally
    spaced grid from the first to the last (then taken as that grid: distances written with a
    few decimals), at least 3 rows, every value a finite number."""
    data = read_input(path, f"profile '{path}': the file", MAX_PROFILE_BYTES)
    if not data:
        raise _fail(path, "is empty; accepted a CSV with a distance and an elevation column")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise _fail(path, f"is not UTF-8 text (byte {exc.start})") from None
    header, rows = None, []
    for n, row in enumerate(csv.reader(text.splitlines())):
        if not row or not any(c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [c.strip() for c in row]
            if len(header) < 2:
                raise _fail(path, f"line {n + 1}: the header has {len(header)} column; accepted a distance and an elevation column")
            continue
        if len(row) < 2:
            raise _fail(path, f"line {n + 1}: {len(row)} value, the header has {len(header)} columns")
        try:
            at, height = float(row[0]), float(row[1])
        except ValueError:
            raise _fail(path, f"line {n + 1}: {row[0].strip()!r} or {row[1].strip()!r} is not a number") from None
        if not (math.isfinite(at) and math.isfinite(height)):
            raise _fail(path, f"line {n + 1}: not a finite number")
        rows.append((at, height))
    if header is None:
        raise _fail(path, "has no header; accepted a header naming the distance and the elevation columns")
    if len(rows) < 3:
        raise _fail(path, f"has {len(rows)} rows; accepted at least 3")
    units = []
    for k, (given, expected, what) in enumerate(((x_unit, "m", "distance"), (h_unit, "m", "elevation"))):
        m = _UNIT.match(header[k])
        in_header = m.group(2) if m else None
        unit = given or in_header or "m"
        factor = unit_factor(unit, expected)
        if factor is None:
            raise _fail(path, f"the {what} unit {unit!r} is not a length; accepted such as m, mm, km")
        units.append((unit, factor))
    arr = np.array(rows)
    x, h = arr[:, 0] * units[0][1], arr[:, 1] * units[1][1]
    steps = np.diff(x)
    if not np.all(steps > 0):
        k = int(np.argmax(steps <= 0))
        raise _fail(path, f"distances are not increasing at row {k + 2}; accepted increasing, equally spaced distances")
    dx = float((x[-1] - x[0]) / (x.size - 1))
    off = np.abs(x - (x[0] + dx * np.arange(x.size)))
    if np.max(off) > SPACING_TOLERANCE * dx:
        k = int(np.argmax(off))
        raise _fail(
            path,
            f"distances are not equally spaced (row {k + 2} lies {off[k]:.6g} m off the grid of {dx:.9g} m; "
            f"accepted within {SPACING_TOLERANCE:g} of a spacing); resample them",
        )
    # distances written with a few decimals: the uniform grid they round
    x = x[0] + dx * np.arange(x.size)
    return x, h, {"x_unit": units[0][0], "h_unit": units[1][0], "columns": header[:2]}


def read_mean_table(path: str, sha256: str | None = None) -> tuple[np.ndarray, np.ndarray, str]:
    """``(x, h, sha256)`` of a case's measured mean profile (``profile.mean.table``): refused as
    a case key (one line naming it); with ``sha256`` the file must still have it."""
    import hashlib

    from ..support.errors import CaseError

    try:
        digest = hashlib.sha256(read_input(path, "case key 'profile.mean.table': the file", MAX_PROFILE_BYTES)).hexdigest()
        if sha256 is not None and digest != sha256:
            raise CaseError(
                f"case key 'profile.mean.table' = {path!r}: the file changed since the case was loaded "
                f"(sha256 {sha256[:12]}... recorded, {digest[:12]}... now)"
            )
        x, h, _ = read_profile_csv(path)
    except CaseError:
        raise
    except MCSimError as exc:
        raise CaseError(f"case key 'profile.mean.table': {exc}") from None
    return x, h, digest
