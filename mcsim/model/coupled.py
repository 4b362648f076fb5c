"""The coupled aircraft-runway model, assembled once from a :class:`~mcsim.case.config.Case`.

Generalised coordinates, in this order (conventions §1)::

    q = [z1, z2, wingL.1..n_w, wingR.1..n_w, runway.1..n_p]

with ``M q'' + C(t) q' + K(t) q = F(t)`` where, from the energy form of conventions §2,

* ``M = blockdiag(M_v, diag(m_r))`` is constant: the vehicle block ``M_v`` (fuselage, gear,
  wing modes with their stores and inertial coupling to ``z1``) and the runway modal masses;
* the tyre couples the vehicle to the runway only through the contact vector
  ``b(t) = e_z2 - [0, psi(x_c)]`` (``psi`` the runway mode shapes at the contact):
  ``C(t) = C0 + C_us b b^T`` and ``K(t) = K0 + K_us b b^T + C_us b (db/dt)^T``, the last term
  being the convective part ``V dy/dx`` of the runway velocity under the moving wheel;
* ``F(t) = b (K_us h_c + C_us h_c') - W_g [0, psi] + V^2 l`` (road input, moving static gear
  load, lift).

:class:`AircraftRunwayModel` keeps this structure (dense vehicle block, diagonal runway block,
rank-one contact terms) so that one time step costs O(n_p) (:meth:`AircraftRunwayModel.acceleration`);
:meth:`AircraftRunwayModel.matrices` forms dense matrices for analysis and tests.

``coupling = "frozen"`` evaluates ``psi`` at ``x_ref`` and drops ``db/dt``: the system is then
time-invariant, the assumption of the paper's closed form. The road input ``h(x_c(t))`` still
moves with the aircraft.

``runway.residual_flexibility`` puts the truncated runway modes' compliance ``R(t)`` in series
with the tyre (:mod:`mcsim.model.residual`): ``K_us``, ``C_us`` become the series pair's
``K_eff(t)``, ``C_eff(t)`` (:meth:`AircraftRunwayModel.tyre_coefficients`) and the road input
gains the dip ``R W`` (:meth:`AircraftRunwayModel.road_depression`); the form above is unchanged.
``runway.residual_pairs`` adds the truncated modes' dynamics as pole pairs, the runway block's last
coordinates (:class:`mcsim.model.receptance.ResidualPairs`): driven by the tyre force with weight 1 but
read through ``b0 y + b1 y'``, so the tyre's terms become ``d b^T`` with the force's direction
``d`` (:meth:`AircraftRunwayModel.contact_weights`); ``R`` keeps only the quasi-static remainder.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..case.config import Case
from ..case.track import MeanProfile
from ..support.blas import with_pinned_blas
from ..support.errors import CaseError, MCSimError
from .oleo import OleoStrut, check_oleo
from .receptance import ResidualPairs
from .residual import ResidualCompliance, reduced_tyre
from .runway import RunwayModes, runway_modes
from .wing import WingModes, wing_modes

__all__ = [
    "AircraftRunwayModel",
    "build_model",
    "linear_twin",
    "control_twin",
    "frozen_variant",
    "ContactWeights",
    "Matrices",
    "StateSpace",
    "StructuredForm",
]


@dataclass(frozen=True)
class Matrices:
    """Dense second-order matrices at one instant: ``M q'' + C q' + K q = F``."""

    M: np.ndarray
    C: np.ndarray
    K: np.ndarray


@dataclass(frozen=True)
class StateSpace:
    """The first-order form ``x' = A x + tyre_input u + load`` with ``x = [q; q']`` (length
    ``2 n``) and the tyre's road input ``u = K_us h_c + C_us h_c'`` (conventions §3).

    ``A = [[0, I], [-M^-1 K, -M^-1 C]]``; ``tyre_input = [0; M^-1 b]``; ``load = [0; M^-1 F]`` with
    ``F`` the moving static gear load and lift (the mean road input enters through ``u``). Built
    only by :meth:`AircraftRunwayModel.state_space`; every consumer (the closed forms, the
    pseudo-excitation method, the output rows of :meth:`mcsim.model.channels.OutputMap.state_space`)
    takes it from there.
    """

    A: np.ndarray
    tyre_input: np.ndarray
    load: np.ndarray
    tyre_stiffness: float
    tyre_damping: float

    @property
    def n(self) -> int:
        """Generalised coordinates (half the state)."""
        return self.A.shape[-1] // 2

    @property
    def road(self) -> np.ndarray:
        """Input vector of ``h_c``: ``K_us tyre_input``."""
        return self.tyre_stiffness * self.tyre_input

    @property
    def road_rate(self) -> np.ndarray:
        """Input vector of ``h_c'``: ``C_us tyre_input``."""
        return self.tyre_damping * self.tyre_input


