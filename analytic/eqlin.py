"""Statistical (equivalent) linearisation by Gaussian closure: ``method = "eqlin"``
(docs/analytic.md, "Statistical linearisation").

At every time each nonlinear element is replaced by its statistically linearised form from the
response's current Gaussian mean and standard deviations (:mod:`mcsim.model.gaussian`):

* the oleo strut ``F(s, s')`` by ``E[F] + k_eq (s - mu_s) + c_eq (s' - mu_v)``, with
  ``k_eq = E[dF/ds]`` and ``c_eq = E[dF/ds']``;
* the unilateral tyre ``min(F_t, W)`` by ``E[min(F_t, W)] + g (F_t - mu_F)``, ``g = P(F_t < W)``.

The mean obeys the linear twin's equations with the elements' expectations
(:func:`mcsim.kernels.closure.closure_mean`); the fluctuation is the linear system with the
coefficients ``k_eq(t)``, ``c_eq(t)``, ``g(t)``, whose second moments are those of the
pseudo-excitation method: the nodes propagated through the tableau's composed step maps with
the coefficients at every stage time, so any motion, moving coupling and modulation works.

**Iteration.** The coefficients at time ``t`` depend on the moments at ``t``; the moments depend
on the coefficients before ``t``. Starting from the linear twin's standard deviations, each
iteration marches the mean with the current standard deviations, evaluates the coefficients at
every stage from that mean and those deviations, and recomputes the deviations with them; the
criterion is the largest change of the three deviation histories (``s``, ``s'``, ``F_t``)
relative to their peaks, and the iteration stops below ``rtol`` (recorded: iterations and
every change). At constant speed the late-time state is the stationary fixed point.

**Outputs.** Mean and variance of every channel from the linearised system; ``strut.force`` is
``-(E[F] - W_s)`` with the linearised fluctuation, ``tyre.force`` under unilateral contact the
Gaussian mean and variance of ``min(F_t, W)``. Probabilities per time, Gaussian: lift-off
``P(F_t > W)``, top-out ``P(s < 0)``, bottoming ``P(s > stroke)``. On the linear gear with
bilateral contact the coefficients are the twin's and the result is the pseudo-excitation
method's (tested to 1e-9).

Limits (refused in one line, :func:`mcsim.case.applicability.applicability`): Gaussian PSDs
(the trapezoid nodes of the twin's pem), the maps' state size, no residual flexibility.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time

import numpy as np

from mcsim.case.applicability import applicability
from mcsim.case.config import Case, case_to_toml
from mcsim.case.psd import Envelope, psd_model
from mcsim.engine import CONTACTS, worker_inputs
from mcsim.kernels.closure import closure_mean
from mcsim.kernels.step_maps import keeping_maps, segment_points
from mcsim.kernels.tableaus import FIXED_METHODS
from mcsim.model.channels import default_channels, output_map, parse_pairs
from mcsim.model.coupled import build_model, linear_twin
from mcsim.model.gaussian import capped_expectations, gauss_legendre, linearised_coefficients, normal_cdf, strut_expectations
from mcsim.support.blas import with_pinned_blas
from mcsim.support.errors import MCSimError
from mcsim.support.io import provenance

from .pem import MAPS_MAX_STATE, _ComposedNodes, _runs, pem_statistics, random_part
from .result import AnalyticResult

__all__ = ["eqlin_statistics"]

PROBABILITIES = ("liftoff", "topout", "bottoming")


@dataclasses.dataclass
class _Closure:
    """What the iteration needs, built once: the twin's maps model, the stage arrays, the strut."""

    case: Case
    model: object  # the input-linear twin the nodes run through
    twin: object  # the twin with its loads (the mean)
    oleo: object  # the oleo model (its strut), or None
    unilateral: bool
    tab: object
    grid: object
    stage_t: np.ndarray  # (n_seg, stride, s)
    t_out: np.ndarray


NOTE_AFTER_S = 5.0  # an iteration this slow or slower is reported to ``notify``


def _check(case: Case, contact: str, model) -> None:
    if contact not in CONTACTS:
        raise MCSimError(f"contact = {contact!r}: accepted one of {', '.join(CONTACTS)}")
    reason = applicability(case, "eqlin")
    if reason:
        raise MCSimError(reason)
    if 2 * model.n > MAPS_MAX_STATE:
        raise MCSimError(
            f'method = "eqlin": {2 * model.n} states exceed the step maps\' {MAPS_MAX_STATE}; accepted fewer runway or wing modes'
        )


