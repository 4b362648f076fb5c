"""The analytical methods' result type: the shared statistics layout with the method's provenance."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mcsim.ensemble.results import Statistics
from mcsim.support.io import attach, label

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
    # Gaussian probabilities per time (eqlin): "liftoff", "topout", "bottoming" -> (n_t,)
    probability: dict = field(default_factory=dict)

    _PROBABILITY = {
        "liftoff": "Gaussian probability that the linear tyre force exceeds the static load (lift-off)",
        "topout": "Gaussian probability that the strut closure is below 0 (top-out)",
        "bottoming": "Gaussian probability that the strut closure exceeds the stroke (bottoming)",
    }

    def _write_more(self, f) -> None:
        if self.probability:
            g = f.create_group("probability")
            for k, v in self.probability.items():
                ds = g.create_dataset(k, data=np.asarray(v, dtype=float), fletcher32=True)
                label(attach(ds, f["t"]), "1", self._PROBABILITY.get(k, k))

    @classmethod
    def _read_more(cls, f, kw: dict) -> None:
        if "probability" in f:
            kw["probability"] = {k: f["probability"][k][...] for k in f["probability"]}
