"""``mcsim validate``: is the closed form true? Monte Carlo against every analytical method that
applies to the case.

For each channel, method and statistic (mean, variance) the standardised error
``z(t) = (MC - analytic - b(t)) / SE(t)`` uses the analytic variance for the standard error
(``SE_mean = sqrt(var / N)``, ``SE_var = var sqrt(2 / (N - 1))`` for Gaussian response). The
verdict ``agrees`` holds when ``max |z|`` stays below the Bonferroni threshold for a family
false-alarm rate of 1 % over every (channel, statistic, time) compared; ``coverage`` is the
fraction of output times where ``analytic + b`` lies inside the Monte Carlo 95 % interval.

A pooled test over time (:func:`_pooled`, from the run's independent batches) sees a small
systematic error that no single time can (5 % of a variance at N = 2000); ``agrees`` requires
both. External references (files, callables) are compared the same way
(:mod:`mcsim.validation.references`).

``b(t)`` is the Monte Carlo engine's own time-discretisation bias, measured rather than assumed:
the pseudo-excitation statistics with the engine's tableau and step minus those with the
sixth-order reference (both deterministic; formulation errors cancel in the difference). The
ensemble estimates the discretised system's statistics, so without ``b`` a sampling test at
large N, or at an instant where an oscillating variance nearly vanishes, would flag the
integrator instead of the closed form. The bias is reported on its own, per channel, and judged
against one standard error of the ensemble at the channel's peak (``integrator`` rows).
"""

from __future__ import annotations

import functools
import json
import math
import os
import time

import numpy as np

from mcsim.analytic import analytic_statistics, control_reference
from mcsim.analytic.pem import deterministic_mean, pem_statistics
from mcsim.analytic.rice import barrier_reference
from mcsim.case.applicability import ANALYTIC_METHODS, applicability, applicable_methods, is_nonlinear
from mcsim.case.config import Case, case_to_toml
from mcsim.case.grid import output_grid
from mcsim.engine import CONTACTS, make_plan, run_ensemble
from mcsim.ensemble.barriers import check_barriers, derivative_channel, parse_levels
from mcsim.ensemble.exceedance import describe, gaussian_exceedance, parse_exceedances, wilson_interval
from mcsim.kernels.step_maps import keeping_maps
from mcsim.kernels.tableaus import FIXED_METHODS
from mcsim.model.channels import channel_long_name, channel_names, channel_unit, product_unit, select_channels
from mcsim.model.coupled import build_model
from mcsim.support.distributions import normal_isf, student_isf
from mcsim.support.errors import MCSimError, check_float
from mcsim.support.io import atomic_directory, outputs
from mcsim.support.plotting import draw_all, pyplot, save_png_over

from . import rice_check
from .references import compared_times, reference_statistics

__all__ = [
    "DEFAULT_CHANNELS",
    "applicable_methods",
    "compare",
    "error_measures",
    "integrator_bias",
    "integrator_summary",
    "validate",
    "validation_batches",
]

DEFAULT_CHANNELS = [
    f"{c}.{s}"
    for c in ("z1", "z2", "wingL.1", "wingL.2", "wingL.3", "runway.1", "runway.2", "runway.3")
    for s in ("disp", "vel", "acc")
] + ["tyre.force", "wingL.tip.disp", "wingL.root_moment"]
FAMILY_ALPHA = 0.01


def _standard_errors(var, N: int):
    """``(SE_mean, SE_var)`` of an N-member ensemble of a Gaussian response of variance ``var``."""
    var = np.abs(var)
    return np.sqrt(var / N), var * math.sqrt(2.0 / (N - 1))


