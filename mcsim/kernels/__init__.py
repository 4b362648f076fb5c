"""Numba kernels: pure array functions (no I/O, no random draws; ``fastmath`` off so that NaN
checks survive; ``cache=True``), one family per module, with the Runge-Kutta methods they step
by as data.

* :mod:`.inputs` - the named tuples the kernels take and fill;
* :mod:`.rhs` - the model's pieces at one time, the block right-hand side and the channel record;
* :mod:`.structured` - the production fixed-step driver (the runway by its exact recursion);
* :mod:`.adaptive` - embedded pairs, one realisation at a time;
* :mod:`.composed` - linear contact by one composed map per output interval;
* :mod:`.barriers` - level crossings counted at every step;
* :mod:`.moments` - the non-finite check and a chunk's moments;
* :mod:`.tableaus` - Runge-Kutta methods as Butcher tableaus;
* :mod:`.step_maps` - the linear algebra of a Runge-Kutta step (runway recursion, interval maps).
"""

from .adaptive import integrate_adaptive
from .composed import input_maps, integrate_composed, window_rows
from .inputs import (
    ChunkSums,
    ComposedMaps,
    KernelModel,
    OutputProgram,
    Recording,
    RoadTraces,
    RunwayRecursion,
    Tableau,
    chunk_sums,
    recording,
)
from .moments import (
    block_moments_kernel,
    chan_merge_kernel,
    chunk_comoments_kernel,
    chunk_counts,
    control_moments_kernel,
    folded_slab_moments,
    nonfinite_realisations,
    slab_moments,
)
from .rhs import record, rhs_block
from .structured import integrate_fixed_structured

__all__ = [
    "KernelModel",
    "RoadTraces",
    "Tableau",
    "OutputProgram",
    "Recording",
    "recording",
    "RunwayRecursion",
    "ComposedMaps",
    "ChunkSums",
    "chunk_sums",
    "rhs_block",
    "record",
    "integrate_fixed_structured",
    "integrate_adaptive",
    "integrate_composed",
    "input_maps",
    "window_rows",
    "nonfinite_realisations",
    "block_moments_kernel",
    "chan_merge_kernel",
    "chunk_counts",
    "slab_moments",
    "folded_slab_moments",
    "chunk_comoments_kernel",
    "control_moments_kernel",
]
