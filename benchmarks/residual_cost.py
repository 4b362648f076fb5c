"""The cost of residual flexibility (`mcsim.cli.bench.residual_cost`) as JSON into results/: the
engine by the path it chooses and by the stage kernel, and pem, on taxi-60 and landing-1.2 (first
4 s) at n_p = 3 without it, at n_p = 3 and 30 with it, and at n_p = 3 with it and four or five
residual pairs, as ratios in the same process."""

import os

from mcsim.cli.bench import record_results, residual_cost, residual_cost_lines

if __name__ == "__main__":
    res = {"residual_cost": residual_cost()}
    out = record_results(res, "residual", os.path.join(os.path.dirname(__file__), "results"))
    print("\n".join(residual_cost_lines(res["residual_cost"])))
    print(f"-> {out}")
