"""Crossing rates and first passage in ``mcsim validate``: the ensemble's counts against Rice's
formula, and the ensemble's first-passage probability against Poisson and Vanmarcke.

**Rates.** For each barrier ``(channel, b)`` and analytical method, per rate window ``w`` of
length ``L``: ``z_w = (rate_MC - rate_Rice) / SE_w``, ``rate_Rice`` the window average of
Rice's ``nu+(b, t)``, ``SE_w = sqrt(max(s_w^2, mu_w) / N) / L`` from the ensemble variance
``s_w^2`` of the window counts, floored at the Poisson value ``mu_w`` (the Rice count) so a
window with no crossings yet keeps a finite error. Together with the expected number of
up-crossings over the whole run (``z`` of ``E N+(0, T)``), the verdict ``agrees`` holds when
every ``|z|`` stays below the Bonferroni threshold at the family rate over all windows and
barriers of the method. ``coverage`` is the fraction of windows whose Monte Carlo 95 % band holds
Rice's value. The counts resolve crossings one integration step apart (``resolution``).

**First passage.** The ensemble's probability that ``x`` (and ``|x|``) reached ``b`` by the end
of the run, with its Clopper-Pearson 95 % interval, beside Poisson's and Vanmarcke's values
(:mod:`mcsim.analytic.rice`): each approximation's miss (approximation - Monte Carlo,
absolute and relative) and whether it lies inside the band. These are approximations under test,
not references: their misses are reported, never turned into a verdict on the run.
"""

from __future__ import annotations

import math

import numpy as np

from mcsim.analytic.pem import pem_statistics
from mcsim.analytic.rice import spectral_bandwidth
from mcsim.ensemble.barriers import derivative_channel, resolve_barriers
from mcsim.model.channels import channel_unit
from mcsim.support.distributions import normal_isf
from mcsim.support.plotting import pyplot, save_png

__all__ = [
    "RATE_WINDOWS",
    "rate_window",
    "barrier_channels",
    "resolve_barriers",  # from mcsim.ensemble.barriers
    "bandwidths",
    "compare_crossings",
    "first_passage_rows",
    "crossing_figure",
    "report_lines",
]

RATE_WINDOWS = 20  # rate windows over a validation run


def rate_window(case, output_dt: float) -> float:
    """A window of about ``duration / RATE_WINDOWS`` in whole output intervals (s)."""
    k = max(1, int(round(case.duration / RATE_WINDOWS / output_dt)))
    return k * output_dt


def barrier_channels(crossings, names) -> list[str]:
    """The crossing channels and their derivative channels, in order, for the analytical runs."""
    out: list[str] = []
    for ch in crossings:
        for c in (ch, derivative_channel(ch)):
            if c is not None and c in names and c not in out:
                out.append(c)
    return out


def bandwidths(case, channels, pem=None) -> dict:
    """``{channel: q(t)}``: Vanmarcke's bandwidth from the pseudo-excitation method's evolutionary
    spectral moments of order 1 and 2; order 0 is the variance, taken from ``pem`` (the run's
    pem statistics) when given."""
    channels = list(channels)
    m0 = pem if pem is not None else pem_statistics(case, channels=channels)
    moments = [m0] + [pem_statistics(case, channels=channels, spectral_order=k) for k in (1, 2)]
    return {c: spectral_bandwidth(*(m.var[m.channel(c)] for m in moments)) for c in channels}


def _threshold(n_tests: int, alpha: float) -> float:
    return float(normal_isf(alpha / (2 * max(n_tests, 1))))


def compare_crossings(cs, references: dict, method: str, alpha: float) -> list[dict]:
    """One row per barrier: Monte Carlo rate windows and expected number against Rice's
    (``references[k]`` from :func:`mcsim.analytic.rice.barrier_reference` for barrier k)."""
    n_windows = cs.window_end.size
    threshold = _threshold(len(references) * (n_windows + 1), alpha)
    rows = []
    N = max(cs.n, 1)
    L = cs.window_length
    for k, ref in references.items():
        ch, b = cs.barriers[k]
        t0, t1, rate, _, _, _ = cs.upcrossing_rate(k)
        end = cs.window_end
        rice_count = ref["expected_up"][end] - ref["expected_up"][end - cs.stride]  # per realisation
        rice_rate = rice_count / L
        v = cs.var[k, 0, end]
        se = np.sqrt(np.maximum(v, rice_count) / N) / L
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.where(se > 0, (rate - rice_rate) / np.where(se > 0, se, 1.0), 0.0)
        inside = np.abs(rate - rice_rate) <= 1.959963984540054 * se
        total, total_se, _, _ = cs.expected_upcrossings(k)
        rice_total = float(ref["expected_up"][-1])
        se_total = math.sqrt(max(float(total_se[-1]) ** 2, rice_total / N))
        z_total = (float(total[-1]) - rice_total) / se_total if se_total > 0 else 0.0
        max_z = float(np.max(np.abs(z))) if z.size else 0.0
        rows.append(
            {
                "channel": ch,
                "level": b,
                "method": method,
                "windows": int(n_windows),
                "window": L,
                "resolution": cs.dt,
                "expected_up_mc": float(total[-1]),
                "expected_up_se": float(total_se[-1]),
                "expected_up_rice": rice_total,
                "z_expected": z_total,
                "max_abs_z": max_z,
                "coverage": float(np.mean(inside)) if inside.size else float("nan"),
                "z_threshold": threshold,
                "agrees": bool(abs(z_total) < threshold and max_z < threshold),
            }
        )
    return rows


