"""The linear algebra of explicit Runge-Kutta steps, in one place.

An explicit Runge-Kutta step of a linear system is a linear map of the state and of the inputs at
the stage times. Two specialisations are built from that fact, both tested against the plain
NumPy composition :func:`step_map_reference`:

* :func:`runway_recursion` - per-stage maps of each runway mode (a 2 x 2 oscillator driven by the tyre
  force), which the Monte Carlo kernel uses to advance thousands of modes in O(n_p);
* :func:`segment_maps` - step maps of the dense input-linear model composed over each output
  interval, which the pseudo-excitation method applies to all wavenumber nodes at once.

Runge-Kutta step maps of the input-linear model, for propagating many inputs at once.

An explicit Runge-Kutta step applied to a linear system ``y' = A(t) y + beta(t) u(t)`` is a
linear map of the state and of the input values at the stage times:

    y_{m+1} = R_m y_m + sum_i g_{m,i} u(t_m + c_i dt).

The pseudo-excitation method integrates the same system for thousands of inputs that differ only
in ``u`` (one per wavenumber node). Composing the step maps over each output interval once,

    y(t_{k+1}) = R_k y(t_k) + sum_p G_k[:, p] u(tau_p),

turns every node's integration into two matrix products per output interval, evaluated for all
nodes together by BLAS. Nothing is approximated beyond the tableau itself: the result is the
tableau's solution, to rounding, whatever the number of inputs.

State ``y = [q; q']`` (length ``N = 2 n``) with ``q'' = -M^-1 (C(t) q' + K(t) q) + M^-1 b(t) u``,
``K(t) = K_0 + K_us b b^T + C_us b db^T``, ``C(t) = C_0 + C_us b b^T`` (the rank-one tyre
contact, :meth:`mcsim.model.coupled.AircraftRunwayModel.matrices`), and ``u = K_us h + C_us h'``.

Kernels are pure array functions (``cache=True``, ``fastmath`` off).
"""

from __future__ import annotations

import contextlib
import hashlib
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
from numba import njit

__all__ = [
    "step_map_reference",
    "runway_recursion",
    "segment_points",
    "segment_maps",
    "segment_maps_into",
    "interval_maps",
    "keeping_maps",
    "pseudo_inputs",
]


def step_map_reference(tab, A_of_t, beta_of_t, t0: float, dt: float):
    """One Runge-Kutta step of ``y' = A(t) y + beta(t) u`` as a map, by plain NumPy: returns
    ``(R, g)`` with ``y_1 = R y_0 + sum_i g[:, i] u(t0 + c_i dt)``.

    Stage ``i``'s state is ``Y_i = P_i y_0 + sum_l Q_il u_l`` and its derivative
    ``k_i = A(t_i) Y_i + beta(t_i) u_i``; the step is ``y_0 + dt sum_i b_i k_i``. The reference
    every specialisation in this module is tested against.
    """
    s = tab.stages
    times = t0 + tab.c * dt
    N = np.asarray(A_of_t(times[0])).shape[0]
    kY = np.zeros((s, N, N))  # k_i = kY_i y_0 + sum_l kU[i, l] u_l
    kU = np.zeros((s, s, N))
    for i in range(s):
        P = np.eye(N) + dt * np.einsum("j,jab->ab", tab.A[i, :i], kY[:i])
        Q = dt * np.einsum("j,jla->la", tab.A[i, :i], kU[:i]) if i else np.zeros((s, N))
        Ai = np.asarray(A_of_t(times[i]))
        kY[i] = Ai @ P
        kU[i] = Q @ Ai.T
        kU[i, i] += np.asarray(beta_of_t(times[i]))
    R = np.eye(N) + dt * np.einsum("i,iab->ab", tab.b, kY)
    g = dt * np.einsum("i,ila->al", tab.b, kU)
    return R, g