def compare(mc, an, method: str, n_compared: int, bias=None, t_from: float = 0.0) -> list[dict]:
    """Per channel and statistic: coverage, max |z|, rms z, verdict (see module docstring), and,
    when the run kept batches, the pooled test over time (:func:`_pooled`).
    ``bias``: ``(mean, var)`` arrays of the engine's discretisation bias on ``mc``'s channels;
    only times ``t >= t_from`` are compared."""
    N = mc.n_realizations
    window = compared_times(mc.t, t_from)
    n_pooled = 2 * len(mc.channels)
    threshold = normal_isf(FAMILY_ALPHA / (2 * n_compared))
    out = []
    for i, ch in enumerate(mc.channels):
        if ch not in an.channels:
            continue  # a reference may give some channels only
        j = an.channel(ch)
        var = an.var[j]
        if not np.any(np.isfinite(var)):  # a reference that gives the mean only: SE from the ensemble
            var_se = mc.var[i]
        else:
            var_se = var
        live = window & (np.abs(var_se) > 1e-12 * max(np.nanmax(np.abs(var_se)), 1e-300))
        b_mean, b_var = (bias[0][i], bias[1][i]) if bias is not None else (0.0, 0.0)
        se_mean, se_var = _standard_errors(var_se, N)
        if mc.control is not None:  # control-variate estimates: their own standard errors
            se_mean, se_var = mc.control["se_mean"][i], mc.control["se_var"][i]
            live = window & (mc.control["var_plain"][i] > 1e-12 * max(float(np.max(mc.control["var_plain"][i])), 1e-300))
            live &= (se_mean > 0) & (se_var > 0)
        # an external reference off the run's grid carries its interpolation error
        errs = {"mean": an.mean_err[j], "var": an.var_err[j]} if getattr(an, "mean_err", np.zeros(0)).size else {}
        if errs:
            se_mean, se_var = np.hypot(se_mean, errs["mean"]), np.hypot(se_var, errs["var"])
        for stat, mc_val, an_val, b, lo, hi, se in (
            ("mean", mc.mean[i], an.mean[j], b_mean, mc.mean_lo[i], mc.mean_hi[i], se_mean),
            ("var", mc.var[i], var, b_var, mc.var_lo[i], mc.var_hi[i], se_var),
        ):
            if not np.any(np.isfinite(an_val[window])):
                continue  # this reference does not give this statistic
            sel = live & np.isfinite(an_val)
            if not np.any(sel):
                continue
            target = (an_val + b)[sel]  # what the discretised ensemble estimates
            z = (mc_val[sel] - target) / se[sel]
            inside = (lo[sel] <= target) & (target <= hi[sel])
            # a variance must be finite and not negative beyond rounding; an external reference
            # is NaN only where it is deliberately not compared (off its own times)
            inw = an_val[window]
            if errs:
                inw = inw[np.isfinite(inw)]
            finite_ok = bool(np.all(np.isfinite(inw)) and (stat == "mean" or np.all(inw >= -1e-9 * np.max(np.abs(inw)))))
            max_z = float(np.max(np.abs(z)))
            row = {
                "channel": ch,
                "method": method,
                "statistic": stat,
                "coverage": float(np.mean(inside)),
                "max_abs_z": max_z,
                "rms_z": float(np.sqrt(np.mean(z * z))),
                "z_threshold": float(threshold),
                "agrees": bool(finite_ok and max_z < threshold),
            }
            row.update(error_measures(mc, i, stat, an_val + b, sel))
            pooled = _pooled(mc, i, stat, target, sel, var_se, errs.get(stat), n_pooled)
            if pooled is not None:
                row.update(pooled)
                row["agrees"] = bool(row["agrees"] and pooled["pooled_agrees"])
            out.append(row)
    return out


_LARGE = 0.1  # a variance's relative error is measured where it exceeds this fraction of its peak


def error_measures(mc, i: int, stat: str, target, sel) -> dict:
    """How far the closed form is from the ensemble, not only whether (docs/validation.md).

    Variance: the relative error ``sum (target - MC) / sum MC`` over the compared times where
    the ensemble variance exceeds :data:`_LARGE` of its peak (a time average weighted by the
    variance), and the largest pointwise ``target / MC - 1`` there with its time and the 95 %
    interval the chi-square band gives. Mean: the same in units of the channel's peak standard
    deviation (a mean near zero has no relative error). The averages' 95 % intervals come from
    the run's independent batches (Student t over their estimates; none without batches)."""
    values, lo, hi = (mc.var, mc.var_lo, mc.var_hi) if stat == "var" else (mc.mean, mc.mean_lo, mc.mean_hi)
    peak_var = float(np.max(mc.var[i][sel])) if np.any(sel) else 0.0
    if not peak_var > 0:
        return {"rel_error": None}
    where = sel & (mc.var[i] >= _LARGE * peak_var) if stat == "var" else sel
    x, tgt = values[i][where], target[where]
    if stat == "var":
        avg = float(np.sum(tgt - x) / np.sum(x))
        point = tgt / x - 1.0
        band = (tgt / hi[i][where] - 1.0, tgt / lo[i][where] - 1.0)
    else:
        sd = math.sqrt(peak_var)
        avg = float(np.mean(tgt - x) / sd)
        point = (tgt - x) / sd
        band = ((tgt - hi[i][where]) / sd, (tgt - lo[i][where]) / sd)
    k = int(np.argmax(np.abs(point)))
    out = {
        "rel_error": avg,
        "rel_error_ci": None,
        "max_rel_error": float(point[k]),
        "max_rel_error_ci": [float(band[0][k]), float(band[1][k])],
        "max_rel_error_t": float(mc.t[where][k]),
        "error_unit": "of the variance" if stat == "var" else "peak standard deviations",
    }
    if getattr(mc, "batch_mean", None) is not None and mc.batch_mean.shape[0] >= 2:
        batches = mc.batch_var if stat == "var" else mc.batch_mean
        est = np.array(
            [
                np.sum(tgt - bv[i][where]) / np.sum(bv[i][where])
                if stat == "var"
                else np.mean(tgt - bv[i][where]) / math.sqrt(peak_var)
                for bv in batches
            ]
        )
        K = est.size
        half = float(student_isf(0.025, K - 1) * np.std(est, ddof=1) / math.sqrt(K))
        out["rel_error_ci"] = [avg - half, avg + half]
    return out


