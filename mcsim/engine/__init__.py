"""Monte Carlo ensembles, split as a solver is split from its driver:

* :mod:`.plan` - :class:`RunPlan`, the complete, picklable description of a run, and
  :func:`make_plan`, which validates it;
* :mod:`.preparation` - per-process preparation (model, stability guard, kernel inputs), cached;
* :mod:`.worker` - :func:`run_block`: draw a block's traces (realisation ``k`` from its own
  stream ``SeedSequence([k, seed])``), integrate them in one kernel call, reduce to chunk moments;
* :mod:`.composed_maps` - a linear run's composed maps, one per output interval;
* :mod:`.executors` - threads or a Dask cluster;
* :mod:`.checkpoint` - the checkpoint backend interface, with HDF5 and memory implementations;
* :mod:`.driver` - :func:`run_ensemble`: blocks folded strictly in index order, checkpoints, resume.
"""

from .checkpoint import CheckpointBackend, HDF5Checkpoint, MemoryCheckpoint
from .composed_maps import PROPAGATIONS
from .driver import run_ensemble
from .plan import CONTACTS, RK_METHODS, RunBudget, RunPlan, make_plan, run_budget
from .preparation import (
    DENSE_EIGEN_LIMIT,
    MCSimWarning,
    Prepared,
    WorkerInputs,
    deterministic_response,
    kernel_model,
    model_of,
    prepare,
    stability_eigenvalues,
    worker_inputs,
)
from .worker import BlockResult, integrate, run_block

__all__ = [
    "RunPlan",
    "make_plan",
    "RunBudget",
    "run_budget",
    "prepare",
    "run_block",
    "run_ensemble",
    "integrate",
    "deterministic_response",
    "MCSimWarning",
    "CONTACTS",
    "RK_METHODS",
    "PROPAGATIONS",
    "WorkerInputs",
    "Prepared",
    "worker_inputs",
    "model_of",
    "stability_eigenvalues",
    "kernel_model",
    "DENSE_EIGEN_LIMIT",
    "BlockResult",
    "CheckpointBackend",
    "HDF5Checkpoint",
    "MemoryCheckpoint",
]
