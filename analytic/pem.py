"""The pseudo-excitation method (conventions §7): exact second moments for any motion, the
moving (time-varying) coupling, uniformly modulated profiles and every PSD of :mod:`mcsim.case.psd`.

For each wavenumber node ``W`` the deterministic linear system is driven from rest by the
pseudo-excitation ``e(x) exp(i W x)`` felt along ``x_c(t)`` (with its exact slope for the tyre
damper); for a real linear system ``|Y(W, t)|^2 = Y_cos^2 + Y_sin^2`` and

    Var y(t) = int_{-inf}^{inf} Phi(W) |Y(W, t)|^2 dW = 2 int_0^{W_max} Phi(W) |Y(W, t)|^2 dW.

**Nodes** (Gaussian PSD; ISO 8608 and tabulated PSDs: :func:`_gauss_legendre_levels`). The
trapezoid rule on ``[0, W_max]``. ``Y(W, t)`` is the Fourier transform of a
function of position supported on the stretch ``D`` the contact has travelled, so
``Phi |Y|^2`` transforms to a function supported within ``D + L`` (``L``: the reach of the
roughness correlation) and, by Poisson's summation formula, the trapezoid rule is exact to the
correlation's tail once the spacing is below ``2 pi / (D + L)``. The first level takes that
spacing; nested levels then halve it, reusing every earlier node, until no channel's variance
history changes by more than ``rtol`` of its peak (normally one halving, which confirms it).

**Integration.** The responses are the engine's Runge-Kutta solution (Butcher's sixth-order
method at the case's step by default: some 3e-6 of the variances on taxi-60). Two equivalent
ways, chosen by the state size:

* ``"maps"`` (up to :data:`MAPS_MAX_STATE` states): the tableau's step maps composed over each
  output interval (:mod:`mcsim.kernels.step_maps`) propagate every node at once by matrix products,
  and the state second moments ``sum_j w_j Re(Z_j Z_j^H)`` give all channel variances and
  covariances. Inputs are evaluated exactly at the stage times.
* ``"runs"``: each node is two runs of the engine's kernel (cos and sin traces on a fine grid,
  read by its Hermite interpolation), O(n_p) per step, for large runway-mode counts.

The mean is the deterministic response to the mean profile, the loads and the initial state,
integrated by the engine's kernel with the same tableau.
"""

from __future__ import annotations

import dataclasses
import math
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from threadpoolctl import threadpool_limits

from mcsim.case.config import Case, GaussianPSD, case_to_toml
from mcsim.case.psd import Envelope, psd_model
from mcsim.engine import deterministic_response, integrate, make_plan, worker_inputs
from mcsim.kernels.step_maps import interval_maps, pseudo_inputs
from mcsim.kernels.tableaus import FIXED_METHODS
from mcsim.model.channels import default_channels, output_map, parse_pairs
from mcsim.model.coupled import build_model, linear_twin
from mcsim.support.blas import with_pinned_blas
from mcsim.support.errors import MCSimError
from mcsim.support.io import provenance

from .result import AnalyticResult

__all__ = ["pem_statistics", "deterministic_mean", "PseudoExcitation", "MAPS_MAX_STATE", "NODE_PROPAGATIONS"]

MAPS_MAX_STATE = 160  # beyond, the dense maps cost more than O(n_p) runs
NODE_PROPAGATIONS = ("auto", "maps", "runs")
_NODE_BLOCK = 1024  # nodes propagated together by "maps" (memory ~ 40 kB per node)
_NODE_SHARES = 2  # node shares summed apart and added last: fixed, so pem's numbers do not depend on the threads
_ROWS_KEPT = 4  # output rows of the last few (model, channels, grid, envelope): validate's
_rows_cache: dict = {}  # reference and bias runs share them (one output map per time: seconds)


