"""The run plan: the complete, picklable description of a Monte Carlo run, validated once."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..case.config import Case, case_to_toml
from ..case.grid import DEFAULT_OUTPUT_DT, output_grid
from ..ensemble.barriers import check_barriers
from ..ensemble.exceedance import parse_exceedances
from ..ensemble.stats import CHUNK
from ..kernels.tableaus import ADAPTIVE_METHODS, FIXED_METHODS
from ..model.channels import channel_names, default_channels, parse_pairs, select_channels
from ..roughness.sampler import check_seed
from ..support.budget import check_memory
from ..support.errors import MCSimError, check_float, check_int
from .composed_maps import PROPAGATIONS, choose_propagation, maps_bytes
from .preparation import model_of, prepare
from .worker import fold_group

__all__ = ["RunPlan", "make_plan", "CONTACTS", "CONTROL_VARIATES", "RK_METHODS", "RunBudget", "run_budget", "control_applies"]

CONTACTS = ("linear", "unilateral")
MAX_REALISATIONS = 10**10  # beyond any ensemble study; the status array alone would be 10 GB
MAX_BLOCK = 2**16
RK_METHODS = tuple(FIXED_METHODS) + tuple(ADAPTIVE_METHODS)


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
    batches: int = 0  # independent sub-ensembles kept beside the totals (pooled tests in validate)
    crossings: tuple = ()  # barriers ((channel, level), ...) followed at every step (mcsim.ensemble.barriers)
    rate_stride: int = 1  # output intervals per crossing-rate window
    propagation: str = "stages"  # "maps" (composed maps, linear contact) or "stages" (mcsim.engine.composed_maps)
    control_variate: str = "off"  # "twin": the control twin beside each realisation (mcsim.ensemble.control)
    exceedances: tuple = ()  # ((channel, level, absolute), ...) counted at the outputs (mcsim.ensemble.exceedance)

    def to_json(self) -> str:
        d = dataclasses.asdict(self)
        for key, default in (("control_variate", "off"), ("exceedances", [])):
            if d[key] == default or d[key] == ():  # a run without them records what it always did
                del d[key]
        return json.dumps(d, sort_keys=True)

    @property
    def n_blocks(self) -> int:
        return -(-self.n // self.block)

    def block_indices(self, b: int) -> np.ndarray:
        return np.arange(b * self.block, min(self.n, (b + 1) * self.block))


@dataclass(frozen=True)
class RunBudget:
    """What a run will take, estimated before it allocates (:func:`run_budget`)."""

    memory: float  # bytes held at the peak: the fold, the blocks in flight, the result
    output: float  # bytes of the result file
    steps_per_realisation: int
    steps: float  # all realisations


def run_budget(plan: RunPlan, workers: int | None = None) -> RunBudget:
    """Memory, output size and step count of ``plan`` on ``workers`` threads (default all cores).

    Upper estimates from the array shapes the driver, the workers and the result allocate (the
    fold, ``2 x workers`` blocks in flight with their traces and chunk moments, the result and
    its copy), not measurements.
    """
    prep = prepare(plan, warn=False)
    inp = prep.inputs
    n_out, n_ch = inp.t.size, inp.n_series  # channels and crossing series
    n_c = len(inp.coarse)
    n_pairs, n_pairs2 = len(plan.cov_pairs), len(plan.cov2_pairs)
    series = 8.0 * n_out
    fold = series * (2 * n_ch + n_pairs + 1) + 8.0 * n_pairs2 * n_c * n_c + plan.n + 8.0 * plan.trajectories * n_ch * n_out
    fold += 2 * series * n_ch * plan.batches
    chunk = series * (2 * n_ch + n_pairs + 1) + 8.0 * n_pairs2 * n_c * n_c
    traces = 8.0 * 4 * inp.sampler.n * plan.block + 16.0 * inp.sampler.n_fft
    threads = workers or os.cpu_count() or 1
    in_flight = 2 * threads
    stored = series * n_ch * plan.block  # a block's outputs (one buffer per thread, reused)
    block = stored + n_out * plan.block + traces + chunk * (plan.block // CHUNK)
    block += 8.0 * min(plan.block, plan.trajectories) * n_ch * n_out
    group = fold_group(plan, inp)
    if group > 1:  # folded as they run, in calls of `group` blocks: no block's outputs stored
        in_flight *= group
        block -= stored
        fold += threads * stored  # the stored path's buffer, for a block with a non-finite output
    result = series * n_ch * 6 + 8.0 * n_pairs * n_out + 8.0 * n_pairs2 * n_c * n_c + 8.0 * plan.trajectories * n_ch * n_out
    result += 2 * series * n_ch * plan.batches
    output = result + plan.n + series + 64.0 * n_ch + 8192.0
    if plan.propagation == "maps":  # the maps, in the driver and (shipped) in each worker process
        fold += 2 * maps_bytes(inp.n_state, inp.grid.n_steps // inp.grid.stride, len(plan.channels))
    steps = inp.grid.n_steps
    return RunBudget(
        memory=fold + in_flight * block + 2 * result, output=output, steps_per_realisation=steps, steps=float(steps) * plan.n
    )


def _check_batches(batches, n: int) -> int:
    """0 (none) or K in [2, 1000] batches, each of at least one chunk of realisations."""
    k = check_int("batches", batches, 0, hi=1000)
    if k == 1 or (k and -(-n // CHUNK) < k):
        raise MCSimError(
            f"batches = {k!r}: accepted 0, or 2 to {min(1000, -(-n // CHUNK))} (one chunk of {CHUNK} realisations at least per batch)"
        )
    return k


def _check_crossings(crossings, rate_dt, method: str, model, grid) -> dict:
    """The plan's ``crossings`` and ``rate_stride``, validated (:mod:`mcsim.ensemble.barriers`)."""
    barriers = check_barriers(crossings, channel_names(model)) if crossings else ()
    if barriers and method not in FIXED_METHODS:
        raise MCSimError(
            f"crossings: counted at every step of a fixed-step method; accepted --method {', '.join(FIXED_METHODS)}, not {method}"
        )
    spacing = grid.stride * grid.dt
    if rate_dt is None:
        return {"crossings": barriers, "rate_stride": 1}
    rate_dt = check_float("rate_dt", rate_dt, lo=0.0, lo_open=True, hi=float(grid.t[-1]), unit="s, at most the duration")
    stride = max(1, int(round(rate_dt / spacing)))
    if not math.isclose(stride * spacing, rate_dt, rel_tol=1e-6):
        raise MCSimError(f"rate_dt = {rate_dt!r}: accepted a whole number of output intervals of {spacing:.6g} s")
    return {"crossings": barriers, "rate_stride": stride}


