"""``mcsim converge``: how the answers converge, in three studies.

* **N** (Monte Carlo): the RMS relative error of the variance histories of a set of channels
  against the analytic reference (``pem``, or ``exact`` when it applies), for N = 125 ... N_max,
  averaged over independent replications (disjoint seeds); log-log with the N^-1/2 line and the
  fitted slope (expected -0.5).
* **dt** (the stepper): the deterministic response (no roughness) of the frozen, constant-speed
  variant against the closed-form mean, as dt halves; the fitted slope is the observed order.
* **n_p** (runway modal truncation): ``runway.contact.disp`` (mean, the bowl under the wheel),
  ``tyre.force`` and ``z2.disp`` (variance) at the end of the run as n_p grows, relative to the
  largest n_p: they settle as the runway's static bowl (about 0.75 m wide) is resolved.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from mcsim.analytic import analytic_statistics
from mcsim.applicability import applicability
from mcsim.config import Case
from mcsim.engine import make_plan, run_ensemble
from mcsim.errors import MCSimError, check_int
from mcsim.io import atomic_directory, outputs

__all__ = ["n_study", "dt_study", "np_study", "converge"]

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


def dt_study(case: Case, *, steps=(4e-3, 2e-3, 1e-3, 5e-4), method="rk4", channels=("z1.disp", "z2.disp", "wingL.1.disp")) -> dict:
    """Max relative error of the deterministic response against the closed-form mean, each run
    compared on its own output times."""
    import dataclasses

    from mcsim.analytic import mean, modal_system
    from mcsim.model import build_model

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


def np_study(case: Case, *, modes=(3, 10, 30, 100, 300, 1000, 3000), n=200, duration=2.0, workers=None) -> dict:
    """End-of-run statistics against n_p, relative to the largest n_p."""
    import dataclasses

    rows = []
    chans = ["runway.contact.disp", "tyre.force", "z2.disp"]
    for n_p in modes:
        c = dataclasses.replace(case, duration=duration, runway=dataclasses.replace(case.runway, n_modes=n_p))
        mc = run_ensemble(make_plan(c, n=n, seed=7, channels=chans), workers=workers, progress=False)
        rows.append(
            {"n_p": n_p, "contact_mean": float(mc.mean[0, -1]), "tyre_var": float(mc.var[1, -1]), "z2_var": float(mc.var[2, -1])}
        )
    last = rows[-1]
    for r in rows:
        r["contact_mean_rel"] = r["contact_mean"] / last["contact_mean"] - 1.0
        r["tyre_var_rel"] = r["tyre_var"] / last["tyre_var"] - 1.0
        r["z2_var_rel"] = r["z2_var"] / last["z2_var"] - 1.0
    return {"rows": rows, "duration": duration, "n": n}


def _plots(tmp, N, D, P, case_name: str = ""):
    from mcsim.plotting import pyplot, save_png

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
    m = [r["n_p"] for r in P["rows"]][:-1]
    for key, label in (
        ("contact_mean_rel", "runway.contact.disp mean"),
        ("tyre_var_rel", "tyre.force variance"),
        ("z2_var_rel", "z2.disp variance"),
    ):
        ax.loglog(m, [max(abs(r[key]), 1e-16) for r in P["rows"][:-1]], "o-", label=label)
    ax.set_title(f"{case_name}: N = {P.get('n', '')} per n_p, duration {P.get('duration', '')} s", fontsize=9)
    ax.set_xlabel("runway modes n_p")
    ax.set_ylabel(f"|relative difference| to n_p = {P['rows'][-1]['n_p']} (1)")
    ax.legend()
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
        out = {"case": case.name, "n_study": N, "dt_study": D, "np_study": P}
        with atomic_directory(out_dir) as tmp:
            with open(os.path.join(tmp, "converge.json"), "w") as fh:
                json.dump(out, fh, indent=2)
            _plots(tmp, N, D, P, case.name)
        return out
