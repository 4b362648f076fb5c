"""Where does each modelling assumption stop holding? In numbers.

``python -m validation.model_form`` prints markdown for docs/model_form.md:

1. frozen against moving coupling (taxi-60): the moving system's variances (pseudo-excitation)
   against the frozen system's (exact closed form), per channel;
2. linear against unilateral tyre contact (the landings): how often the linear tyre would pull
   on the runway, and what the unilateral contact changes (Monte Carlo);
3. the nonlinear gear and lift-off (taxi-60-oleo; landing-1.2 and landing-1.2-oleo with
   unilateral contact): how far the Gaussian closure (eqlin) and the linear twin are from the
   Monte Carlo, over the run and at touchdown (:func:`nonlinear_study`);
4. published against exact: see ``validation.published_error``.
"""

from __future__ import annotations

import numpy as np

from mcsim.analytic import analytic_statistics
from mcsim.case.config import load_case
from mcsim.engine import make_plan, run_ensemble
from mcsim.validation.validate import error_measures, validation_batches

CHANNELS = ["z1.disp", "z2.disp", "z2.acc", "tyre.force", "wingL.1.disp", "wingL.root_moment", "runway.1.disp", "runway.contact.disp"]


def coupling_study(name="taxi-60"):
    moving = load_case(name)
    frozen = load_case(name, {"runway": {"coupling": "frozen"}})
    pm = analytic_statistics(moving, "pem", channels=CHANNELS)
    ex = analytic_statistics(frozen, "exact", channels=CHANNELS)
    rows = []
    for i, c in enumerate(CHANNELS):
        end = pm.var[i, -1] / ex.var[i, -1] - 1.0
        peak = np.max(np.abs(pm.var[i] - ex.var[i])) / np.max(ex.var[i])
        rows.append((c, end, peak))
    return rows


def contact_study(names=("landing-0.6", "landing-0.9", "landing-1.2"), n=1000, seed=1):
    rows = []
    chans = ["tyre.force", "z2.acc", "z1.disp", "wingL.root_moment"]
    for name in names:
        case = load_case(name)
        lin = run_ensemble(make_plan(case, n=n, seed=seed, channels=chans), progress=False)
        uni = run_ensemble(make_plan(case, n=n, seed=seed, channels=chans, contact="unilateral"), progress=False)
        peak = {c: float(np.max(np.abs(uni.var[i] - lin.var[i])) / np.max(lin.var[i])) for i, c in enumerate(chans)}
        rows.append((name, lin.lifted_fraction, float(lin.liftoff_fraction.max()), uni.lifted_fraction, peak))
    return rows


NONLINEAR = (("taxi-60-oleo", "linear"), ("landing-1.2", "unilateral"), ("landing-1.2-oleo", "unilateral"))
NONLINEAR_CHANNELS = ["tyre.force", "z1.acc", "wingL.root_moment"]
TOUCHDOWN = 1.0  # s: the window after touchdown where the landing's response is least Gaussian


def nonlinear_study(cases=NONLINEAR, n=1000, seed=1):
    """Per case, channel and statistic: eqlin's and the linear twin's time-averaged error with
    its 95 % interval (``mcsim validate``'s measure), the largest and when, and eqlin's over the
    touchdown window and after it; with the lift-off (and stop) fractions against eqlin's
    Gaussian probabilities."""
    rows, fractions = [], []
    for name, contact in cases:
        case = load_case(name)
        plan = make_plan(case, n=n, seed=seed, channels=NONLINEAR_CHANNELS, contact=contact, batches=validation_batches(n))
        mc = run_ensemble(plan, progress=False)
        forms = {
            "eqlin": analytic_statistics(case, "eqlin", channels=NONLINEAR_CHANNELS, contact=contact),
            "linear": analytic_statistics(case, "pem", channels=NONLINEAR_CHANNELS),
        }
        live = mc.t > 0.0
        windows = {"all": live, "touchdown": live & (mc.t <= TOUCHDOWN), "after": mc.t > TOUCHDOWN}
        for i, ch in enumerate(NONLINEAR_CHANNELS):
            for stat in ("mean", "var"):
                row = {"case": name, "contact": contact, "channel": ch, "statistic": stat}
                for form, an in forms.items():
                    target = (an.mean if stat == "mean" else an.var)[an.channel(ch)]
                    for w, sel in windows.items():
                        row[(form, w)] = error_measures(mc, i, stat, target, sel)
                rows.append(row)
        eq = forms["eqlin"].probability
        fractions.append(
            {
                "case": name,
                "liftoff_mc": float(mc.liftoff_fraction.max()),
                "liftoff_eqlin": float(eq["liftoff"].max()),
                "liftoff_gap": float(np.max(np.abs(eq["liftoff"] - mc.liftoff_fraction))),
                "iterations": int(forms["eqlin"].attrs["iterations"]),
                "stops_mc": None if mc.stopped_fraction is None else mc.stopped_fraction.tolist(),
            }
        )
    return rows, fractions