class StructuredForm(NamedTuple):
    """The first-order form split the way the O(n_p) kernels use it: a dense vehicle block, a
    diagonal runway block and the rank-one tyre contact (``q'' = ...`` of
    :meth:`AircraftRunwayModel.acceleration`, coefficient by coefficient)."""

    vehicle_damping: np.ndarray  # M_v^-1 C_v
    vehicle_stiffness: np.ndarray  # M_v^-1 K_v
    tyre_direction: np.ndarray  # M_v^-1 e_z2: the tyre force's effect on the vehicle
    lift: np.ndarray  # M_v^-1 l: lift's, per V^2
    runway_damping: np.ndarray  # c_r / m_r
    runway_stiffness: np.ndarray  # k_r / m_r
    runway_compliance: np.ndarray  # 1 / m_r
    wavenumber: np.ndarray  # i pi / L_p: psi_i(x) = sin(wavenumber_i x)


class ContactWeights(NamedTuple):
    """How each runway-block coordinate meets the tyre at a time, each ``(n_runway,) +
    np.shape(t)`` (:meth:`AircraftRunwayModel.contact_weights`): the coordinate is driven by
    ``drive (F_t - W)``; the runway's deflection under the tyre is ``sum disp q + disp_vel q'``
    and its rate ``sum rate q + rate_vel q'``."""

    drive: np.ndarray
    disp: np.ndarray
    disp_vel: np.ndarray
    rate: np.ndarray
    rate_vel: np.ndarray


