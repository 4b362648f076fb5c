"""``mcsim converge``: how the answers converge, in three studies.

* **N** (Monte Carlo): the RMS relative error of the variance histories of a set of channels
  against the analytic reference (``pem``, or ``exact`` when it applies), for N = 125 ... N_max,
  averaged over independent replications (disjoint seeds); log-log with the N^-1/2 line and the
  fitted slope (expected -0.5).
* **dt** (the stepper): the deterministic response (no roughness) of the frozen, constant-speed
  variant against the closed-form mean, as dt halves; the fitted slope is the observed order.
* **n_p** (runway modal truncation): ``runway.contact.disp`` (mean, the bowl under the wheel, and
  variance), ``tyre.force`` and ``z2.disp`` (variance) at the end of the run as n_p grows,
  without and with residual flexibility, relative to the largest n_p with it: without, they
  settle only as the runway's static bowl (about 0.75 m wide) is resolved.
* **control variates** (a nonlinear case: the oleo strut): the confidence width of the variance
  against N for the plain and the control-variate estimators (:func:`control_study`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import numpy as np

from mcsim.analytic import analytic_statistics, control_reference, mean, modal_system
from mcsim.case.applicability import applicability
from mcsim.case.config import Case
from mcsim.engine import make_plan, run_ensemble
from mcsim.model.coupled import build_model
from mcsim.support.errors import MCSimError, check_int
from mcsim.support.io import atomic_directory, outputs
from mcsim.support.plotting import pyplot, save_png

__all__ = ["n_study", "control_study", "dt_study", "np_study", "residual_study", "converge"]

N_CHANNELS = ["z1.disp", "z2.disp", "z2.acc", "tyre.force", "wingL.1.disp", "runway.1.disp"]


def _reference(case: Case, channels):
    return analytic_statistics(case, "exact" if applicability(case, "exact") is None else "pem", channels=channels)


def n_study(case: Case, *, counts=(125, 250, 500, 1000, 2000), replications=4, seed=1000, channels=N_CHANNELS, workers=None) -> dict:
    """RMS relative variance error against N; returns counts, errors and the fitted slope."""
    check_int("replications", replications, 1, hi=1000)
    if len(counts) < 2:
        raise MCSimError(f"counts = {counts!r}: accepted at least two ensemble sizes (the slope needs two points)")
    ref = _reference(case, channels)
    live = ref.var > 1e-9 * ref.var.max(axis=1, keepdims=True)
    errs = []
    for n in counts:
        sq = []
        for r in range(replications):
            mc = run_ensemble(make_plan(case, n=n, seed=seed + r, channels=channels), workers=workers, progress=False)
            rel = (mc.var[live] - ref.var[live]) / ref.var[live]
            sq.append(np.mean(rel * rel))
        errs.append(math.sqrt(np.mean(sq)))
    slope, icpt = np.polyfit(np.log(counts), np.log(errs), 1)
    return {
        "counts": list(counts),
        "rms_relative_error": errs,
        "slope": float(slope),
        "intercept": float(icpt),
        "reference": ref.attrs["method"],
        "replications": replications,
        "seed": seed,
    }


def control_study(case: Case, *, counts=(125, 250, 500, 1000, 2000), seed=3000, channels=N_CHANNELS, workers=None) -> dict | None:
    """On a nonlinear case (the oleo strut), the 95 % confidence half-width of the variance
    relative to it against N, for the plain estimator (its own spread, from the fourth moment)
    and the control-variate one (:mod:`mcsim.ensemble.control`): the median over the channels of
    each channel's median over the times where its variance exceeds a tenth of its 90th
    percentile; with the fitted slopes (both about -0.5: the control divides the width, it does
    not change the rate). None where no control twin applies."""
    probe = make_plan(case, n=2, seed=seed, channels=channels, control_variate="auto")
    if probe.control_variate != "twin":
        return None
    reference = control_reference(probe)  # one for every N: it depends on the case and the grid only
    widths: dict = {"plain": [], "control": []}
    for n in counts:
        plan = make_plan(case, n=n, seed=seed, channels=channels, control_variate="auto")
        res = run_ensemble(plan, workers=workers, progress=False, control_reference=reference)
        per = {"plain": [], "control": []}
        for i in range(len(channels)):
            v = res.control["var_plain"][i]
            live = v > 0.1 * np.percentile(v, 90)
            for key, se in (("plain", "se_var_plain"), ("control", "se_var")):
                per[key].append(float(np.median(1.96 * res.control[se][i][live] / v[live])))
        for key in widths:
            widths[key].append(float(np.median(per[key])))
    slopes = {k: float(np.polyfit(np.log(counts), np.log(w), 1)[0]) for k, w in widths.items()}
    return {
        "counts": list(counts),
        "relative_half_width": widths,
        "slope": slopes,
        "reduction": [p / c for p, c in zip(widths["plain"], widths["control"])],
        "channels": list(channels),
        "seed": seed,
        "twin": reference.twin,
    }


def dt_study(case: Case, *, steps=(4e-3, 2e-3, 1e-3, 5e-4), method="rk4", channels=("z1.disp", "z2.disp", "wingL.1.disp")) -> dict:
    """Max relative error of the deterministic response against the closed-form mean, each run
    compared on its own output times."""
    base = dataclasses.replace(
        case,
        runway=dataclasses.replace(case.runway, coupling="frozen"),
        motion=dataclasses.replace(case.motion, acceleration=0.0),
        profile=dataclasses.replace(case.profile, psd=dataclasses.replace(case.profile.psd, A_r=0.0)),
    )
    ms = modal_system(build_model(base), list(channels))
    errs = []
    for dt in steps:
        mc = run_ensemble(
            make_plan(dataclasses.replace(base, dt=dt), n=2, seed=0, method=method, channels=list(channels)), workers=1, progress=False
        )
        ref = mean(ms, base, mc.t)
        errs.append(float(np.max(np.abs(mc.mean - ref) / np.abs(ref).max(axis=1, keepdims=True))))
    # points at rounding level (1e-11 of the response) say nothing about the order
    keep = np.array(errs) > 1e-11
    if keep.sum() < 2:
        raise MCSimError("dt study: every error is at rounding level; take larger steps")
    slope = float(np.polyfit(np.log(np.array(steps)[keep]), np.log(np.array(errs)[keep]), 1)[0])
    return {"steps": list(steps), "max_relative_error": errs, "slope": slope, "method": method, "fitted": [bool(k) for k in keep]}


def _paired(X, Y):
    """Variance ratio ``var X / var Y - 1`` per column and its paired standard error, for runs
    on common seeds (rows: realisations)."""
    vx, vy = X.var(axis=0, ddof=1), Y.var(axis=0, ddof=1)
    d = (X - X.mean(axis=0)) ** 2 - (Y - Y.mean(axis=0)) ** 2
    return vx / vy - 1.0, d.std(axis=0, ddof=1) / math.sqrt(d.shape[0]) / vy


def _np_runs(case, variants, *, n, duration, channels, workers, seed=7):
    """One run per ``(n_p, residual[, pairs])`` of ``variants``, all on ``seed``, trajectories
    kept (``pairs``: ``runway.residual_pairs``, default 0)."""
    out = []
    for n_p, residual, *more in variants:
        pairs = more[0] if more else 0
        runway = dataclasses.replace(case.runway, n_modes=n_p, residual_flexibility=residual, residual_pairs=pairs)
        c = dataclasses.replace(case, duration=duration, runway=runway)
        out.append(run_ensemble(make_plan(c, n=n, seed=seed, channels=channels, trajectories=n), workers=workers, progress=False))
    return out


def np_study(case: Case, *, modes=(3, 10, 30, 100, 300, 1000, 3000), n=200, duration=2.0, workers=None, pairs=5) -> dict:
    """End-of-run statistics against n_p, without and with residual flexibility
    (``runway.residual_flexibility``), relative to the largest n_p with it (the truncated modes
    beyond are stiff enough to act statically).

    Every run shares the seed, so the realisations meet the same roughness: each variance ratio
    carries a paired standard error (``*_var_se``, from the kept trajectories), far below the
    unpaired one. With ``pairs`` the smallest n_p also runs with that many residual pairs
    (``runway.residual_pairs``; rows carry ``pairs``).
    """
    chans = ["runway.contact.disp", "tyre.force", "z2.disp"]
    variants = [(modes[0], True, pairs)] if pairs else []
    variants += [(n_p, residual, 0) for residual in (False, True) for n_p in modes]
    runs = _np_runs(case, variants, n=n, duration=duration, channels=chans, workers=workers)
    ref = runs[-1]
    rows = []
    for (n_p, residual, n_pairs), mc in zip(variants, runs):
        row = {"n_p": n_p, "residual": residual, "pairs": n_pairs, "contact_mean": float(mc.mean[0, -1])}
        row["contact_mean_rel"] = row["contact_mean"] / float(ref.mean[0, -1]) - 1.0
        rel, se = _paired(mc.trajectories[:, :, -1], ref.trajectories[:, :, -1])
        for c, key in enumerate(("contact", "tyre", "z2")):
            row[f"{key}_var"] = float(mc.var[c, -1])
            row[f"{key}_var_rel"] = float(rel[c])
            row[f"{key}_var_se"] = float(se[c])
        rows.append(row)
    return {"rows": rows, "duration": duration, "n": n, "reference": {"n_p": modes[-1], "residual": True}}


def residual_study(
    case: Case,
    *,
    variants=((3, False), (3, True), (30, True), (300, True), (1000, True), (3000, False), (3, True, 5)),
    reference=(3000, True),
    n=200,
    duration=6.0,
    settle=1.0,
    workers=None,
) -> dict:
    """How residual flexibility converges with n_p: per variant ``(n_p, residual)``, the
    variance of ``tyre.force``, ``runway.contact.disp`` and ``z2.disp`` against ``reference``
    over the outputs from ``settle`` on (mean and largest relative difference, the paired z
    there) and the mean contact deflection's relative difference, on common seeds. A third
    entry in a variant is its ``runway.residual_pairs``."""
    chans = ["tyre.force", "runway.contact.disp", "z2.disp"]
    runs = _np_runs(case, [reference, *variants], n=n, duration=duration, channels=chans, workers=workers)
    ref = runs[0]
    late = ref.t >= settle
    rows = []
    for (n_p, residual, *more), mc in zip(variants, runs[1:]):
        row = {"n_p": n_p, "residual": residual, "pairs": more[0] if more else 0}
        row["contact_mean_rel"] = float(np.mean(mc.mean[1, late]) / np.mean(ref.mean[1, late]) - 1.0)
        for c, name in enumerate(chans):
            rel, se = _paired(mc.trajectories[:, c, late], ref.trajectories[:, c, late])
            k = int(np.argmax(np.abs(rel)))
            row[name] = {"mean_rel": float(np.mean(rel)), "max_rel": float(rel[k]), "z_at_max": float(rel[k] / se[k])}
        rows.append(row)
    return {
        "case": case.name,
        "reference": {"n_p": reference[0], "residual": reference[1]},
        "n": n,
        "duration": duration,
        "rows": rows,
    }


def _plots(tmp, N, D, P, case_name: str = ""):

    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.set_title(f"{case_name}: {N.get('replications', '')} ensembles per N, seeds from {N.get('seed', '')}", fontsize=9)
    c, e = np.array(N["counts"]), np.array(N["rms_relative_error"])
    ax.loglog(c, e, "o-", label=f"MC, fitted slope {N['slope']:.3f}")
    ax.loglog(c, e[0] * (c / c[0]) ** -0.5, "k--", label="N^-1/2")
    ax.set_xlabel("N")
    ax.set_ylabel(f"RMS relative variance error vs {N['reference']} (1)")
    ax.legend()
    fig.tight_layout()
    save_png(fig, os.path.join(tmp, "error_vs_n.png"), dpi=100)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    s, e = np.array(D["steps"]), np.array(D["max_relative_error"])
    ax.loglog(s, e, "o-", label=f"{D['method']}, fitted slope {D['slope']:.2f}")
    ax.loglog(s, e[-1] * (s / s[-1]) ** 4, "k--", label="dt^4")
    ax.set_title(f"{case_name}: deterministic response (no roughness), {D['method']}", fontsize=9)
    ax.set_xlabel("dt (s)")
    ax.set_ylabel("max relative error of the deterministic response (1)")
    ax.legend()
    fig.tight_layout()
    save_png(fig, os.path.join(tmp, "error_vs_dt.png"), dpi=100)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for key, label, colour in (
        ("contact_mean_rel", "runway.contact.disp mean", "C0"),
        ("contact_var_rel", "runway.contact.disp variance", "C1"),
        ("tyre_var_rel", "tyre.force variance", "C2"),
        ("z2_var_rel", "z2.disp variance", "C3"),
    ):
        for residual, style in ((False, "o-"), (True, "s--")):
            rows = [r for r in P["rows"] if r["residual"] == residual and not r["pairs"] and not (residual and r is P["rows"][-1])]
            lab = f"{label}{', residual flexibility' if residual else ''}"
            ax.loglog([r["n_p"] for r in rows], [max(abs(r[key]), 1e-16) for r in rows], style, color=colour, label=lab, ms=4)
    ax.set_title(f"{case_name}: N = {P.get('n', '')} per n_p (common seeds), duration {P.get('duration', '')} s", fontsize=9)
    ax.set_xlabel("runway modes n_p")
    ref = P["reference"]
    ax.set_ylabel(f"|relative difference| to n_p = {ref['n_p']} + residual (1)")
    ax.legend(fontsize=6)
    fig.tight_layout()
    save_png(fig, os.path.join(tmp, "error_vs_np.png"), dpi=100)


def converge(
    case: Case,
    out_dir: str,
    *,
    counts=(125, 250, 500, 1000, 2000),
    replications=4,
    modes=(3, 10, 30, 100, 300, 1000, 3000),
    workers=None,
) -> dict:
    """All three studies into ``out_dir``: ``converge.json`` and three figures."""
    with outputs() as declared:
        declared.folder(out_dir, "output folder")  # checked before any work
        N = n_study(case, counts=counts, replications=replications, workers=workers)
        D = dt_study(case)
        P = np_study(case, modes=modes, workers=workers)
        C = control_study(case, counts=counts, workers=workers)
        out = {"case": case.name, "n_study": N, "dt_study": D, "np_study": P, "control_study": C}
        with atomic_directory(out_dir) as tmp:
            with open(os.path.join(tmp, "converge.json"), "w") as fh:
                json.dump(out, fh, indent=2)
            _plots(tmp, N, D, P, case.name)
            if C is not None:
                _control_plot(tmp, C, case.name)
        return out


def _control_plot(tmp: str, C: dict, case_name: str) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    c = np.array(C["counts"])
    for key, label in (("plain", "plain Monte Carlo"), ("control", "control variates (linear twin)")):
        w = np.array(C["relative_half_width"][key])
        ax.loglog(c, w, "o-", label=f"{label}, fitted slope {C['slope'][key]:.3f}")
    w0 = C["relative_half_width"]["plain"][0]
    ax.loglog(c, w0 * (c / c[0]) ** -0.5, "k--", label="N^-1/2")
    ax.set_title(f"{case_name}: 95 % half-width of the variance, median over channels", fontsize=9)
    ax.set_xlabel("N")
    ax.set_ylabel("half-width / variance (1)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, os.path.join(tmp, "width_vs_n.png"), dpi=100)
