"""Monte Carlo by composed maps: one matrix product per output interval and realisation.

With linear contact the response is the deterministic response (mean profile, loads, the
initial state: the same for every realisation) plus the response of the input-linear system to
the realisation's roughness, from rest. Over each output interval the fixed-step tableau applied
to that system is a linear map of the state and of the inputs at the stage times
(:func:`mcsim.kernels.step_maps.interval_maps`); the inputs ``u = K_us h + C_us V h'`` are linear in the
few trace values ``(h_j, h'_j)`` the Hermite interpolation reads in that interval, so

    x(t_{k+1}) = R_k x(t_k) + M_k d_k,      y(t_k) = mean(t_k) + C_k x(t_k) + D_k d_k,

with ``M_k = G_k H_k``. The maps are shared by all realisations and cost nothing per
realisation; a realisation then costs one ``N x N`` and one ``N x 2w`` product per output
interval instead of ``stride`` Runge-Kutta steps. Where the system changes with time the maps
are the tableau's step maps composed, so the numbers are the tableau's solution, as the stage
kernel gives them, to rounding (the discretisation and its bias are the same); where it does not
(frozen coupling at constant speed, ``model.time_invariant``) they are the exact matrix
exponential (:func:`exact_interval_maps`).

The stage kernel stays for unilateral contact, adaptive methods, barriers counted at every step
(:mod:`mcsim.ensemble.barriers`) and large states (dense maps cost ``N^2`` per interval);
:func:`choose_propagation` picks, and the plan and the result file record the choice.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from math import comb, factorial

import numpy as np
from scipy.linalg import expm

from ..kernels import ComposedMaps, input_maps, window_rows
from ..kernels.step_maps import interval_maps, segment_points
from ..model.channels import output_map

__all__ = ["PROPAGATIONS", "MAPS_MAX_STATE", "MAPS_MAX_BYTES", "maps_bytes", "choose_propagation", "composed_maps"]

PROPAGATIONS = ("auto", "maps", "stages")
MAPS_MAX_STATE = 160  # states; beyond, N^2 per interval costs more than the O(n_p) stage kernel
MAPS_MAX_BYTES = 256e6  # the maps of one plan, held by every worker process
_WINDOW = 8  # trace values an interval reads, about (for the estimate)


def maps_bytes(n_state: int, n_intervals: int, n_channels: int) -> float:
    """About the memory of a plan's maps: ``R``, ``M`` per interval, ``C``, ``D`` per output."""
    return 8.0 * n_intervals * n_state * (n_state + _WINDOW) + 8.0 * (n_intervals + 1) * (n_channels + 1) * (n_state + _WINDOW)


def choose_propagation(
    requested: str,
    *,
    method_fixed: bool,
    contact: str,
    crossings,
    n_state: int,
    n_intervals: int = 0,
    n_channels: int = 0,
    gear: str = "linear",
) -> tuple[str, str]:
    """``(propagation, why)``: "maps" where they apply and were not refused, else "stages"."""
    reasons = []
    if not method_fixed:
        reasons.append("an adaptive method")
    if contact != "linear":
        reasons.append(f"{contact} contact")
    if gear != "linear":
        reasons.append(f"the {gear} strut (a nonlinear gear)")
    if crossings:
        reasons.append("barriers counted at every step")
    if n_state > MAPS_MAX_STATE:
        reasons.append(f"{n_state} states (dense maps beyond {MAPS_MAX_STATE})")
    elif maps_bytes(n_state, n_intervals, n_channels) > MAPS_MAX_BYTES:
        size = maps_bytes(n_state, n_intervals, n_channels) / 1e6
        reasons.append(f"maps of {size:.0f} MB for {n_intervals} output intervals (beyond {MAPS_MAX_BYTES / 1e6:.0f} MB)")
    if requested == "stages":
        return "stages", "asked for"
    if reasons:
        return "stages", "; ".join(reasons)
    return "maps", "linear contact, fixed step"


def _hermite_rows(x, V, x0: float, dx: float, nx: int):
    """Per point: the first trace index ``i0`` and the weights of ``(h[i0], h'[i0], h[i0+1],
    h'[i0+1])`` in ``h(x)`` and in ``V dh/dx`` (the kernel's ``_road``, term for term)."""
    u = (x - x0) / dx
    i0 = np.clip(np.floor(u).astype(np.int64), 0, nx - 2)
    s = u - i0
    s2, s3 = s * s, s * s * s
    w = np.stack([2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * dx, -2 * s3 + 3 * s2, (s3 - s2) * dx], axis=-1)
    dw = np.stack([(6 * s2 - 6 * s) / dx, 3 * s2 - 4 * s + 1, (-6 * s2 + 6 * s) / dx, 3 * s2 - 2 * s], axis=-1)
    return i0, w, dw * np.asarray(V)[..., None]