def _stage_arrays(cl: _Closure):
    """The tyre, contact, mean road and loads at every stage time of the run."""
    m, twin, t = cl.model, cl.twin, cl.stage_t
    n_steps = cl.grid.n_steps
    s = cl.tab.stages
    kt, ct = m.tyre_coefficients(t)
    b, db = m.contact_vector(t)
    mb = m.tyre_input(t)
    hm, hmd = twin.mean_input(t)
    load = _load_acceleration(twin, t)

    def flat(a):
        return np.ascontiguousarray(np.reshape(a, (n_steps, s) + np.shape(a)[3:]), dtype=float)

    return tuple(flat(a) for a in (kt, ct, mb, b, db, hm, hmd, load))


def _load_acceleration(twin, t) -> np.ndarray:
    """``M^-1`` times the loads at times ``t`` (any shape): the moving gear load on the runway and
    the lift on the vehicle (:meth:`~mcsim.model.coupled.AircraftRunwayModel.deterministic_force`
    without the road, which the closure's tyre force carries)."""
    d = twin.force_vector(t)
    F = np.zeros(np.shape(t) + (twin.n,))
    F[..., twin.runway_slice] = twin.moving_load * d[..., twin.runway_slice]
    F[..., : twin.n_vehicle] = (twin.case.forward_speed(t) ** 2)[..., None] * twin.lift_vector
    return F @ twin.mass_inv.T


def _strut_tuple(cl: _Closure):
    twin = cl.twin
    n = twin.n
    us = np.zeros(n)
    us[twin.Z2], us[twin.Z1] = 1.0, -1.0  # s = s_g + z2 - z1
    mup = -(twin.mass_inv @ us)  # M^-1 (e_z1 - e_z2)
    gl_x, gl_w = gauss_legendre()
    if cl.oleo is None:
        law, s_g, W_s = np.zeros(10), 0.0, 0.0
    else:
        law, s_g, W_s = np.array(cl.oleo.oleo.parameters), cl.oleo.oleo.s_g, cl.oleo.strut_load
    K_tw, c_tw = twin.strut_stiffness, twin.strut_damping
    return (cl.oleo is not None, law, s_g, W_s, K_tw, c_tw, us, mup, twin.gear_load, gl_x, gl_w), us


def _coefficients(cl: _Closure, strut, mu, sd):
    """``(gain, dk, dc)`` at the points given by the means ``mu`` and deviations ``sd``
    ``(3, ...)`` of ``s``, ``s'``, ``F_t``: the linearised coefficients beyond the twin's."""
    oleo, law, _, _, K_tw, c_tw, _, _, W_g, gl_x, gl_w = strut
    shape = mu.shape[1:]
    out = linearised_coefficients(
        np.ascontiguousarray(mu.reshape(3, -1)),
        np.ascontiguousarray(sd.reshape(3, -1)),
        oleo,
        cl.unilateral,
        law,
        K_tw,
        c_tw,
        W_g,
        gl_x,
        gl_w,
    )
    return tuple(a.reshape(shape) for a in out)


def _at_stages(cl: _Closure, history: np.ndarray) -> np.ndarray:
    """Histories ``(3, n_out)`` at the output times, linearly interpolated to every stage time."""
    t = cl.stage_t.reshape(-1)
    return np.ascontiguousarray(np.stack([np.interp(t, cl.t_out, h) for h in history]).reshape((3, cl.grid.n_steps, cl.tab.stages)))


def _point_gain(cl: _Closure, gain: np.ndarray) -> np.ndarray:
    """The stage-time gains ``(n_seg, stride, s)`` at the interval points ``(n_seg, P)``."""
    offs, point = segment_points(cl.tab.c, cl.grid.stride)
    first = np.zeros(offs.size, dtype=np.int64)
    for flat in range(point.size - 1, -1, -1):  # any stage reading a point has its time
        first[point.reshape(-1)[flat]] = flat
    return gain.reshape(gain.shape[0], -1)[:, first]


