"""Where does each modelling assumption stop holding? In numbers.

``python -m validation.model_form`` prints markdown for docs/model_form.md:

1. frozen against moving coupling (taxi-60): the moving system's variances (pseudo-excitation)
   against the frozen system's (exact closed form), per channel;
2. linear against unilateral tyre contact (the landings): how often the linear tyre would pull
   on the runway, and what the unilateral contact changes (Monte Carlo);
3. published against exact: see ``validation.published_error``.
"""

from __future__ import annotations

import numpy as np

from mcsim.analytic import analytic_statistics
from mcsim.case.config import load_case
from mcsim.engine import make_plan, run_ensemble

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
    return "\n".join(out)


if __name__ == "__main__":
    print(report())