def _scatter(i0, first, width, weights):
    """``(..., 2 width)`` rows on the window ``[h[first..first+width), h'[...]]`` from per-point
    Hermite weights (heights at columns ``j``, slopes at ``width + j``)."""
    lead = weights.shape[:-1]
    j = np.ascontiguousarray(np.broadcast_to(i0 - first, lead), dtype=np.int64).reshape(-1)
    rows = window_rows(j, np.ascontiguousarray(weights, dtype=float).reshape(-1, 4), int(width))
    return rows.reshape(lead + (2 * width,))


def _cell_pieces(x_a: float, x_b: float, x0: float, dx: float, nx: int):
    """The stretches of ``[x_a, x_b]`` inside one trace cell: ``[(x_lo, x_hi, cell), ...]``."""
    if x_b <= x_a:
        cell = int(min(max(np.floor((x_a - x0) / dx), 0), nx - 2))
        return [(x_a, x_a, cell)]
    out = []
    x = x_a
    while x < x_b:
        cell = int(np.floor((x - x0) / dx + 1e-12))
        end = x0 + (cell + 1) * dx
        clipped = int(min(max(cell, 0), nx - 2))
        if cell < 0 or cell > nx - 2:  # beyond the trace the end cell's cubic continues
            end = x_b if cell > nx - 2 else min(x_b, x0)
        end = min(end, x_b)
        if end <= x:  # rounding at a boundary
            end = min(x_b, x + 1e-9 * dx)
        out.append((x, end, clipped))
        x = end
    return out


def _substitution(s_a: float, alpha: float) -> np.ndarray:
    """``T`` with ``sum_j c_j (s_a + alpha sigma)^j = sum_m (c @ T)_m sigma^m`` for cubics."""
    T = np.zeros((4, 4))
    for j in range(4):
        for m in range(j + 1):
            T[j, m] = comb(j, m) * s_a ** (j - m) * alpha**m
    return T


def exact_interval_maps(model, grid, sampler, first: np.ndarray, width: int):
    """``(R, M)`` of a time-invariant case by the exact matrix exponential: over each output
    interval the input ``u = K_us h + C_us V h'`` is a cubic in time on every stretch inside one
    trace cell, and Van Loan's augmented exponential ``expm([[A, b e_0^T], [0, S^T]] l)`` gives
    both ``exp(A l)`` and the input map of the polynomial basis ``tau^m / m!`` (``S`` the shift).
    No tableau: the random part is the linear system's solution to rounding."""
    case = model.case
    ss = model.state_space(0.0)
    A, b = ss.A, ss.tyre_input
    N = A.shape[0]
    kt, ct = model.tyre_coefficients(0.0)  # constant: R is too in a time-invariant case
    V = float(case.forward_speed(0.0))
    x0, dx, nx = float(sampler.x[0]), float(sampler.dx), int(sampler.n)
    aug = np.zeros((N + 4, N + 4))
    aug[:N, :N], aug[:N, N] = A, b
    aug[N:, N:] = np.diag(np.ones(3), -1).T
    # Hermite basis in s (h_i, h'_i, h_i+1, h'_i+1) as polynomial coefficients s^0..s^3
    basis = np.array([[1, 0, -3, 2], [0, dx, -2 * dx, dx], [0, 0, 3, -2], [0, 0, -dx, dx]], dtype=float)
    slope_basis = np.zeros_like(basis)  # d/ds of each, same layout
    slope_basis[:, :3] = basis[:, 1:] * np.arange(1, 4)
    fact = np.array([float(factorial(m)) for m in range(4)])  # sigma^m -> sigma^m / m! basis
    t = grid.t
    n_seg = t.size - 1
    R = np.empty((n_seg, N, N))
    M = np.zeros((n_seg, N, 2 * width))
    cache: dict = {}
    for k in range(n_seg):
        xa, xb = float(case.contact_position(t[k])), float(case.contact_position(t[k + 1]))
        pieces = _cell_pieces(xa, xb, x0, dx, nx) if V > 0 else [(xa, xa, int(min(max(np.floor((xa - x0) / dx), 0), nx - 2)))]
        after = np.eye(N)
        for lo, hi, cell in reversed(pieces):
            ell = (hi - lo) / V if V > 0 else float(t[k + 1] - t[k])
            key = round(ell, 15)
            if key not in cache:
                E = expm(aug * ell)
                cache[key] = (E[:N, :N], E[:N, N:])
            Phi, Gamma = cache[key]
            # u(sigma) on this stretch: s = s_a + alpha sigma
            s_a, alpha = (lo - x0) / dx - cell, V / dx
            P = np.zeros((4, 2 * width))
            j = cell - first[k + 1]
            shift = _substitution(s_a, alpha)  # s^j -> sigma^m coefficients
            u = (kt * basis + ct * (V / dx) * slope_basis) @ shift * fact  # rows: the 4 trace values
            for q, col in enumerate((j, width + j, j + 1, width + j + 1)):
                P[:, col] += u[q]
            M[k] += after @ Gamma @ P
            after = after @ Phi
        R[k] = after
    return R, M


