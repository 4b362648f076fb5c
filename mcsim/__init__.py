"""mcsim: Monte Carlo time-domain simulation of a flexible aircraft on an elastic, randomly
rough runway, checked against closed-form random-vibration statistics (the model of the paper
*Non-stationary response of a variable section flexible wing aircraft over uneven elastic
track*, with the conventions of ``docs/model.md``).

The physical model is defined once and consumed by both the simulator and :mod:`mcsim.analytic`;
the public names are re-exported here:

* :func:`load_case` / :class:`Case` - validated configuration, built-in cases, TOML;
* :func:`build_model` / :class:`AircraftRunwayModel` - modes, structured matrices, loads,
  initial state;
* :func:`wing_modes`, :func:`runway_modes` - the modal analyses;
* :func:`channel_names`, :func:`output_map` - output channels shared by every result file.

The package's folders are its layers (``docs/architecture.md``): ``support``, ``case``,
``model``, ``roughness``, ``kernels``, ``ensemble``, ``engine``, ``analytic``, ``validation``,
``cli``; a module imports only its own layer and those below.
"""

from .support import kernel_cache  # noqa: F401, I001  (first: sets the kernel cache folder before Numba reads its config)
from .case.builtin import DEFAULT_CASE, builtin_case_names, paper_case_names
from .case.config import Case, case_to_toml, load_case
from .model.channels import OutputMap, channel_names, output_map
from .model.coupled import AircraftRunwayModel, Matrices, build_model
from .model.runway import RunwayModes, runway_modes
from .model.wing import WingModes, wing_modes
from .support.errors import CaseError, MCSimError
from .support.version import __version__

__all__ = [
    "DEFAULT_CASE",
    "builtin_case_names",
    "paper_case_names",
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
