"""Response criteria: the probability that a channel exceeds a level, per time and over the run.

``--exceedance z1.acc:0.4g`` asks for ``P(z1.acc(t) > 0.4 g)``; ``|z1.acc|:0.4g`` for
``P(|z1.acc(t)| > 0.4 g)`` (the usual "rough" line for the cockpit or centre-of-gravity
acceleration is about 0.4 g either way). Any channel; the level in the channel's unit or in one
of its dimension (``g``, ``mm``, ``kN``; :mod:`mcsim.support.units`).

Counted at the output times: per time, the realisations beyond the level; over the run, those
beyond it at some output time (a fine output grid resolves a peak; the crossings of a
``.disp``/``.vel`` channel at every integration step are ``--crossings``). Counts are integers
summed per chunk in index order, so they are bitwise the same across blocks, threads, Dask and
resume. Intervals: Wilson's 95 % score interval of a binomial proportion.

The Gaussian prediction of a closed form (mean ``m``, standard deviation ``s``) per time is
``1 - Phi((b - m) / s)`` (plus ``Phi((-b - m) / s)`` for ``|y|``): :func:`gaussian_exceedance`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from ..model.channels import channel_unit
from ..support.distributions import normal_cdf, normal_isf, normal_sf
from ..support.errors import MCSimError
from ..support.units import unit_factor

__all__ = [
    "parse_exceedances",
    "exceedance_counts",
    "ExceedanceStatistics",
    "wilson_interval",
    "gaussian_exceedance",
    "describe",
]

_ITEM = re.compile(r"^\s*(\|?)([A-Za-z0-9_.]+)(\|?)\s*:\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def parse_exceedances(items, channel_names) -> tuple:
    """``((channel, level, absolute), ...)`` from ``"z1.acc:0.4g, |tyre.force|:2MN"`` (or a
    sequence of such strings, or of ready triples); the level converted to the channel's SI
    unit. Refused in one line: an unknown channel, a unit of another dimension, a level that is
    not a finite number (or not positive for ``|y|``), the same criterion twice."""
    if isinstance(items, str):
        items = [items]
    out = []
    for item in items:
        if isinstance(item, tuple) and len(item) == 3:
            ch, level, absolute = item
            texts: list[str | None] = [None]
        else:
            texts = [t for t in str(item).split(",") if t.strip()]
        for text in texts:
            if text is not None:
                m = _ITEM.match(text)
                if not m or (m.group(1) != m.group(3)):
                    raise MCSimError(
                        f"exceedance {text.strip()!r}: accepted CHANNEL:LEVEL[UNIT] or |CHANNEL|:LEVEL[UNIT], such as z1.acc:0.4g"
                    )
                ch, absolute = m.group(2), bool(m.group(1))
                value, unit = float(m.group(4)), m.group(5)
                if ch not in channel_names:
                    raise MCSimError(f"exceedance {text.strip()!r}: channel {ch!r} is not one of this case's channels")
                expected = channel_unit(ch)
                factor = 1.0 if not unit else unit_factor(unit, expected)
                if factor is None:
                    raise MCSimError(
                        f"exceedance {text.strip()!r}: {unit!r} is not a unit of {ch} ({expected}); accepted such as {expected}"
                    )
                level = value * factor
            if ch not in channel_names:
                raise MCSimError(f"exceedance: channel {ch!r} is not one of this case's channels")
            if not (isinstance(level, (int, float)) and math.isfinite(level) and abs(level) <= 1e12):
                raise MCSimError(f"exceedance {ch}: level {level!r}: accepted a finite number within +-1e12")
            if absolute and not level > 0:
                raise MCSimError(f"exceedance |{ch}|: level {level!r}: accepted a level > 0 for an absolute value")
            key = (str(ch), float(level), bool(absolute))
            if key in out:
                raise MCSimError(f"exceedance {describe(key)} is asked twice; accepted each criterion once")
            out.append(key)
    return tuple(out)


def describe(criterion) -> str:
    ch, level, absolute = criterion
    return f"{'|' + ch + '|' if absolute else ch} > {level:.6g} {channel_unit(ch)}"


def exceedance_counts(Y, a: int, b: int, ok, rows, criteria) -> tuple[np.ndarray, np.ndarray]:
    """``(per output time (n_crit, n_out), at some time (n_crit,))``: the successful realisations
    ``a..b-1`` of a block's outputs ``Y`` (n_out, n_ch, B) beyond each criterion's level; ``rows``
    the channel row of each criterion."""
    sel = np.flatnonzero(np.asarray(ok[a:b], dtype=bool)) + a
    n_out = Y.shape[0]
    per_time = np.zeros((len(criteria), n_out), dtype=np.int64)
    ever = np.zeros(len(criteria), dtype=np.int64)
    for k, ((_, level, absolute), row) in enumerate(zip(criteria, rows)):
        y = Y[:, row, sel]
        beyond = (np.abs(y) > level) if absolute else (y > level)
        per_time[k] = beyond.sum(axis=1)
        ever[k] = int(np.any(beyond, axis=0).sum())
    return per_time, ever


def wilson_interval(count, n: int, level: float = 0.95):
    """Wilson's score interval of the proportion ``count / n``."""
    count = np.asarray(count, dtype=float)
    if n < 1:
        nan = np.full(count.shape, np.nan)
        return nan, nan
    z = normal_isf(0.5 - level / 2)
    p = count / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # at a count of 0 or n the interval's end is exactly 0 or 1, not its rounding
    lo = np.where(count <= 0, 0.0, np.clip(centre - half, 0.0, 1.0))
    hi = np.where(count >= n, 1.0, np.clip(centre + half, 0.0, 1.0))
    return lo, hi