def _pooled(mc, i: int, stat: str, target, sel, var_se, err, n_tests: int) -> dict | None:
    """The pooled test over time, from the run's K independent batches (None without batches).

    Per batch b: ``T_b`` = the time average of ``z_b(t) = (x_b(t) - target(t)) / SE_b(t)`` over
    the compared times, with ``SE_b`` the standard error of a batch of ``n_b`` realisations. The
    batches share no realisation, so the ``T_b`` are independent and
    ``t = mean(T_b) / (sd(T_b) / sqrt(K))`` is Student-t with K - 1 degrees of freedom whatever
    the correlation over time; a reference's interpolation error ``e(t)`` is a bound on a
    systematic offset and is allowed for (``|mean T_b|`` less the time average of ``e / SE_b``).
    Bonferroni over the ``n_tests`` (channel, statistic) pairs at the family rate.
    """
    if getattr(mc, "batch_mean", None) is None:
        return None
    K = mc.batch_mean.shape[0]
    counts = np.asarray(mc.batch_count, dtype=float)
    if K < 2 or np.any(counts < 3):
        return None
    values = mc.batch_mean[:, i] if stat == "mean" else mc.batch_var[:, i]
    T = np.empty(K)
    allowance = np.empty(K)
    for b in range(K):
        if getattr(mc, "control", None) is not None:  # a batch's control-variate error, from the whole run's
            se = mc.control["se_mean" if stat == "mean" else "se_var"][i][sel] * math.sqrt(mc.n_realizations / counts[b])
        else:
            se_mean, se_var = _standard_errors(var_se, int(counts[b]))
            se = (se_mean if stat == "mean" else se_var)[sel]
        T[b] = float(np.mean((values[b][sel] - target) / se))
        allowance[b] = float(np.mean(err[sel] / se)) if err is not None else 0.0
    spread = float(np.std(T, ddof=1)) / math.sqrt(K)
    excess = max(0.0, abs(float(np.mean(T))) - float(np.mean(allowance)))
    t_stat = excess / spread if spread > 0 else (0.0 if excess == 0 else math.inf)
    threshold = float(student_isf(FAMILY_ALPHA / (2 * n_tests), K - 1))
    return {"pooled_t": t_stat, "pooled_threshold": threshold, "batches": K, "pooled_agrees": bool(t_stat < threshold)}


def _figure_label(method: str, an) -> str:
    if "linear_twin" in an.attrs:
        return f"{method} (linear twin)"
    return f"{method} ({an.attrs['contact']} contact)" if method == "eqlin" else method


_channel_figure: list = []  # this process's figure and axes, drawn again for every channel


def _blank_channel_figure():
    """The three-panel figure of :func:`_figure`, emptied: its axes and their ticks are made once
    per process (a third of a figure's cost) and every channel's lines drawn on them afresh, so
    a file is byte for byte what a new figure gives (tested), whatever was drawn before."""
    if not _channel_figure:
        fig, axes = pyplot().subplots(3, 1, figsize=(8, 8), dpi=90, sharex=True)
        # fixed margins: a tight layout measured every text twice and cost as much as the drawing
        fig.subplots_adjust(left=0.11, right=0.975, bottom=0.065, top=0.95, hspace=0.13)
        _channel_figure[:] = [fig, axes]
    fig, axes = _channel_figure
    for ax in axes:
        for artist in [*ax.lines, *ax.collections, *ax.texts]:
            artist.remove()
        if ax.get_legend() is not None:
            ax.get_legend().remove()
        ax.relim()  # the data limits of what is left: nothing
    return fig, axes


def _figure(path, ch, mc, analytics, bias=None, t_from: float = 0.0):
    i = mc.channel(ch)
    fig, axes = _blank_channel_figure()
    N = mc.n_realizations
    unit = channel_unit(ch)
    units = {"mean": unit, "variance": product_unit(unit, unit)}
    fig.suptitle(f"{mc.attrs.get('case', '')}: {ch} ({channel_long_name(ch)}); N = {N}, seed {mc.attrs.get('seed', '')}", fontsize=10)
    for ax, (val, lo, hi, name) in zip(
        axes[:2], ((mc.mean, mc.mean_lo, mc.mean_hi, "mean"), (mc.var, mc.var_lo, mc.var_hi, "variance"))
    ):
        ax.fill_between(mc.t, lo[i], hi[i], color="C0", alpha=0.3, lw=0, label="MC 95%")
        ax.plot(mc.t, val[i], "C0-", lw=0.7, label=f"MC, N = {N}")
        for k, (method, an) in enumerate(analytics.items()):
            if ch not in an.channels:
                continue
            j = an.channel(ch)
            ref = an.mean[j] if name == "mean" else an.var[j]
            if not np.any(np.isfinite(ref)):
                continue
            if method == "published" and np.nanmax(np.abs(ref)) > 1e3 * np.nanmax(np.abs(val[i])):
                continue  # off the scale; its numbers are in the report
            ax.plot(an.t, ref, ["k--", "C3:", "C2-.", "C1-"][k % 4], lw=1.0, label=_figure_label(method, an))
        ax.set_ylabel(f"{name} ({units[name]})")
        ax.legend(fontsize=7)
    for k, (method, an) in enumerate(analytics.items()):
        if ch not in an.channels or not np.any(np.isfinite(an.var[an.channel(ch)])):
            continue
        j = an.channel(ch)
        var = an.var[j]
        live = var > 1e-12 * max(var.max(), 1e-300)
        b = bias[1][i] if bias is not None else 0.0
        z = np.full(mc.t.size, np.nan)
        se = mc.control["se_var"][i] if mc.control is not None else _standard_errors(var, N)[1]  # as compare's
        live &= se > 0
        z[live] = (mc.var[i] - var - b)[live] / se[live]
        if np.any(np.isfinite(z)) and np.nanmax(np.abs(z)) < 1e3:
            axes[2].plot(mc.t, z, ["k-", "C3-", "C2-"][k % 3], lw=0.6, label=f"z of the variance, {method}")
    axes[2].axhline(0, color="0.6", lw=0.5)
    if t_from > 0:
        for ax in axes:
            ax.axvline(t_from, color="0.5", lw=0.8, ls=":")
        axes[2].text(t_from, 0, " compared from here", fontsize=7, color="0.4", va="bottom")
    axes[2].set_ylabel("z of the variance (1)")
    axes[2].set_xlabel("t (s)")
    axes[2].legend(fontsize=7)
    # the time axes are the same for every channel of a run: drawn once, kept as pixels
    save_png_over(fig, path, [ax.xaxis for ax in axes], key=(tuple(axes[0].get_xlim()), axes[2].get_xlabel()))


