"""mcsim: Monte Carlo time-domain simulation of a flexible aircraft on an elastic, randomly
rough runway (the model of the paper in ``shared/seed``, conventions of ``shared/SPEC.md``).

The physical model is defined once here and consumed by both the simulator and :mod:`analytic`:

* :func:`load_case` / :class:`Case` - validated configuration, built-in cases, TOML;
* :func:`build_model` / :class:`AircraftRunwayModel` - modes, structured matrices, loads,
  initial state;
* :func:`wing_modes`, :func:`runway_modes` - the modal analyses;
* :func:`channel_names`, :func:`output_map` - output channels shared by every result file.
"""

from . import _numba_cache  # noqa: F401  (first: sets the kernel cache folder before Numba reads its config)
from ._version import __version__
from .builtin_cases import DEFAULT_CASE, builtin_case_names
from .channels import OutputMap, channel_names, output_map
from .config import Case, case_to_toml, load_case
from .errors import CaseError, MCSimError
from .model import AircraftRunwayModel, Matrices, build_model
from .runway import RunwayModes, runway_modes
from .wing import WingModes, wing_modes

__all__ = [
    "DEFAULT_CASE",
    "builtin_case_names",
    "OutputMap",
    "channel_names",
    "output_map",
    "Case",
    "case_to_toml",
    "load_case",
    "CaseError",
    "MCSimError",
    "AircraftRunwayModel",
    "Matrices",
    "build_model",
    "RunwayModes",
    "runway_modes",
    "WingModes",
    "wing_modes",
    "__version__",
]