def control_applies(model, method: str, contact: str, grid, n_channels: int) -> str | None:
    """Why a run has no control twin (:mod:`mcsim.ensemble.control`), or None where it has one:
    a nonlinear run (oleo strut or unilateral contact) with a fixed-step method whose linear twin
    the composed maps can propagate."""
    if contact == "linear" and model.case.gear.model == "linear":
        return "a linear run (its own statistics are exact already: nothing to control)"
    if method not in FIXED_METHODS:
        return f"an adaptive method ({method}); the twin follows a fixed tableau"
    twin, why = choose_propagation(
        "auto",
        method_fixed=True,
        contact="linear",
        crossings=(),
        n_state=2 * model.n,
        n_intervals=grid.n_steps // grid.stride,
        n_channels=n_channels,
    )
    return None if twin == "maps" else f"the twin's maps do not apply ({why})"


def _control_variate(asked, model, method: str, contact: str, grid, n_channels: int) -> str:
    if asked not in CONTROL_VARIATES:
        raise MCSimError(f"control_variate = {asked!r}: accepted one of {', '.join(CONTROL_VARIATES)}")
    if asked == "off" or control_applies(model, method, contact, grid, n_channels) is not None:
        return "off"
    return "twin"


# what a caller asks of make_plan besides the case, n and seed: RunPlan's own fields (their
# defaults are RunPlan's, but for these, which the plan holds resolved) and the rate window
_ASKED = {"channels": None, "output_dt": None, "crossings": (), "propagation": "auto", "control_variate": "off", "exceedances": ()}
CONTROL_VARIATES = ("auto", "off")
_SETTINGS = frozenset(f.name for f in dataclasses.fields(RunPlan)) - {"case_toml", "n", "seed", "rate_stride"}