def validate(
    case: Case,
    *,
    n: int = 2000,
    seed: int = 0,
    out_dir: str,
    channels=None,
    workers=None,
    progress=False,
    references=(),
    crossings=(),
    levels="1s,2s,3s",
    rate_dt: float | None = None,
    compare_from: float = 0.0,
    contact: str = "linear",
    control_variate: str = "auto",
    exceedances=(),
    notify=None,
) -> dict:
    """Run the validation and write ``summary.json``, ``report.md`` and figures into ``out_dir``.

    ``notify``: ``notify(text)`` with the progress of a slow Gaussian closure (eqlin on a long
    nonlinear case: minutes; :func:`mcsim.analytic.eqlin.eqlin_statistics`) and the Monte
    Carlo's time to go where it is more than a minute (:func:`mcsim.engine.run_ensemble`).

    ``contact``: the Monte Carlo's tyre contact. On a nonlinear case (an oleo strut, or
    unilateral contact) the ensemble is compared with the Gaussian closure (eqlin, with the same
    contact) and with the linear closed forms of its linear twin (bilateral contact), each with
    how far it is (:func:`error_measures`).

    ``references``: ``(label, source)`` pairs, each an external closed form (an HDF5 or CSV file,
    or a callable; :mod:`mcsim.validation.references`) compared like the built-in methods; their
    channels join the compared ones.

    ``crossings``: coordinate ``.disp``/``.vel`` channels whose level crossings and first passage
    are compared too (:mod:`mcsim.validation.rice_check`), at ``levels`` (channel units, or ``2s``
    for twice the channel's largest standard deviation by the pseudo-excitation method), with rate
    windows of ``rate_dt`` s (default: about a twentieth of the run).

    ``compare_from``: compare the mean and variance from this time on (s), for stationary closed
    forms after the run's transient; references then need to cover only ``[compare_from, T]``.

    ``control_variate``: "auto" estimates a nonlinear run's statistics with its linear twin as
    the control (:mod:`mcsim.ensemble.control`; the comparisons then use its standard errors),
    "off" the plain ones.

    ``exceedances``: response criteria (``"|z1.acc|:0.4g"``; :mod:`mcsim.ensemble.exceedance`)
    whose probability per time and over the run the ensemble counts, against the Gaussian
    prediction of every method that gives the channel (:func:`exceedance_rows`).
    """
    # keeping_maps: the step maps of pem, eqlin and the Monte Carlo are found again by the pem
    # runs of equal systems (another model of the same case, its random part)
    with outputs() as declared, keeping_maps():
        declared.folder(out_dir, "output folder")  # checked before any work
        t0 = time.perf_counter()
        model = build_model(case)
        compare_from = check_float("compare_from", compare_from, lo=0.0, hi=case.duration, hi_open=True, unit="s, before the end")
        chosen, external, crossings = _compared_channels(case, model, channels, references, crossings, levels, compare_from)
        criteria = parse_exceedances(exceedances, channel_names(model)) if exceedances else ()
        chosen += [c for c, _, _ in criteria if c not in chosen]
        if contact not in CONTACTS:
            raise MCSimError(f"contact = {contact!r}: accepted one of {', '.join(CONTACTS)}")
        # Rice needs each barrier's and each coordinate criterion's covariance with its derivative
        rice = list(dict.fromkeys([*crossings, *(c for c, _, _ in criteria if derivative_channel(c) in channel_names(model))]))
        chosen += [d for d in (derivative_channel(c) for c in rice) if d and d not in chosen]
        analytics, notes = _analytic_statistics(case, chosen, [(c, derivative_channel(c)) for c in rice], contact, notify)
        barriers, rate_dt = _barriers(case, analytics, crossings, levels, rate_dt)
        plan = make_plan(
            case,
            n=n,
            seed=seed,
            channels=chosen,
            batches=validation_batches(n),
            crossings=barriers,
            rate_dt=rate_dt,
            contact=contact,
            control_variate=control_variate,
            exceedances=criteria,
        )
        reference = control_reference(plan) if plan.control_variate == "twin" else None
        mc = run_ensemble(plan, workers=workers, progress=progress, control_reference=reference, notify=notify)
        analytics.update(external)
        exact = plan.propagation == "maps" and model.time_invariant  # the random part by the exact exponential
        bias, integrator = integrator_bias(case, plan.method, chosen, analytics.get("pem"), n, exact_variance=exact)
        if bias is None:
            notes.append(
                f"integrator: the engine's {plan.method} bias is not measured (it needs a fixed-step method); the comparisons carry it"
            )
        n_compared = 2 * len(chosen) * int(np.sum(compared_times(mc.t, compare_from)))
        results = []
        for m, an in analytics.items():
            results += compare(mc, an, m, n_compared, bias, compare_from)
        crossing_rows, passage_rows, crossing_refs = _crossing_comparisons(case, mc, analytics, crossings, barriers)
        summary = {
            "case": case.name,
            "n": n,
            "seed": seed,
            "engine_method": plan.method,
            "contact": contact,
            "methods": list(analytics),
            "references": {label: ref.attrs["reference_source"] for label, ref in external.items()},
            "reference_grids": {label: ref.attrs["interpolation"] for label, ref in external.items()},
            "family_alpha": FAMILY_ALPHA,
            "compared_from": float(compare_from),
            "results": results,
            "integrator": integrator,
            "crossings": crossing_rows,
            "first_passage": passage_rows,
            "notes": notes,
            "control_variate": _control_summary(mc),
            "exceedance": exceedance_rows(mc, analytics) if criteria else [],
            "wall_time": None,
        }
        _write_folder(out_dir, case, summary, chosen, crossings, mc, analytics, bias, crossing_refs, t0)
        return summary