def gaussian_exceedance(mean, var, level: float, absolute: bool) -> np.ndarray:
    """``P(y > b)`` (or ``P(|y| > b)``) per time of a Gaussian response of ``mean``, ``var``; a
    response without variance is beyond the level or not."""
    mean, var = np.asarray(mean, dtype=float), np.asarray(var, dtype=float)
    s = np.sqrt(np.maximum(var, 0.0))
    live = s > 0
    safe = np.where(live, s, 1.0)
    up = np.where(live, normal_sf((level - mean) / safe), (mean > level).astype(float))
    if not absolute:
        return up
    down = np.where(live, normal_cdf((-level - mean) / safe), (mean < -level).astype(float))
    return up + down


@dataclass
class ExceedanceStatistics:
    """The exceedance counts of a run: ``criteria`` ``((channel, level, absolute), ...)``,
    ``per_time`` (n_crit, n_t) and ``ever`` (n_crit,) counts over ``n`` successful realisations."""

    criteria: tuple
    t: np.ndarray
    per_time: np.ndarray
    ever: np.ndarray
    n: int

    @property
    def fraction(self) -> np.ndarray:
        return self.per_time / max(self.n, 1)

    @property
    def ever_fraction(self) -> np.ndarray:
        return self.ever / max(self.n, 1)

    def write(self, g) -> None:
        from ..support.io import attach, dimension, label

        crit = dimension(g.create_dataset("criterion", data=np.arange(len(self.criteria))), "criterion", "1", "criterion index")
        g.create_dataset("channel", data=np.array([c for c, _, _ in self.criteria], dtype=object), dtype=_str_dtype())
        attach(g["channel"], crit)
        units = [channel_unit(c) for c, _, _ in self.criteria]
        levels = g.create_dataset("level", data=[lv for _, lv, _ in self.criteria])
        label(attach(levels, crit), units, "level, in the channel's unit")
        absolute = g.create_dataset("absolute", data=[int(a) for _, _, a in self.criteria])
        label(attach(absolute, crit), "1", "1: |y| > level; 0: y > level")
        count = g.create_dataset("count", data=self.per_time, fletcher32=True)
        label(attach(count, crit, g.file["t"]), "1", "realisations beyond the level at t")
        label(attach(g.create_dataset("ever", data=self.ever), crit), "1", "realisations beyond the level at some output time")
        g.attrs["n"] = int(self.n)

    @classmethod
    def read(cls, g, t) -> ExceedanceStatistics:
        channels = [c.decode() if isinstance(c, bytes) else str(c) for c in g["channel"][...]]
        criteria = tuple((c, float(lv), bool(a)) for c, lv, a in zip(channels, g["level"][...], g["absolute"][...]))
        return cls(criteria=criteria, t=t, per_time=g["count"][...], ever=g["ever"][...], n=int(g.attrs["n"]))


def _str_dtype():
    import h5py

    return h5py.string_dtype()
