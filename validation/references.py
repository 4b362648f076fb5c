"""Anyone's closed form as a reference for ``mcsim validate``: files and callables.

A reference gives, for some channels, the mean and/or the variance as functions of time:

* an HDF5 file in the simulator's layout (``t``, ``channels``, ``mean``, ``var``; what
  ``mcsim analytic -o`` writes; its digests are checked when it carries them);
* a CSV file: ``#`` comment lines (units, provenance) anywhere before the header, a header ``t``
  followed by columns ``<channel>.mean`` and ``<channel>.var`` (any subset), one row per time;
* from Python, a callable ``f(t) -> {channel: (mean, var)}`` (either may be None) on the run's
  output times.

Times need not match the run's grid. A reference whose times all fall on the run's output grid
(the same grid, or a coarser multiple of it) is compared at its own times and nowhere else:
nothing is interpolated. One whose times fall off the grid is interpolated by a cubic spline
inside its range, with ``|cubic - linear|`` as the interpolation error the comparisons carry, and
refused inside any step over which the statistic changes by more than :data:`STEP_CHANGE` of its
range (the interpolation cannot know what happens there); ``attrs["interpolation"]`` says
which was done.
Every way a reference can be unusable is refused in one line that names the reference: a missing
or malformed file, a non-numeric, complex or non-finite value, a negative variance (beyond
rounding), times that are not increasing or do not cover the run (or its compared part), an
unknown channel or statistic, a channel given twice, an HDF5 dataset of another type, shape or
dimension than the layout's, a unit that is not one of the channel's (``units`` attributes in a
scaled unit, ``mm`` or ``kN m``, are converted to the channel's SI unit). A file is read once
and bounded by what it yields (:func:`mcsim.support.inputs.read_input`): a pipe works, a
device is refused.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass, field

import h5py
import numpy as np

from mcsim.analytic import AnalyticResult
from mcsim.model.channels import channel_unit, product_unit
from mcsim.support.digests import DIGEST_ATTR, check_sealed
from mcsim.support.errors import MCSimError
from mcsim.support.inputs import read_input
from mcsim.support.units import unit_factor

__all__ = ["compared_times", "reference_statistics", "read_reference_csv", "ReferenceResult", "SCHEMA"]

SCHEMA = "mcsim.reference/1"
_STATISTICS = ("mean", "var")
_MAX_BYTES = 512 * 2**20  # a reference table of a few million numbers at most


@dataclass(kw_only=True)
class ReferenceResult(AnalyticResult):
    """An external reference on the run's grid, with the estimated error of its interpolation
    (``mean_err``, ``var_err``, (n_ch, n_t); added to the standard errors of the comparison)."""

    mean_err: np.ndarray = field(default_factory=lambda: np.zeros(0))
    var_err: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _fail(label: str, text: str) -> MCSimError:
    return MCSimError(f"reference '{label}': {text}")


def read_reference_csv(path: str, label: str) -> tuple[np.ndarray, dict]:
    """``(t, {(channel, statistic): values})`` of a reference CSV (module docstring)."""
    return _parse_csv(_csv_text(read_input(path, f"reference '{label}': the file", _MAX_BYTES), path, label), path, label)


def _csv_text(data: bytes, path: str, label: str) -> str:
    if not data:
        raise _fail(label, f"'{path}' is empty (a FIFO nobody writes to reads as empty); accepted a CSV table")
    try:
        return data.decode("utf-8-sig")  # a byte-order mark is no part of the header
    except UnicodeDecodeError as exc:
        raise _fail(label, f"'{path}' is not UTF-8 text (byte {exc.start})") from None


def _parse_csv(text: str, path: str, label: str) -> tuple[np.ndarray, dict]:
    """The CSV layout from its text, in two streaming passes (the header and the count, then
    the values into one array): memory about twice the file's, whatever its length."""

    def lines():  # one line at a time: a StringIO would copy the text at four bytes a character
        start = 0
        while start < len(text):
            end = text.find("\n", start)
            end = len(text) if end < 0 else end + 1
            yield text[start:end]
            start = end

    def rows():
        try:
            for n, row in enumerate(csv.reader(lines())):
                if row and not row[0].lstrip().startswith("#") and any(x.strip() for x in row):
                    yield n + 1, row
        except csv.Error as exc:
            raise _fail(label, f"'{path}' cannot be read as CSV text ({' '.join(str(exc).split())[:120]})") from None

    found = rows()
    first = next(found, None)
    if first is None:
        raise _fail(label, f"'{path}' has no header; accepted a header 't,<channel>.mean,<channel>.var,...'")
    line, header = first
    header = [h.strip() for h in header]
    if header[0] != "t" or len(header) < 2:
        raise _fail(label, f"'{path}' line {line}: the header must start with 't' and name at least one column; got {header[:3]}")
    columns = {}
    for k, name in enumerate(header[1:], start=1):
        channel, _, stat = name.rpartition(".")
        if stat not in _STATISTICS or not channel:
            raise _fail(label, f"'{path}': column '{name}' is not '<channel>.mean' or '<channel>.var'")
        if (channel, stat) in columns:
            raise _fail(label, f"'{path}': column '{name}' appears twice")
        columns[(channel, stat)] = k
    count = sum(1 for _ in found)
    values = np.empty((count, len(header)))
    for r, (line, row) in enumerate(_skip_first(rows())):
        if len(row) != len(header):
            raise _fail(label, f"'{path}' line {line}: {len(row)} values, the header has {len(header)} columns")
        for k, cell in enumerate(row):
            try:
                values[r, k] = float(cell)
            except ValueError:
                raise _fail(label, f"'{path}' line {line}, column '{header[k]}': {cell.strip()!r} is not a number") from None
            if not math.isfinite(values[r, k]):
                raise _fail(label, f"'{path}' line {line}, column '{header[k]}': {cell.strip()} is not a finite number")
    if count < 2:
        raise _fail(label, f"'{path}' has {count} data rows; accepted at least two times")
    return values[:, 0], {key: values[:, k] for key, k in columns.items()}


