"""Per-process preparation of a run: the model, the stability guard, the workers' inputs.

Everything here is computed once per plan by the driver (cached) and shipped to workers as
plain arrays and named tuples: workers never rebuild the model, so no LAPACK result (whose last
bits depend on the BLAS thread count) can differ between processes.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..case.config import case_to_toml, loads_case
from ..case.grid import OutputGrid, output_grid
from ..ensemble.barriers import N_SERIES, CrossingProgram, crossing_program
from ..kernels import (
    ComposedMaps,
    KernelModel,
    OutputProgram,
    RoadTraces,
    RunwayRecursion,
    Tableau,
    integrate_fixed_structured,
    recording,
)
from ..kernels.step_maps import keeping_maps, runway_recursion
from ..kernels.tableaus import FIXED_METHODS, max_stable_step
from ..model.channels import output_map
from ..model.coupled import AircraftRunwayModel, build_model, control_twin, frozen_variant
from ..model.receptance import residual_note
from ..roughness.profiles import case_sampler
from ..support.blas import with_pinned_blas
from ..support.errors import MCSimError, MCSimWarning
from .composed_maps import composed_maps

__all__ = [
    "MCSimWarning",  # defined in mcsim.support.errors, re-exported for earlier imports
    "WorkerInputs",
    "ControlTwin",
    "control_twin_plan",
    "Prepared",
    "deterministic_response",
    "prepare",
    "worker_inputs",
    "model_of",
    "stability_eigenvalues",
    "kernel_model",
    "DENSE_EIGEN_LIMIT",
]

_INPUT_RESOLUTION = 0.63  # warn beyond omega_in dt: fewer than 10 steps per shortest input period
DENSE_EIGEN_LIMIT = 400  # coordinates; beyond, a dense eigen-decomposition takes seconds to minutes


@functools.lru_cache(maxsize=8)
@with_pinned_blas
def model_of(case_toml: str) -> AircraftRunwayModel:
    """The model of a resolved case's TOML text (cached per process)."""
    return build_model(loads_case(case_toml))


@functools.lru_cache(maxsize=8)
@with_pinned_blas
def stability_eigenvalues(case_toml: str) -> np.ndarray:
    """Eigenvalues that decide the fixed-step stability limit (frozen system at x_ref).

    Up to :data:`DENSE_EIGEN_LIMIT` coordinates: all of them. Beyond: the 16 of largest
    magnitude of the full system (ARPACK on the structured O(n) operator) together with all
    eigenvalues of the same model truncated to 40 runway modes, which holds the vehicle's
    lightly damped modes near the imaginary axis.
    """
    model = model_of(case_toml)
    if model.n <= DENSE_EIGEN_LIMIT:
        return model.frozen_eigenvalues()
    from scipy.sparse.linalg import LinearOperator, eigs  # large models only (every command would pay 0.06 s)

    frozen = frozen_variant(model)
    n = model.n
    base = frozen.acceleration(0.0, np.zeros(n), np.zeros(n))  # the constant loads

    def matvec(x):
        x = np.asarray(x).ravel()
        return np.concatenate([x[n:], frozen.acceleration(0.0, x[:n], x[n:]) - base])

    op = LinearOperator((2 * n, 2 * n), matvec=matvec, dtype=float)
    big = eigs(op, k=16, which="LM", return_eigenvectors=False, tol=1e-8)
    case = model.case
    reduced = dataclasses.replace(case, runway=dataclasses.replace(case.runway, n_modes=40, x_ref=model.x_ref))
    small = build_model(reduced).frozen_eigenvalues()
    return np.concatenate([big, small])


