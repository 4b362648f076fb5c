"""One output grid: Monte Carlo, exact, published and pem files share their times for any
accepted output_dt (the engine's rule: whole numbers of steps, the step shrunk to fill the run)."""

import numpy as np
import pytest

from mcsim import load_case
from mcsim.analytic import analytic_statistics
from mcsim.case.grid import output_grid
from mcsim.engine import make_plan, run_ensemble


@pytest.mark.parametrize("output_dt", [0.01, 0.015, 0.0137, 0.1, 0.35])
def test_every_method_has_the_same_time_grid(output_dt):
    case = load_case("taxi-60", {"duration": 1.0, "runway": {"coupling": "frozen"}})
    chans = ["z1.disp", "tyre.force"]
    mc = run_ensemble(make_plan(case, n=2, seed=0, channels=chans, output_dt=output_dt), workers=1)
    grid = output_grid(case, output_dt)
    assert np.array_equal(mc.t, grid.t)
    assert grid.t[-1] == case.duration and grid.n_steps % grid.stride == 0
    assert grid.dt <= case.dt and np.allclose(np.diff(grid.t), grid.stride * grid.dt, rtol=1e-12)
    for method in ("exact", "published", "pem"):
        an = analytic_statistics(case, method, channels=chans, output_dt=output_dt)
        assert np.array_equal(an.t, mc.t), method


def test_the_issue_example_no_longer_differs():
    """taxi-60 at output_dt = 0.015 gave 1335 Monte Carlo times and 1334 closed-form times."""
    case = load_case("taxi-60", {"runway": {"coupling": "frozen"}})
    grid = output_grid(case, 0.015)
    assert grid.t.size == 1335
    an = analytic_statistics(case, "exact", channels=["z1.disp"], output_dt=0.015)
    assert an.t.size == 1335