class AircraftRunwayModel:
    """The physical model of one case: modes, structured matrices, loads and initial state.

    Build it with :func:`build_model`. All arrays are float64; ``n = n_vehicle + n_runway``.

    Attributes
    ----------
    case : Case
    wing_modes : dict ``{"wingL": WingModes, "wingR": WingModes}``
    runway : RunwayModes
    n_vehicle, n_runway, n : coordinate counts (``n_vehicle = 2 + n_wL + n_wR``)
    coordinates : list of coordinate names (``z1``, ``z2``, ``wingL.1``, ..., ``runway.n_p``)
    vehicle_mass, vehicle_damping, vehicle_stiffness : ``n_vehicle x n_vehicle`` blocks without the tyre
    vehicle_mass_inv : inverse of ``vehicle_mass``
    runway_mass, runway_damping, runway_stiffness : runway diagonals (length ``n_runway``)
    tyre_stiffness, tyre_damping : ``K_us``, ``C_us``
    lift_vector : ``l`` with the lift force ``V(t)^2 l`` on the vehicle coordinates (zero when off)
    gear_load : ``W_g``, the static load the gear puts on the runway (N)
    moving_load : ``W_g`` if ``runway.moving_weight`` else 0
    frozen : True for ``coupling = "frozen"``; x_ref : its contact point (m)
    mean_profile : MeanProfile
    residual : :class:`~mcsim.model.residual.ResidualCompliance` of the truncated runway modes, or
        None (``runway.residual_flexibility = false``, the paper's model)
    """

    Z1 = 0
    Z2 = 1

    def __init__(self, case: Case, *, modes: tuple | None = None, truncated: ResidualCompliance | None = None):
        """Assemble the model of ``case``. ``modes`` = ``(wing_modes, runway_modes)`` and
        ``truncated`` (the truncated runway modes' whole compliance table) reuse what an equal
        aircraft and runway already computed (:func:`frozen_variant`, the pairs' base model)."""
        self.case = case
        ac = case.aircraft
        if modes is None:
            modes = ({side: wing_modes(w) for side, w in case.wings}, runway_modes(case.runway))
        self.wing_modes: dict[str, WingModes] = modes[0]
        self.runway: RunwayModes = modes[1]
        self.mean_profile = MeanProfile(case.profile.mean)
        self.frozen = case.runway.coupling == "frozen"
        # frozen coupling at constant speed: one system matrix for the whole run
        self.time_invariant = self.frozen and case.motion.acceleration == 0.0
        self.x_ref = case.resolved_x_ref

        self.coordinates = ["z1", "z2"]
        self.wing_slices: dict[str, slice] = {}
        start = 2
        for side, wm in self.wing_modes.items():
            self.wing_slices[side] = slice(start, start + wm.n_modes)
            self.coordinates += [f"{side}.{k + 1}" for k in range(wm.n_modes)]
            start += wm.n_modes
        self.n_vehicle = start
        self.coordinates += [f"runway.{k + 1}" for k in range(self.runway.n_modes)]

        nv = self.n_vehicle
        Mv = np.zeros((nv, nv))
        Cv = np.zeros((nv, nv))
        Kv = np.zeros((nv, nv))
        Mv[0, 0] = ac.sprung_mass
        Mv[1, 1] = ac.unsprung_mass
        wing_mass = 0.0
        for wm in self.wing_modes.values():
            wing_mass += wm.total_mass
        g = ac.gravity
        self.gear_load = (ac.sprung_mass + wing_mass + ac.unsprung_mass) * g
        self.strut_load = (ac.sprung_mass + wing_mass) * g
        self._set_strut(case)
        Kv[np.ix_([0, 1], [0, 1])] = self.strut_stiffness * np.array([[1.0, -1.0], [-1.0, 1.0]])
        Cv[np.ix_([0, 1], [0, 1])] = self.strut_damping * np.array([[1.0, -1.0], [-1.0, 1.0]])
        lift = np.zeros(nv)
        for (side, spec), wm in zip(case.wings, self.wing_modes.values()):
            s = self.wing_slices[side]
            D = spec.damping_rate
            # kinetic energy 1/2 int m (z1' + w')^2 + stores: wing mass rides on z1 (rigid or not)
            Mv[0, 0] += wm.total_mass
            Mv[0, s] = Mv[s, 0] = wm.participation
            Mv[s, s] = np.diag(wm.generalised_mass)
            # dissipation 1/2 int D m (z1' + w')^2, distributed mass only: full overlap matrix
            Cv[0, 0] += D * wm.distributed_mass
            Cv[0, s] = Cv[s, 0] = D * wm.damping_participation
            Cv[s, s] = D * wm.damping_overlap
            Kv[s, s] = np.diag(wm.stiffness)
            if case.aero.lift:
                L0 = self.lift_constant(spec.semi_span)
                lift[0] += L0 * 2.0 * spec.semi_span / 3.0  # int_0^L sqrt(1 - s/L) ds = 2L/3
                lift[s] = L0 * wm.lift_participation
        self.vehicle_mass = Mv
        self.vehicle_mass_inv = np.linalg.inv(Mv)
        self.vehicle_damping = Cv
        self.vehicle_stiffness = Kv
        self.lift_vector = lift
        self.tyre_stiffness = ac.tyre_stiffness
        self.tyre_damping = ac.tyre_damping
        self.wing_mass = wing_mass
        self.moving_load = self.gear_load if case.runway.moving_weight else 0.0
        # the runway block: the sine modes, then the residual pairs (fitted on this model
        # without them), which take their static share of the truncated modes' compliance
        k = self.runway.n_modes
        if truncated is None and case.runway.residual_flexibility:
            truncated = ResidualCompliance(case, k, self.frozen, self.x_ref)
        self.residual_pairs: ResidualPairs | None = None
        if case.runway.residual_pairs:
            assert truncated is not None  # the case refuses pairs without residual flexibility
            without = dataclasses.replace(case, runway=dataclasses.replace(case.runway, residual_pairs=0))
            self.residual_pairs = ResidualPairs(
                AircraftRunwayModel(without, modes=modes, truncated=truncated), case.runway.residual_pairs
            )
            truncated = truncated.minus(*self.residual_pairs.static(truncated.times))
            if np.any(1.0 + self.tyre_stiffness * truncated.R <= 0.0):
                raise MCSimError(
                    "runway.residual_pairs: the fitted pairs take more than the whole residual compliance; take fewer pairs"
                )
        self.residual: ResidualCompliance | None = truncated
        self.n_pairs = 0 if self.residual_pairs is None else self.residual_pairs.n_pairs
        self.runway_mass = self.runway.modal_mass
        self.runway_damping = self.runway.modal_damping
        self.runway_stiffness = self.runway.modal_stiffness
        if self.residual_pairs is not None:  # unit mass, 2 zeta omega, omega^2: driven by F_t - W
            self.runway_mass = np.concatenate([self.runway.modal_mass, np.ones(self.n_pairs)])
            self.runway_damping = np.concatenate(
                [self.runway.modal_damping, 2.0 * self.residual_pairs.zeta * self.residual_pairs.omega]
            )
            self.runway_stiffness = np.concatenate([self.runway.modal_stiffness, self.residual_pairs.omega**2])
        self.n_runway = k + self.n_pairs
        self.n = self.n_vehicle + self.n_runway
        self.runway_slice = slice(self.n_vehicle, self.n)
        self.coordinates += [f"residual.{i + 1}" for i in range(self.n_pairs)]
        self._built = True

    def _set_strut(self, case: Case) -> None:
        """The strut in the vehicle block: the paper's linear one, or the oleo strut's linear twin
        (its small-amplitude stiffness and linear damping at the initial static closure, which
        lift at the initial speed moves off the closure under the weight; docs/model.md)."""
        ac = case.aircraft
        self.oleo: OleoStrut | None = None
        self.strut_stiffness, self.strut_damping = ac.strut_stiffness, ac.strut_damping
        self.strut_closure = float("nan")  # the initial static closure of an oleo strut
        if case.gear.model != "oleo":
            return
        why = check_oleo(case.gear, self.strut_load)
        if why:
            raise CaseError(why)
        self.oleo = OleoStrut(case.gear, self.strut_load)
        lifted = 0.0
        if case.initial.state == "static" and case.aero.lift:
            for _, spec in case.wings:
                lifted += self.lift_constant(spec.semi_span) * 2.0 * spec.semi_span / 3.0
            lifted *= case.forward_speed(0.0) ** 2
        if not self.oleo.preload() < self.strut_load - lifted:
            raise CaseError("gear: lift at the initial speed unloads the strut to its top-out stop; accepted a lower initial speed")
        self.strut_closure = self.oleo.closure_under(self.strut_load - lifted)
        self.strut_stiffness = float(self.oleo.force(self.strut_closure)[1])
        self.strut_damping = self.oleo.c_lin

    def strut_extra(self, q, qd):
        """The oleo strut's force beyond its linear twin in the vehicle block, ``F(s, s') - W_s -
        (K_twin (s - s_g) + c_twin s')`` (zero for the linear gear); the generalised force is
        ``(e_z1 - e_z2)`` times it. ``q``, ``qd``: ``(n,)`` or ``(n, B)``."""
        if self.oleo is None:
            return np.zeros(np.shape(q)[1:])
        s = self.oleo.s_g + q[self.Z2] - q[self.Z1]
        v = qd[self.Z2] - qd[self.Z1]
        F = self.oleo.force(s, v)[0]
        return F - self.strut_load - (self.strut_stiffness * (s - self.oleo.s_g) + self.strut_damping * v)

    def __setattr__(self, name, value):
        if getattr(self, "_built", False):
            raise AttributeError(
                f"AircraftRunwayModel.{name}: the model is immutable once built; build another (build_model, frozen_variant)"
            )
        object.__setattr__(self, name, value)

    # ---------------------------------------------------------------------------------------
    # time-dependent pieces

    def lift_constant(self, semi_span: float) -> float:
        """``L0 = rho_a c_L S_w / (2 pi L_w)`` with ``S_w = (2 L_w)^2 / A_T`` (paper eq. 9)."""
        aero = self.case.aero
        area = (2.0 * semi_span) ** 2 / aero.aspect_ratio
        return aero.air_density * aero.lift_coefficient * area / (2.0 * np.pi * semi_span)

    def contact(self, t):
        """Runway mode shapes at the contact and their time derivative.

        Returns ``(psi, dpsi_dt)`` of the sine modes, shape ``(runway.n_modes,) + np.shape(t)``
        (the residual pairs' weights: :meth:`contact_weights`): ``psi(x_c(t))`` and
        ``V(t) psi'(x_c(t))`` for moving coupling; ``psi(x_ref)`` and zero for frozen coupling.
        """
        t = np.asarray(t, dtype=float)
        if self.frozen:
            psi = self.runway.shape(self.x_ref + 0.0 * t)
            return psi, np.zeros_like(psi)
        x = self.case.contact_position(t)
        return self.runway.shape(x), self.runway.slope(x) * self.case.forward_speed(t)

    def contact_weights(self, t) -> ContactWeights:
        """How each runway-block coordinate meets the tyre (:class:`ContactWeights`). A sine
        mode: ``psi``, ``psi``, 0, ``dpsi/dt``, ``psi``. A residual pair (``b0 y + b1 y'`` read, ``y''`` replaced by its equation; the
        ``b1`` sum to zero): 1, ``b0``, ``b1``, ``b0' - b1 omega^2``, ``b0 - 2 zeta omega b1 +
        b1'``."""
        psi, dpsi = self.contact(t)
        if self.residual_pairs is None:
            return ContactWeights(psi, psi, np.zeros_like(psi), dpsi, psi)
        b0, b0d, b1, b1d = self.residual_pairs.at(t)
        w = self.residual_pairs.omega.reshape((-1,) + (1,) * np.ndim(t))
        z = self.residual_pairs.zeta.reshape(w.shape)
        ones = np.ones_like(b0)
        return ContactWeights(
            np.concatenate([psi, ones]),
            np.concatenate([psi, b0]),
            np.concatenate([np.zeros_like(psi), b1]),
            np.concatenate([dpsi, b0d - b1 * w * w]),
            np.concatenate([psi, b0 - 2.0 * z * w * b1 + b1d]),
        )

    def tyre_coefficients(self, t):
        """``(K, C)`` of the tyre at ``t`` (shaped like ``t``): ``K_us`` and ``C_us``, or with
        residual flexibility the reduced series coefficients ``K_eff``, ``C_eff``
        (:func:`mcsim.model.residual.reduced_tyre`)."""
        if self.residual is None:
            if np.ndim(t) == 0:
                return self.tyre_stiffness, self.tyre_damping
            return np.full(np.shape(t), self.tyre_stiffness), np.full(np.shape(t), self.tyre_damping)
        R, Rd = self.residual_compliance(t)
        return reduced_tyre(self.tyre_stiffness, self.tyre_damping, R, Rd)

    def residual_compliance(self, t):
        """``(R, dR/dt)`` of the truncated runway modes at the contact (zero without residual
        flexibility), shaped like ``t``."""
        if self.residual is None:
            z = 0.0 if np.ndim(t) == 0 else np.zeros(np.shape(t))
            return z, z
        R, Rd = self.residual.at(t)
        return (float(R), float(Rd)) if np.ndim(t) == 0 else (R, Rd)

    def truncated_compliance(self, t):
        """The truncated modes' whole static compliance ``R`` at the contact: with residual pairs
        :meth:`residual_compliance` is only its quasi-static remainder ``D``, the pairs hold
        ``sum b0 / omega^2`` (zero without residual flexibility)."""
        R, _ = self.residual_compliance(t)
        if self.residual_pairs is None:
            return R
        share, _ = self.residual_pairs.static(t)
        return float(share) + R if np.ndim(t) == 0 else share + R

    def road_depression(self, t):
        """``(R W, R' W)``: the truncated modes' static deflection under the moving gear load
        and its rate, which the tyre feels as a dip in the road (zero without residual
        flexibility)."""
        R, Rd = self.residual_compliance(t)
        return R * self.moving_load, Rd * self.moving_load

    def mean_input(self, t):
        """Mean road input felt by the tyre: ``(h_m(x_c) - h_m(a0), V h_m'(x_c))``."""
        t = np.asarray(t, dtype=float)
        x = self.case.contact_position(t)
        h0 = self.mean_profile.height(self.case.motion.a0)
        return self.mean_profile.height(x) - h0, self.mean_profile.slope(x) * self.case.forward_speed(t)

    def contact_vector(self, t) -> tuple[np.ndarray, np.ndarray]:
        """``b(t)`` and ``db/dt`` of the tyre deflection ``delta = b . q - h_c``: shape
        ``np.shape(t) + (n,)`` (length n for a scalar time). With residual pairs ``b`` holds the
        deflection's displacement part and ``db`` its rate's (:meth:`contact_weights`)."""
        shape = np.shape(t) + (self.n,)
        b = np.zeros(shape)
        db = np.zeros(shape)
        b[..., self.Z2] = 1.0
        if self.residual_pairs is None:
            psi, dpsi = self.contact(t)
        else:
            w = self.contact_weights(t)
            psi, dpsi = w.disp, w.rate
        b[..., self.runway_slice] = -np.moveaxis(psi, 0, -1)
        db[..., self.runway_slice] = -np.moveaxis(dpsi, 0, -1)
        return b, db

    def force_vector(self, t) -> np.ndarray:
        """The tyre force's direction on the coordinates (``M q'' + ... = -d F_t``): ``b`` for
        sine modes; a residual pair is driven with weight 1."""
        if self.residual_pairs is None:
            return self.contact_vector(t)[0]
        drive = self.contact_weights(t).drive
        d = np.zeros(np.shape(t) + (self.n,))
        d[..., self.Z2] = 1.0
        d[..., self.runway_slice] = -np.moveaxis(drive, 0, -1)
        return d

    def tyre_velocity_extra(self, t) -> np.ndarray:
        """What residual pairs add to the tyre force's velocity gradient beyond ``C b``: ``F_t =
        (K b + C db) . q + (C b + extra) . q' + ...`` (zeros without pairs)."""
        out = np.zeros(np.shape(t) + (self.n,))
        if self.residual_pairs is None:
            return out
        w = self.contact_weights(t)
        disp, disp_vel, rate_vel = w.disp, w.disp_vel, w.rate_vel
        kt, ct = self.tyre_coefficients(t)
        kt, ct = np.asarray(kt)[..., None], np.asarray(ct)[..., None]
        out[..., self.runway_slice] = ct * np.moveaxis(disp - rate_vel, 0, -1) - kt * np.moveaxis(disp_vel, 0, -1)
        return out

    def deterministic_force(self, t, h=0.0, h_dot=0.0) -> np.ndarray:
        """``F(t)`` (length n) for road input ``h``, ``h_dot`` at the contact, with the moving
        static gear load and lift."""
        d = self.force_vector(t)
        k, c = self.tyre_coefficients(t)
        if self.residual is not None:
            s, sd = self.road_depression(t)
            h, h_dot = h - s, h_dot - sd
        F = d * (k * h + c * h_dot)
        F[self.runway_slice] += self.moving_load * d[..., self.runway_slice]
        F[: self.n_vehicle] += self.case.forward_speed(t) ** 2 * self.lift_vector
        return F

    # ---------------------------------------------------------------------------------------
    # dense forms (analysis, tests); O(n^2) memory

    def contact_free_matrices(self) -> Matrices:
        """Dense ``M``, ``C_0``, ``K_0``: the vehicle and runway blocks without the tyre, which
        :meth:`matrices` adds as ``C_us b b^T`` and ``K_us b b^T + C_us b db^T``."""
        n, nv = self.n, self.n_vehicle
        M = np.zeros((n, n))
        C = np.zeros((n, n))
        K = np.zeros((n, n))
        M[:nv, :nv] = self.vehicle_mass
        C[:nv, :nv] = self.vehicle_damping
        K[:nv, :nv] = self.vehicle_stiffness
        r = self.runway_slice
        M[r, r] = np.diag(self.runway_mass)
        C[r, r] = np.diag(self.runway_damping)
        K[r, r] = np.diag(self.runway_stiffness)
        return Matrices(M=M, C=C, K=K)

    def matrices(self, t: float = 0.0) -> Matrices:
        """Dense ``M``, ``C(t)``, ``K(t)`` of the case's coupling at time ``t``."""
        free = self.contact_free_matrices()
        b, db = self.contact_vector(t)
        d = self.force_vector(t)
        kt, ct = self.tyre_coefficients(t)
        C = free.C + ct * np.outer(d, b)
        if self.residual_pairs is not None:
            C = C + np.outer(d, self.tyre_velocity_extra(t))
        K = free.K + kt * np.outer(d, b) + ct * np.outer(d, db)
        return Matrices(M=free.M, C=C, K=K)

    def elastic_stiffness(self, t: float = 0.0) -> np.ndarray:
        """Dense stiffness without the convective damping term: ``K0 + K b b^T`` (``K`` of
        :meth:`tyre_coefficients`)."""
        mats = self.matrices(t)
        _, db = self.contact_vector(t)
        return mats.K - self.tyre_coefficients(t)[1] * np.outer(self.force_vector(t), db)

    @functools.cached_property
    def mass_inv(self) -> np.ndarray:
        """Dense ``M^-1`` (n x n), computed once."""
        return np.linalg.inv(self.contact_free_matrices().M)

    def tyre_input(self, t) -> np.ndarray:
        """``M^-1 d(t)`` (:meth:`force_vector`; ``b`` without residual pairs): the coordinates'
        response direction to the tyre force, shape ``np.shape(t) + (n,)``."""
        return self.force_vector(t) @ self.mass_inv.T

    def state_space(self, t: float = 0.0) -> StateSpace:
        """The first-order form at time ``t`` (:class:`StateSpace`)."""
        mats = self.matrices(t)
        kt, ct = self.tyre_coefficients(t)
        return self._state_space(mats.C, mats.K, self.tyre_input(t), self.mass_inv @ self.deterministic_force(t), kt, ct)

    def contact_free_state_space(self) -> StateSpace:
        """The first-order form without the tyre (vehicle and runway blocks only): the part of
        :meth:`state_space` that does not depend on time; the tyre adds rank-one terms."""
        free = self.contact_free_matrices()
        zero = np.zeros(self.n)
        return self._state_space(free.C, free.K, zero, zero, self.tyre_stiffness, self.tyre_damping)

    def _state_space(self, C, K, tyre_input, load, kt, ct) -> StateSpace:
        n, Minv = self.n, self.mass_inv
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -(Minv @ K)
        A[n:, n:] = -(Minv @ C)
        lift = np.zeros(2 * n)
        lift[n:] = load
        u = np.zeros(2 * n)
        u[n:] = tyre_input
        return StateSpace(A=A, tyre_input=u, load=lift, tyre_stiffness=kt, tyre_damping=ct)

    def structured_form(self) -> StructuredForm:
        """The first-order form in the kernels' O(n_p) layout (:class:`StructuredForm`)."""
        Minv = self.vehicle_mass_inv
        return StructuredForm(
            vehicle_damping=np.ascontiguousarray(Minv @ self.vehicle_damping),
            vehicle_stiffness=np.ascontiguousarray(Minv @ self.vehicle_stiffness),
            tyre_direction=np.ascontiguousarray(Minv[:, self.Z2]),
            lift=Minv @ self.lift_vector,
            runway_damping=self.runway_damping / self.runway_mass,
            runway_stiffness=self.runway_stiffness / self.runway_mass,
            runway_compliance=1.0 / self.runway_mass,
            wavenumber=self.runway.wavenumber.copy(),
        )

    def first_order_matrix(self, t: float = 0.0) -> np.ndarray:
        """The paper's ``A`` (eq. 17) for ``p' + A p = P`` with ``p = [q', q]``: the negated
        :meth:`state_space` matrix in the paper's state order."""
        A = self.state_space(t).A
        n = self.n
        order = np.r_[n : 2 * n, 0:n]
        return -A[np.ix_(order, order)] + 0.0  # + 0.0: no negative zeros

    # ---------------------------------------------------------------------------------------
    # structured evaluation: O(n_p) per realisation

    def acceleration(self, t, q, qd, h=0.0, h_dot=0.0):
        """``q''`` from the equations of motion, in O(n_p) per column.

        Parameters
        ----------
        t : float
        q, qd : arrays of shape ``(n,)`` or ``(n, B)`` (a block of realisations)
        h, h_dot : road input at the contact (scalars or length-B arrays), mean plus random.

        Returns
        -------
        qdd : array shaped like ``q``
        """
        drive, disp, disp_vel, rate, rate_vel = self.contact_weights(t)  # every field, in order
        nv, r = self.n_vehicle, self.runway_slice
        qv, qr = q[:nv], q[r]
        qdv, qdr = qd[:nv], qd[r]
        delta = qv[self.Z2] - disp @ qr - h
        if self.residual_pairs is not None:
            delta = delta - disp_vel @ qdr
        delta_dot = qdv[self.Z2] - rate_vel @ qdr - rate @ qr - h_dot
        kt, ct = self.tyre_coefficients(t)
        if self.residual is not None:
            s, sd = self.road_depression(t)
            delta, delta_dot = delta + s, delta_dot + sd
        tyre = kt * delta + ct * delta_dot
        V = self.case.forward_speed(t)
        fv = -(self.vehicle_damping @ qdv) - self.vehicle_stiffness @ qv
        fv += (V * V * self.lift_vector).reshape((nv,) + (1,) * (q.ndim - 1))
        fv[self.Z2] -= tyre
        if self.oleo is not None:  # the strut beyond its linear twin
            extra = self.strut_extra(q, qd)
            fv[self.Z1] += extra
            fv[self.Z2] -= extra
        fr = (-self.runway_damping * qdr.T - self.runway_stiffness * qr.T).T
        fr += np.multiply.outer(drive, tyre - self.moving_load)
        # complex inputs are allowed (harmonic and pseudo-excitation responses)
        out = np.empty(q.shape, dtype=np.result_type(q, qd, h, h_dot, float))
        out[:nv] = self.vehicle_mass_inv @ fv
        out[r] = (fr.T / self.runway_mass).T
        return out

    def static_solution(self, t: float = 0.0, h: float = 0.0, extra: np.ndarray | None = None) -> np.ndarray:
        """Static deflection ``(K0 + K_us b b^T) q = F(t)`` under the deterministic loads at ``t``.

        Solved in O(n_p) by eliminating the runway block (diagonal plus rank one) and the
        rank-one tyre coupling; the convective term, a velocity effect, plays no part.
        """
        F = self.deterministic_force(t, h, 0.0)
        if extra is not None:
            F = F + extra
        # the runway block is driven along u and deflects the tyre along v: the same shapes for
        # sine modes, not for residual pairs (contact_weights)
        w = self.contact_weights(t)
        u, v = w.drive, w.disp
        kus = self.tyre_coefficients(t)[0]
        nv, r = self.n_vehicle, self.runway_slice
        k = self.runway_stiffness
        Fv, Fr = F[:nv], F[r]

        def runway_solve(y):
            # (diag(k) + K_us u v^T)^-1 y by Sherman-Morrison
            yk = y / k
            pk = u / k
            return yk - pk * (kus * (v @ yk) / (1.0 + kus * (v @ pk)))

        A = self.vehicle_stiffness.copy()
        A[self.Z2, self.Z2] += kus
        g = runway_solve(u)
        S = A.copy()
        S[self.Z2, self.Z2] -= kus * kus * (v @ g)
        rhs = Fv.copy()
        rhs[self.Z2] += kus * (v @ runway_solve(Fr))
        qv = np.linalg.solve(S, rhs)
        qr = runway_solve(Fr + kus * u * qv[self.Z2])
        return np.concatenate([qv, qr])

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """``(q0, qd0)`` of conventions §5.

        ``static``: the static solution under the loads acting at t = 0 (moving gear load, lift at
        V(0)), at rest. ``touchdown``: strut and tyre unloaded (``z1 = d_s + d_t``, ``z2 = d_t``),
        ``z1' = z2' = -v_sink``, wings at rest relative to the root, runway unloaded and at rest.
        """
        init = self.case.initial
        qd0 = np.zeros(self.n)
        if init.state == "static":
            q0 = self.static_solution(0.0)
            if self.oleo is not None:  # the gas spring's equilibrium: its twin's, corrected
                u = np.zeros(self.n)
                u[self.Z1], u[self.Z2] = 1.0, -1.0
                for _ in range(50):
                    q1 = self.static_solution(0.0, extra=u * self.strut_extra(q0, qd0))
                    if np.max(np.abs(q1 - q0)) <= 1e-14 * max(1.0, np.max(np.abs(q1))):
                        break
                    q0 = q1
                q0 = q1
            return q0, qd0
        d_t = self.gear_load / self.tyre_stiffness
        if self.residual is not None:  # no load in the series pair: tyre force W_g at delta = d_t
            d_t = self.gear_load / self.tyre_coefficients(0.0)[0] - self.road_depression(0.0)[0]
        # the strut unloaded: the linear one at its static deflection, the oleo strut hanging on
        # its top-out stop (which holds the gas preload: zero net force at s = -preload / k_stop)
        if self.oleo is None:
            d_s = self.strut_load / self.case.aircraft.strut_stiffness
        else:
            d_s = self.oleo.s_g + self.oleo.preload() / self.oleo.k_stop
        q0 = np.zeros(self.n)
        q0[self.Z1] = d_s + d_t
        q0[self.Z2] = d_t
        qd0[self.Z1] = qd0[self.Z2] = -init.sink_velocity
        return q0, qd0

    def energy(self, t, q, qd) -> float:
        """Mechanical energy ``1/2 q'^T M q' + 1/2 q^T (K0 + K b b^T) q`` about static
        equilibrium, for a free run (no road input); with residual flexibility ``1/2 K_eff
        delta^2`` is the energy of the tyre and the residual spring in series. Residual pairs
        are no mechanical elements (they are read through their velocity too): no energy."""
        if self.residual_pairs is not None:
            raise MCSimError(
                "energy: not defined with runway.residual_pairs (the pairs are a fitted realisation, not springs and masses)"
            )
        if self.oleo is not None:
            raise MCSimError("energy: defined for the linear gear (the oleo strut's gas spring is not quadratic)")
        nv, r = self.n_vehicle, self.runway_slice
        psi, _ = self.contact(t)
        kin = 0.5 * qd[:nv] @ self.vehicle_mass @ qd[:nv] + 0.5 * np.sum(self.runway_mass * qd[r] ** 2)
        pot = 0.5 * q[:nv] @ self.vehicle_stiffness @ q[:nv] + 0.5 * np.sum(self.runway_stiffness * q[r] ** 2)
        delta = q[self.Z2] - psi @ q[r]
        return float(kin + pot + 0.5 * self.tyre_coefficients(t)[0] * delta * delta)

    def frozen_eigenvalues(self) -> np.ndarray:
        """Eigenvalues ``lambda`` (rad/s) of the frozen first-order system ``p' = -A p``.

        The paper's ``alpha_i`` are ``-lambda_i``. Sorted by imaginary part, then real part.
        """
        model = self if self.frozen else frozen_variant(self)
        lam = np.linalg.eigvals(-model.first_order_matrix(0.0))
        return lam[np.lexsort((lam.real, lam.imag))]