def kernel_model(model: AircraftRunwayModel, contact: str) -> KernelModel:
    """The model in the kernels' layout: its structured form and the scalar constants."""
    case = model.case
    mp = model.mean_profile
    m = case.motion
    return KernelModel(
        **model.structured_form()._asdict(),
        tyre_stiffness=model.tyre_stiffness,
        tyre_damping=model.tyre_damping,
        moving_load=model.moving_load,
        gear_load=model.gear_load,
        strut_stiffness=model.strut_stiffness,
        strut_damping=model.strut_damping,
        x_ref=model.x_ref,
        a0=m.a0,
        speed=m.speed,
        acceleration=m.acceleration,
        frozen=bool(model.frozen),
        unilateral=contact == "unilateral",
        mean_coefficients=np.asarray(mp.coefficients, dtype=float),
        mean_slope_coefficients=np.asarray(mp.slope_coefficients, dtype=float),
        mean_amplitude=float(case.profile.mean.amplitude),
        mean_wavenumber=float(mp.wavenumber),
        mean_origin=float(mp.height(m.a0)),
        mean_table_x0=mp.table[0] if mp.table is not None else 0.0,
        mean_table_dx=mp.table[1] if mp.table is not None else 1.0,
        mean_table_h=mp.table[2] if mp.table is not None else np.zeros(0),
        mean_table_s=mp.table[3] if mp.table is not None else np.zeros(0),
        residual_flexibility=model.residual is not None,
        residual_dt=model.residual.dt if model.residual is not None else 1.0,
        residual_R=model.residual.R if model.residual is not None else np.zeros(2),
        residual_Rdot=model.residual.Rdot if model.residual is not None else np.zeros(2),
        **_pair_fields(model),
        **_strut_fields(model),
    )


def _strut_fields(model: AircraftRunwayModel) -> dict:
    """An oleo strut's law in the kernels' layout (zeros for the linear gear)."""
    Minv = model.vehicle_mass_inv
    oleo = model.oleo
    return {
        "oleo": oleo is not None,
        "strut_direction": np.ascontiguousarray(Minv[:, model.Z1] - Minv[:, model.Z2]),
        "strut_law": np.array(oleo.parameters if oleo is not None else np.zeros(10), dtype=float),
        **dict(zip(("strut_gas", "strut_gas_slope"), oleo.gas_table() if oleo is not None else (np.zeros(2), np.zeros(2)))),
        "strut_s_g": float(oleo.s_g) if oleo is not None else 0.0,
        "strut_load": float(model.strut_load),
    }


def _pair_fields(model: AircraftRunwayModel) -> dict:
    """The residual pairs' constants and numerator tables in the kernels' layout (empty arrays
    of the right kinds without them)."""
    P = model.residual_pairs
    names = ("omega", "zeta", "b0", "b0dot", "b1", "b1dot")
    if P is None:
        return {"n_pairs": 0} | {f"pair_{k}": np.zeros(0) if k in ("omega", "zeta") else np.zeros((0, 2)) for k in names}
    return {"n_pairs": P.n_pairs} | {f"pair_{k}": getattr(P, k) for k in names}


@dataclass(frozen=True)
class ControlTwin:
    """The control twin a nonlinear run propagates beside each realisation: its composed maps,
    its static gear load, and its exact mean on the channels (the maps' deterministic response:
    the random part has mean zero), the centre of the second moments."""

    maps: ComposedMaps
    gear_load: float
    center: np.ndarray  # (n_out, n_ch)


@dataclass(frozen=True)
class WorkerInputs:
    """What a worker needs beyond the plan: plain arrays, named tuples and the profile sampler."""

    model: KernelModel
    program: OutputProgram
    sampler: Any  # a ProfileSampler, or a stand-in with its sample(indices, seed), x, dx
    grid: OutputGrid
    q0: np.ndarray
    qd0: np.ndarray
    cov_rows: np.ndarray  # (k, 2) channel rows of the equal-time covariances
    cov2_rows: np.ndarray  # and of the two-time ones
    coarse: np.ndarray
    runway_recursion: RunwayRecursion | None  # fixed-step methods only
    first_step: float  # the adaptive stepper's first step: the case's dt
    crossings: CrossingProgram  # the barriers the kernel follows (none: an empty program)
    composed: ComposedMaps | None = None  # propagation = "maps" (mcsim.engine.composed_maps)
    control: ControlTwin | None = None  # control_variate = "twin" (mcsim.ensemble.control)

    @property
    def t(self) -> np.ndarray:
        return self.grid.t

    @property
    def n_state(self) -> int:
        return 2 * self.q0.size

    @property
    def n_series(self) -> int:
        """Channels plus the crossing series the kernel writes after them."""
        return self.program.kind.size + N_SERIES * self.crossings.row.size


@dataclass
class Prepared:
    """The driver's preparation: the model, the workers' inputs and the warnings to issue."""

    model: AircraftRunwayModel
    inputs: WorkerInputs
    warnings: list = field(default_factory=list)

    @property
    def grid(self) -> OutputGrid:
        return self.inputs.grid

    @property
    def t(self) -> np.ndarray:
        return self.inputs.grid.t

    @property
    def sampler(self):
        return self.inputs.sampler

    @property
    def coarse(self) -> np.ndarray:
        return self.inputs.coarse


