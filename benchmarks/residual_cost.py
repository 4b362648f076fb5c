"""The cost of residual flexibility (`mcsim.bench.residual_cost`) as JSON into results/: the
engine by the path it chooses and by the stage kernel, and pem, on taxi-60 and landing-1.2 (first
4 s) at n_p = 3 without it and at n_p = 3 and 30 with it, as ratios in the same process."""

import datetime
import json
import os
import platform

from mcsim.bench import residual_cost

if __name__ == "__main__":
    res = {"residual_cost": residual_cost()}
    res["machine"] = {
        "processor": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }
    res["date"] = datetime.date.today().isoformat()
    out = os.path.join(os.path.dirname(__file__), "results", f"residual-{res['date']}.json")
    with open(out, "w") as fh:
        json.dump(res, fh, indent=2)
    for name, rows in res["residual_cost"].items():
        for k, r in rows.items():
            line = f"{name:<12} n_p = {k:<11} engine {r['engine_cost_ratio']:5.2f} x ({r['path']})"
            print(line + f"  stages {r['stages_cost_ratio']:5.2f} x  pem {r['pem_cost_ratio']:5.2f} x")
    print(f"-> {out}")