def _skip_first(it):
    next(it, None)
    return it


def _strings(ds, label: str, path: str, name: str) -> list:
    """A 1-d dataset of UTF-8 strings, as a list."""
    if not isinstance(ds, h5py.Dataset) or ds.ndim != 1 or ds.dtype.kind not in "OSU":
        raise _fail(label, f"'{path}': '{name}' is not a one-dimensional array of names; accepted the simulator's layout")
    out = []
    for x in ds[...]:
        try:
            out.append(x.decode("utf-8") if isinstance(x, bytes) else str(x))
        except UnicodeDecodeError:
            raise _fail(label, f"'{path}': a name in '{name}' is not UTF-8 text") from None
    return out


def _numbers(ds, label: str, path: str, name: str, shape) -> np.ndarray:
    """A real floating-point dataset of the given shape, every value finite."""
    if not isinstance(ds, h5py.Dataset) or ds.dtype.kind not in "fiu":
        kind = "a group" if isinstance(ds, h5py.Group) else f"of type {getattr(ds, 'dtype', '?')}"
        raise _fail(label, f"'{path}': '{name}' is {kind}; accepted real numbers")
    arr = np.asarray(ds[...], dtype=float)
    if arr.shape != shape:
        raise _fail(label, f"'{path}': '{name}' has shape {arr.shape}; accepted {shape}")
    if not np.all(np.isfinite(arr)):
        raise _fail(label, f"'{path}': '{name}' holds non-finite values; accepted finite numbers")
    return arr


def _factors(ds, label: str, path: str, name: str, expected: list) -> np.ndarray:
    """Per row the factor to the expected unit, from the dataset's ``units`` (one string, or one
    per row); 1 where it carries none. A unit of another dimension is refused."""
    units = ds.attrs.get("units") if isinstance(ds, h5py.Dataset) else None
    if units is None:
        return np.ones(len(expected))
    if isinstance(units, (bytes, str)):
        units = [units] * len(expected)
    units = [u.decode("utf-8", errors="replace") if isinstance(u, bytes) else str(u) for u in np.atleast_1d(units)]
    if len(units) != len(expected):
        raise _fail(label, f"'{path}': '{name}' has {len(units)} units for {len(expected)} rows")
    out = np.empty(len(expected))
    for i, (given, want) in enumerate(zip(units, expected)):
        f = unit_factor(given, want)
        if f is None:
            raise _fail(
                label, f"'{path}': '{name}' row {i} is in '{given}', which is no unit of '{want}'; accepted '{want}' or a scaled one"
            )
        out[i] = f
    return out