def _compared_channels(case, model, channels, references, crossings, levels, compare_from):
    """``(channels compared, external references by label, barrier channels)``: the asked or
    default channels, those the references name and those the barriers need (their
    derivatives), every one refused before any work if it cannot be compared."""
    names = channel_names(model)
    if channels:
        chosen = select_channels(model, channels)
    else:  # the default set, less what the case lacks (a rigid wing, a rigid runway)
        chosen = [c for c in DEFAULT_CHANNELS if c in names]
    external = _load_references(case, references, names, compare_from)
    for ref in external.values():
        chosen += [c for c in ref.channels if c not in chosen]
    crossings = select_channels(model, crossings) if crossings else []
    if crossings:
        parse_levels(levels)
        check_barriers([(c, 1.0) for c in crossings], names)
        chosen += [c for c in rice_check.barrier_channels(crossings, names) if c not in chosen]
    return chosen, external, crossings


def _analytic_statistics(case, chosen, cov_pairs, contact: str = "linear", notify=None) -> tuple[dict, list]:
    """Every analytical method that applies, by name, and the notes on those that do not; the
    linear ones with bilateral contact, eqlin with the run's."""
    methods = applicable_methods(case, contact)
    notes = [f"{m}: {applicability(case, m)}" for m in ANALYTIC_METHODS if m not in methods and applicability(case, m)]
    analytics = {}
    for m in methods:
        try:
            analytics[m] = analytic_statistics(
                case, m, channels=chosen, cov_pairs=cov_pairs, contact=contact if m == "eqlin" else "linear", notify=notify
            )
        except MCSimError as exc:
            notes.append(f"{m}: {exc}")
    if is_nonlinear(case, contact):
        gear = "the oleo strut's linear twin (its tangent at the static closure)" if case.gear.model == "oleo" else "the linear gear"
        twin = f"{gear} with bilateral contact"
        notes.append(f"{', '.join(m for m in analytics if m != 'eqlin')}: {twin}; eqlin: the Gaussian closure with {contact} contact")
    return analytics, notes