def _strut_note(model, tab, dt: float, method: str) -> str | None:
    """The oleo strut stiffens up to its stops' stiffness and damps by ``2 c_q |s'|``, beyond the
    linear twin the stability guard reads: a step that the unsprung mass against the airframe
    would make unstable at a stop, or at touchdown (``s'`` about the sink speed), is a warning,
    since a run may never go there."""
    if model.oleo is None:
        return None
    oleo, case = model.oleo, model.case
    mass = 1.0 / (1.0 / case.aircraft.unsprung_mass + 1.0 / model.vehicle_mass[0, 0])
    where = {f"the stops (gear.stop_stiffness {oleo.k_stop:.4g} N/m)": oleo.c_lin}
    if case.initial.state == "touchdown":
        v = case.initial.sink_velocity
        where[f"touchdown (orifice damping 2 c_q s' = {2 * oleo.c_comp * v:.4g} N s/m at s' = {v:g} m/s)"] = (
            oleo.c_lin + 2 * oleo.c_comp * v
        )
    for what, damping in where.items():
        lam = np.roots([mass, damping, oleo.k_stop])
        limit = max_stable_step(tab, lam)
        if dt > limit:
            return (
                f"dt = {dt:.4g} s is beyond the stability limit of {method} for the oleo strut at {what}: "
                f"a realisation going there diverges; take dt <= {limit:.3g} s"
            )
    return None


@functools.lru_cache(maxsize=8)
@with_pinned_blas
def _prepared(plan) -> Prepared:
    model = model_of(plan.case_toml)
    case = model.case
    grid = output_grid(case, plan.output_dt)
    dt = grid.dt
    notes = []
    if plan.method in FIXED_METHODS:
        lam = stability_eigenvalues(plan.case_toml)
        limit = max_stable_step(FIXED_METHODS[plan.method], lam)
        if dt > limit:
            raise MCSimError(
                f"dt = {case.dt:g} s is beyond the stability limit of {plan.method} for this case's "
                f"fastest eigenvalue (|lambda| = {np.abs(lam).max():.6g} 1/s); accepted dt <= {limit:.6g} s"
            )
        strut = _strut_note(model, FIXED_METHODS[plan.method], dt, plan.method)
        if strut:
            notes.append(strut)
    # the contact stretch the traces must cover
    x_lo, x_hi = case.contact_range()
    if x_hi > x_lo:
        sampler = case_sampler(case, x_start=x_lo, x_end=x_hi)
    else:  # an aircraft standing still: the profile is one random height under the gear
        sampler = case_sampler(case, x_start=x_lo, x_end=x_lo + 1.0)
    if sampler.n < 2:
        sampler = case_sampler(case, x_start=x_lo, x_end=x_lo + sampler.dx)
    T = case.duration
    v_max = max(abs(case.forward_speed(0.0)), abs(case.forward_speed(T)))  # V is linear in t
    omega_in = v_max * sampler.band
    if plan.method in FIXED_METHODS and sampler.psd.variance > 0 and omega_in * dt > _INPUT_RESOLUTION:
        notes.append(
            f"dt = {dt:.4g} s under-resolves the road input: at {v_max:.4g} m/s the band "
            f"carrying 99.9% of the roughness reaches {omega_in:.4g} rad/s (omega dt = "
            f"{omega_in * dt:.2f} > {_INPUT_RESOLUTION}); take dt <= {_INPUT_RESOLUTION / omega_in:.3g} s"
        )
    residual = residual_note(model)  # what the quasi-static residual flexibility misses here
    if residual:
        notes.append(residual)
    q0, qd0 = model.initial_state()
    names = list(plan.channels)

    def rows(pairs):
        return np.array([[names.index(a), names.index(b)] for a, b in pairs], dtype=np.int64).reshape(-1, 2)

    coarse = grid.coarse(plan.cov2_dt) if plan.cov2_pairs else np.zeros(0, dtype=np.int64)
    km = kernel_model(model, plan.contact)
    recursion = None
    if plan.method in FIXED_METHODS:
        recursion = RunwayRecursion(*runway_recursion(FIXED_METHODS[plan.method], dt, km.runway_stiffness, km.runway_damping))
    program = OutputProgram(*output_map(model, 0.0, names).program(model.n_vehicle))
    cross = crossing_program(model, plan.crossings, len(names), plan.rate_stride)
    ensemble = None
    if plan.propagation == "maps":
        tab = FIXED_METHODS[plan.method]
        # the deterministic response (one stage-kernel run) beside the maps' threads: neither
        # reads the other, and each is computed alone, so the overlap changes no number
        with ThreadPoolExecutor(1) as pool:
            response = pool.submit(_deterministic_response, model, km, tab, grid, sampler, q0, qd0, recursion, names)
            ensemble = composed_maps(model, names, tab, grid, sampler, response, workers=os.cpu_count() or 1)
    control = None
    if plan.control_variate == "twin":
        with keeping_maps():  # the twin's maps are its control reference's (pem)
            twin = _prepared(control_twin_plan(plan)).inputs
        center = np.ascontiguousarray(twin.composed.mean[:, : len(names)])
        control = ControlTwin(maps=twin.composed, gear_load=float(twin.model.gear_load), center=center)
    inputs = WorkerInputs(
        model=km,
        program=program,
        sampler=sampler,
        grid=grid,
        q0=q0,
        qd0=qd0,
        cov_rows=rows(plan.cov_pairs),
        cov2_rows=rows(plan.cov2_pairs),
        coarse=coarse,
        runway_recursion=recursion,
        first_step=case.dt,
        crossings=cross,
        composed=ensemble,
        control=control,
    )
    return Prepared(model=model, inputs=inputs, warnings=notes)


