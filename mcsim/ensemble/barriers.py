"""Level crossings and first passage counted by the Monte Carlo engine at every integration step.

A *barrier* is a channel and a level ``b`` (in the channel's unit). For each barrier the kernel
follows every realisation step by step and keeps five running series, written at each output
time next to the channels (so the ensemble statistics fold them with the same chunk rule and
keep every guarantee of :mod:`mcsim.ensemble.stats`: bitwise equal across blocks, workers and resume):

======================  ==================================================================
``up_window``           up-crossings of ``b`` in the current rate window (reset after each
                        window's last output): at a window's last output, that window's count
``up_total``            up-crossings of ``b`` in ``[0, t]``
``out_total``           up-crossings of ``b`` plus down-crossings of ``-b`` in ``[0, t]``
                        (the two-sided barrier ``|x| = b``)
``exceeded``            1 once ``x >= b`` at some step in ``[0, t]``, else 0
``exceeded_abs``        1 once ``|x| >= b`` at some step in ``[0, t]``, else 0
======================  ==================================================================

An up-crossing is a step from ``x < b`` to ``x >= b``; the count resolves crossings one
integration step apart (``dt``), and misses pairs closer than that. The rate windows are
``rate_stride`` output intervals long. Means over the ensemble give the up-crossing rate
``nu+(b, t)`` per window, the expected number of up-crossings ``E N+(0, t)`` and the
first-passage probabilities ``P[max x >= b]`` and ``P[max |x| >= b]`` by ``t``, each with its
confidence band (:class:`CrossingStatistics`). Barriers are on channels read straight from the
state (coordinate ``.disp`` and ``.vel``): their derivative is a channel too, which Rice's
formula needs (:mod:`mcsim.analytic.rice`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import NamedTuple

import h5py
import numpy as np

from ..model.channels import CH_DISP, channel_unit, output_map
from ..support.distributions import beta_ppf
from ..support.errors import MCSimError
from ..support.io import label

__all__ = [
    "SERIES",
    "CrossingProgram",
    "CrossingStatistics",
    "derivative_channel",
    "parse_levels",
    "resolve_barriers",
    "check_barriers",
    "crossing_program",
    "proportion_interval",
]

SERIES = ("up_window", "up_total", "out_total", "exceeded", "exceeded_abs")
N_SERIES = len(SERIES)
MAX_BARRIERS = 64
_SIGMA = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(s|sd|sigma)\s*$")


class CrossingProgram(NamedTuple):
    """What the kernel counts: per barrier the state row it reads and its level; the series
    go to channels ``base + 5 k + s`` of the output array; rate windows of ``stride`` outputs."""

    row: np.ndarray  # (n_b,) int64
    level: np.ndarray  # (n_b,) float64
    base: int
    stride: int


def derivative_channel(name: str) -> str | None:
    """The name of the time derivative of coordinate channel ``name`` (``z1.disp`` ->
    ``z1.vel``, ``.vel`` -> ``.acc``), or None for other suffixes."""
    for a, b in (("disp", "vel"), ("vel", "acc")):
        if name.endswith(f".{a}"):
            return f"{name[: -len(a)]}{b}"
    return None


def parse_levels(levels) -> list[tuple[float, bool]]:
    """``[(value, in_sd), ...]`` from ``"0.01, 2s, 3sigma"`` or a sequence of numbers/strings:
    a bare number is a level in the channel's unit, a number with ``s`` (``sd``, ``sigma``) a
    multiple of the channel's largest standard deviation over the run."""
    items = levels.split(",") if isinstance(levels, str) else list(levels)
    out = []
    for item in items:
        if isinstance(item, str):
            text = item.strip()
            if not text:
                continue
            m = _SIGMA.match(text)
            try:
                value, in_sd = (float(m.group(1)), True) if m else (float(text), False)
            except ValueError:
                raise MCSimError(
                    f"levels: {text!r} is not a level; accepted numbers in the channel's unit (0.01) or multiples of its "
                    "standard deviation (2s)"
                ) from None
        elif isinstance(item, (int, float, np.floating)) and not isinstance(item, bool):
            value, in_sd = float(item), False
        else:
            raise MCSimError(f"levels: {item!r} is not a level; accepted numbers or strings such as '2s'")
        if not math.isfinite(value) or abs(value) > 1e12:
            raise MCSimError(f"levels: {item!r}: accepted a finite level within +-1e12")
        if in_sd and not value > 0:
            raise MCSimError(f"levels: {item!r}: a multiple of the standard deviation must be > 0; accepted such as '2s'")
        out.append((value, in_sd))
    if not out:
        raise MCSimError("levels: none given; accepted a comma-separated list such as '1s,2s,3s' or '0.005,0.01'")
    return out


