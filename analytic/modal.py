"""Complex modal decoupling of the frozen first-order system (paper eqs 16-21).

The model's frozen equations ``M q'' + C q' + K q = F`` are written with the state
``x = [q, q']`` as ``x' = A x + b_k h + b_c h' + f_0`` (``h`` the road input at the contact, ``f_0``
the constant loads), and ``A = V diag(lambda) V^-1``. The paper uses ``p = [q', q]``,
``p' + A_paper p = P``, whose eigenvalues are ``alpha = -lambda``; the modal coordinates are the same
up to ordering. Every output channel ``y = C x + D h + E h'`` becomes ``y = sum_i c_i xi_i + D h + E h'``
with ``xi' = lambda xi + g h + e h' + phi_0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcsim.case.applicability import modal_reason
from mcsim.model.channels import output_map
from mcsim.support.errors import MCSimError

__all__ = ["ModalSystem", "modal_system"]


@dataclass(frozen=True)
class ModalSystem:
    """The decoupled frozen system and the modal form of chosen output channels.

    Attributes
    ----------
    lam : eigenvalues ``lambda_i`` (2n,) of ``x' = A x``; the paper's ``alpha_i = -lambda_i``.
    V, Vinv : modal matrix and its inverse.
    g, e, phi0 : modal input vectors of ``h``, ``h'`` and the constant loads (2n,).
    channels : the output names; C_modal (n_ch, 2n), D (n_ch,), E (n_ch,), y0 (n_ch,) the
        constant part of each output from the constant loads (accelerations only).
    reconstruction_error : ``||V diag(lambda) V^-1 - A|| / ||A||``; condition : ``cond(V)``.
    x0 : the initial state.
    """

    lam: np.ndarray
    V: np.ndarray
    Vinv: np.ndarray
    g: np.ndarray
    e: np.ndarray
    phi0: np.ndarray
    channels: list
    C_modal: np.ndarray
    D: np.ndarray
    E: np.ndarray
    y0: np.ndarray
    reconstruction_error: float
    condition: float
    x0: np.ndarray
    speed: float


def modal_system(model, channels, *, variable_speed: bool = False) -> ModalSystem:
    """Decouple ``model`` (frozen coupling) and map ``channels`` to modal form.

    Raises :class:`~mcsim.support.errors.MCSimError` for a moving coupling, and for a varying speed unless
    ``variable_speed`` (the random response's modal data do not depend on the speed; the mean's
    constant loads, lift among them, do, and are then not meaningful).
    """
    case = model.case
    reason = modal_reason(case, variable_speed=variable_speed)
    if reason:
        raise MCSimError(reason)
    ss = model.state_space(0.0)  # constant speed, frozen coupling: the loads are constant too
    A = ss.A
    lam, V = np.linalg.eig(A)
    Vinv = np.linalg.inv(V)
    recon = np.linalg.norm(V @ np.diag(lam) @ Vinv - A) / np.linalg.norm(A)
    rows = output_map(model, 0.0, channels).state_space(ss)
    q0, qd0 = model.initial_state()
    return ModalSystem(
        lam=lam,
        V=V,
        Vinv=Vinv,
        g=Vinv @ ss.road,
        e=Vinv @ ss.road_rate,
        phi0=Vinv @ ss.load,
        channels=list(channels),
        C_modal=rows.C @ V,
        D=rows.D,
        E=rows.E,
        y0=rows.y0,
        reconstruction_error=float(recon),
        condition=float(np.linalg.cond(V)),
        x0=np.concatenate([q0, qd0]),
        speed=case.motion.speed,
    )