def _internal_rows(cl: _Closure, us: np.ndarray) -> np.ndarray:
    """Rows ``(n_out, 3, N + 2)`` giving ``s``, ``s'`` and the linear ``F_t`` from the nodes' states."""
    n = cl.model.n
    rows = np.zeros((cl.t_out.size, 3, 2 * n + 2))
    rows[:, 0, :n] = us
    rows[:, 1, n : 2 * n] = us
    return rows


class _Rows:
    """The pieces of the output rows that the coefficients change, at every output time, built
    once: the accelerations' response to the tyre force and to the strut (``acc M^-1 d``,
    ``acc M^-1 u_s``), the tyre's rows ``K b + C db``, ``C b``, and the linear ``F_t``'s own row."""

    def __init__(self, cl: _Closure, names, us):
        m = cl.model
        n = m.n
        t = cl.t_out
        ms = m.mass_inv @ us
        e_o, de_o = Envelope(cl.case.profile.modulation)(cl.case.contact_position(t))
        V_o = cl.case.forward_speed(t)
        b, db = m.contact_vector(t)
        kt, ct = m.tyre_coefficients(t)
        mb = m.tyre_input(t)
        self.acc_u = np.empty((t.size, len(names)))
        self.acc_s = np.empty((t.size, len(names)))
        self.tyre = np.zeros((t.size, 2 * n + 2))
        for k, tk in enumerate(t):
            acc = output_map(m, float(tk), names).acc
            self.acc_u[k], self.acc_s[k] = acc @ mb[k], acc @ ms
            rows = output_map(m, float(tk), ["tyre.force"]).state_space(m.state_space(float(tk)))
            self.tyre[k, : 2 * n] = rows.C[0]
            self.tyre[k, 2 * n] = rows.D[0] * e_o[k] + rows.E[0] * V_o[k] * de_o[k]
            self.tyre[k, 2 * n + 1] = rows.E[0] * V_o[k] * e_o[k]
        self.kb, self.cb = kt[:, None] * b + ct[:, None] * db, ct[:, None] * b
        # the road's columns: D e + E V e', E V e, with D = K acc_u, E = C acc_u
        self.road = np.stack([(kt * e_o + ct * V_o * de_o)[:, None] * self.acc_u, (ct * V_o * e_o)[:, None] * self.acc_u], axis=-1)
        self.us, self.n = us, n
        self.strut = names.index("strut.force") if "strut.force" in names else None

    def linearised(self, L, gain, dk, dc):
        """The twin's rows ``L`` (n_out, n_ch, N + 2) with the coefficients' changes at the output
        times (accelerations and ``strut.force`` move with them)."""
        n, us = self.n, self.us
        g1 = gain - 1.0
        L = L.copy()
        L[:, :, :n] -= (
            g1[:, None, None] * self.acc_u[:, :, None] * self.kb[:, None, :] + dk[:, None, None] * self.acc_s[:, :, None] * us
        )
        L[:, :, n : 2 * n] -= (
            g1[:, None, None] * self.acc_u[:, :, None] * self.cb[:, None, :] + dc[:, None, None] * self.acc_s[:, :, None] * us
        )
        L[:, :, 2 * n :] += g1[:, None, None] * self.road
        if self.strut is not None:  # -(k_eq s + c_eq s'): the twin's row less the changes
            L[:, self.strut, :n] -= dk[:, None] * us
            L[:, self.strut, n : 2 * n] -= dc[:, None] * us
        return L