def _read_hdf5(data: bytes, path: str, label: str) -> tuple[np.ndarray, dict]:
    try:
        f = h5py.File(io.BytesIO(data), "r")
    except OSError as exc:
        raise _fail(label, f"'{path}' is not a readable HDF5 file ({' '.join(str(exc).split())[:120]})") from None
    with f:
        try:
            return _hdf5_layout(f, path, label)
        except MCSimError:
            raise
        except (OSError, KeyError, TypeError, ValueError, RuntimeError) as exc:  # a damaged or foreign structure
            raise _fail(label, f"'{path}' cannot be read in the simulator's layout ({' '.join(str(exc).split())[:120]})") from None


def _hdf5_layout(f, path: str, label: str) -> tuple[np.ndarray, dict]:
    if DIGEST_ATTR in f.attrs:  # written by mcsim: hold it to its digests
        check_sealed(f, path, f"reference '{label}'")
    if "t" not in f or "channels" not in f or not any(s in f for s in _STATISTICS):
        raise _fail(label, f"'{path}' lacks 't', 'channels' or both 'mean' and 'var'; accepted the simulator's layout")
    if not isinstance(f["t"], h5py.Dataset) or f["t"].ndim != 1:
        raise _fail(label, f"'{path}': 't' is not a one-dimensional array of times")
    t = _numbers(f["t"], label, path, "t", (f["t"].shape[0],)) * _factors(f["t"], label, path, "t", ["s"])[0]
    channels = _strings(f["channels"], label, path, "channels")
    twice = sorted({c for c in channels if channels.count(c) > 1})
    if twice:
        raise _fail(label, f"'{path}': channel '{twice[0]}' appears twice in 'channels'")
    values = {}
    for stat in _STATISTICS:
        if stat not in f:
            continue
        units = [channel_unit(c) if stat == "mean" else product_unit(channel_unit(c), channel_unit(c)) for c in channels]
        arr = _numbers(f[stat], label, path, stat, (len(channels), t.size)) * _factors(f[stat], label, path, stat, units)[:, None]
        for i, ch in enumerate(channels):
            values[(ch, stat)] = arr[i]
    return t, values


def _call(source, t: np.ndarray, label: str) -> dict:
    try:
        out = source(t.copy())
    except MCSimError:
        raise
    except Exception as exc:  # the user's code: say what it raised, in one line
        raise _fail(label, f"the callable raised {type(exc).__name__}: {' '.join(str(exc).split())[:200]}") from None
    if not isinstance(out, dict) or not out:
        raise _fail(label, "the callable must return a non-empty {channel: (mean, var)} dictionary")
    values = {}
    for ch, pair in out.items():
        if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
            raise _fail(label, f"channel {ch!r}: accepted a (mean, var) pair, either of them None")
        for stat, v in zip(_STATISTICS, pair):
            if v is None:
                continue
            if np.iscomplexobj(v):
                raise _fail(label, f"channel {ch!r}: its {stat} is complex; accepted real numbers")
            try:
                arr = np.broadcast_to(np.asarray(v, dtype=float), t.shape).copy()
            except (TypeError, ValueError):
                raise _fail(label, f"channel {ch!r}: its {stat} is not an array of numbers on the run's {t.size} times") from None
            if not np.all(np.isfinite(arr)):
                raise _fail(label, f"channel {ch!r}: its {stat} is not finite everywhere")
            values[(str(ch), stat)] = arr
    if not values:
        raise _fail(label, "the callable gave neither a mean nor a variance")
    return values


NEGATIVE_VARIANCE = 1e-12  # of a variance's peak: rounding in a user's formula, read as zero


