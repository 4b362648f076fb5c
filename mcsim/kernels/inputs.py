"""The kernels' inputs and outputs: named tuples of plain arrays (built by
:mod:`mcsim.engine.preparation`), so that a kernel call carries no Python object.

* :class:`KernelModel` - the model's :class:`~mcsim.model.coupled.StructuredForm` with the tyre,
  strut, motion and mean-profile constants;
* :class:`RoadTraces` - a block's roughness traces and slopes on their grid;
* :class:`Tableau` - a Butcher tableau (:mod:`mcsim.kernels.tableaus`);
* :class:`OutputProgram` - what to record per channel (:meth:`mcsim.model.channels.OutputMap.program`);
* :class:`Recording` - the output arrays the drivers fill;
* :class:`RunwayRecursion` - the tableau applied to each runway mode;
* :class:`ComposedMaps` - the composed maps of a linear run.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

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
]


class KernelModel(NamedTuple):
    """The model in the kernels' layout (:meth:`mcsim.model.coupled.AircraftRunwayModel.structured_form`)."""

    vehicle_damping: np.ndarray  # M_v^-1 C_v (nv, nv)
    vehicle_stiffness: np.ndarray  # M_v^-1 K_v (nv, nv)
    tyre_direction: np.ndarray  # M_v^-1 e_z2 (nv,)
    lift: np.ndarray  # M_v^-1 l (nv,)
    runway_damping: np.ndarray  # c_r / m_r (n_p,)
    runway_stiffness: np.ndarray  # k_r / m_r (n_p,)
    runway_compliance: np.ndarray  # 1 / m_r (n_p,)
    wavenumber: np.ndarray  # runway mode wavenumbers (n_p,)
    tyre_stiffness: float
    tyre_damping: float
    moving_load: float  # W_g on the runway, or 0
    gear_load: float  # W_g: a larger linear tyre force pulls on the runway
    strut_stiffness: float
    strut_damping: float
    x_ref: float  # frozen contact point
    a0: float  # motion: x_c(t) = a0 + speed t + acceleration t^2 / 2
    speed: float
    acceleration: float
    frozen: bool
    unilateral: bool
    mean_coefficients: np.ndarray  # h_m polynomial (x^0, x^1, ...)
    mean_slope_coefficients: np.ndarray  # its derivative
    mean_amplitude: float  # sinusoid amplitude and wavenumber
    mean_wavenumber: float
    mean_origin: float  # h_m(a0): the input is measured from the start
    mean_table_x0: float  # a measured mean profile (mcsim.case.track): its grid's start and spacing,
    mean_table_dx: float
    mean_table_h: np.ndarray  # its heights and slopes (empty without one)
    mean_table_s: np.ndarray
    residual_flexibility: bool  # residual flexibility of the truncated runway modes (mcsim.model.residual)
    residual_dt: float  # its table of R(t), R'(t) on t = m residual_dt
    residual_R: np.ndarray
    residual_Rdot: np.ndarray
    n_pairs: int  # residual pole pairs (mcsim.model.receptance): the last runway-block coordinates
    pair_omega: np.ndarray  # (pairs,)
    pair_zeta: np.ndarray
    pair_b0: np.ndarray  # numerator tables (pairs, n_t) on t = m residual_dt, and their rates
    pair_b0dot: np.ndarray
    pair_b1: np.ndarray
    pair_b1dot: np.ndarray
    oleo: bool  # an oleo-pneumatic strut (mcsim.model.oleo): its force beyond the linear twin in the matrices
    strut_direction: np.ndarray  # M_v^-1 (e_z1 - e_z2) (nv,)
    strut_law: np.ndarray  # the scalars of mcsim.model.oleo.strut_force after s and v (10,)
    strut_gas: np.ndarray  # the gas force at uniform closures on [0, stroke] (mcsim.model.oleo.GAS_TABLE_NODES)
    strut_gas_slope: np.ndarray  # ... and its slope there: a cubic Hermite table
    strut_s_g: float  # the closure at the coordinates' origin (the equilibrium under gravity)
    strut_load: float  # the weight above the strut, W_s


class RoadTraces(NamedTuple):
    """The block's roughness on the grid ``x0 + dx i``: heights and slopes ``(nx, B)``."""

    height: np.ndarray
    slope: np.ndarray
    x0: float
    dx: float


class Tableau(NamedTuple):
    A: np.ndarray
    b: np.ndarray
    c: np.ndarray


