"""The analytical methods' result type: the shared statistics layout with the method's provenance."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mcsim.ensemble.results import Statistics

__all__ = ["AnalyticResult"]


@dataclass(kw_only=True)
class AnalyticResult(Statistics):
    """``t`` (n_t), ``channels``, ``mean`` and ``var`` (n_ch x n_t), optional ``cov`` pairs and
    two-time ``cov2`` on ``cov2_t``, ``attrs`` (method, case, quadrature, versions)."""

    SCHEMA = "mcsim.analytic/1"

    t: np.ndarray
    channels: list
    mean: np.ndarray
    var: np.ndarray
    cov: dict = field(default_factory=dict)
    cov2: dict = field(default_factory=dict)  # "a|b" -> (n_c, n_c), two-time K(t1, t2)
    cov2_t: np.ndarray | None = None
    attrs: dict = field(default_factory=dict)