def first_passage_rows(cs, references: dict, method: str) -> list[dict]:
    """Per barrier and side: the ensemble's first-passage probability by the end of the run with
    its 95 % interval, and Poisson's and Vanmarcke's misses (module docstring)."""
    rows = []
    for k, ref in references.items():
        ch, b = cs.barriers[k]
        for two in (False, True):
            p, lo, hi = cs.first_passage(k, two)
            row = {
                "channel": ch,
                "level": b,
                "barrier": "|x| >= b" if two else "x >= b",
                "method": method,
                "p_mc": float(p[-1]),
                "p_lo": float(lo[-1]),
                "p_hi": float(hi[-1]),
            }
            for name in ("poisson", "vanmarcke"):
                key = f"{name}_abs" if two else name
                if key not in ref:
                    continue
                val = float(ref[key][-1])
                row[name] = val
                row[f"{name}_miss"] = val - row["p_mc"]
                row[f"{name}_miss_relative"] = (val - row["p_mc"]) / row["p_mc"] if row["p_mc"] > 0 else float("nan")
                row[f"{name}_inside"] = bool(row["p_lo"] <= val <= row["p_hi"])
            rows.append(row)
    return rows


def crossing_figure(path: str, channel: str, cs, references: dict, method: str) -> None:
    """Up-crossing rate per window (Monte Carlo band, Rice's line) and first-passage probability
    by ``t`` (Monte Carlo band, Poisson and Vanmarcke) for every level of ``channel``."""
    plt = pyplot()
    ks = [k for k in references if cs.barriers[k][0] == channel]
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    unit = channel_unit(channel)
    fig.suptitle(
        f"{cs.attrs.get('case', '')}: {channel} level crossings; N = {cs.n}, seed {cs.attrs.get('seed', '')}, "
        f"counted every {cs.dt:.3g} s; Rice, Poisson, Vanmarcke from {method}",
        fontsize=9,
    )
    for n, k in enumerate(ks):
        b = cs.barriers[k][1]
        color = f"C{n % 10}"
        t0, t1, rate, _, lo, hi = cs.upcrossing_rate(k)
        mid = 0.5 * (t0 + t1)
        axes[0].fill_between(mid, np.maximum(lo, 0), hi, color=color, alpha=0.25, lw=0, step="mid")
        axes[0].step(mid, rate, where="mid", color=color, lw=0.8, label=f"b = {b:.3g} {unit}: MC")
        axes[0].plot(cs.t, references[k]["up"], color=color, ls="--", lw=1.0, label="Rice")
        p, plo, phi = cs.first_passage(k)
        axes[1].fill_between(cs.t, plo, phi, color=color, alpha=0.25, lw=0)
        axes[1].plot(cs.t, p, color=color, lw=0.8, label=f"b = {b:.3g} {unit}: MC, x >= b")
        axes[1].plot(cs.t, references[k]["poisson"], color=color, ls=":", lw=1.0, label="Poisson")
        if "vanmarcke" in references[k]:
            axes[1].plot(cs.t, references[k]["vanmarcke"], color=color, ls="-.", lw=1.0, label="Vanmarcke")
    axes[0].set_ylabel("up-crossing rate (1/s)")
    axes[0].legend(fontsize=6, ncol=2)
    axes[1].set_ylabel("first-passage probability (1)")
    axes[1].set_xlabel("t (s)")
    axes[1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    save_png(fig, path, dpi=90)


def report_lines(summary: dict) -> list[str]:
    """The report's crossing and first-passage sections."""
    rows, fp = summary.get("crossings", []), summary.get("first_passage", [])
    if not rows:
        return []
    r0 = rows[0]
    lines = [
        "",
        "## Level crossings",
        "",
        f"Up-crossings counted at every integration step ({r0['resolution']:.3g} s) in {r0['windows']} windows of "
        f"{r0['window']:.3g} s, against Rice's formula from each method's mean, variance and response-derivative "
        f"covariance; verdict at the family rate (|z| < {r0['z_threshold']:.2f} over every window and the run total).",
        "",
        "| channel | level | method | E N+ MC | +- SE | E N+ Rice | z | max abs z (windows) | coverage | agrees |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['channel']} | {r['level']:.4g} | {r['method']} | {r['expected_up_mc']:.4g} | {r['expected_up_se']:.2g} | "
            f"{r['expected_up_rice']:.4g} | {r['z_expected']:.2f} | {r['max_abs_z']:.2f} | {r['coverage']:.2f} | "
            f"{'yes' if r['agrees'] else 'NO'} |"
        )
    if fp:
        lines += [
            "",
            "## First passage by the end of the run",
            "",
            "Monte Carlo with its Clopper-Pearson 95 % interval; each approximation's miss is approximation - Monte Carlo "
            "(Poisson ignores the clumping of crossings and over-estimates at low levels; Vanmarcke corrects it through "
            "the bandwidth, fitted to stationary narrow-band response).",
            "",
            "| channel | level | barrier | method | P MC | 95 % | Poisson | miss | Vanmarcke | miss |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in fp:

            def cell(name, r=r):
                if name not in r:
                    return "-", "-"
                mark = "" if r[f"{name}_inside"] else " (outside)"
                return f"{r[name]:.3g}", f"{r[f'{name}_miss']:+.3g}{mark}"

            pv, pm = cell("poisson")
            vv, vm = cell("vanmarcke")
            lines.append(
                f"| {r['channel']} | {r['level']:.4g} | {r['barrier']} | {r['method']} | {r['p_mc']:.3g} | "
                f"[{r['p_lo']:.3g}, {r['p_hi']:.3g}] | {pv} | {pm} | {vv} | {vm} |"
            )
    return lines