def composed_maps(model, names, tab, grid, sampler, response, workers: int = 1) -> ComposedMaps:
    """The :class:`~mcsim.kernels.ComposedMaps` of ``model`` for ``names`` on ``grid``.

    ``response`` is the deterministic response's ``(channels (n_out, n_ch), tyre force
    (n_out,))`` (the stage kernel with no roughness), or a future of it, read last so that it
    can be computed meanwhile: the tyre force is the maps' last row. Time-invariant cases get
    the exact maps (:func:`exact_interval_maps`), the others the tableau's composed step maps.
    """
    exact = bool(model.time_invariant)  # one system matrix: the exact exponential
    offs, _ = segment_points(tab.c, grid.stride)  # interval_maps' point times, the same numbers
    point_t = (np.arange(grid.n_steps // grid.stride)[:, None] * grid.stride + offs[None, :]) * grid.dt
    with ThreadPoolExecutor(1) as side:
        # the step maps (their own threads, no GIL) while this thread builds everything else
        # from the grid and the model: only M = G H waits for them
        maps = None if exact else side.submit(interval_maps, model, tab, grid, workers)
        return _composed(model, names, grid, sampler, response, exact, point_t, maps)


def _composed(model, names, grid, sampler, response, exact, point_t, maps) -> ComposedMaps:
    case = model.case
    x0, dx, nx = float(sampler.x[0]), float(sampler.dx), int(sampler.n)
    kt, ct = (np.asarray(v)[..., None] for v in model.tyre_coefficients(point_t))  # per point
    # trace points read by each interval's stages, and by each output
    i_pts, w_pts, dw_pts = _hermite_rows(case.contact_position(point_t), case.forward_speed(point_t), x0, dx, nx)
    t_out = grid.t
    i_out, w_out, dw_out = _hermite_rows(case.contact_position(t_out), case.forward_speed(t_out), x0, dx, nx)
    first = np.empty(t_out.size, dtype=np.int64)
    first[0] = i_out[0]
    first[1:] = np.minimum(i_pts.min(axis=1), i_out[1:])  # an interval's window holds its end too
    last = np.empty_like(first)
    last[0] = i_out[0] + 1
    last[1:] = np.maximum(i_pts.max(axis=1), i_out[1:]) + 1
    width = int(np.max(last - first)) + 1
    if exact:
        R, M = exact_interval_maps(model, grid, sampler, first, width)
    else:
        H = _scatter(i_pts, first[1:, None], width, kt * w_pts + ct * dw_pts)  # (n_seg, P, 2 width): u at the points
    hw = _scatter(i_out, first, width, w_out)  # h_c at each output, (n_out, 2 width)
    hdw = _scatter(i_out, first, width, dw_out)  # its rate
    rows_names = list(names) + ["tyre.force"]  # the channels, and the tyre force for lift-off
    C, Dh, Eh = output_map(model, t_out, rows_names).state_space_over_time(model, t_out)
    D = Dh[:, :, None] * hw[:, None, :] + Eh[:, :, None] * hdw[:, None, :]
    # each row's columns: the union of its nonzero entries over the run
    used = np.any(C != 0.0, axis=0)
    ncols = used.sum(axis=1).astype(np.int64)
    K = max(1, int(ncols.max()))
    cols = np.zeros((len(rows_names), K), dtype=np.int64)
    Cv = np.zeros((t_out.size, len(rows_names), K))
    for c in range(len(rows_names)):
        idx = np.flatnonzero(used[c])
        cols[c, : idx.size] = idx
        Cv[:, c, : idx.size] = C[:, c, idx]
    if not exact:
        R, G, _ = maps.result()
        M = input_maps(G, H)  # np.einsum("kNp,kpq->kNq", G, H), the same numbers
    mean, tyre_mean = response.result() if hasattr(response, "result") else response
    return ComposedMaps(
        R=np.ascontiguousarray(R),
        M=np.ascontiguousarray(M),
        first=first,
        cols=cols,
        ncols=ncols,
        C=Cv,
        D=np.ascontiguousarray(D),
        mean=np.ascontiguousarray(np.column_stack([mean, tyre_mean])),
        trace_grid=np.array([x0, dx, float(nx)]),
    )