def control_twin_plan(plan):
    """The plan of ``plan``'s control twin (:func:`mcsim.model.coupled.control_twin`): the same
    channels, grid, tableau and seed, bilateral contact, by the composed maps, nothing else kept."""
    twin = control_twin(model_of(plan.case_toml).case)
    return dataclasses.replace(
        plan,
        case_toml=case_to_toml(twin),
        contact="linear",
        cov_pairs=(),
        cov2_pairs=(),
        cov2_dt=0.0,
        trajectories=0,
        batches=0,
        crossings=(),
        rate_stride=1,
        propagation="maps",
        control_variate="off",
    )


def _deterministic_response(model, km, tab, grid, sampler, q0, qd0, runway, names):
    """The response without roughness (mean profile, loads, initial state) by the stage kernel:
    ``(channels (n_out, n_ch), tyre force (n_out,))``, the part every realisation shares."""
    n_out = grid.t.size
    zero = np.zeros((sampler.n, 1))
    road = RoadTraces(zero, zero, float(sampler.x[0]), float(sampler.dx))
    program = OutputProgram(*output_map(model, 0.0, list(names) + ["tyre.force"]).program(model.n_vehicle))
    rec = recording(np.empty((n_out, len(names) + 1, 1)))
    none = crossing_program(model, (), len(names) + 1, 1)
    tableau = Tableau(tab.A, tab.b, tab.c)
    integrate_fixed_structured(tableau, km, road, q0, qd0, grid.dt, grid.n_steps, grid.stride, runway, program, rec, none)
    return np.ascontiguousarray(rec.Y[:, : len(names), 0]), np.ascontiguousarray(rec.Y[:, len(names), 0])


def deterministic_response(plan) -> np.ndarray:
    """The plan's channels without roughness (mean profile, loads, initial state) by its
    fixed-step tableau in the stage kernel, ``(n_out, n_ch)``: the mean of a linear run."""
    prep = _prepared(plan)
    inp = prep.inputs
    if plan.method not in FIXED_METHODS:
        raise MCSimError(f"method = {plan.method!r}: the deterministic response takes a fixed-step method")
    return _deterministic_response(
        prep.model, inp.model, FIXED_METHODS[plan.method], inp.grid, inp.sampler, inp.q0, inp.qd0, inp.runway_recursion, plan.channels
    )[0]


def worker_inputs(plan) -> WorkerInputs:
    """The worker-side inputs of ``plan`` (cached in the driver)."""
    return _prepared(plan).inputs


def prepare(plan, *, warn: bool = True) -> Prepared:
    """The driver-side preparation of ``plan`` (model, arrays, sampler, grids), cached; its
    warnings are issued when ``warn`` (:func:`mcsim.engine.make_plan` issues them once per plan)."""
    prep = _prepared(plan)
    if warn:
        for note in prep.warnings:
            warnings.warn(note, MCSimWarning, stacklevel=2)
    return prep