def _err(d) -> str:
    if d.get("rel_error") is None:
        return "-"
    ci = d.get("rel_error_ci")
    return f"{d['rel_error']:+.3f}" + (f" [{ci[0]:+.3f}, {ci[1]:+.3f}]" if ci else "")


def nonlinear_report(n=1000) -> list[str]:
    rows, fractions = nonlinear_study(n=n)
    out = [
        f"### The nonlinear gear and lift-off: eqlin and the linear twin against Monte Carlo (N = {n})",
        "",
        "Errors as `mcsim validate` measures them: variance `sum (closed - MC) / sum MC` over the times where the "
        "ensemble variance exceeds 0.1 of its peak, mean in peak standard deviations; 95 % intervals from 20 "
        f"batches. Touchdown: the first {TOUCHDOWN:g} s.",
        "",
        "| case | channel | statistic | eqlin | linear twin | eqlin largest (at t) | eqlin at touchdown | eqlin after |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        e = r[("eqlin", "all")]
        largest = f"{e['max_rel_error']:+.3f} ({e['max_rel_error_t']:.2f} s)" if e.get("rel_error") is not None else "-"
        touch = _err(r[("eqlin", "touchdown")]) if r["case"].startswith("landing") else "-"
        after = _err(r[("eqlin", "after")]) if r["case"].startswith("landing") else "-"
        out.append(
            f"| {r['case']} ({r['contact']}) | {r['channel']} | {r['statistic']} | {_err(e)} | {_err(r[('linear', 'all')])} | "
            f"{largest} | {touch} | {after} |"
        )
    out += [
        "",
        "| case | largest lift-off fraction (MC) | largest P(lift-off) (eqlin) | largest gap over time | "
        "stops reached (top-out, bottoming; MC) | eqlin iterations |",
        "|---|---|---|---|---|---|",
    ]
    for f in fractions:
        stops = "-" if f["stops_mc"] is None else ", ".join(f"{100 * v:.1f} %" for v in f["stops_mc"])
        out.append(
            f"| {f['case']} | {100 * f['liftoff_mc']:.1f} % | {100 * f['liftoff_eqlin']:.1f} % | "
            f"{100 * f['liftoff_gap']:.1f} % | {stops} | {f['iterations']} |"
        )
    return out


def report() -> str:
    out = [
        "### Frozen against moving coupling (taxi-60, variances)",
        "",
        "| channel | moving / frozen - 1 at t = 20 s | max difference over the run / peak |",
        "|---|---|---|",
    ]
    for c, end, peak in coupling_study():
        out.append(f"| {c} | {100 * end:+.2f} % | {100 * peak:.2f} % |")
    out += [
        "",
        "### Linear against unilateral tyre contact (landings, Monte Carlo N = 1000)",
        "",
        "| case | realisations in which the linear tyre pulls | largest fraction pulling at one time | "
        "lift-off with unilateral contact | max variance change (tyre.force, z2.acc, z1.disp, root moment) |",
        "|---|---|---|---|---|",
    ]
    for name, lf, peakf, uf, peak in contact_study():
        ch = ", ".join(f"{100 * v:.1f} %" for v in peak.values())
        out.append(f"| {name} | {100 * lf:.1f} % | {100 * peakf:.1f} % | {100 * uf:.1f} % | {ch} |")
    out += [""] + nonlinear_report()
    return "\n".join(out)


if __name__ == "__main__":
    import sys

    print("\n".join(nonlinear_report()) if "--nonlinear" in sys.argv else report())
