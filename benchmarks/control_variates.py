"""Control variates on every nonlinear built-in run: what they gain and what they cost.

For each nonlinear run (the oleo variants; the paper's landings with unilateral contact) at its
full duration: the variance reduction factor of the mean and of the variance per channel (median
over time, :meth:`EnsembleResult.variance_reduction`), the twin's correlation with the run, and
the cost of following the twin, as the ratio of wall times of the same plan with and without it
in this process (preparation apart: the twin's maps and its pem variance, timed separately). The
effective gain is the variance reduction over the cost ratio: how many plain realisations one
controlled realisation is worth per second.

    python benchmarks/control_variates.py            # N = 256, into results/control-<date>.json
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import sys
import time
import warnings

import numpy as np

from mcsim import load_case
from mcsim.analytic import control_reference
from mcsim.engine import make_plan, run_ensemble

RUNS = [
    ("taxi-60-oleo", "linear"),
    ("takeoff-2.0-oleo", "linear"),
    ("landing-1.2-oleo", "linear"),
    ("landing-1.2-oleo", "unilateral"),
    ("landing-0.6", "unilateral"),
    ("landing-1.2", "unilateral"),
]
CHANNELS = ["tyre.force", "wingL.root_moment", "z1.acc", "z2.acc", "wingL.tip.disp", "strut.force"]


def measure(name: str, contact: str, n: int) -> dict:
    case = load_case(name)
    plain = make_plan(case, n=n, seed=1, channels=CHANNELS, contact=contact)
    t0 = time.perf_counter()  # the twin's maps (in the plan's preparation) and its pem variance
    cv = make_plan(case, n=n, seed=1, channels=CHANNELS, contact=contact, control_variate="auto")
    ref = control_reference(cv)
    prep = time.perf_counter() - t0
    run_ensemble(make_plan(case, n=64, seed=2, channels=CHANNELS, contact=contact), progress=False)  # warm the kernels
    t0 = time.perf_counter()
    res_plain = run_ensemble(plain, progress=False)
    t_plain = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = run_ensemble(cv, control_reference=ref, progress=False)
    t_cv = time.perf_counter() - t0
    vrf = res.variance_reduction()
    corr = {c: float(np.median(res.control["twin_correlation"][i][res.t > 0.5 * res.t[-1]])) for i, c in enumerate(res.channels)}
    assert np.array_equal(res_plain.var, res.control["var_plain"])
    cost = t_cv / t_plain
    return {
        "case": name,
        "contact": contact,
        "n": n,
        "lifted_fraction": res.lifted_fraction,
        "twin_preparation_s": prep,
        "cost_ratio": cost,
        "channels": {
            c: {"vrf_mean": v[0], "vrf_var": v[1], "twin_correlation_late": corr[c], "gain_per_second_var": v[1] / cost}
            for c, v in vrf.items()
        },
    }


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 256
    warnings.simplefilter("ignore")
    rows = []
    for name, contact in RUNS:
        row = measure(name, contact, n)
        rows.append(row)
        tyre, root = row["channels"]["tyre.force"], row["channels"]["wingL.root_moment"]
        print(
            f"{name:17s} {contact:10s} lift-off {100 * row['lifted_fraction']:5.1f} %  cost x{row['cost_ratio']:.2f}  "
            f"variance reduction of the variance: tyre.force {tyre['vrf_var']:.3g}, wingL.root_moment {root['vrf_var']:.3g}  "
            f"(twin prep {row['twin_preparation_s']:.1f} s)",
            flush=True,
        )
    out = {
        "date": datetime.date.today().isoformat(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "processor": platform.processor()},
        "runs": rows,
    }
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", f"control-{out['date']}.json")
    with open(path, "w") as fh:
        json.dump(out, fh, indent=2)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
