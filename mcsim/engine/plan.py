"""The run plan: the complete, picklable description of a Monte Carlo run, validated once."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

import numpy as np

from ..channels import default_channels, parse_pairs, select_channels
from ..config import Case, case_to_toml
from ..errors import MCSimError, check_int
from ..grid import DEFAULT_OUTPUT_DT, output_grid
from ..roughness import check_seed
from ..stats import CHUNK
from ..tableaus import ADAPTIVE_METHODS, FIXED_METHODS
from .preparation import model_of, prepare

__all__ = ["RunPlan", "make_plan", "CONTACTS", "METHODS"]

CONTACTS = ("linear", "unilateral")
METHODS = tuple(FIXED_METHODS) + tuple(ADAPTIVE_METHODS)


@dataclass(frozen=True)
class RunPlan:
    """Everything a run needs; equal plans give bitwise-equal results."""

    case_toml: str
    n: int
    seed: int
    block: int = 64
    method: str = "rk4"
    contact: str = "linear"
    channels: tuple = ()
    output_dt: float = DEFAULT_OUTPUT_DT
    cov_pairs: tuple = ()
    cov2_pairs: tuple = ()
    cov2_dt: float = 0.0
    trajectories: int = 0
    rtol: float = 1e-7
    atol: float = 1e-10
    max_steps: int = 2_000_000

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @property
    def n_blocks(self) -> int:
        return -(-self.n // self.block)

    def block_indices(self, b: int) -> np.ndarray:
        return np.arange(b * self.block, min(self.n, (b + 1) * self.block))


def make_plan(
    case: Case,
    *,
    n: int,
    seed: int,
    block: int = 64,
    method: str = "rk4",
    contact: str = "linear",
    channels=None,
    output_dt: float | None = None,
    cov_pairs=(),
    cov2_pairs=(),
    cov2_dt: float = 0.0,
    trajectories: int = 0,
    rtol: float = 1e-7,
    atol: float = 1e-10,
    max_steps: int = 2_000_000,
) -> RunPlan:
    """Validate a run's settings and resolve its defaults into a :class:`RunPlan`.

    ``channels`` may hold exact names or shell patterns (``wingL.*``); ``block`` is rounded up
    to a whole number of ``CHUNK`` realisations. The stability guard and the warnings of
    :func:`mcsim.engine.preparation` run here, before any work.
    """
    n = check_int("n", n, 2, " (variances need two realisations)")
    seed = check_seed(seed)
    block = check_int("block", block, 1)
    block = -(-block // CHUNK) * CHUNK
    if method not in METHODS:
        raise MCSimError(f"method = {method!r}: accepted one of {', '.join(METHODS)}")
    if contact not in CONTACTS:
        raise MCSimError(f"contact = {contact!r}: accepted one of {', '.join(CONTACTS)}")
    trajectories = check_int("trajectories", trajectories, 0)
    model = model_of(case_to_toml(case))
    chosen = select_channels(model, channels) if channels else default_channels(model)
    grid = output_grid(case, output_dt)  # the one validator of output_dt and cov2_dt
    if cov2_pairs:
        grid.coarse(cov2_dt)
    output_dt = DEFAULT_OUTPUT_DT if output_dt is None else output_dt
    for name, v in (("rtol", rtol), ("atol", atol)):
        if not (math.isfinite(v) and v > 0):
            raise MCSimError(f"{name} = {v!r}: accepted a number > 0")
    plan = RunPlan(
        case_toml=case_to_toml(case),
        n=n,
        seed=seed,
        block=block,
        method=method,
        contact=contact,
        channels=tuple(chosen),
        output_dt=float(output_dt),
        cov_pairs=parse_pairs(cov_pairs, chosen, "covariance"),
        cov2_pairs=parse_pairs(cov2_pairs, chosen, "two-time covariance"),
        cov2_dt=float(cov2_dt),
        trajectories=min(trajectories, n),
        rtol=float(rtol),
        atol=float(atol),
        max_steps=check_int("max_steps", max_steps, 1),
    )
    prepare(plan)
    return plan