@with_pinned_blas
@keeping_maps()  # its pem reference and its first closure pass compose the same step maps
def eqlin_statistics(
    case: Case,
    *,
    contact: str = "linear",
    channels=None,
    output_dt=None,
    cov_pairs=(),
    rtol: float = 1e-6,
    max_iterations: int = 60,
    workers: int | None = None,
    integrator: str = "rk6",
    notify=None,
) -> AnalyticResult:
    """Mean, variance, covariances and the Gaussian probabilities of lift-off, top-out and
    bottoming by Gaussian closure (module docstring). ``contact``: ``"linear"`` or
    ``"unilateral"`` (the tyre cannot pull). Returns an :class:`AnalyticResult` with
    ``method = "eqlin"``, its ``probability`` histories, and attrs recording the iterations and
    the change at each.

    ``notify``: ``notify(text)`` where the closure is slow (an iteration of :data:`NOTE_AFTER_S`
    or more: a long landing takes about 40 s an iteration, minutes in all), once when the
    linear twin's statistics are done and after each iteration with its change, so that a user
    sees it advance (the CLI prints them as ``mcsim: note:``)."""
    started = time.perf_counter()
    workers = workers or os.cpu_count() or 1
    oleo_model = build_model(case)
    names = list(channels) if channels else default_channels(oleo_model)
    cov_pairs = parse_pairs(cov_pairs, names, "covariance")
    twin_case = linear_twin(case)
    twin = build_model(twin_case)
    lin_case = random_part(twin_case, twin.x_ref)
    lin = build_model(lin_case)
    _check(case, contact, lin)
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise MCSimError(f"max_iterations = {max_iterations!r}: accepted an integer >= 1")
    if not (math.isfinite(rtol) and 0 < rtol < 1):
        raise MCSimError(f"rtol = {rtol!r}: accepted a number in (0, 1)")
    # the twin's pem sets the wavenumber nodes (trapezoid, converged to 1e-4 of the peaks)
    reference = pem_statistics(twin_case, channels=names, output_dt=output_dt, cov_pairs=cov_pairs, integrator=integrator)
    tab = FIXED_METHODS[integrator]
    plan = _runs(lin_case, names, 2, case.dt, integrator)
    if output_dt is not None:
        plan = dataclasses.replace(plan, output_dt=float(output_dt))
    inputs = worker_inputs(plan)
    grid = inputs.grid
    n_seg = grid.n_steps // grid.stride
    stage_t = (np.arange(n_seg)[:, None, None] * grid.stride + np.arange(grid.stride)[None, :, None] + tab.c[None, None, :]) * grid.dt
    cl = _Closure(
        case=case,
        model=lin,
        twin=twin,
        oleo=oleo_model if oleo_model.oleo is not None else None,
        unilateral=contact == "unilateral",
        tab=tab,
        grid=grid,
        stage_t=stage_t,
        t_out=inputs.t,
    )
    arrays = _stage_arrays(cl)
    strut, us = _strut_tuple(cl)
    q0, qd0 = (oleo_model if cl.oleo is not None else twin).initial_state()
    y0 = np.concatenate([q0, qd0])
    A0 = lin.contact_free_state_space().A
    n = lin.n
    MK0, MC0 = np.ascontiguousarray(-A0[n:, :n]), np.ascontiguousarray(-A0[n:, n:])
    psd = psd_model(case.profile.psd)
    M_nodes = int(reference.attrs["wavenumber_nodes"])
    W_max = float(reference.attrs["W_max"])
    dW = W_max / (M_nodes - 1)
    W = dW * np.arange(M_nodes)
    w = np.full(M_nodes, 2.0 * dW)
    w[0] = w[-1] = dW
    w = w * psd(W)
    groups = np.array([[0.0, dW, M_nodes]])
    envelope = Envelope(case.profile.modulation)
    cov_rows = [(names.index(a), names.index(b)) for a, b in cov_pairs]
    coarse = np.zeros(0, dtype=np.int64)

    parts = _Rows(cl, names, us)
    rows = _internal_rows(cl, us)
    rows[:, 2] = parts.tyre

    twin_rows = []

    def moments(linearised, point_gain, out_coeffs):
        nodes = _ComposedNodes(
            lin,
            names,
            tab,
            inputs,
            envelope,
            cov_rows,
            [],
            coarse,
            workers,
            linearised,
            point_gain,
            twin_rows[0] if twin_rows else None,
        )
        twin_rows[:] = [nodes.L]
        nodes.L = parts.linearised(nodes.L, *out_coeffs)
        var, cross, _ = nodes(groups, w)
        sd = np.sqrt(np.maximum(np.einsum("kca,kab,kcb->ck", rows, nodes.S, rows), 0.0))
        return var, cross, sd

    ones = np.ones(cl.t_out.size)
    zeros = np.zeros(cl.t_out.size)
    t0 = time.perf_counter()
    _, _, sd = moments(None, None, (ones, zeros, zeros))  # the twin's deviations
    took = time.perf_counter() - t0  # an iteration's moments, its larger part
    if notify is not None and took >= NOTE_AFTER_S:
        notify(
            f"eqlin: the linear twin's statistics took {time.perf_counter() - started:.0f} s; the Gaussian closure "
            f"iterates until its change is below rtol = {rtol:g} of the peaks (at most {max_iterations}), "
            f"each iteration taking {took:.0f} s or more"
        )
    changes, Y = [], None
    mu = np.zeros((3, grid.n_steps, tab.stages))
    scale = np.maximum(sd.max(axis=1, keepdims=True), 1e-300)
    mixer = _Anderson(depth=5, damping=0.5)
    for _ in range(max_iterations):
        t0 = time.perf_counter()
        Y = np.zeros((cl.t_out.size, 2 * n))
        stages_sd = _at_stages(cl, sd)
        closure_mean(tab.A, tab.b, grid.dt, grid.n_steps, grid.stride, y0, MK0, MC0, *arrays, strut, cl.unilateral, stages_sd, Y, mu)
        mu_out, acc_out = _output_means(cl, arrays, strut, Y, sd, MK0, MC0, us)
        gain, dk, dc = (a.reshape(stage_t.shape) for a in _coefficients(cl, strut, mu, stages_sd))
        out_coeffs = _coefficients(cl, strut, mu_out, sd)
        var, cross, new = moments((gain, dk, dc, us), _point_gain(cl, gain), out_coeffs)
        peak = np.maximum(new.max(axis=1, keepdims=True), 1e-300)
        changes.append(float(np.max(np.abs(new - sd) / peak)))
        took = time.perf_counter() - t0
        if notify is not None and took >= NOTE_AFTER_S:
            notify(f"eqlin: iteration {len(changes)}: change {changes[-1]:.3g} of the peaks (rtol {rtol:g}; {took:.0f} s)")
        if changes[-1] <= rtol:
            break
        sd = np.maximum(mixer.next(sd / scale, new / scale) * scale, 0.0)
    else:
        raise MCSimError(
            f'method = "eqlin": the Gaussian closure did not settle in {max_iterations} iterations (last change '
            f"{changes[-1]:.3g} of the peaks, accepted rtol = {rtol:g}); raise max_iterations or rtol"
        )
    mean = _channel_means(cl, names, Y, acc_out, mu_out, sd, strut)
    var = var.copy()
    if cl.unilateral and "tyre.force" in names:  # the capped force's Gaussian moments
        j = names.index("tyre.force")
        m1, m2 = np.vectorize(lambda a, b: capped_expectations(a, b, strut[8])[:2])(mu_out[2], sd[2])
        mean[j], var[j] = m1, np.maximum(m2 - m1 * m1, 0.0)
    return _assemble(cl, names, mean, var, cross, cov_pairs, mu_out, sd, strut, changes, reference, contact, integrator)


