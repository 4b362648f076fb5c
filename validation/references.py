"""Anyone's closed form as a reference for ``mcsim validate``: files and callables.

A reference gives, for some channels, the mean and/or the variance as functions of time:

* an HDF5 file in the simulator's layout (``t``, ``channels``, ``mean``, ``var``; what
  ``mcsim analytic -o`` writes; its digests are checked when it carries them);
* a CSV file: ``#`` comment lines (units, provenance) anywhere before the header, a header ``t``
  followed by columns ``<channel>.mean`` and ``<channel>.var`` (any subset), one row per time;
* from Python, a callable ``f(t) -> {channel: (mean, var)}`` (either may be None) on the run's
  output times.

Times need not match the run's grid: values are interpolated by a cubic spline inside the
reference's range, with ``|cubic - linear|`` as the interpolation error the comparisons carry.
Every way a reference can be unusable is refused in one line that names the reference: a missing
or malformed file, a non-numeric or non-finite value, times that are not increasing or do not
cover the run (or its compared part), an unknown channel or statistic, two columns for one
statistic.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field

import h5py
import numpy as np
from scipy.interpolate import CubicSpline

from mcsim.analytic import AnalyticResult
from mcsim.support.errors import MCSimError
from mcsim.support.io import DIGEST_ATTR, check_sealed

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
    try:
        if os.path.getsize(path) > _MAX_BYTES:
            raise _fail(label, f"'{path}' exceeds {_MAX_BYTES // 2**20} MiB; accepted a smaller table")
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [(n + 1, row) for n, row in enumerate(csv.reader(fh)) if row and not row[0].lstrip().startswith("#")]
    except FileNotFoundError:
        raise _fail(label, f"the file '{path}' does not exist") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise _fail(label, f"'{path}' cannot be read as CSV text ({' '.join(str(exc).split())[:120]})") from None
    if not rows:
        raise _fail(label, f"'{path}' has no header; accepted a header 't,<channel>.mean,<channel>.var,...'")
    line, header = rows[0]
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
    data = np.empty((len(rows) - 1, len(header)))
    for r, (line, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise _fail(label, f"'{path}' line {line}: {len(row)} values, the header has {len(header)} columns")
        for k, text in enumerate(row):
            try:
                data[r, k] = float(text)
            except ValueError:
                raise _fail(label, f"'{path}' line {line}, column '{header[k]}': {text.strip()!r} is not a number") from None
            if not math.isfinite(data[r, k]):
                raise _fail(label, f"'{path}' line {line}, column '{header[k]}': {text.strip()} is not a finite number")
    if data.shape[0] < 2:
        raise _fail(label, f"'{path}' has {data.shape[0]} data rows; accepted at least two times")
    return data[:, 0], {key: data[:, k] for key, k in columns.items()}


def _read_hdf5(path: str, label: str) -> tuple[np.ndarray, dict]:

    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        raise _fail(label, f"the file '{path}' does not exist") from None
    except OSError as exc:
        raise _fail(label, f"'{path}' is not a readable HDF5 file ({' '.join(str(exc).split())[:120]})") from None
    with f:
        if DIGEST_ATTR in f.attrs:  # written by mcsim: hold it to its digests
            check_sealed(f, path, f"reference '{label}'")
        if "t" not in f or "channels" not in f or not any(s in f for s in _STATISTICS):
            raise _fail(label, f"'{path}' lacks 't', 'channels' or both 'mean' and 'var'; accepted the simulator's layout")
        t = np.asarray(f["t"][...], dtype=float)
        channels = [c.decode() if isinstance(c, bytes) else str(c) for c in f["channels"][...]]
        values = {}
        for stat in _STATISTICS:
            if stat not in f:
                continue
            arr = np.asarray(f[stat][...], dtype=float)
            if arr.shape != (len(channels), t.size):
                raise _fail(label, f"'{path}': '{stat}' has shape {arr.shape}; accepted (channels, t) = {(len(channels), t.size)}")
            for i, ch in enumerate(channels):
                values[(ch, stat)] = arr[i]
    bad = [f"{c}.{s}" for (c, s), v in values.items() if not np.all(np.isfinite(v))]
    if bad or not np.all(np.isfinite(t)):
        raise _fail(label, f"'{path}' holds non-finite values ({', '.join(bad[:3]) or 't'}); accepted finite numbers")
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
            arr = np.broadcast_to(np.asarray(v, dtype=float), t.shape).copy()
            if not np.all(np.isfinite(arr)):
                raise _fail(label, f"channel {ch!r}: its {stat} is not finite everywhere")
            values[(str(ch), stat)] = arr
    if not values:
        raise _fail(label, "the callable gave neither a mean nor a variance")
    return values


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
        try:
            with open(path, "rb") as fh:
                magic = fh.read(8)
        except FileNotFoundError:
            raise _fail(label, f"the file '{path}' does not exist") from None
        except OSError as exc:
            raise _fail(label, f"'{path}' cannot be read: {exc.strerror or exc}") from None
        if magic == b"\x89HDF\r\n\x1a\n":
            (t_ref, values), kind = _read_hdf5(path, label), "hdf5"
        else:
            (t_ref, values), kind = read_reference_csv(path, label), "csv"
        where = path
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
    same_grid = t_ref.size == t.size and np.allclose(t_ref, t, rtol=0.0, atol=eps)
    for i, ch in enumerate(channels):
        for s in _STATISTICS:
            if (ch, s) in values:
                arrays[s][i], errors[s][i] = _interpolate(t_ref, values[(ch, s)], t, same_grid)
                if s == "var" and not same_grid:  # a spline may overshoot below zero where a variance starts
                    arrays[s][i] = np.maximum(arrays[s][i], 0.0)
    attrs = {
        "schema": SCHEMA,
        "method": label,
        "reference_kind": kind,
        "reference_source": str(where),
        "reference_times": int(t_ref.size),
        "interpolation": "none (the run's grid)" if same_grid else "cubic spline; error estimate |cubic - linear|",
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


def _interpolate(t_ref, values, t, same_grid: bool):
    """``(values on t, error estimate)``: a cubic spline through the reference's points, with
    ``|cubic - linear|`` as the estimate of its error (0 on the run's own grid; linear and no
    estimate below four points, where a reference is a constant or a line)."""
    if same_grid:
        return np.asarray(values, dtype=float).copy(), np.zeros(t.size)
    linear = np.interp(t, t_ref, values)
    if t_ref.size < 4:
        return linear, np.zeros(t.size)

    cubic = CubicSpline(t_ref, values)(np.clip(t, t_ref[0], t_ref[-1]))
    return cubic, np.abs(cubic - linear)