def make_plan(case: Case, *, n: int, seed: int, rate_dt: float | None = None, **settings) -> RunPlan:
    """Validate a run's settings and resolve its defaults into a :class:`RunPlan`.

    ``settings`` are :class:`RunPlan`'s fields (``block``, ``method``, ``contact``, ``channels``,
    ``output_dt``, ``cov_pairs``, ``cov2_pairs``, ``cov2_dt``, ``trajectories``, ``rtol``,
    ``atol``, ``max_steps``, ``batches``, ``crossings``, ``propagation``) with its defaults;
    another name is a ``TypeError`` as for any keyword.

    ``channels`` may hold exact names or shell patterns (``wingL.*``); ``block`` is rounded up
    to a whole number of ``CHUNK`` realisations. The stability guard and the warnings of
    :func:`mcsim.engine.preparation` run here, before any work.

    ``crossings``: barriers ``(channel, level)`` whose level crossings and first passage are
    counted at every integration step (:mod:`mcsim.ensemble.barriers`; fixed-step methods), with rate
    windows of ``rate_dt`` seconds (a whole number of output intervals; default one).

    ``propagation``: "auto" takes the composed maps wherever they apply (linear contact, a
    fixed-step method, no barriers, at most :data:`~mcsim.engine.composed_maps.MAPS_MAX_STATE` states),
    else the stage kernel; "stages" forces the stage kernel; "maps" refuses a run they cannot do.

    ``exceedances``: criteria ``"z1.acc:0.4g"`` or ``"|z1.acc|:0.4g"`` (or ``(channel, level,
    absolute)`` triples) whose exceedance is counted at every output, per time and over the run
    (:mod:`mcsim.ensemble.exceedance`); their channels join the recorded ones.

    ``control_variate``: "auto" follows the control twin beside every realisation of a nonlinear
    run where it applies (:func:`control_applies`; the plan then holds "twin", and
    :func:`~mcsim.engine.run_ensemble` needs the twin's exact variance,
    :func:`mcsim.analytic.control_reference`); "off" (the default) never.
    """
    unknown = sorted(set(settings) - _SETTINGS)
    if unknown:
        raise TypeError(f"make_plan() got unexpected settings {unknown}; accepted {sorted(_SETTINGS)}")
    asked: dict[str, Any] = {f.name: f.default for f in dataclasses.fields(RunPlan) if f.name in _SETTINGS} | _ASKED | settings
    block, method, contact, channels = asked["block"], asked["method"], asked["contact"], asked["channels"]
    output_dt, cov_pairs, cov2_pairs, cov2_dt = asked["output_dt"], asked["cov_pairs"], asked["cov2_pairs"], asked["cov2_dt"]
    trajectories, rtol, atol, max_steps = asked["trajectories"], asked["rtol"], asked["atol"], asked["max_steps"]
    batches, crossings, propagation = asked["batches"], asked["crossings"], asked["propagation"]
    n = check_int("n", n, 2, " (variances need two realisations)", hi=MAX_REALISATIONS)
    seed = check_seed(seed)
    block = check_int("block", block, 1, hi=MAX_BLOCK)
    block = -(-block // CHUNK) * CHUNK
    if method not in RK_METHODS:
        raise MCSimError(f"method = {method!r}: accepted one of {', '.join(RK_METHODS)}")
    if contact not in CONTACTS:
        raise MCSimError(f"contact = {contact!r}: accepted one of {', '.join(CONTACTS)}")
    trajectories = check_int("trajectories", trajectories, 0)
    model = model_of(case_to_toml(case))
    chosen = select_channels(model, channels) if channels else default_channels(model)
    exceedances = parse_exceedances(asked["exceedances"], channel_names(model)) if asked["exceedances"] else ()
    chosen = list(chosen) + [c for c, _, _ in exceedances if c not in chosen]  # a criterion's channel is recorded too
    grid = output_grid(case, output_dt)  # the one validator of output_dt and cov2_dt
    if cov2_pairs:
        grid.coarse(cov2_dt)
    output_dt = DEFAULT_OUTPUT_DT if output_dt is None else output_dt
    for name, v in (("rtol", rtol), ("atol", atol)):
        check_float(name, v, lo=1e-15, hi=1.0)

    if propagation not in PROPAGATIONS:
        raise MCSimError(f"propagation = {propagation!r}: accepted one of {', '.join(PROPAGATIONS)}")
    checked = _check_crossings(crossings, rate_dt, method, model, grid)
    chosen_propagation, why = choose_propagation(
        propagation,
        method_fixed=method in FIXED_METHODS,
        contact=contact,
        crossings=checked["crossings"],
        n_state=2 * model.n,
        n_intervals=grid.n_steps // grid.stride,
        n_channels=len(chosen),
        gear=model.case.gear.model,
    )
    if propagation == "maps" and chosen_propagation != "maps":
        raise MCSimError(f"propagation = 'maps': the composed maps do not apply ({why}); accepted 'auto' or 'stages'")
    control = _control_variate(asked["control_variate"], model, method, contact, grid, len(chosen))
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
        batches=_check_batches(batches, n),
        propagation=chosen_propagation,
        control_variate=control,
        exceedances=exceedances,
        **checked,
    )
    prepare(plan)
    budget = run_budget(plan)
    check_memory(f"a run of n = {plan.n} with {plan.trajectories} trajectories, {len(plan.channels)} channels", budget.memory)
    return plan
