"""The public entry points the golden digests exercise (one place to follow a move)."""

from mcsim.analytic import analytic_statistics, pem_statistics  # noqa: F401
from mcsim.engine import make_plan, run_ensemble  # noqa: F401
from mcsim.profiles import write_profiles  # noqa: F401
