"""How wrong is the published closed form? Per mode and per channel, for the constant-speed
built-in cases with frozen coupling (the closed forms' assumption).

Writes the markdown table of docs/analytic.md: ``python -m validation.published_error``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import wofz

from mcsim.analytic import modal_system, variance
from mcsim.case.config import load_case
from mcsim.model.coupled import build_model

CHANNELS = ["z1.disp", "z2.disp", "wingL.1.disp", "tyre.force", "runway.1.disp"]


def _erfc(z):
    return np.exp(-z * z) * wofz(1j * z)


def table(cases=("taxi-40", "taxi-60", "taxi-80")) -> str:
    lines = []
    for name in cases:
        case = load_case(name, {"runway": {"coupling": "frozen"}})
        ms = modal_system(build_model(case), CHANNELS)
        theta = math.sqrt(2 * case.profile.psd.k_r) / ms.speed
        lines.append(f"\n### {name} (V = {ms.speed:.4g} m/s, theta = {theta:.4g} s)\n")
        lines.append("| mode alpha = -lambda (1/s) | alpha theta | 1/erfc(alpha theta/sqrt 2) |")
        lines.append("|---|---|---|")
        lam = ms.lam[ms.lam.imag >= -1e-12]
        for l in sorted(lam, key=lambda z: abs(z)):
            a = -l
            x = a * theta / math.sqrt(2)
            f = 1 / _erfc(x) if abs(x) < 25 else np.inf
            ftxt = (
                f"{abs(f):.4g} at {math.degrees(np.angle(f)):.1f} deg" if np.isfinite(f) else f"~ 10^{(x.real**2) / math.log(10):.0f}"
            )
            lines.append(f"| {a.real:.4g} {'+' if a.imag >= 0 else '-'} {abs(a.imag):.4g}i | {abs(a * theta):.4g} | {ftxt} |")
        t = np.array([case.duration])
        ex = variance(ms, case.profile.psd, t)[:, 0]
        pub = variance(ms, case.profile.psd, t, method="published")[:, 0]
        lines.append("")
        lines.append("| channel | exact variance at t = 20 s | published / exact |")
        lines.append("|---|---|---|")
        for c, e, p in zip(CHANNELS, ex, pub):
            lines.append(f"| {c} | {e:.4g} | {p / e:.3g} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(table())