def runway_recursion(tab, dt: float, rk: np.ndarray, rc: np.ndarray):
    """The tableau applied to each runway mode ``z' = A_j z + e u`` (``A_j = [[0, 1], [-k_j, -c_j]]``,
    ``e = [0, 1]``): stage states ``z_i = M_i z_n + sum_{l<i} W_il u_l`` and the step
    ``z_{n+1} = P z_n + sum_i Q_i u_i``. Returns ``(M (s,np,2,2), W (s,s,np,2), P (np,2,2), Q (s,np,2))``.
    """
    s, n_p = tab.stages, rk.size
    Aj = np.zeros((n_p, 2, 2))
    Aj[:, 0, 1] = 1.0
    Aj[:, 1, 0] = -rk
    Aj[:, 1, 1] = -rc
    e = np.array([0.0, 1.0])
    M = np.zeros((s, n_p, 2, 2))
    W = np.zeros((s, s, n_p, 2))
    kM = np.zeros((s, n_p, 2, 2))  # stage derivative k_i = kM_i z_n + sum_l kW_il u_l + e u_i
    kW = np.zeros((s, s, n_p, 2))
    eye = np.broadcast_to(np.eye(2), (n_p, 2, 2))
    for i in range(s):
        M[i] = eye + dt * np.einsum("l,ljab->jab", tab.A[i, :i], kM[:i]) if i else eye
        for l in range(i):
            W[i, l] = dt * (np.einsum("m,mjb->jb", tab.A[i, l + 1 : i], kW[l + 1 : i, l]) + tab.A[i, l] * e)
        kM[i] = Aj @ M[i]
        for l in range(i):
            kW[i, l] = np.einsum("jab,jb->ja", Aj, W[i, l])
    P = eye + dt * np.einsum("i,ijab->jab", tab.b, kM)
    Q = np.zeros((s, n_p, 2))
    for l in range(s):
        Q[l] = dt * (np.einsum("i,ijb->jb", tab.b[l + 1 :], kW[l + 1 :, l]) + tab.b[l] * e)
    return M, W, P, Q


