"""Which dt does taxi-60 need? Variance histories at several steps against dt/4, same realisations.

For each step the worst channel's max |var(dt) - var(dt/4)| over time, relative to that channel's
peak variance. The built-in cases use the coarsest step below 0.5 %.
"""

import numpy as np

from mcsim import load_case
from mcsim.engine import make_plan, run_ensemble


def study(steps=(1 / 400, 1 / 800, 1 / 1200, 1 / 1600), n=200, seed=7):
    rows = []
    for dt in steps:
        runs = [run_ensemble(make_plan(load_case("taxi-60", {"dt": h}), n=n, seed=seed), progress=False) for h in (dt, dt / 4)]
        rel = np.abs(runs[0].var - runs[1].var).max(axis=1) / runs[1].var.max(axis=1)
        worst = int(np.argmax(rel))
        rows.append((dt, rel.max(), runs[0].channels[worst]))
    return rows


if __name__ == "__main__":
    for dt, rel, ch in study():
        print(f"dt = {dt:.6g} s: worst variance difference against dt/4 {100 * rel:6.3f} % ({ch})")
