"""Analytical statistics of a case in the simulator's layout and channel names."""

from __future__ import annotations

import math
import warnings

import numpy as np

from mcsim.case.applicability import ANALYTIC_METHODS, applicability
from mcsim.case.config import Case, case_to_toml
from mcsim.case.grid import output_grid
from mcsim.engine import CONTACTS
from mcsim.engine.preparation import control_twin_plan, model_of
from mcsim.ensemble.control import ControlReference, control_key
from mcsim.model.channels import default_channels, parse_pairs
from mcsim.model.coupled import build_model
from mcsim.model.receptance import residual_note
from mcsim.support.blas import with_pinned_blas
from mcsim.support.errors import MCSimError, MCSimWarning
from mcsim.support.io import provenance

from .closed_form import covariance, mean, variance
from .eqlin import eqlin_statistics
from .modal import modal_system
from .pem import deterministic_mean, pem_statistics, twin_result
from .result import AnalyticResult

__all__ = ["AnalyticResult", "analytic_statistics"]


def _residual_warning(model) -> None:
    note = residual_note(model)  # every method holds the same residual (quasi-static or pairs)
    if note:
        warnings.warn(note, MCSimWarning, stacklevel=3)


@with_pinned_blas
def analytic_statistics(
    case: Case,
    method: str = "exact",
    *,
    channels=None,
    output_dt=None,
    cov_pairs=(),
    cov2_pairs=(),
    cov2_dt: float = 0.1,
    contact: str = "linear",
    notify=None,
) -> AnalyticResult:
    """Mean and variance of ``channels`` (default: the simulator's default channels) on the
    simulator's output grid, by the closed form ``method`` ("exact" or "published"), the
    pseudo-excitation method ("pem") or the Gaussian closure ("eqlin", which alone takes
    ``contact = "unilateral"``; :mod:`mcsim.analytic.eqlin`). On an oleo case the linear methods
    give the linear twin's statistics (the result's ``linear_twin`` attribute). ``notify``:
    eqlin's progress where its iterations are slow (:func:`~mcsim.analytic.eqlin.eqlin_statistics`).

    Raises :class:`~mcsim.support.errors.MCSimError` when the method does not apply to the case (moving
    coupling, varying speed, a non-Gaussian PSD, a modulated profile) or has no finite value.
    """
    if method not in ANALYTIC_METHODS:
        raise MCSimError(f"method = {method!r}: accepted one of {', '.join(ANALYTIC_METHODS)}")
    if contact not in CONTACTS:
        raise MCSimError(f"contact = {contact!r}: accepted one of {', '.join(CONTACTS)}")
    if contact != "linear" and method != "eqlin":
        raise MCSimError(f'contact = "{contact}": method = "{method}" is linear (bilateral contact); accepted method = "eqlin"')
    grid = output_grid(case, output_dt)  # also checks output_dt
    if cov2_pairs and not (math.isfinite(cov2_dt) and cov2_dt > 0):
        raise MCSimError(f"cov2_dt = {cov2_dt!r}: accepted a number > 0 (s) when two-time pairs are asked")
    model = build_model(case)
    names = list(channels) if channels else default_channels(model)
    cov_pairs = parse_pairs(cov_pairs, names, "covariance")
    cov2_pairs = parse_pairs(cov2_pairs, names, "two-time covariance")
    if method == "eqlin":
        if cov2_pairs:
            raise MCSimError('method = "eqlin": two-time covariances are not implemented; accepted equal-time --cov pairs')
        return eqlin_statistics(case, contact=contact, channels=names, output_dt=output_dt, cov_pairs=cov_pairs, notify=notify)
    if case.gear.model == "oleo":  # the linear closed form of a nonlinear gear: its twin's
        return twin_result(
            analytic_statistics,
            case,
            method,
            channels=channels,
            output_dt=output_dt,
            cov_pairs=cov_pairs,
            cov2_pairs=cov2_pairs,
            cov2_dt=cov2_dt,
        )
    if method == "pem":
        _residual_warning(model)
        return pem_statistics(case, channels=names, output_dt=output_dt, cov_pairs=cov_pairs, cov2_pairs=cov2_pairs, cov2_dt=cov2_dt)
    reason = applicability(case, method)
    if reason:
        raise MCSimError(reason)
    _residual_warning(model)
    variable = case.motion.acceleration != 0.0
    ms = modal_system(model, names, variable_speed=variable)
    t = grid.t
    speed = None
    if variable:
        # the paper's eq. (3): the constant-speed formula at the local speed V(t)
        speed = case.forward_speed(t)
        mu = deterministic_mean(case, names, output_dt=output_dt)
    else:
        mu = mean(ms, case, t)
    var = variance(ms, case.profile.psd, t, method, speed=speed)
    cov, cov2 = {}, {}
    cov2_t = None
    if cov2_pairs:
        cov2_t = t[grid.coarse(cov2_dt)]
        T1, T2 = np.meshgrid(cov2_t, cov2_t, indexing="ij")
        for a, b in cov2_pairs:
            if variable:
                raise MCSimError('two-time covariances at variable speed: use method = "pem"')
            k = covariance(ms, case.profile.psd, names.index(a), names.index(b), T1.ravel(), T2.ravel(), method)
            cov2[f"{a}|{b}"] = k.real.reshape(T1.shape)
    for a, b in cov_pairs:
        cov[f"{a}|{b}"] = covariance(ms, case.profile.psd, names.index(a), names.index(b), t, t, method, speed=speed).real
    attrs = {
        "schema": AnalyticResult.SCHEMA,
        "case": case.name,
        "case_toml": case_to_toml(case),
        "method": method,
        "speed_mapping": "local (eq. 3)" if variable else "constant",
        "modal_reconstruction_error": ms.reconstruction_error,
        "modal_condition": ms.condition,
        **provenance(),
    }
    return AnalyticResult(t=t, channels=names, mean=mu, var=var, cov=cov, cov2=cov2, cov2_t=cov2_t, attrs=attrs)


def control_reference(plan) -> ControlReference:
    """The exact variance of ``plan``'s control twin (:mod:`mcsim.ensemble.control`) on its
    outputs: pem on the twin, integrated by the tableau the twin's maps compose (their random part
    is that tableau's solution), or by rk6 where the maps are the exact exponential."""
    twin_plan = control_twin_plan(plan)
    model = model_of(twin_plan.case_toml)
    integrator = "rk6" if model.time_invariant else plan.method
    res = pem_statistics(model.case, channels=list(plan.channels), output_dt=plan.output_dt, integrator=integrator)
    ac = model.case.aircraft
    twin = (
        f"the case's linear gear (strut_stiffness = {ac.strut_stiffness:.9g} N/m, strut_damping = "
        f"{ac.strut_damping:.9g} N s/m), bilateral contact, by the composed maps"
    )
    return ControlReference(var=np.ascontiguousarray(res.var.T), key=control_key(plan), twin=twin, method=f"pem ({integrator})")