def _check_variances(values: dict, t: np.ndarray, label: str) -> None:
    """A variance below zero (beyond rounding, :data:`NEGATIVE_VARIANCE` of its peak) is no
    variance; within rounding it is read as zero."""
    for (ch, stat), v in values.items():
        if stat != "var":
            continue
        floor = -NEGATIVE_VARIANCE * max(float(np.max(np.abs(v))), 0.0)
        k = int(np.argmin(v))
        if v[k] < floor:
            where = f" at t = {t[k]:g} s" if t.size == v.size else ""
            raise _fail(label, f"channel '{ch}': its variance is negative ({v[k]:.6g}{where}); accepted variances >= 0")
        values[(ch, stat)] = np.maximum(v, 0.0)


def compared_times(t, t_from: float) -> np.ndarray:
    """The mask of the output times ``t`` a validation compares: ``t >= t_from`` (to rounding)."""
    t = np.asarray(t, dtype=float)
    return t >= t_from - 1e-9 * max(abs(float(t[-1])), 1.0)


def reference_statistics(source, t: np.ndarray, *, label: str, channel_names, t_from: float = 0.0):
    """The reference ``source`` on the run's output times ``t`` as an
    :class:`~mcsim.analytic.AnalyticResult` (NaN for a statistic it does not give).

    Parameters
    ----------
    source : str, path-like or callable
        An HDF5 or CSV file (module docstring), or ``f(t) -> {channel: (mean, var)}``.
    t : (n_t,) array
        The run's output times (s).
    label : str
        The name the comparisons, the report and the figures give it.
    channel_names : sequence of str
        The case's channels: a reference naming another is refused.
    t_from : float
        Compare from this time on (s): the reference must cover ``[t_from, t[-1]]`` and is NaN
        before (a stationary closed form, after the run's transient).
    """
    t_all = np.asarray(t, dtype=float)
    t = t_all[compared_times(t_all, t_from)]
    if callable(source):
        values, kind, where = _call(source, t, label), "callable", getattr(source, "__name__", repr(source))
        t_ref = t
    else:
        path = os.fspath(source)
        data = read_input(path, f"reference '{label}': the file", _MAX_BYTES)  # once: a pipe is read once
        if data[:8] == b"\x89HDF\r\n\x1a\n":
            (t_ref, values), kind = _read_hdf5(data, path, label), "hdf5"
        else:
            text = _csv_text(data, path, label)
            del data  # the text alone while the table is parsed
            (t_ref, values), kind = _parse_csv(text, path, label), "csv"
        where = path
    _check_variances(values, t_ref, label)
    if t_ref.size < 2 or not np.all(np.diff(t_ref) > 0):
        raise _fail(label, "its times are not strictly increasing; accepted at least two increasing times")
    eps = 1e-9 * max(abs(t[-1]), 1.0)
    if t_ref[0] > t[0] + eps or t_ref[-1] < t[-1] - eps:
        raise _fail(label, f"covers t in [{t_ref[0]:g}, {t_ref[-1]:g}] s; the run needs [{t[0]:g}, {t[-1]:g}] s")
    known = set(channel_names)
    unknown = sorted({c for c, _ in values if c not in known})
    if unknown:
        listed = ", ".join(sorted(known))
        raise _fail(label, f"names channel '{unknown[0]}', which this case does not have; its channels are {listed}")
    channels = [c for c in channel_names if any((c, s) in values for s in _STATISTICS)]
    arrays = {s: np.full((len(channels), t.size), np.nan) for s in _STATISTICS}
    errors = {s: np.zeros((len(channels), t.size)) for s in _STATISTICS}
    hit, placed = _on_grid(t_ref, t, eps)
    mode = "same" if np.all(hit >= 0) else ("own" if placed else "interpolated")
    refused = 0
    for i, ch in enumerate(channels):
        for s in _STATISTICS:
            if (ch, s) not in values:
                continue
            v = np.asarray(values[(ch, s)], dtype=float)
            if mode == "interpolated":
                arrays[s][i], errors[s][i], gone = _interpolate(t_ref, v, t, hit)
                refused += int(np.sum(gone))
                if s == "var":  # a spline may overshoot below zero where a variance starts
                    arrays[s][i] = np.maximum(arrays[s][i], 0.0)
            else:  # at the reference's own times only: nothing interpolated
                on = hit >= 0
                arrays[s][i][on] = v[hit[on]]
    n_own = int(np.sum(hit >= 0))
    attrs = {
        "schema": SCHEMA,
        "method": label,
        "reference_kind": kind,
        "reference_source": str(where),
        "reference_times": int(t_ref.size),
        "interpolation": {
            "same": "none (the run's grid)",
            "own": f"none: compared at its own {n_own} times, which fall on the run's grid",
            "interpolated": (
                f"cubic spline off the run's grid (error estimate |cubic - linear|; exact at its {n_own} times on the grid); "
                f"{refused} (channel, statistic, time) values refused where the statistic changes by more than "
                f"{STEP_CHANGE:g} of its range within one reference step"
            ),
        }[mode],
        "compared_times": n_own if mode == "own" else int(t.size),
    }
    if t_from > 0:
        attrs["compared_from"] = float(t_from)
    skipped = t_all.size - t.size  # NaN before t_from: not compared there

    def pad(a, fill):
        return np.concatenate([np.full((a.shape[0], skipped), fill), a], axis=1)

    return ReferenceResult(
        t=t_all.copy(),
        channels=channels,
        mean=pad(arrays["mean"], np.nan),
        var=pad(arrays["var"], np.nan),
        attrs=attrs,
        mean_err=pad(errors["mean"], 0.0),
        var_err=pad(errors["var"], 0.0),
    )


