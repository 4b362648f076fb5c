"""Analytical second-order statistics of the aircraft-runway model (conventions §7).

Consumes the model of :mod:`mcsim` (``mcsim.build_model``) and defines no physics of its own.

* :func:`modal_system` - complex modal decoupling of the frozen first-order system (eqs 16-21);
* :func:`mean` - the mean response in stable closed form (polynomial and sinusoidal profiles,
  constant loads, initial state) at constant speed;
* :func:`covariance`, :func:`variance` - the covariance at constant speed with frozen coupling:
  ``method="exact"`` (Faddeeva-function building blocks, transient included, t1 = t2 or not) and
  ``method="published"`` (the paper's eq. 37 factor);
* :func:`pem_statistics` - the pseudo-excitation method for any motion, moving coupling, any PSD and
  modulated profiles;
* :func:`analytic_statistics` - any of them, in the simulator's layout and channel names;
* :func:`control_reference` - the exact variance of a nonlinear run's control twin.
"""

from .api import analytic_statistics, control_reference
from .closed_form import CLOSED_FORMS, causal_block, covariance, mean, phi, variance
from .modal import ModalSystem, modal_system
from .pem import pem_statistics
from .result import AnalyticResult

__all__ = [
    "AnalyticResult",
    "analytic_statistics",
    "control_reference",
    "CLOSED_FORMS",
    "causal_block",
    "covariance",
    "mean",
    "phi",
    "variance",
    "ModalSystem",
    "modal_system",
    "pem_statistics",
]