class _Anderson:
    """Anderson's mixing of a fixed-point iteration ``x = g(x)`` (Walker and Ni 2011, type II):
    the next iterate combines the last ``depth`` iterates so that their residuals ``g(x) - x``
    cancel in the least-squares sense, ``damping`` of each residual taken. The closure's plain
    iteration oscillates (the twin's deviations overshoot, the next undershoot); mixed, it
    settles in a handful of iterations."""

    def __init__(self, depth: int, damping: float):
        self.depth, self.damping = depth, damping
        self.x, self.f = [], []

    def next(self, x: np.ndarray, gx: np.ndarray) -> np.ndarray:
        x, f = x.ravel(), (gx - x).ravel()
        self.x.append(x)
        self.f.append(f)
        self.x, self.f = self.x[-(self.depth + 1) :], self.f[-(self.depth + 1) :]
        step = x + self.damping * f
        if len(self.f) > 1:
            dF = np.stack([b - a for a, b in zip(self.f[:-1], self.f[1:])], axis=1)
            dX = np.stack([b - a for a, b in zip(self.x[:-1], self.x[1:])], axis=1)
            gamma = np.linalg.lstsq(dF, f, rcond=None)[0]
            step = step - (dX + self.damping * dF) @ gamma
        return step.reshape(gx.shape)