def exceedance_rows(mc, analytics: dict) -> list[dict]:
    """Per criterion and method giving its channel: the ensemble's fraction beyond the level per
    time against the method's Gaussian prediction (``|z|`` with the binomial standard error of
    the prediction, Bonferroni over the criteria, methods and times where the prediction is
    neither 0 nor 1 at the family rate), and over the run the ensemble's fraction (Wilson 95 %)
    against the largest per-time prediction, a lower bound of the probability over the run."""
    ex = mc.exceedance
    n = ex.n
    rows = []
    plans = [(k, m, an) for k, _ in enumerate(ex.criteria) for m, an in analytics.items() if ex.criteria[k][0] in an.channels]
    tests = 0
    preds = {}
    for k, m, an in plans:
        ch, level, absolute = ex.criteria[k]
        i = an.channel(ch)
        p = gaussian_exceedance(an.mean[i], an.var[i], level, absolute)
        live = np.isfinite(p) & (p > 1e-9) & (p < 1 - 1e-9)
        preds[(k, m)] = (p, live)
        tests += int(live.sum())
    threshold = float(normal_isf(FAMILY_ALPHA / (2 * max(tests, 1))))
    for k, m, _ in plans:
        p, live = preds[(k, m)]
        frac = ex.fraction[k]
        z = np.zeros(frac.size)
        z[live] = (frac[live] - p[live]) / np.sqrt(p[live] * (1 - p[live]) / n)
        j = int(np.argmax(np.abs(z))) if np.any(live) else 0
        lo, hi = wilson_interval(ex.ever[k], n)
        bound = float(np.nanmax(p)) if np.any(np.isfinite(p)) else 0.0
        poisson = _poisson_over_run(an, ex.criteria[k], p)
        rows.append(
            {
                "criterion": describe(ex.criteria[k]),
                "method": m,
                "max_abs_z": float(abs(z[j])),
                "at_t": float(mc.t[j]),
                "z_threshold": threshold,
                "tested_times": int(live.sum()),  # where the prediction is neither 0 nor 1
                "agrees": bool(abs(z[j]) < threshold),
                "largest_fraction_mc": float(frac.max()),
                "largest_probability": bound,
                "over_run_mc": float(ex.ever_fraction[k]),
                "over_run_mc_ci": [float(lo), float(hi)],
                "over_run_at_least": bound,
                "over_run_consistent": bool(hi >= bound),
                "over_run_poisson": poisson,
                "over_run_poisson_inside": None if poisson is None else bool(lo <= poisson <= hi),
            }
        )
    return rows


def _poisson_over_run(an, criterion, p) -> float | None:
    """``1 - (1 - p(0)) exp(-int nu dt)``: beyond the level at the start, or crossing out of it
    later with Poisson-independent crossings at Rice's rate (up-crossings of ``b``, and down-
    crossings of ``-b`` for ``|y|``), where the method gives the channel's covariance with its
    derivative; None elsewhere (an acceleration, a reference without it)."""
    ch, level, absolute = criterion
    d = derivative_channel(ch)
    if d is None or d not in an.channels or (f"{ch}|{d}" not in an.cov and f"{d}|{ch}" not in an.cov):
        return None
    ref = barrier_reference(an, ch, level)
    expected = ref["expected_out"][-1] if absolute else ref["expected_up"][-1]
    return float(1.0 - (1.0 - p[0]) * np.exp(-expected))


def _control_summary(mc) -> dict | None:
    """The control twin and, per channel, the median variance reduction of the mean and the variance."""
    vrf = mc.variance_reduction()
    if not vrf:
        return None
    return {
        "twin": mc.attrs["control_twin"],
        "twin_variance": mc.attrs["control_twin_variance"],
        "variance_reduction": {c: {"mean": a, "var": b} for c, (a, b) in vrf.items()},
    }


def _barriers(case, analytics, crossings, levels, rate_dt):
    """``(barriers, rate window)``: levels in standard deviations are pem's."""
    if not crossings:
        return [], rate_dt
    if "pem" not in analytics:
        raise MCSimError(f"crossings: the pseudo-excitation method does not apply to {case.name}, so no Rice reference")
    pem = analytics["pem"]
    barriers = rice_check.resolve_barriers(crossings, levels, lambda c: math.sqrt(float(np.max(pem.var[pem.channel(c)]))))
    return barriers, rice_check.rate_window(case, pem.t[1] - pem.t[0]) if rate_dt is None else rate_dt


def _write_folder(out_dir, case, summary, chosen, crossings, mc, analytics, bias, crossing_refs, t0) -> None:
    """The figures, ``summary.json``, ``report.md`` and ``case.toml``, as one folder."""
    with atomic_directory(out_dir) as tmp:
        tasks = [
            functools.partial(
                _figure, os.path.join(tmp, f"{ch.replace('.', '_')}.png"), ch, mc, analytics, bias, summary["compared_from"]
            )
            for ch in chosen
        ]
        tasks += [
            functools.partial(
                rice_check.crossing_figure,
                os.path.join(tmp, f"crossings_{ch.replace('.', '_')}.png"),
                ch,
                mc.crossings,
                crossing_refs,
                "pem",
            )
            for ch in crossings
        ]
        draw_all(tasks)
        summary["wall_time"] = time.perf_counter() - t0
        with open(os.path.join(tmp, "summary.json"), "w") as fh:
            json.dump(summary, fh, indent=2)
        with open(os.path.join(tmp, "report.md"), "w") as fh:
            fh.write(_report(case, summary, chosen, crossings))
        with open(os.path.join(tmp, "case.toml"), "w") as fh:
            fh.write(case_to_toml(case))


def _crossing_comparisons(case, mc, analytics: dict, crossings, barriers):
    """Rice against the ensemble's rates for every method with the derivative covariances, and
    the first-passage rows (Poisson from every such method, Vanmarcke from pem's bandwidth).
    Returns ``(rate rows, first-passage rows, pem's references by barrier)``."""
    if not barriers:
        return [], [], {}
    q = rice_check.bandwidths(case, crossings, analytics["pem"])
    rate_rows, passage_rows, pem_refs = [], [], {}
    for m, an in analytics.items():
        refs = {}
        for k, (ch, b) in enumerate(barriers):
            try:
                refs[k] = barrier_reference(an, ch, b, q[ch] if m == "pem" else None)
            except (KeyError, MCSimError):
                break  # this method does not give the derivative covariance (an external reference)
        if len(refs) != len(barriers):
            continue
        rate_rows += rice_check.compare_crossings(mc.crossings, refs, m, FAMILY_ALPHA)
        passage_rows += rice_check.first_passage_rows(mc.crossings, refs, m)
        if m == "pem":
            pem_refs = refs
    return rate_rows, passage_rows, pem_refs


