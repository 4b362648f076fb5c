"""``mcsim paper``: the paper's Figures 2-7 with Monte Carlo bands, and a check of the statements
of its section 3 that the figures can decide.

Figures: mean (2, 4, 6) and variance (3, 5, 7) of the displacement, velocity and acceleration of
z1, z2, the left wing's and the runway's first three modes, for the three taxi speeds, take-off
accelerations and landing sink velocities; Monte Carlo means with their 95 % bands, and the
pseudo-excitation method's lines for every case (``analytic="taxi"``: the taxi cases only,
``"none"``: no lines; the nine pem runs take about 70 s on 2 cores).

Each checked statement is quoted, tested on the Monte Carlo statistics with a stated criterion,
and reported as holding or not, with the numbers.
"""

from __future__ import annotations

import json
import os

import numpy as np

from mcsim.analytic import analytic_statistics
from mcsim.case.config import load_case
from mcsim.engine import make_plan, run_ensemble
from mcsim.model.channels import channel_unit, product_unit
from mcsim.support.io import atomic_directory, outputs
from mcsim.support.plotting import pyplot, save_png

__all__ = ["GROUPS", "COORDS", "run_cases", "check_statements", "paper"]

GROUPS = {
    "taxi": (["taxi-40", "taxi-60", "taxi-80"], "vehicle speed (km/h)", ["40", "60", "80"], (2, 3)),
    "takeoff": (["takeoff-1.6", "takeoff-1.8", "takeoff-2.0"], "acceleration (m/s^2)", ["1.6", "1.8", "2.0"], (4, 5)),
    "landing": (["landing-0.6", "landing-0.9", "landing-1.2"], "sink velocity (m/s)", ["0.6", "0.9", "1.2"], (6, 7)),
}
COORDS = ["z1", "z2", "wingL.1", "wingL.2", "wingL.3", "runway.1", "runway.2", "runway.3"]
CHANNELS = [f"{c}.{s}" for c in COORDS for s in ("disp", "vel", "acc")]


def run_cases(n=500, seed=0, analytic="all", workers=None):
    """Monte Carlo (and pseudo-excitation) statistics of the nine cases."""
    mc, an = {}, {}
    for group, (names, *_rest) in GROUPS.items():
        for name in names:
            case = load_case(name)
            mc[name] = run_ensemble(make_plan(case, n=n, seed=seed, channels=CHANNELS), workers=workers, progress=False)
            if analytic == "all" or (analytic == "taxi" and group == "taxi"):
                an[name] = analytic_statistics(case, "pem", channels=CHANNELS)
    return mc, an


def _figure(path, group, stat, mc, an):

    plt = pyplot()

    names, label, keys, figs = GROUPS[group]
    fig, axes = plt.subplots(len(COORDS), 3, figsize=(11, 2.0 * len(COORDS)), squeeze=False)
    styles = ["-", "--", ":"]
    for r, coord in enumerate(COORDS):
        for c, suffix in enumerate(("disp", "vel", "acc")):
            ax = axes[r, c]
            ch = f"{coord}.{suffix}"
            for k, name in enumerate(names):
                res = mc[name]
                i = res.channel(ch)
                val, lo, hi = (res.mean, res.mean_lo, res.mean_hi) if stat == "mean" else (res.var, res.var_lo, res.var_hi)
                ax.fill_between(res.t, lo[i], hi[i], color=f"C{k}", alpha=0.25, lw=0)
                ax.plot(res.t, val[i], f"C{k}{styles[k]}", lw=0.7, label=keys[k])
                if name in an:
                    j = an[name].channel(ch)
                    ref = an[name].mean[j] if stat == "mean" else an[name].var[j]
                    ax.plot(an[name].t, ref, "k", lw=0.5, ls=styles[k])
            unit = channel_unit(ch)
            ax.set_title(f"{ch} {stat} ({unit if stat == 'mean' else product_unit(unit, unit)})", fontsize=8)
            ax.tick_params(labelsize=6)
    axes[0, 0].legend(title=label, fontsize=6, title_fontsize=6)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)", fontsize=7)
    n = mc[names[0]].n_realizations
    fig.suptitle(
        f"Figure {figs[0] if stat == 'mean' else figs[1]}: {stat} response, {group} "
        f"(Monte Carlo N = {n}, seed {mc[names[0]].attrs.get('seed', '')}, 95 % bands{'; black: pseudo-excitation' if an else ''})",
        fontsize=9,
    )
    fig.tight_layout()
    save_png(fig, path, dpi=80)


def _end(res, ch, stat="var", frac=0.25):
    """Average of a statistic over the last ``frac`` of the run (the 'steady state')."""
    i = res.channel(ch)
    arr = res.var[i] if stat == "var" else res.mean[i]
    k = max(1, int(frac * arr.size))
    return float(np.mean(arr[-k:]))