def resolve_barriers(crossings, levels, sd_of) -> list[tuple[str, float]]:
    """``[(channel, b), ...]`` for every channel and level; a level in standard deviations is
    ``k`` times ``sd_of(channel)``, the channel's largest standard deviation over the run."""
    parsed = parse_levels(levels)
    out = []
    for ch in crossings:
        for value, in_sd in parsed:
            b = value * sd_of(ch) if in_sd else value
            if in_sd and not (math.isfinite(b) and b != 0.0):
                raise MCSimError(f"levels: {value:g}s on {ch}: its standard deviation is not a positive number")
            out.append((ch, float(b)))
    return out


def check_barriers(barriers, names: list[str]) -> tuple:
    """Validated ``((channel, level), ...)``: channels of the model with a derivative channel,
    finite levels, at most :data:`MAX_BARRIERS`, none repeated."""
    out = []
    for item in barriers:
        try:
            ch, level = item
        except (TypeError, ValueError):
            raise MCSimError(f"crossings: {item!r} is not a (channel, level) pair") from None
        if ch not in names:
            raise MCSimError(f"crossings: unknown channel {ch!r}; accepted coordinate .disp or .vel channels of the model")
        if derivative_channel(ch) not in names:
            raise MCSimError(
                f"crossings: channel {ch!r} has no derivative channel, so Rice's formula does not apply (a tyre force with "
                "tyre damping is not even differentiable); accepted coordinate .disp or .vel channels such as z1.disp"
            )
        if isinstance(level, bool) or not isinstance(level, (int, float, np.floating)) or not math.isfinite(level):
            raise MCSimError(f"crossings: level {level!r} of {ch}: accepted a finite number")
        out.append((str(ch), float(level)))
    if len(out) > MAX_BARRIERS:
        raise MCSimError(f"crossings: {len(out)} barriers: accepted at most {MAX_BARRIERS} (channel, level) pairs")
    if len(set(out)) != len(out):
        raise MCSimError("crossings: a (channel, level) pair is given twice; accepted distinct barriers")
    return tuple(out)


def crossing_program(model, barriers, base: int, stride: int) -> CrossingProgram:
    """The kernel's :class:`CrossingProgram` of ``barriers`` on ``model``'s state ``[q; q']``."""
    kinds = output_map(model, 0.0, [c for c, _ in barriers]).kinds if barriers else []
    rows = [coord if code == CH_DISP else model.n + coord for code, coord in kinds]
    return CrossingProgram(
        row=np.array(rows, dtype=np.int64),
        level=np.array([b for _, b in barriers], dtype=float),
        base=int(base),
        stride=int(stride),
    )


def proportion_interval(k, n: int, level: float = 0.95):
    """Clopper-Pearson interval of a binomial proportion ``k / n`` (exact, conservative)."""
    k = np.asarray(k, dtype=float)
    a = (1.0 - level) / 2.0
    with np.errstate(invalid="ignore"):
        lo = np.where(k > 0, beta_ppf(a, k, n - k + 1), 0.0)
        hi = np.where(k < n, beta_ppf(1.0 - a, k + 1, n - k), 1.0)
    return lo, hi


