"""The output grid of a run, one rule for the Monte Carlo engine and every analytical method.

Outputs fall on whole numbers of integration steps: ``output_dt`` is rounded to ``stride``
steps of the case's ``dt`` and the step is then shrunk so that whole output intervals fill the
duration exactly. The closed forms and the pseudo-excitation method evaluate on the same times,
so that comparisons are array against array.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ..support.budget import check_steps
from ..support.errors import MCSimError, MCSimWarning

__all__ = ["OutputGrid", "output_grid", "DEFAULT_OUTPUT_DT"]

DEFAULT_OUTPUT_DT = 0.01  # s


@dataclass(frozen=True)
class OutputGrid:
    """``t`` (n_out,) output times; ``dt`` the integration step actually used, ``n_steps`` steps
    in all, an output every ``stride`` steps."""

    t: np.ndarray
    dt: float
    n_steps: int
    stride: int

    def coarse(self, cov2_dt: float) -> np.ndarray:
        """Output indices of the two-time covariance grid of spacing about ``cov2_dt`` (s)."""
        if (
            isinstance(cov2_dt, bool)
            or not isinstance(cov2_dt, (int, float, np.floating))
            or not (math.isfinite(cov2_dt) and cov2_dt > 0)
        ):
            raise MCSimError(f"cov2_dt = {cov2_dt!r}: accepted a number > 0 (s) when two-time pairs are asked")
        every = max(1, int(round(cov2_dt / (self.stride * self.dt))))
        return np.arange(0, self.t.size, every, dtype=np.int64)


def output_grid(case, output_dt: float | None = None) -> OutputGrid:
    """The output grid of ``case`` for ``output_dt`` (s; default :data:`DEFAULT_OUTPUT_DT`)."""
    output_dt = DEFAULT_OUTPUT_DT if output_dt is None else output_dt
    if (
        isinstance(output_dt, bool)
        or not isinstance(output_dt, (int, float, np.floating))
        or not (math.isfinite(output_dt) and output_dt > 0)
    ):
        raise MCSimError(f"output_dt = {output_dt!r}: accepted a number > 0 (s)")
    T = case.duration
    if output_dt > T:
        raise MCSimError(f"output_dt = {output_dt!r}: accepted a number > 0 and <= duration = {T:g} (s)")
    check_steps("dt", case.dt, T / case.dt, "steps_per_realisation", f"duration {T:g} s / dt; raise dt or shorten the run")
    stride = max(1, int(round(output_dt / case.dt)))
    n_steps = stride * int(math.ceil(T / (stride * case.dt) - 1e-9))
    check_steps("output_dt", output_dt, n_steps // stride + 1, "output_times", "raise output_dt")
    grid = OutputGrid(t=np.linspace(0.0, T, n_steps // stride + 1), dt=T / n_steps, n_steps=n_steps, stride=stride)
    if not math.isclose(stride * grid.dt, output_dt, rel_tol=1e-9, abs_tol=0.0) or not math.isclose(grid.dt, case.dt, rel_tol=1e-9):
        # outputs fall on whole steps that fill the duration: say so when that moved either
        warnings.warn(
            f"output_dt = {output_dt:g} s with dt = {case.dt:g} s over {T:g} s: outputs every {stride * grid.dt:.6g} s "
            f"({stride} steps of {grid.dt:.6g} s)",
            MCSimWarning,
            stacklevel=2,
        )
    return grid