BATCHES = 20  # independent sub-ensembles of a validation run, for the pooled test


def validation_batches(n: int) -> int:
    """As many batches as :data:`BATCHES`, fewer for a small ensemble (each at least 3 chunks)."""
    k = min(BATCHES, -(-n // 16) // 3)
    return k if k >= 2 else 0


def _load_references(case: Case, references, names, t_from: float = 0.0) -> dict:
    """``{label: AnalyticResult}`` of the external references on the run's output grid."""
    out: dict = {}
    if not references:
        return out
    t = output_grid(case).t
    for label, source in references:
        if not isinstance(label, str) or not label.strip() or label != label.strip() or not label.isprintable():
            raise MCSimError(f"reference label {label!r}: accepted a non-empty printable name without surrounding spaces")
        if label in ANALYTIC_METHODS or label in out:
            raise MCSimError(
                f"reference label '{label}' is already taken (by a built-in method or another reference); accepted distinct labels"
            )
        out[label] = reference_statistics(source, t, label=label, channel_names=names, t_from=t_from)
    return out


def integrator_bias(case: Case, method: str, channels, reference=None, n: int = 2000, exact_variance: bool = False):
    """The engine's time-discretisation bias on ``channels`` (module docstring).

    Returns ``((mean_bias, var_bias), rows)`` with arrays ``(n_ch, n_t)`` and, per channel, the
    largest variance and mean bias relative to the channel's peak and whether it stays below one
    standard error of an ``n``-member ensemble at that peak; ``(None, [])`` for an adaptive
    method (no fixed tableau to reproduce). ``exact_variance``: the run's random part came from
    the exact maps (:mod:`mcsim.engine.composed_maps`), so only the mean (the stage kernel's) has a bias.
    """
    if method not in FIXED_METHODS:
        return None, []
    ref = reference if reference is not None else pem_statistics(case, channels=channels)
    ref_method = ref.attrs.get("integrator", "rk6")
    idx = [ref.channel(c) for c in channels]
    if method == ref_method:
        eng_mean, eng_var = ref.mean[idx], ref.var[idx]
    elif exact_variance:
        # only the mean can have a bias, and pem's mean is one deterministic run of the stage
        # kernel (:func:`deterministic_mean`, the same numbers): 0.13 s instead of pem's 1.3 s
        eng_mean, eng_var = deterministic_mean(case, channels, integrator=method), None
    else:
        eng = pem_statistics(case, channels=channels, integrator=method)
        eng_mean, eng_var = eng.mean, eng.var
    b_mean = eng_mean - ref.mean[idx]
    b_var = np.zeros_like(b_mean) if exact_variance else eng_var - ref.var[idx]
    rows = []
    for k, ch in enumerate(channels):
        peak = float(np.max(np.abs(ref.var[idx[k]])))
        sd = math.sqrt(peak) if peak > 0 else 1.0
        rel_var = float(np.max(np.abs(b_var[k])) / peak) if peak > 0 else 0.0
        rel_mean = float(np.max(np.abs(b_mean[k])) / sd)
        rows.append(
            {
                "channel": ch,
                "method": method,
                "reference": ref_method,
                "variance": "exact maps" if exact_variance else method,
                "var_bias_of_peak": rel_var,
                "mean_bias_of_peak_sd": rel_mean,
                "negligible": bool(rel_var < math.sqrt(2.0 / (n - 1)) and rel_mean < 1.0 / math.sqrt(n)),
            }
        )
    return (b_mean, b_var), rows


def integrator_summary(rows) -> tuple[dict, int]:
    """The channel with the largest variance bias, and how many channels stay below one SE."""
    return max(rows, key=lambda r: r["var_bias_of_peak"]), sum(r["negligible"] for r in rows)


def _how_far_lines(summary) -> list[str]:
    rows = [r for r in summary["results"] if r.get("rel_error") is not None]
    if not rows:
        return []

    def ci(v):
        return f"[{v[0]:+.4f}, {v[1]:+.4f}]" if v else "-"

    lines = [
        "",
        "**How far.** Variance: the closed form's relative error, `sum (closed - MC) / sum MC` over the times "
        f"where the ensemble variance exceeds {_LARGE:g} of its peak, with its 95 % interval from the batches, and "
        "the largest pointwise `closed / MC - 1` with the time and its chi-square interval. Mean: the same in "
        "peak standard deviations.",
        "",
        "| channel | method | statistic | average error (95 %) | largest error (95 %) | at t (s) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['channel']} | {r['method']} | {r['statistic']} | {r['rel_error']:+.4f} {ci(r['rel_error_ci'])} | "
            f"{r['max_rel_error']:+.4f} {ci(r['max_rel_error_ci'])} | {r['max_rel_error_t']:.3f} |"
        )
    return lines


def _report(case, summary, chosen, crossings=()) -> str:
    lines = [
        f"# Validation of {case.name}",
        "",
        f"{case.description}. Monte Carlo with N = {summary['n']} (seed {summary['seed']}) against "
        f"{', '.join(summary['methods'])}. Verdicts at a family false-alarm rate of "
        f"{100 * FAMILY_ALPHA:g} % (Bonferroni over every channel, statistic and time: "
        f"|z| < {summary['results'][0]['z_threshold']:.2f})"
        + (f"; compared from t = {summary['compared_from']:g} s on." if summary.get("compared_from") else "."),
        "",
    ]
    cv = summary.get("control_variate")
    if cv:
        vrf = cv["variance_reduction"]
        lines += [
            f"The ensemble's means and variances are control-variate estimates: the control is {cv['twin']} on the "
            f"same roughness, its exact variance by {cv['twin_variance']}. Variance reduction factor (the plain "
            "estimator's variance over the control-variate one's, median over time), per channel:",
            "",
            "| channel | of the mean | of the variance |",
            "|---|---|---|",
            *(f"| {c} | {v['mean']:.3g} | {v['var']:.3g} |" for c, v in vrf.items()),
            "",
        ]
    if summary.get("exceedance"):
        lines += [
            "**Exceedance** (at the output times): the ensemble's fraction beyond the level against the Gaussian "
            "prediction per time (|z| with the binomial standard error), and over the run the ensemble's fraction "
            "(Wilson 95 %) against the largest per-time prediction, a lower bound.",
            "",
            "| criterion | method | max abs z (at t, threshold) | agrees | largest fraction: MC / predicted "
            "| over the run: MC (95 %) / at least / Poisson-Rice |",
            "|---|---|---|---|---|---|",
        ]
        for r in summary["exceedance"]:
            lo, hi = r["over_run_mc_ci"]
            lines.append(
                f"| {r['criterion']} | {r['method']} | {r['max_abs_z']:.3g} ({r['at_t']:.3g} s, {r['z_threshold']:.3g}) | "
                f"{'yes' if r['agrees'] else 'NO'} | {r['largest_fraction_mc']:.4f} / {r['largest_probability']:.4f} | "
                f"{r['over_run_mc']:.4f} [{lo:.4f}, {hi:.4f}] / {r['over_run_at_least']:.4f} / "
                + (f"{r['over_run_poisson']:.4f} |" if r["over_run_poisson"] is not None else "- |")
            )
        lines.append("")
    for m in summary["methods"]:
        rs = [r for r in summary["results"] if r["method"] == m]
        ok = sum(r["agrees"] for r in rs)
        covs = [r["coverage"] for r in rs if r["statistic"] == "var"]
        source = summary.get("references", {}).get(m)
        grid = summary.get("reference_grids", {}).get(m)
        lines.append(
            f"- **{m}**{f' (reference {source})' if source else ''}: {ok} of {len(rs)} (channel, statistic) comparisons agree"
            + (f"; median variance coverage {np.median(covs):.3f}" if covs else "")
            + (f"; interpolation: {grid}." if grid else ".")
        )
    lines += [
        "",
        "| channel | method | statistic | coverage | max abs z | rms z | pooled t (threshold) | agrees |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in summary["results"]:
        pooled = f"{r['pooled_t']:.3g} ({r['pooled_threshold']:.3g})" if "pooled_t" in r else "-"
        lines.append(
            f"| {r['channel']} | {r['method']} | {r['statistic']} | {r['coverage']:.3f} | "
            f"{r['max_abs_z']:.3g} | {r['rms_z']:.3g} | {pooled} | {'yes' if r['agrees'] else 'NO'} |"
        )
    lines += _how_far_lines(summary)
    if summary["integrator"]:
        rows = summary["integrator"]
        worst, below = integrator_summary(rows)
        lines += [
            "",
            f"**Integrator.** The engine's {worst['method']} at its step against {worst['reference']} "
            f"(pseudo-excitation statistics of both; subtracted above as b(t)): the largest variance bias is "
            f"{worst['var_bias_of_peak']:.2e} of the channel's peak ({worst['channel']}); "
            f"{below} of {len(rows)} channels stay below one standard "
            f"error of the ensemble at their peak (mean and variance).",
            "",
            "| channel | variance bias / peak | mean bias / peak sd | below one SE |",
            "|---|---|---|---|",
        ]
        lines += [
            f"| {r['channel']} | {r['var_bias_of_peak']:.2e} | {r['mean_bias_of_peak_sd']:.2e} | "
            f"{'yes' if r['negligible'] else 'NO'} |"
            for r in rows
        ]

    lines += rice_check.report_lines(summary)
    if summary["notes"]:
        lines += ["", "Not evaluated:", ""] + [f"- {n}" for n in summary["notes"]]
    figures = [f"{c.replace('.', '_')}.png" for c in chosen] + [f"crossings_{c.replace('.', '_')}.png" for c in crossings]
    lines += ["", "Figures: " + ", ".join(f"`{f}`" for f in figures), ""]
    return "\n".join(lines)