STEP_CHANGE = 0.25  # of a statistic's range: a change this large in one reference step is not resolved


def _on_grid(t_ref, t, eps: float) -> tuple[np.ndarray, bool]:
    """``(hit, placed)``: for every run time the index of the reference time at it (to
    ``eps``), -1 where none; ``placed``: every reference time inside the run's span is one of
    the run's times (a reference written on a coarser multiple of the run's grid)."""
    k = np.clip(np.searchsorted(t_ref, t), 1, t_ref.size - 1)
    near = np.where(np.abs(t_ref[k - 1] - t) <= np.abs(t_ref[k] - t), k - 1, k)
    hit = np.where(np.abs(t_ref[near] - t) <= eps, near, -1)
    inside = (t_ref >= t[0] - eps) & (t_ref <= t[-1] + eps)
    return hit, bool(np.all(np.isin(np.flatnonzero(inside), hit)))


def _interpolate(t_ref, values, t, hit):
    """``(values on t, error estimate, refused)`` of a reference whose times are off the run's
    grid: a cubic spline through its points, with the largest ``|cubic - linear|`` in each
    reference step as the estimate of its error over the step (linear and no estimate below
    four points, where a reference is a constant or a line); exact, with no error, at the run
    times that are reference times (``hit >= 0``).

    The estimate holds only where the reference resolves the statistic: where it changes by
    more than :data:`STEP_CHANGE` of its range between two reference times (a variance rising
    from rest within the first step) neither interpolant nor their difference says what happens
    inside, so run times strictly inside such a step are refused (NaN: not compared) and
    counted in ``refused``."""
    from scipy.interpolate import CubicSpline  # here: scipy.interpolate costs every command 0.3 s to import

    linear = np.interp(t, t_ref, values)
    if t_ref.size < 4:
        value, err = linear, np.zeros(t.size)
    else:
        value = CubicSpline(t_ref, values)(np.clip(t, t_ref[0], t_ref[-1]))
        err = np.abs(value - linear)
    k = np.clip(np.searchsorted(t_ref, t, side="right") - 1, 0, t_ref.size - 2)
    # the largest difference in each step stands for the whole step: pointwise it vanishes
    # wherever the two interpolants cross, which the cubic's error does not
    widest = np.zeros(t_ref.size - 1)
    np.maximum.at(widest, k, err)
    err = widest[k]
    span = float(np.max(values) - np.min(values))
    step = np.abs(np.diff(values)) > STEP_CHANGE * span if span > 0 else np.zeros(values.size - 1, dtype=bool)
    refused = step[k] & (hit < 0)
    on = hit >= 0
    value[on], err[on] = np.asarray(values)[hit[on]], 0.0
    value[refused], err[refused] = np.nan, 0.0
    return value, err, refused