@with_pinned_blas
def frozen_variant(model: AircraftRunwayModel) -> AircraftRunwayModel:
    """The same model with ``coupling = "frozen"`` at its ``x_ref``, built from the replaced case
    (the modal analyses are reused; residual pairs are refitted, since the frozen runway's
    receptance does not move)."""
    runway = dataclasses.replace(model.case.runway, coupling="frozen", x_ref=model.x_ref)
    return AircraftRunwayModel(dataclasses.replace(model.case, runway=runway), modes=(model.wing_modes, model.runway))


@with_pinned_blas
def build_model(case: Case) -> AircraftRunwayModel:
    """Assemble the model of ``case`` (wing and runway modal analyses included)."""
    return AircraftRunwayModel(case)


def control_twin(case: Case) -> Case:
    """The twin a nonlinear run's control variates follow (:mod:`mcsim.ensemble.control`): the
    case's own linear gear (``aircraft.strut_stiffness``, ``strut_damping``), run with bilateral
    contact. Unlike :func:`linear_twin` (the tangent at rest, whose damping is the orifice's
    slope there, ``c_l``) it damps like the orifice does in motion: the built-in oleo variants
    were sized so that their statistically linearised damping is the paper's ``C_s``
    (docs/model.md), and the closer the twin, the larger the variance reduction."""
    if case.gear.model == "linear":
        return case
    return dataclasses.replace(case, gear=dataclasses.replace(case.gear, model="linear"))


def linear_twin(case: Case) -> Case:
    """``case`` on the paper's linear gear: an oleo strut replaced by its tangent at the initial
    static closure (``K_s = dF/ds`` there, ``C_s = c_l``, the linear damping; the orifice's
    ``s'|s'|`` has no slope at rest). The linear closed forms of an oleo case are this twin's;
    ``case`` itself when its gear is linear."""
    if case.gear.model != "oleo":
        return case
    model = build_model(case)
    aircraft = dataclasses.replace(case.aircraft, strut_stiffness=model.strut_stiffness, strut_damping=model.strut_damping)
    return dataclasses.replace(case, aircraft=aircraft, gear=dataclasses.replace(case.gear, model="linear"))