class PseudoExcitation:
    """Stands in for the profile sampler: "trace" ``2j`` is ``e cos(W_j x)``, ``2j + 1`` is
    ``e sin(W_j x)``, with exact slopes, on a grid fine enough for the largest node."""

    def __init__(self, W, envelope: Envelope, x_start: float, x_end: float, dx: float):
        self.W = np.asarray(W, dtype=float)
        self.envelope = envelope
        self.dx = dx
        self.n = int(math.ceil((x_end - x_start) / dx - 1e-9)) + 1
        self.x = x_start + dx * np.arange(self.n)

    def sample(self, indices, seed):
        idx = np.asarray(indices)
        W = self.W[idx // 2][:, None]
        phase = W * self.x[None, :]
        cos, sin = np.cos(phase), np.sin(phase)
        odd = (idx % 2 == 1)[:, None]
        h0 = np.where(odd, sin, cos)
        dh0 = np.where(odd, W * cos, -W * sin)
        e, de = self.envelope(self.x)
        return e * h0, de * h0 + e * dh0


def _runs(case: Case, channels, n_real: int, dt: float, method: str = "rk4"):
    """A plan for the engine's stage kernel (its traces are replaced by pseudo-excitations on
    their own grid, which composed maps, built for the sampler's grid, would not read)."""
    c = dataclasses.replace(case, dt=dt)
    return make_plan(c, n=max(2, n_real), seed=0, block=64, channels=channels, method=method, propagation="stages")


def _mean_plan(case: Case, names, output_dt=None, step_divisor: int = 1, integrator: str = "rk6"):
    """The plan of :func:`deterministic_mean`, prepared (its model and arrays made here)."""
    flat = dataclasses.replace(
        case, profile=dataclasses.replace(case.profile, psd=GaussianPSD(A_r=0.0, k_r=1.0))
    )  # no roughness, whatever the case's PSD
    plan = _runs(flat, list(names), 2, case.dt / step_divisor, integrator)
    if output_dt is not None:
        plan = dataclasses.replace(plan, output_dt=float(output_dt))
    worker_inputs(plan)
    return plan


def deterministic_mean(case: Case, names, *, output_dt=None, step_divisor: int = 1, integrator: str = "rk6") -> np.ndarray:
    """The mean response for any motion and coupling: the full deterministic model (mean profile,
    loads, initial state) without roughness, by the engine's stage kernel (``integrator`` at
    ``dt / step_divisor``; :func:`mcsim.engine.deterministic_response`). The case's PSD is set to
    zero so that the plan draws no warning about resolving a roughness it does not read.
    Returns ``(n_ch, n_t)`` on the engine's output grid."""
    return deterministic_response(_mean_plan(case, names, output_dt, step_divisor, integrator)).T.copy()


# ------------------------------------------------------------------------------------------
# two ways of integrating a batch of nodes; each returns, for node weights w_j (psd and
# quadrature weight included), sum_j w_j Re(y_a conj y_b) as
# (variances (n_ch, n_out), pair covariances (n_pairs, n_out), two-time (n_pairs2, n_c, n_c))


class _RunsNodes:
    """Each node as two runs (cos, sin) of the engine's kernel."""

    def __init__(self, lin_case, names, dt, integrator, output_dt, sampler, envelope, W_max, workers, cov_rows, cov2_rows, coarse):
        self.args = (lin_case, names, dt, integrator, output_dt)
        self.sampler = sampler
        self.dx = min(self.sampler.dx, math.pi / (8.0 * W_max))
        self.envelope, self.workers = envelope, workers
        self.cov_rows, self.cov2_rows, self.coarse = cov_rows, cov2_rows, coarse

    def __call__(self, W, w):
        lin_case, names, dt, integrator, output_dt = self.args
        plan = _runs(lin_case, names, 2 * len(W), dt, integrator)
        if output_dt is not None:
            plan = dataclasses.replace(plan, output_dt=float(output_dt))
        inp = worker_inputs(plan)
        exc = PseudoExcitation(W, self.envelope, self.sampler.x[0], self.sampler.x[-1], self.dx)
        inp = dataclasses.replace(inp, sampler=exc, q0=np.zeros_like(inp.q0), qd0=np.zeros_like(inp.qd0))
        n_real = 2 * len(W)
        blocks = [np.arange(a, min(n_real, a + plan.block)) for a in range(0, n_real, plan.block)]
        cov_rows, cov2_rows, coarse = self.cov_rows, self.cov2_rows, self.coarse

        def reduce(idx):  # memory: one block per thread whatever the node count
            Y = integrate(plan, idx, inp)[0]
            c, s = Y[:, :, 0::2], Y[:, :, 1::2]  # blocks hold whole (cos, sin) pairs
            wb = w[idx[0] // 2 : idx[0] // 2 + c.shape[2]]
            power = np.einsum("ocj,j->co", c * c + s * s, wb)
            cross = np.array([np.einsum("oj,j->o", c[:, a] * c[:, b] + s[:, a] * s[:, b], wb) for a, b in cov_rows])
            two = np.array(
                [
                    np.einsum("ij,kj,j->ik", c[coarse, a], c[coarse, b], wb) + np.einsum("ij,kj,j->ik", s[coarse, a], s[coarse, b], wb)
                    for a, b in cov2_rows
                ]
            )
            return power, cross.reshape(len(cov_rows), Y.shape[0]), two.reshape(len(cov2_rows), coarse.size, coarse.size)

        with ThreadPoolExecutor(max_workers=self.workers) as pool:
            parts = list(pool.map(reduce, blocks))
        return tuple(np.sum([p[i] for p in parts], axis=0) for i in range(3))  # fixed order


class _ComposedNodes:
    """All nodes of a batch through the composed step maps (:mod:`mcsim.kernels.step_maps`), in blocks
    of nodes on parallel threads (single-threaded BLAS each: the products are small)."""

    def __init__(
        self, model, names, tab, inputs, envelope, cov_rows, cov2_rows, coarse, workers, linearised=None, point_gain=None, rows=None
    ):
        """``linearised``, ``point_gain``: a statistical linearisation's coefficients at every stage
        time (:func:`mcsim.kernels.step_maps.interval_maps`) and its tyre gain at the interval
        points (the inputs pass through the tyre), or None. ``rows``: the output rows ``L`` of an
        earlier instance on the same model, grid and channels (they do not depend on the maps)."""
        case = model.case
        N = 2 * model.n
        dt, stride, n_steps = inputs.grid.dt, inputs.grid.stride, inputs.grid.n_steps
        n_seg = n_steps // stride
        t_out = np.arange(n_seg + 1) * stride * dt
        with ThreadPoolExecutor(1) as side:  # the output rows (NumPy) beside the maps' threads (Numba, no GIL)
            future = side.submit(self._cached_rows, model, names, t_out, envelope) if rows is None else None
            R, G, point_t = interval_maps(model, tab, inputs.grid, workers, linearised)
            L = rows if future is None else future.result()
        kt, ct = model.tyre_coefficients(point_t)  # (n_seg, P): residual flexibility varies them
        if point_gain is not None:
            kt, ct = kt * point_gain, ct * point_gain
        P = point_t.shape[1]
        # input u = K_us h + C_us h' with h = e E, h' = V (e' + i W e) E, E = exp(i W x_c):
        # one product per interval, [y; E_0; iW E_0; E_1; ...] -> y at its end
        x = case.contact_position(point_t)
        V = case.forward_speed(point_t)
        e, de = envelope(x)
        M = np.zeros((n_seg, N, N + 2 * P))
        M[:, :, :N] = R
        M[:, :, N::2] = G * (kt * e + ct * V * de)[:, None, :]
        M[:, :, N + 1 :: 2] = G * (ct * V * e)[:, None, :]
        self.M, self.x, self.x_end = M, np.ascontiguousarray(x), np.array([x[-1, -1]])
        # outputs y = L [y; E; i W E] at each output time (t = 0 and the interval ends): L above
        self.L, self.N, self.P = L, N, P
        self.cov_rows, self.cov2_rows, self.coarse, self.workers = cov_rows, cov2_rows, coarse, workers
        self.sel = sorted({c for p in cov2_rows for c in p})

    @classmethod
    def _cached_rows(cls, model, names, t_out, envelope) -> np.ndarray:
        """:meth:`_output_rows`, kept for the last few models (by their case), channels, output
        times and envelopes: the rows do not depend on the tableau, so another integrator's run
        of the same case reads the same numbers instead of computing them again."""
        key = (case_to_toml(model.case), tuple(names), t_out.tobytes(), repr(envelope.spec))
        rows = _rows_cache.get(key)
        if rows is None:
            rows = cls._output_rows(model, names, t_out, envelope)
            rows.setflags(write=False)
            while len(_rows_cache) >= _ROWS_KEPT:
                _rows_cache.pop(next(iter(_rows_cache)))
            _rows_cache[key] = rows
        return rows

    @staticmethod
    def _output_rows(model, names, t_out, envelope) -> np.ndarray:
        """``L[k] = [C, D e + E V e', E V e]`` at each output time: the channels' first-order rows
        (:meth:`~mcsim.model.channels.OutputMap.state_space` on
        :meth:`~mcsim.model.coupled.AircraftRunwayModel.state_space`), with the same products
        per time. Every piece is evaluated for all times at once: the outer products
        elementwise, and ``M^-1 K``, ``M^-1 C`` and the output rows as stacked matrix products
        (NumPy makes one BLAS call per time, the call a single product makes: the same numbers,
        checked on taxi-60, a landing, a take-off and residual flexibility). A per-time loop
        through the model's methods spent 1.2 ms a time in Python, 2.5 s of the README main job
        beside the maps; a per-time loop over the products 0.1-0.3 s (2.3 s with 30 runway modes)."""
        case = model.case
        n = model.n
        N = 2 * n
        x_o, V_o = case.contact_position(t_out), case.forward_speed(t_out)
        e_o, de_o = envelope(x_o)
        om = output_map(model, t_out, names)
        b, db = model.contact_vector(t_out)
        d = model.force_vector(t_out)
        free, Minv = model.contact_free_matrices(), model.mass_inv
        road = np.broadcast_to(om.road, (t_out.size, len(names)))
        road_rate = np.broadcast_to(om.road_rate, (t_out.size, len(names)))
        if model.residual is None:  # the scalar path's K_us, C_us: Python floats
            kk, ck = model.tyre_stiffness, model.tyre_damping
            k3 = c3 = None
        else:
            kk, ck = model.tyre_coefficients(t_out)
            k3, c3 = kk[:, None, None], ck[:, None, None]
            kk, ck = kk[:, None], ck[:, None]
        # AircraftRunwayModel.matrices and _state_space, term by term
        d_b = d[:, :, None] * b[:, None, :]  # np.outer(d[k], b[k]) at every time
        C = free.C + (ck if c3 is None else c3) * d_b
        if model.residual_pairs is not None:
            C = C + d[:, :, None] * model.tyre_velocity_extra(t_out)[:, None, :]
        K = free.K + (kk if k3 is None else k3) * d_b + (ck if c3 is None else c3) * (d[:, :, None] * db[:, None, :])
        A_q, A_v = -(Minv @ K), -(Minv @ C)  # A[n:, :n] and A[n:, n:]
        tyre_input = d[:, None, :] @ Minv.T  # d[k] @ Minv.T, (n_t, 1, n)
        # OutputMap.state_space
        acc = np.broadcast_to(om.acc, (t_out.size,) + np.shape(om.acc)[-2:])
        L = np.zeros((t_out.size, len(names), N + 2))
        L[:, :, :n] = om.disp + acc @ A_q
        L[:, :, n:N] = om.vel + acc @ A_v
        acc_u = (acc @ tyre_input.transpose(0, 2, 1))[..., 0]
        Dk, Ek = kk * acc_u + road, ck * acc_u + road_rate
        L[:, :, N] = Dk * e_o[:, None] + Ek * V_o[:, None] * de_o[:, None]
        L[:, :, N + 1] = Ek * V_o[:, None] * e_o[:, None]
        return L

    def _block(self, groups, root, S, two):
        """Add the second moments ``sum_j Re(Z_j Z_j^H)`` at every output time to ``S``, and the
        two-time products to ``two``, for the nodes of ``groups`` (uniform runs ``(W0, dW,
        count)``) whose inputs carry the factor ``root_j`` (the square root of their weight)."""
        N, P, M = self.N, self.P, self.M
        n_out, J = self.L.shape[0], root.size
        X = [np.zeros((N + 2 * P, J), dtype=complex) for _ in range(2)]
        coarse = {int(k): i for i, k in enumerate(self.coarse)}
        Yc = np.zeros((self.coarse.size, len(self.sel), 2 * J))

        def record(k, Z):
            Zv = Z.view(np.float64)
            S[k] += Zv @ Zv.T
            if k in coarse:
                Yc[coarse[k]] = self.L[k, self.sel] @ Zv

        pseudo_inputs(self.x[0], groups, root, X[0][N:])
        record(0, X[0][: N + 2])
        for k in range(n_out - 1):
            src, dst = X[k % 2], X[(k + 1) % 2]
            np.matmul(M[k], src.view(np.float64), out=dst[:N].view(np.float64))
            if k + 2 < n_out:
                pseudo_inputs(self.x[k + 1], groups, root, dst[N:])
            else:
                pseudo_inputs(self.x_end, groups, root, dst[N : N + 2])
            record(k + 1, dst[: N + 2])
        for q, (a, b) in enumerate(self.cov2_rows):
            two[q] += Yc[:, self.sel.index(a)] @ Yc[:, self.sel.index(b)].T

    def __call__(self, groups, w):

        count = w.size
        n_blocks = _NODE_SHARES * -(-count // (_NODE_SHARES * _NODE_BLOCK))
        size = -(-count // n_blocks)
        starts = list(range(0, count, size))
        root = np.sqrt(w)
        n_c = self.coarse.size
        ends = np.cumsum(groups[:, 2]).astype(int)

        def part(j0, j1):  # the groups' pieces inside columns [j0, j1)
            out, first = [], 0
            for (W0, dW, _), last in zip(groups, ends):
                lo, hi = max(j0, first), min(j1, last)
                if hi > lo:
                    out.append((W0 + (lo - first) * dW, dW, hi - lo))
                first = last
            return np.array(out, dtype=float)

        def summed(block_starts):  # the blocks' sums, in place in their order
            S = np.zeros((self.L.shape[0], self.N + 2, self.N + 2))
            two = np.zeros((len(self.cov2_rows), n_c, n_c))
            for j0 in block_starts:
                self._block(part(j0, min(count, j0 + size)), root[j0 : min(count, j0 + size)], S, two)
            return [S, two]

        # The shares are added last. Up to _NODE_SHARES threads take a share each, summed in place
        # (one sum per share in memory, as before). More threads take the blocks in rounds, each into
        # its own sums, which are then added to its share's in block order: each block adds one
        # product per time and 0 + x never gives -0, so these are the numbers of adding in place.
        n_shares = min(_NODE_SHARES, len(starts))
        threads = max(1, self.workers)
        with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(threads) as pool:
            if threads <= _NODE_SHARES:
                parts = list(pool.map(summed, [starts[r::_NODE_SHARES] for r in range(n_shares)]))
            else:
                parts = [None] * n_shares
                for a in range(0, len(starts), threads):
                    for b, (S_b, two_b) in enumerate(pool.map(summed, [[j0] for j0 in starts[a : a + threads]]), start=a):
                        r = b % _NODE_SHARES
                        if parts[r] is None:
                            parts[r] = [S_b, two_b]
                        else:
                            parts[r][0] += S_b
                            parts[r][1] += two_b
        S = np.sum([p[0] for p in parts], axis=0)
        self.S = S  # the state's second moments at the output times (the closure reads them)
        two = np.sum([p[1] for p in parts], axis=0)
        var = np.einsum("kca,kab,kcb->ck", self.L, S, self.L, optimize=True)
        cross = np.array([np.einsum("ka,kab,kb->k", self.L[:, a], S, self.L[:, b]) for a, b in self.cov_rows])
        return var, cross.reshape(len(self.cov_rows), S.shape[0]), two


@with_pinned_blas
def pem_statistics(
    case: Case,
    *,
    channels=None,
    output_dt=None,
    rtol: float = 1e-4,
    max_nodes: int = 65536,
    workers: int | None = None,
    step_divisor: int = 1,
    integrator: str = "rk6",
    cov_pairs=(),
    cov2_pairs=(),
    cov2_dt: float = 0.1,
    propagation: str = "auto",
    first_level: int | None = None,
    spectral_order: int = 0,
):
    """Mean and variance of ``channels`` by the pseudo-excitation method.

    Parameters
    ----------
    case : Case
        Any linear case: Gaussian PSDs by the trapezoid rule (module docstring), ISO 8608 and
        tabulated PSDs by composite Gauss-Legendre on their smooth intervals.
    channels : list of str, optional
        Default: the simulator's default channels.
    output_dt : float, optional
        Output spacing (s), the engine's default otherwise.
    rtol : float
        Accept a node level when no channel's variance history changes by more than ``rtol`` of
        its peak from the previous level.
    max_nodes : int
        Refuse (with :class:`~mcsim.support.errors.MCSimError`) rather than exceed this many nodes.
    workers : int, optional
        Threads (default: the CPU count).
    step_divisor, integrator :
        The Runge-Kutta tableau (a fixed-step method) and ``dt = case.dt / step_divisor``.
    cov_pairs, cov2_pairs : sequences of ``"a:b"`` or ``(a, b)``
        Equal-time covariances, and two-time covariances ``K(t1, t2)`` on a grid of step ``cov2_dt``.
    propagation : {"auto", "maps", "runs"}
        How the nodes are integrated (module docstring); "auto" takes "maps" up to
        :data:`MAPS_MAX_STATE` states.
    first_level : int, optional
        Intervals of the first trapezoid level on ``[0, W_max]`` (default: the spacing
        ``2 pi / (D + L)`` of the module docstring, at least 64); for the Gauss-Legendre
        quadrature, panels per smooth interval of the PSD (default: from ``D``).

    Returns
    -------
    AnalyticResult
        ``method = "pem"``; attrs record the node count, ``W_max``, ``rtol``, the step, the
        tableau, the propagation, the quadrature and its change at each level.
    """
    workers = workers or os.cpu_count() or 1
    _check_options(spectral_order, first_level, propagation, integrator)
    if case.gear.model == "oleo":  # the linear closed form of a nonlinear gear: its twin's
        return twin_result(
            pem_statistics,
            case,
            channels=channels,
            output_dt=output_dt,
            rtol=rtol,
            max_nodes=max_nodes,
            workers=workers,
            step_divisor=step_divisor,
            integrator=integrator,
            cov_pairs=cov_pairs,
            cov2_pairs=cov2_pairs,
            cov2_dt=cov2_dt,
            propagation=propagation,
            first_level=first_level,
            spectral_order=spectral_order,
        )
    model = build_model(case)
    names = list(channels) if channels else default_channels(model)
    dt = case.dt / step_divisor
    # the mean, one stage-kernel run (Numba, no GIL, no BLAS: its plan is prepared here), beside
    # everything up to the nodes' propagation: the same numbers, sooner
    mean_plan = _mean_plan(case, names, output_dt, step_divisor, integrator)
    side = ThreadPoolExecutor(1)
    mean_future = side.submit(deterministic_response, mean_plan)
    side.shutdown(wait=False)
    lin_case = random_part(case, model.x_ref)
    psd = psd_model(case.profile.psd)
    if case.profile.psd.kind == "gaussian":
        W_max = psd.band(1.0 - 1e-10)  # the tail beyond carries 1e-10 of the variance
    else:
        W_max = max(b for _, b in psd.segments())
    base_plan = _runs(lin_case, names, 2, dt, integrator)
    if output_dt is not None:
        base_plan = dataclasses.replace(base_plan, output_dt=float(output_dt))
    base_inputs = worker_inputs(base_plan)
    envelope = Envelope(case.profile.modulation)

    cov_pairs = parse_pairs(cov_pairs, names, "covariance")
    cov2_pairs = parse_pairs(cov2_pairs, names, "two-time covariance")
    cov_rows = [(names.index(a), names.index(b)) for a, b in cov_pairs]
    cov2_rows = [(names.index(a), names.index(b)) for a, b in cov2_pairs]
    coarse = base_inputs.grid.coarse(cov2_dt) if cov2_pairs else np.zeros(0, dtype=np.int64)

    lin_model = build_model(lin_case)
    if propagation == "auto":
        propagation = "maps" if 2 * lin_model.n <= MAPS_MAX_STATE else "runs"
    if propagation == "maps":
        nodes = _ComposedNodes(
            lin_model, names, FIXED_METHODS[integrator], base_inputs, envelope, cov_rows, cov2_rows, coarse, workers
        )
    else:
        nodes = _RunsNodes(
            lin_case, names, dt, integrator, output_dt, base_inputs.sampler, envelope, W_max, workers, cov_rows, cov2_rows, coarse
        )

    def batch(groups, w):
        """Weighted sums over the nodes of ``groups`` (rows ``(W0, dW, count)``), the psd included."""
        groups = np.asarray(groups, dtype=float).reshape(-1, 3)
        W = np.concatenate([g[0] + g[1] * np.arange(int(g[2])) for g in groups])
        w = w * psd(W) * W**spectral_order
        return nodes(groups, w) if propagation == "maps" else nodes(W, w)

    x_lo, x_hi = case.contact_range()
    mean = mean_future.result().T.copy()
    common = dict(
        case=case,
        names=names,
        t_out=base_inputs.t,
        mean=mean,
        cov_pairs=cov_pairs,
        cov2_pairs=cov2_pairs,
        coarse=coarse,
        W_max=W_max,
        rtol=rtol,
        dt=dt,
        integrator=integrator,
        propagation=propagation,
        spectral_order=spectral_order,
    )
    if case.profile.psd.kind != "gaussian":
        return _gauss_legendre_levels(batch, psd, x_hi - x_lo, max_nodes, first_level, **common)
    return _trapezoid_levels(batch, psd, x_hi - x_lo, max_nodes, first_level, **common)


def twin_result(method, case: Case, *args, **kw):
    """``method`` on the linear twin of ``case``'s oleo strut (:func:`mcsim.model.coupled.linear_twin`),
    its result saying so: the case it answers for, and the twin's strut constants."""
    twin = linear_twin(case)
    res = method(twin, *args, **kw)
    ac = twin.aircraft
    res.attrs["case_toml"] = case_to_toml(case)
    res.attrs["linear_twin"] = (
        f"the oleo strut's tangent at its static closure: strut_stiffness = {ac.strut_stiffness:.9g} N/m, "
        f"strut_damping = {ac.strut_damping:.9g} N s/m (the linear damping), bilateral contact"
    )
    return res


def _check_options(spectral_order, first_level, propagation, integrator) -> None:
    if isinstance(spectral_order, bool) or spectral_order not in range(5):
        raise MCSimError(f"spectral_order = {spectral_order!r}: accepted an integer in 0..4")
    if first_level is not None and (int(first_level) != first_level or first_level < 1):
        raise MCSimError(f"first_level = {first_level!r}: accepted an integer >= 1")
    if propagation not in NODE_PROPAGATIONS:
        raise MCSimError(f"propagation = {propagation!r}: accepted one of {', '.join(NODE_PROPAGATIONS)}")
    if integrator not in FIXED_METHODS:
        raise MCSimError(f"integrator = {integrator!r}: accepted one of {', '.join(FIXED_METHODS)}")


def random_part(case: Case, x_ref: float) -> Case:
    """The input-linear part of ``case`` the nodes are propagated through: no loads, a flat mean
    profile, from rest (the mean is the deterministic run of the case itself)."""
    return dataclasses.replace(
        case,
        aero=dataclasses.replace(case.aero, lift=False),
        runway=dataclasses.replace(case.runway, moving_weight=False, x_ref=x_ref),
        profile=dataclasses.replace(
            case.profile, mean=dataclasses.replace(case.profile.mean, slope=0.0, amplitude=0.0, polynomial=())
        ),
    )


def _trapezoid_levels(batch, psd, travelled: float, max_nodes: int, first_level, **common):
    """A Gaussian PSD by the trapezoid rule on ``[0, W_max]``, halving the spacing until no
    variance history changes by more than ``rtol`` of its peak; a refinement integrates only the
    new nodes."""
    W_max, rtol = common["W_max"], common["rtol"]
    # first level at the spacing the travelled stretch needs (module docstring)
    reach = psd.correlation_reach(1e-16)
    level = max(64, int(math.ceil(W_max * (travelled + reach) / (2.0 * math.pi))))
    if first_level is not None:
        level = int(first_level)
    if 2 * level + 1 > max_nodes:
        raise MCSimError(
            f'method = "pem": the {travelled:.6g} m travelled need {2 * level + 1} wavenumber '
            f"nodes, beyond max_nodes = {max_nodes}; raise max_nodes or shorten the run"
        )
    dW = W_max / level
    wts = np.ones(level + 1)
    wts[0] = wts[-1] = 0.5
    # weight-1 sums (ends halved); times 2 dW below
    sums = batch([(0.0, dW, level + 1)], wts)
    total_nodes = level + 1
    var = 2.0 * dW * sums[0]
    changes = []
    while True:
        if 2 * total_nodes - 1 > max_nodes:
            raise MCSimError(
                f'method = "pem": {total_nodes} wavenumber nodes did not reach rtol = {rtol:g}; raise max_nodes or shorten the run'
            )
        more = batch([(dW / 2, dW, total_nodes - 1)], np.ones(total_nodes - 1))
        sums = tuple(a + b for a, b in zip(sums, more))
        dW /= 2
        total_nodes = 2 * total_nodes - 1
        new = 2.0 * dW * sums[0]
        changes.append(_change(new, var))
        var = new
        if changes[-1] <= rtol:
            break
    cov = {f"{a}|{b}": 2.0 * dW * sums[1][k] for k, (a, b) in enumerate(common["cov_pairs"])}
    cov2 = {f"{a}|{b}": 2.0 * dW * sums[2][k] for k, (a, b) in enumerate(common["cov2_pairs"])}
    return _assemble(var=var, cov=cov, cov2=cov2, nodes=total_nodes, changes=changes, quadrature="trapezoid", **common)


def _change(new, old) -> float:
    """The largest change of any channel's variance history, relative to its peak."""
    peak = np.maximum(np.abs(new).max(axis=1, keepdims=True), 1e-300)
    return float(np.max(np.abs(new - old) / peak))


_GL_POINTS = 32  # Gauss-Legendre points per panel
_GL_HALF_PHASE = 40.0  # D * panel / 2: J_64(40) ~ 1e-9, so exp(i D W) is integrated to ~1e-9
_GL_GROWTH = 1.25  # panels grow by this factor from level to level


def _gauss_legendre_levels(batch, psd, travelled, max_nodes, first_level, **common):
    """Composite Gauss-Legendre on each interval where ``Phi`` is smooth (ISO 8608 band, the
    tabulated segments): ``|Y|^2`` oscillates in W no faster than ``exp(i D W)`` (D: the stretch
    travelled), so panels of ``2 * 40 / D`` with 32 points resolve it to ~1e-9 (the Legendre
    coefficients of ``exp(i w u)`` on [-1, 1] are Bessel values ``J_k(w)``, negligible beyond
    ``k = 64`` for ``w = 40``); each further level has 1.25 times the panels (new nodes), until
    the variance changes by less than ``rtol`` of its peak. The nodes with one abscissa index
    form a uniform run, which the step-map propagation evaluates fastest."""
    xi, om = np.polynomial.legendre.leggauss(_GL_POINTS)
    width = 2.0 * _GL_HALF_PHASE / max(travelled, 1e-9)
    segments = psd.segments()
    base = [max(1, int(math.ceil((b - a) / width))) for a, b in segments]
    if first_level is not None:
        base = [int(first_level)] * len(segments)
    rtol = common["rtol"]
    prev, changes, level = None, [], 0
    while True:
        groups, weights = [], []
        for (a, b), m in zip(segments, base):
            M = m if level == 0 else max(m + level, int(math.ceil(m * _GL_GROWTH**level)))
            step = (b - a) / M
            for k in range(_GL_POINTS):
                groups.append((a + step * 0.5 * (xi[k] + 1.0), step, M))
                weights.append(np.full(M, 0.5 * step * om[k]))
        weights = np.concatenate(weights)
        if weights.size > max_nodes:
            raise MCSimError(
                f'method = "pem": {weights.size} wavenumber nodes '
                f"{'would be needed' if prev is None else f'did not reach rtol = {rtol:g}'}"
                f", beyond max_nodes = {max_nodes}; raise max_nodes or shorten the run"
            )
        sums = batch(groups, weights)
        var = 2.0 * sums[0]
        if prev is not None:
            changes.append(_change(var, prev))
            if changes[-1] <= rtol:
                break
        prev, level = var, level + 1
    cov_pairs, cov2_pairs = common["cov_pairs"], common["cov2_pairs"]
    cov = {f"{a}|{b}": 2.0 * sums[1][k] for k, (a, b) in enumerate(cov_pairs)}
    cov2 = {f"{a}|{b}": 2.0 * sums[2][k] for k, (a, b) in enumerate(cov2_pairs)}
    return _assemble(
        var=var,
        cov=cov,
        cov2=cov2,
        nodes=weights.size,
        changes=changes,
        quadrature=f"Gauss-Legendre, {_GL_POINTS} points per panel",
        **common,
    )


def _assemble(
    *,
    case,
    names,
    t_out,
    mean,
    cov_pairs,
    cov2_pairs,
    coarse,
    W_max,
    rtol,
    dt,
    integrator,
    propagation,
    spectral_order,
    var,
    cov,
    cov2,
    nodes,
    changes,
    quadrature,
):

    for what, arr in (("mean", mean), ("variance", var)):
        if not np.all(np.isfinite(arr)):
            bad = names[int(np.argmax(~np.all(np.isfinite(arr), axis=1)))]
            raise MCSimError(
                f"method = \"pem\": the {what} of channel '{bad}' is not finite; "
                "the case's integration diverged (check dt against its eigenvalues)"
            )
    t = np.linspace(0.0, case.duration, t_out.size)
    attrs = {
        "schema": AnalyticResult.SCHEMA,
        "case": case.name,
        "case_toml": case_to_toml(case),
        "method": "pem",
        "wavenumber_nodes": int(nodes),
        "quadrature": quadrature,
        "W_max": W_max,
        "rtol": rtol,
        "quadrature_changes": np.array(changes),
        "time_step": dt,
        "integrator": integrator,
        "propagation": propagation,
        **({"spectral_order": int(spectral_order)} if spectral_order else {}),
        **provenance(),
    }
    return AnalyticResult(
        t=t, channels=names, mean=mean, var=var, cov=cov, cov2=cov2, cov2_t=t[coarse] if cov2_pairs else None, attrs=attrs
    )