@dataclass
class CrossingStatistics:
    """Ensemble statistics of the barriers of one run (raw arrays; estimates as methods).

    ``mean`` and ``var`` are ``(n_b, 5, n_t)``: the ensemble mean and variance of each series of
    :data:`SERIES` at every output time, over ``n`` successful realisations. ``window_end`` are
    the output indices that close a rate window (``stride`` outputs apart).
    """

    channels: list
    levels: np.ndarray
    t: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    n: int
    stride: int
    dt: float  # the integration step: the resolution of the counts
    attrs: dict = field(default_factory=dict)

    def __post_init__(self):
        self.levels = np.asarray(self.levels, dtype=float)

    @property
    def barriers(self) -> list[tuple[str, float]]:
        return list(zip(self.channels, self.levels.tolist()))

    @property
    def window_end(self) -> np.ndarray:
        return np.arange(self.stride, self.t.size, self.stride)

    @property
    def window_length(self) -> float:
        return float(self.t[self.stride] - self.t[0]) if self.t.size > self.stride else float("nan")

    def _series(self, k: int, name: str):
        s = SERIES.index(name)
        return self.mean[k, s], self.var[k, s]

    def upcrossing_rate(self, k: int, z: float = 1.959963984540054):
        """``(t_lo, t_hi, rate, se, lo, hi)`` per rate window of barrier ``k`` (1/s): the mean
        count in the window over its length, its standard error and the normal band."""
        end = self.window_end
        m, v = self._series(k, "up_window")
        L = self.window_length
        rate = m[end] / L
        se = np.sqrt(np.maximum(v[end], 0.0) / max(self.n, 1)) / L
        return self.t[end - self.stride], self.t[end], rate, se, rate - z * se, rate + z * se

    def expected_upcrossings(self, k: int, two_sided: bool = False, z: float = 1.959963984540054):
        """``(mean, se, lo, hi)`` of the expected number of up-crossings of ``b`` (two-sided:
        plus down-crossings of ``-b``) in ``[0, t]`` at every output time."""
        m, v = self._series(k, "out_total" if two_sided else "up_total")
        se = np.sqrt(np.maximum(v, 0.0) / max(self.n, 1))
        return m, se, m - z * se, m + z * se

    def first_passage(self, k: int, two_sided: bool = False, level: float = 0.95):
        """``(probability, lo, hi)`` that ``x`` (two-sided: ``|x|``) reached ``b`` in ``[0, t]``,
        at every output time, with the Clopper-Pearson interval of the binomial count."""
        m, _ = self._series(k, "exceeded_abs" if two_sided else "exceeded")
        hits = np.rint(m * self.n)  # a mean of 0/1 values times n is the count, exactly
        lo, hi = proportion_interval(hits, self.n, level)
        return hits / max(self.n, 1), lo, hi

    # -- files ------------------------------------------------------------------------------

    def write(self, group) -> None:
        """Into an h5py group: the barriers, the series' means and variances, with units."""
        units = [channel_unit(c) for c in self.channels]
        group.attrs["series"] = list(SERIES)
        group.attrs["rate_stride"] = int(self.stride)
        group.attrs["dt"] = float(self.dt)
        group.attrs["n"] = int(self.n)
        label(group.create_dataset("channel", data=np.array(self.channels, dtype=object), dtype=_vlen()), "1", "barrier channel")
        label(group.create_dataset("level", data=self.levels), units or "1", "barrier level b, in the channel's unit")
        for name, arr, what in (("mean", self.mean, "ensemble mean"), ("var", self.var, "ensemble variance")):
            ds = group.create_dataset(name, data=arr, fletcher32=True)
            label(ds, "1", f"{what} of each series (barrier, series, t): counts and 0/1 indicators")

    @classmethod
    def read(cls, group, t) -> CrossingStatistics:
        return cls(
            channels=[c.decode() if isinstance(c, bytes) else str(c) for c in group["channel"][...]],
            levels=group["level"][...],
            t=np.asarray(t),
            mean=group["mean"][...],
            var=group["var"][...],
            n=int(group.attrs["n"]),
            stride=int(group.attrs["rate_stride"]),
            dt=float(group.attrs["dt"]),
        )


def _vlen():

    return h5py.string_dtype()