def check_statements(mc) -> list[dict]:
    """The quantifiable statements of the paper's section 3, tested on the statistics."""
    out = []

    def add(section, quote, criterion, holds, evidence):
        out.append({"section": section, "statement": quote, "criterion": criterion, "holds": bool(holds), "evidence": evidence})

    taxi = GROUPS["taxi"][0]
    # 3.1 steady variances against speed
    for ch in ("z1.disp", "z2.disp", "wingL.1.disp", "runway.1.disp"):
        v = [_end(mc[n], ch) for n in taxi]
        add(
            "3.1",
            "The steady state covariance magnitudes for displacements are higher for higher vehicle speeds.",
            f"variance of {ch} averaged over the last quarter of the run rises from 40 to 60 to 80 km/h",
            v[0] < v[1] < v[2],
            {k: f"{x:.4g}" for k, x in zip(taxi, v)},
        )
    v = {ch: [_end(mc[n], ch) for n in taxi] for ch in CHANNELS}
    rising = [ch for ch, x in v.items() if x[0] < x[1] < x[2]]
    add(
        "3.1",
        "Increase in the vehicle speed is seen to increase the magnitude of the response variances for all the co-ordinates.",
        "steady variance rises with speed in every one of the 24 channels",
        len(rising) == len(CHANNELS),
        {
            "channels rising with speed": f"{len(rising)} of {len(CHANNELS)}",
            "not rising": [c for c in CHANNELS if c not in rising][:8],
        },
    )
    for family in ("wingL", "runway"):
        for name in taxi:
            x = [_end(mc[name], f"{family}.{k}.disp") for k in (1, 2, 3)]
            add(
                "3.1",
                "Response magnitude decreases as the order of mode increases (first three wing and track modes).",
                f"{name}: steady variance of {family}.1 > .2 > .3 (displacement)",
                x[0] > x[1] > x[2],
                {f"{family}.{k}": f"{xi:.4g}" for k, xi in zip((1, 2, 3), x)},
            )
    # 3.2 take-off
    to = GROUPS["takeoff"][0]
    for name in to:
        r = mc[name]
        z1d, z2d = _end(r, "z1.disp"), _end(r, "z2.disp")
        z1v, z2v = _end(r, "z1.vel"), _end(r, "z2.vel")
        z1a, z2a = _end(r, "z1.acc"), _end(r, "z2.acc")
        add(
            "3.2",
            "The unsprung mass response variances are smaller when compared to the sprung mass in displacement "
            "but larger in velocity and acceleration.",
            f"{name}, last quarter: var z2.disp < var z1.disp, var z2.vel > var z1.vel, var z2.acc > var z1.acc",
            z2d < z1d and z2v > z1v and z2a > z1a,
            {"disp z1, z2": f"{z1d:.3g}, {z2d:.3g}", "vel z1, z2": f"{z1v:.3g}, {z2v:.3g}", "acc z1, z2": f"{z1a:.3g}, {z2a:.3g}"},
        )
    early = [float(np.mean(mc[n].var[mc[n].channel("z1.disp")][: mc[n].t.size // 10])) for n in to]
    late = [_end(mc[n], "z1.disp") for n in to]
    add(
        "3.2",
        "The variances for the vehicle response show very low values in the initial stage.",
        "take-off: mean variance of z1.disp over the first tenth of the run below a tenth of the last quarter's",
        all(e < 0.1 * l for e, l in zip(early, late)),
        {n: f"{e:.3g} vs {l:.3g}" for n, e, l in zip(to, early, late)},
    )
    # 3.3 landing
    ld = GROUPS["landing"][0]
    peaks = []
    for name in ld:
        r = mc[name]
        i = r.channel("z1.disp")
        k = r.t.size // 8
        peaks.append(float(np.max(np.abs(r.mean[i][:k] - r.mean[i][0]))))
    add(
        "3.3",
        "The response pattern shows initial high values due to touch down impact, increasing with a rise in sink velocity.",
        "peak excursion of the mean z1.disp in the first eighth of the run rises with the sink velocity",
        peaks[0] < peaks[1] < peaks[2],
        {n: f"{p:.4g} m" for n, p in zip(ld, peaks)},
    )
    first = []
    for name in ld:
        r = mc[name]
        i = r.channel("z1.disp")
        first.append(float(np.max(r.var[i][: r.t.size // 8])))
    spread = (max(first) - min(first)) / np.mean(first)
    add(
        "3.3",
        "The magnitude of the first peak [of the variances] seems to be higher with higher sink velocity.",
        "largest variance of z1.disp in the first eighth of the run rises with the sink velocity by more than "
        "its sampling error (the linear model's variance does not depend on the sink velocity at all)",
        first[0] < first[1] < first[2] and spread > 0.1,
        {n: f"{f:.4g}" for n, f in zip(ld, first)},
    )
    return out


def paper(out_dir: str, *, n: int = 500, seed: int = 0, analytic: str = "all", workers=None) -> dict:
    """Figures 2-7, ``statements.json`` and ``paper.md`` into ``out_dir``."""
    with outputs() as declared:
        declared.folder(out_dir, "output folder")  # checked before any work
        mc, an = run_cases(n=n, seed=seed, analytic=analytic, workers=workers)
        checks = check_statements(mc)
        with atomic_directory(out_dir) as tmp:
            for group, (_, _, _, figs) in GROUPS.items():
                _figure(os.path.join(tmp, f"figure{figs[0]}_{group}_mean.png"), group, "mean", mc, an)
                _figure(os.path.join(tmp, f"figure{figs[1]}_{group}_variance.png"), group, "var", mc, an)
            with open(os.path.join(tmp, "statements.json"), "w") as fh:
                json.dump({"n": n, "seed": seed, "statements": checks}, fh, indent=2)
            lines = [
                "# The paper's section 3, checked",
                "",
                f"Monte Carlo, N = {n} per case (seed {seed}), the nine built-in cases of mcsim's conventions §5 "
                "(moving coupling, three runway modes, linear contact). Figures 2-7 beside this file.",
                "",
                "| section | statement | criterion | holds | evidence |",
                "|---|---|---|---|---|",
            ]
            for c in checks:
                ev = "; ".join(f"{k}: {v}" for k, v in c["evidence"].items())
                lines.append(f"| {c['section']} | {c['statement']} | {c['criterion']} | {'yes' if c['holds'] else '**no**'} | {ev} |")
            with open(os.path.join(tmp, "paper.md"), "w") as fh:
                fh.write("\n".join(lines) + "\n")
        return {"statements": checks}