def segment_points(c: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """The distinct input times of one output interval of ``stride`` steps, in steps from its
    start (sorted, both ends included), and the point each ``(step, stage)`` reads.

    Stages with equal times share a point (Butcher's RK6 has 7 stages but 4 new times per step;
    a step's ``c = 1`` is the next step's ``c = 0``)."""
    c = np.asarray(c, dtype=float)
    when = np.arange(stride)[:, None] + c[None, :]
    key = np.round(when * 2**20).astype(np.int64)  # equal times, whatever their last bits
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    return when.ravel()[first], inverse.reshape(stride, c.size).astype(np.int64)


@njit(cache=True, nogil=True)
def _apply_A(MK, MC, X, out):
    """``out = A X`` for ``A = [[0, I], [-MK, -MC]]`` and ``X`` of shape ``(2n, cols)``."""
    n = MK.shape[0]
    cols = X.shape[1]
    for i in range(n):
        for j in range(cols):
            out[i, j] = X[n + i, j]
    # each entry's sum runs over k in order; k outside the column loop keeps that order and
    # makes the innermost loop contiguous (vectorised): the same numbers, a third of the time.
    # Two rows a pass share the loads of X's rows (a tenth of the step maps' time; four gain no more)
    i = 0
    while i < n:
        two = i + 1 < n
        row0 = out[n + i]
        row1 = out[n + i + 1] if two else out[n + i]
        for j in range(cols):
            row0[j] = 0.0
        if two:
            for j in range(cols):
                row1[j] = 0.0
        for k in range(n):
            a0, c0 = MK[i, k], MC[i, k]
            xk, xv = X[k], X[n + k]
            if two:
                a1, c1 = MK[i + 1, k], MC[i + 1, k]
                for j in range(cols):
                    x = xk[j]
                    v = xv[j]
                    row0[j] -= a0 * x + c0 * v
                    row1[j] -= a1 * x + c1 * v
            else:
                for j in range(cols):
                    row0[j] -= a0 * xk[j] + c0 * xv[j]
        i += 2


@njit(cache=True, nogil=True)
def _padded(count):
    return -(-count // 8) * 8


@njit(cache=True, nogil=True)
def _apply_A_to_identity(MK, MC, out) -> bool:
    """``out = A I``: the numbers :func:`_apply_A` gives for ``X = I``, in O(n^2). Each entry's
    sum there has one term ``a 1 + c 0`` or ``a 0 + c 1`` that can be nonzero and adds only
    signed zeros besides, which leave it unchanged, so it is ``-a`` (``-c``), and ``+0`` where
    that is zero. Infinities and NaNs make the zero terms NaN: then False, out untouched."""
    n = MK.shape[0]
    for i in range(n):
        for k in range(n):
            if not (np.isfinite(MK[i, k]) and np.isfinite(MC[i, k])):
                return False
    for i in range(n):
        for j in range(2 * n):
            out[i, j] = 1.0 if j == n + i else 0.0
    for i in range(n):
        row = out[n + i]
        for j in range(n):
            a, c = MK[i, j], MC[i, j]
            row[j] = -a if a != 0.0 else 0.0
            row[n + j] = -c if c != 0.0 else 0.0
    return True


@njit(cache=True, nogil=True)
def _stage_matrices(MK0, MC0, kt, ct, mb, b, db, xv, extra, MK, MC, v):
    n = MK0.shape[0]
    for k in range(n):  # the row's factors, once (the same products as inside the loop)
        v[k] = kt * b[k] + ct * db[k]
    for i in range(n):
        m, cm = mb[i], ct * mb[i]
        for k in range(n):
            MK[i, k] = MK0[i, k] + m * v[k]
            MC[i, k] = MC0[i, k] + cm * b[k]
    if extra:  # residual pairs: the tyre force's velocity gradient beyond C b
        for i in range(n):
            for k in range(n):
                MC[i, k] += mb[i] * xv[k]


@njit(cache=True, nogil=True)
def _add_strut(ms, us, dk, dc, MK, MC):
    """A strut stiffness ``dk`` and damping ``dc`` beyond the twin's, along ``s = u_s . q``:
    ``M^-1 u_s u_s^T`` times each (the statistical linearisation's coefficients)."""
    n = ms.size
    for i in range(n):
        for k in range(n):
            MK[i, k] += dk * ms[i] * us[k]
            MC[i, k] += dc * ms[i] * us[k]


@njit(cache=True, nogil=True)
def segment_maps(A, bw, dt, point, n_points, MK0, MC0, kt, ct, mb, b, db, xv, extra, ms, us, dk, dc, strut):
    """The composed step maps of every output interval (:func:`segment_maps_into`, new arrays)."""
    n_seg, _, _, n = mb.shape
    R = np.empty((n_seg, 2 * n, 2 * n))
    G = np.empty((n_seg, 2 * n, n_points))
    segment_maps_into(A, bw, dt, point, n_points, MK0, MC0, kt, ct, mb, b, db, xv, extra, ms, us, dk, dc, strut, R, G)
    return R, G


@njit(cache=True, nogil=True)
def segment_maps_into(A, bw, dt, point, n_points, MK0, MC0, kt, ct, mb, b, db, xv, extra, ms, us, dk, dc, strut, R, G):
    """The composed step maps of every output interval, written into ``R`` and ``G``.

    Parameters
    ----------
    A, bw : tableau matrix (s, s) and weights (s,)
    dt : step (s)
    point : (stride, s) int, the interval point each stage reads (:func:`segment_points`)
    n_points : number of distinct points per interval
    MK0, MC0 : ``M^-1 K_0``, ``M^-1 C_0`` (n, n), the contact-free parts
    kt, ct : (n_seg, stride, s): tyre stiffness and damping at every stage time
    mb, b, db : (n_seg, stride, s, n): ``M^-1 d`` (the tyre force's direction), ``b`` and
        ``db/dt`` at every stage time
    xv, extra : (n_seg, stride, s, n) the residual pairs' velocity gradient, read if ``extra``
    ms, us, dk, dc, strut : ``M^-1 u_s`` and ``u_s`` (n,), and (n_seg, stride, s) a strut
        stiffness and damping beyond the model's along ``s = u_s . q``, read if ``strut``

    Returns
    -------
    R : (n_seg, 2n, 2n), G : (n_seg, 2n, n_points), overwritten with
    ``y(t_{k+1}) = R[k] y(t_k) + G[k] @ u(points of interval k)``.
    """
    n_seg, stride, s, n = mb.shape
    N = 2 * n
    # Rows padded with zeros to a multiple of 8 entries: the vectorised loops over them then
    # have no scalar remainder (22 entries cost more than 24). Every entry's operations and
    # their order are as unpadded; the padding never enters a sum.
    NP = _padded(N)
    W = _padded(N + s - 1)  # a stage's state columns, then its input columns (l < i)
    G[:, :, :] = 0.0
    MK = np.empty((n, n))
    MC = np.empty((n, n))
    KY = np.zeros((s, N, W))  # stage derivative maps: of the state (:N), of the inputs l < i (N + l)
    KU = np.zeros((s, s, N))  # ... of the stage inputs: KU[i, l]
    X = np.zeros((N, W))  # [P | the input columns Q_l, l < i]: a stage's operand, all at once
    Q = np.empty(N)
    v = np.empty(n)
    g = np.zeros(NP)
    T = np.zeros((N, NP))  # the map from the end of step m to the interval's end, transposed
    T2 = np.zeros((N, NP))
    Rm = np.zeros((N, NP))
    for k in range(n_seg):
        T[:, :] = 0.0
        for r in range(N):
            T[r, r] = 1.0
        for m in range(stride - 1, -1, -1):
            for i in range(s):
                _stage_matrices(
                    MK0,
                    MC0,
                    kt[k, m, i],
                    ct[k, m, i],
                    mb[k, m, i],
                    b[k, m, i],
                    db[k, m, i],
                    xv[k, m, i] if extra else xv[0, 0, 0],
                    extra,
                    MK,
                    MC,
                    v,
                )
                if strut:
                    _add_strut(ms, us, dk[k, m, i], dc[k, m, i], MK, MC)
                # stage state Y_i = P y + sum_l Q_l u_l; P = I at the first stage, which has no
                # inputs yet (a quarter of rk4's stage products skipped, with the same numbers)
                if not (i == 0 and _apply_A_to_identity(MK, MC, KY[i])):
                    for r in range(N):  # (columns N to NP: overwritten below, or never read)
                        for cc in range(NP):
                            X[r, cc] = 1.0 if r == cc else 0.0
                    for j in range(i):
                        a = dt * A[i, j]
                        if a != 0.0:
                            for r in range(N):
                                for cc in range(NP):
                                    X[r, cc] += a * KY[j, r, cc]
                    # the columns l < i beside P: each column's numbers as alone
                    for r in range(N):
                        for l in range(i):
                            acc = 0.0
                            for j in range(l, i):
                                acc += dt * A[i, j] * KU[j, l, r]
                            X[r, N + l] = acc
                    _apply_A(MK, MC, X, KY[i])
                    for l in range(i):
                        for r in range(N):
                            KU[i, l, r] = KY[i, r, N + l]
                for r in range(N):
                    KU[i, i, r] = 0.0
                for r in range(n):
                    KU[i, i, n + r] = mb[k, m, i, r]
                for l in range(i + 1, s):
                    for r in range(N):
                        KU[i, l, r] = 0.0
            # the step: R_m = I + dt sum_i b_i KY_i ; g_l = dt sum_i b_i KU[i, l]
            for r in range(N):  # (columns N to NP never read)
                for cc in range(NP):
                    Rm[r, cc] = 1.0 if r == cc else 0.0
                for i in range(s):  # per entry the same order over i (see _apply_A)
                    w = dt * bw[i]
                    for cc in range(NP):
                        Rm[r, cc] += w * KY[i, r, cc]
            for l in range(s):
                p = point[m, l]
                for r in range(N):
                    acc = 0.0
                    for i in range(l, s):
                        acc += dt * bw[i] * KU[i, l, r]
                    Q[r] = acc
                # G[k, :, p] += (T Q): each entry's sum over j in order, all entries at once
                # (a vectorised loop, where a dot product per entry is one serial chain of adds)
                for r in range(NP):
                    g[r] = 0.0
                for j in range(N):
                    w = Q[j]
                    Tj = T[j]
                    for r in range(NP):
                        g[r] += Tj[r] * w
                for r in range(N):
                    G[k, r, p] += g[r]
            for cc in range(N):  # T <- T R_m, transposed: per entry the same order over j
                row = T2[cc]
                for r in range(NP):
                    row[r] = 0.0
                for j in range(N):
                    w = Rm[j, cc]
                    Tj = T[j]
                    for r in range(NP):
                        row[r] += Tj[r] * w
            T, T2 = T2, T
        for r in range(N):
            for cc in range(N):
                R[k, r, cc] = T[cc, r]


def interval_maps(model, tab, grid, workers: int = 1, linearised=None):
    """The composed step maps of ``model``'s input-linear system over every output interval of
    ``grid`` with the tableau ``tab``: ``y(t_{k+1}) = R[k] y(t_k) + G[k] @ u(point_t[k])``.

    ``linearised``: a statistical linearisation's coefficients at every stage time, ``(gain,
    dk, dc, u_s)``: the tyre's stiffness and damping times ``gain`` (n_seg, stride, s) and a strut
    stiffness ``dk`` and damping ``dc`` beyond the model's along ``s = u_s . q`` (or None).

    Returns ``(R (n_seg, 2n, 2n), G (n_seg, 2n, P), point_t (n_seg, P))``: the inputs
    ``u = K h + C h'`` (:meth:`~mcsim.model.coupled.AircraftRunwayModel.tyre_coefficients` at the same
    times) are read at the ``P`` distinct stage times of each interval
    (:func:`segment_points`). Intervals are split across ``workers`` threads (the kernel releases
    the GIL; each interval's maps are computed alone, so the split does not change them).
    """
    n = model.n
    dt, stride, n_steps = grid.dt, grid.stride, grid.n_steps
    n_seg = n_steps // stride
    offs, point = segment_points(tab.c, stride)
    P = offs.size
    start = np.arange(n_seg) * stride
    stage_t = (start[:, None, None] + np.arange(stride)[None, :, None] + tab.c[None, None, :]) * dt
    point_t = (start[:, None] + offs[None, :]) * dt
    # the same model object (mcsim.engine.preparation.model_of holds one per case), tableau and
    # grid: the same inputs, so the same maps, found without computing them
    same = (tab.A.tobytes(), tab.b.tobytes(), tab.c.tobytes(), float(dt), int(stride), int(n_steps))
    keep = linearised is None and n_seg * 2 * n * (2 * n + P) * 8 <= _KEEP_BYTES  # (eqlin's never repeat)
    with _maps_lock:
        kept = _maps_kept[0] if _maps_kept and keep else None
    if kept is not None and kept.model is model and kept.same == same:
        return kept.R.copy(), kept.G.copy(), point_t
    kt, ct = model.tyre_coefficients(stage_t)  # (n_seg, stride, s): residual flexibility varies them
    b, db = model.contact_vector(stage_t)
    mb = np.ascontiguousarray(model.tyre_input(stage_t))
    extra = model.residual_pairs is not None
    xv = np.ascontiguousarray(model.tyre_velocity_extra(stage_t)) if extra else np.zeros((1, 1, 1, 1))
    A0 = model.contact_free_state_space().A
    MK0, MC0 = np.ascontiguousarray(-A0[n:, :n]), np.ascontiguousarray(-A0[n:, n:])
    cuts = np.linspace(0, n_seg, max(1, workers) + 1).astype(int)
    strut = linearised is not None
    ms = us = np.zeros(n)
    dk = dc = np.zeros((1, 1, 1))
    if strut:
        gain, dk, dc, us = linearised
        kt, ct = kt * gain, ct * gain
        if extra:
            xv = xv * gain[..., None]
        us = np.ascontiguousarray(us, dtype=float)
        ms = model.mass_inv @ us
        dk, dc = np.ascontiguousarray(dk, dtype=float), np.ascontiguousarray(dc, dtype=float)

    R = np.empty((n_seg, 2 * n, 2 * n))
    G = np.empty((n_seg, 2 * n, P))

    def part(a, z):  # intervals [a, z) into their rows of R and G (no parts to join after)
        segment_maps_into(
            tab.A,
            tab.b,
            dt,
            point,
            P,
            MK0,
            MC0,
            kt[a:z],
            ct[a:z],
            mb[a:z],
            b[a:z],
            db[a:z],
            xv[a:z] if extra else xv,
            extra,
            ms,
            us,
            dk[a:z] if strut else dk,
            dc[a:z] if strut else dc,
            strut,
            R[a:z],
            G[a:z],
        )

    # an equal system of another model (a case's random part): by a digest of every input, made
    # inside keeping_maps() and where the kept maps have one to compare
    digest = None
    if keep and (_keepers > 0 or (kept is not None and kept.digest is not None)):
        digest = _maps_key(tab.A, tab.b, dt, point, P, MK0, MC0, kt, ct, mb, b, db, xv, extra, ms, us, dk, dc, strut)
        if kept is not None and kept.digest == digest:
            return kept.R.copy(), kept.G.copy(), point_t
    if workers > 1:
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(part, cuts[:-1], cuts[1:]))
    else:
        part(0, n_seg)
    if keep:
        entry = _KeptMaps(model, same, digest if _keepers > 0 else None, R.copy(), G.copy())
        with _maps_lock:
            _maps_kept[:] = [entry]
    return R, G, point_t


# The last maps made (segment_maps is a pure function: equal inputs give equal maps), found
# again by their model object, tableau and grid (plans of one case differing in seed or N), and
# inside keeping_maps() by a digest of every input: validate's Monte Carlo and its
# integrator-bias pem compose the same rk4 maps of the same system (the case, and its random
# part without loads, another model), 0.3-0.5 s each on taxi-60, as do a run's control twin and
# its reference pem. The digest costs 0.05 s on a landing, so it is made only there. One entry,
# copied in and out (no caller can change it), and only maps of at most _KEEP_BYTES (taxi-60's
# are 18 MiB, a 40-s landing's 37 MiB), so a plan near the engine's 256-MB map budget does not
# hold them twice.
_KEEP_BYTES = 128 * 2**20
_maps_kept: list = []  # [_KeptMaps] or []
_maps_lock = threading.Lock()
_keepers = 0  # keeping_maps() blocks open, in any thread (the maps are made on worker threads)


class _KeptMaps(NamedTuple):
    model: object  # held, so no other model takes its id
    same: tuple  # the tableau and the grid
    digest: bytes | None
    R: np.ndarray
    G: np.ndarray


@contextlib.contextmanager
def keeping_maps():
    """Maps made inside the block can be found by a later request for an equal system of another
    model (validate: its Monte Carlo's are its integrator-bias pem's; a run's control twin's are
    its reference's), inside the block or after it, until other maps are made."""
    global _keepers
    with _maps_lock:
        _keepers += 1
    try:
        yield
    finally:
        with _maps_lock:
            _keepers -= 1


def forget_kept_maps() -> None:
    """Drop the kept maps (benchmarks timing a preparation as a fresh process pays it)."""
    with _maps_lock:
        _maps_kept.clear()


def _maps_key(*inputs) -> bytes:
    h = hashlib.sha256()  # with the CPU's SHA instructions twice blake2b's rate: 0.03 s on taxi-60
    for v in inputs:
        a = np.ascontiguousarray(v)
        h.update(f"{a.dtype.str}{a.shape};".encode())
        h.update(a.data)
    return h.digest()


@njit(cache=True, nogil=True)
def pseudo_inputs(x, groups, root, out):
    """Rows ``2p`` and ``2p + 1`` of ``out`` (2P, J) complex: ``r_j exp(i W_j x_p)`` and
    ``i W_j r_j exp(i W_j x_p)`` for weights ``r_j`` and nodes ``W_j`` given as consecutive
    uniform groups, ``groups[g] = (W0, dW, count)``: ``W0 + m dW``, ``m < count``.

    Each run of 64 nodes starts from a direct ``exp`` and multiplies it by the powers
    ``exp(i m dW x_p)``, ``m < 64`` (independent products, so they vectorise; error some 64 ulp)."""
    run = 64
    powers = np.empty(run, dtype=np.complex128)
    for p in range(x.size):
        xp = x[p]
        col = 0
        for g in range(groups.shape[0]):
            W0, dW, count = groups[g, 0], groups[g, 1], int(groups[g, 2])
            step = np.exp(1j * dW * xp)
            powers[0] = 1.0
            for m in range(1, run):
                powers[m] = powers[m - 1] * step
            for m0 in range(0, count, run):
                base = np.exp(1j * (W0 + m0 * dW) * xp)
                for m in range(min(run, count - m0)):
                    j = col + m0 + m
                    v = root[j] * (base * powers[m])
                    out[2 * p, j] = v
                    out[2 * p + 1, j] = (1j * (W0 + (m0 + m) * dW)) * v
            col += count