def _output_means(cl: _Closure, arrays, strut, Y, sd, MK0, MC0, us):
    """The means of ``s``, ``s'``, ``F_t`` ``(3, n_out)`` and the mean accelerations ``(n_out,
    n)`` at the output times (the closure's derivative there)."""
    m, twin = cl.model, cl.twin
    n = m.n
    t = cl.t_out
    q, qd = Y[:, :n], Y[:, n:]
    b, db = m.contact_vector(t)
    kt, ct = m.tyre_coefficients(t)
    hm, hmd = twin.mean_input(t)
    mb = m.tyre_input(t)
    Ft = kt * (np.einsum("ka,ka->k", b, q) - hm) + ct * (np.einsum("ka,ka->k", b, qd) + np.einsum("ka,ka->k", db, q) - hmd)
    oleo, law, s_g, W_s, K_tw, c_tw, _, mup, W_g, gl_x, gl_w = strut
    s, v = s_g + q @ us, qd @ us
    Feff = Ft.copy()
    e = np.zeros(t.size)
    for k in range(t.size):
        if cl.unilateral:
            Feff[k] = capped_expectations(Ft[k], sd[2, k], W_g)[0]
        if oleo:
            EF = strut_expectations(s[k], sd[0, k], v[k], sd[1, k], law, gl_x, gl_w)[0]
            e[k] = EF - W_s - K_tw * (s[k] - s_g) - c_tw * v[k]
    acc = _load_acceleration(twin, t) - mb * Feff[:, None] + np.outer(e, mup) - q @ MK0.T - qd @ MC0.T
    return np.stack([s if oleo else np.zeros(t.size), v if oleo else np.zeros(t.size), Ft]), acc


def _channel_means(cl: _Closure, names, Y, acc, mu_out, sd, strut):
    """Every channel's mean from the mean state, accelerations and road; the strut's force from
    its expectation."""
    twin = cl.twin
    n = twin.n
    hm, hmd = twin.mean_input(cl.t_out)
    mean = np.empty((len(names), cl.t_out.size))
    for k, t in enumerate(cl.t_out):
        mean[:, k] = output_map(twin, float(t), names)(Y[k, :n], Y[k, n:], acc[k], hm[k], hmd[k])
    oleo, law, _, W_s, _, _, _, _, _, gl_x, gl_w = strut
    if oleo and "strut.force" in names:
        EF = np.array([strut_expectations(a, b, c, d, law, gl_x, gl_w)[0] for a, b, c, d in zip(mu_out[0], sd[0], mu_out[1], sd[1])])
        mean[names.index("strut.force")] = -(EF - W_s)
    return mean


def _assemble(cl, names, mean, var, cross, cov_pairs, mu_out, sd, strut, changes, reference, contact, integrator):
    def beyond(mu, sd, level):  # P(x > level) for x ~ N(mu, sd), sd = 0 included
        z = np.divide(mu - level, sd, out=np.where(mu > level, np.inf, -np.inf), where=sd > 0)
        return np.vectorize(normal_cdf)(z)

    probability = {"liftoff": beyond(mu_out[2], sd[2], strut[8])}
    if strut[0]:
        probability["topout"] = 1.0 - beyond(mu_out[0], sd[0], 0.0)
        probability["bottoming"] = beyond(mu_out[0], sd[0], strut[1][8])
    for what, arr in (("mean", mean), ("variance", var)):
        if not np.all(np.isfinite(arr)):
            bad = names[int(np.argmax(~np.all(np.isfinite(arr), axis=1)))]
            raise MCSimError(f"method = \"eqlin\": the {what} of channel '{bad}' is not finite")
    attrs = {
        "schema": AnalyticResult.SCHEMA,
        "case": cl.case.name,
        "case_toml": case_to_toml(cl.case),
        "method": "eqlin",
        "contact": contact,
        "closure": "Gaussian (statistical linearisation of the oleo strut and the unilateral tyre)",
        "iterations": len(changes),
        "iteration_changes": np.array(changes),
        "wavenumber_nodes": reference.attrs["wavenumber_nodes"],
        "W_max": reference.attrs["W_max"],
        "time_step": cl.grid.dt,
        "integrator": integrator,
        **provenance(),
    }
    cov = {f"{a}|{b}": cross[k] for k, (a, b) in enumerate(cov_pairs)}
    t = np.linspace(0.0, cl.case.duration, cl.t_out.size)
    return AnalyticResult(t=t, channels=names, mean=mean, var=var, cov=cov, attrs=attrs, probability=probability)