class OutputProgram(NamedTuple):
    """Per channel a kind code (:mod:`mcsim.model.channels`), an index and, for weighted channels,
    a row of ``weights`` on the vehicle coordinates."""

    kind: np.ndarray
    index: np.ndarray
    weights: np.ndarray


class Recording(NamedTuple):
    """What the drivers fill: outputs ``Y`` (n_out, n_ch, B), per realisation ``status`` and
    ``lifted`` (the linear tyre force exceeded the static load at some stage), and
    ``liftoff[o, r]`` (lift-off at output ``o``); for an oleo strut, ``stopped`` (the stops
    reached at some stage: bits :data:`~mcsim.model.oleo.TOP_OUT`, :data:`~mcsim.model.oleo.BOTTOMING`)
    and ``stops[o, r]`` (at output ``o``)."""

    Y: np.ndarray
    status: np.ndarray
    lifted: np.ndarray
    liftoff: np.ndarray
    stopped: np.ndarray
    stops: np.ndarray


def recording(Y: np.ndarray, n_out: int | None = None) -> Recording:
    """A :class:`Recording` for the outputs ``Y`` (n_out, n_ch, B), flags cleared; ``n_out``
    output times where ``Y`` holds one slab only (:func:`mcsim.kernels.composed.integrate_composed`)."""
    n_out, B = Y.shape[0] if n_out is None else n_out, Y.shape[2]
    flags = np.zeros(B, dtype=np.int8)
    return Recording(
        Y=Y,
        status=flags.copy(),
        lifted=flags.copy(),
        liftoff=np.zeros((n_out, B), dtype=np.int8),
        stopped=flags.copy(),
        stops=np.zeros((n_out, B), dtype=np.int8),
    )


class ChunkSums(NamedTuple):
    """The chunk moments a driver folds as it makes each output (:func:`mcsim.kernels.moments.folded_slab_moments`):
    per chunk of ``chunk`` realisations ``count`` (n_chunks,), ``mean`` and ``m2`` (n_chunks,
    n_out, n_ch), every realisation ``ok``, so that a non-finite output makes its chunk's
    ``m2`` NaN (the caller's check). With ``count`` empty nothing is folded."""

    ok: np.ndarray
    chunk: int
    count: np.ndarray
    mean: np.ndarray
    m2: np.ndarray


def chunk_sums(n_out: int, n_ch: int, B: int, chunk: int) -> ChunkSums:
    """A :class:`ChunkSums` for a block of ``B`` realisations; with ``n_out = 0`` an empty one:
    the driver folds nothing."""
    n_chunks = -(-B // chunk) if n_out else 0
    return ChunkSums(
        ok=np.ones(B, dtype=np.bool_),
        chunk=int(chunk),
        count=np.zeros(n_chunks, dtype=np.int64),
        mean=np.empty((n_chunks, n_out, n_ch)),
        m2=np.empty((n_chunks, n_out, n_ch)),
    )


class RunwayRecursion(NamedTuple):
    """The tableau applied to each runway mode (:func:`mcsim.kernels.step_maps.runway_recursion`): stage states
    ``M (s, n_p, 2, 2)`` from the step's start, ``W (s, s, n_p, 2)`` from earlier stage inputs;
    the step ``P (n_p, 2, 2)`` and ``Q (s, n_p, 2)``."""

    M: np.ndarray
    W: np.ndarray
    P: np.ndarray
    Q: np.ndarray


class ComposedMaps(NamedTuple):
    """The random part of a linear run as maps (:func:`mcsim.engine.composed_maps.composed_maps`).

    Over output interval ``k`` the state moves by ``x <- R[k] x + M[k] d_k``, ``d_k`` the trace
    values ``[h[first[k] + j], h'[first[k] + j]]``, ``j < width``; output row ``c`` at ``t_o`` is
    ``mean[o, c] + C[o, c] x + D[o, c] d`` with ``C`` stored by columns ``cols[c, :ncols[c]]``.
    The rows are the channels and, last, the tyre force, checked against the static load."""

    R: np.ndarray  # (n_seg, N, N)
    M: np.ndarray  # (n_seg, N, 2 width)
    first: np.ndarray  # (n_out,) int64: the trace window of the interval ending at each output
    cols: np.ndarray  # (n_ch + 1, K) int64
    ncols: np.ndarray  # (n_ch + 1,) int64
    C: np.ndarray  # (n_out, n_ch + 1, K)
    D: np.ndarray  # (n_out, n_ch + 1, 2 width)
    mean: np.ndarray  # (n_out, n_ch + 1): the deterministic response (mean profile, loads, start)
    trace_grid: np.ndarray  # (x0, dx, nx) of the traces the windows index
