"""Runway beam modes (conventions §3): a simply supported Euler-Bernoulli beam on a damped
Winkler foundation.

``psi_j(x) = sin(j pi x / L_p)``, modal mass ``m_p L_p / 2``,
``omega_j^2 = (E_p I_p (j pi / L_p)^4 + k_f) / m_p``, foundation damping
``c_f = 2 xi_f sqrt(k_f m_p)``: every mode has the damping rate ``c_f / m_p``. Runway modal
coordinates are therefore deflections (m) at the antinodes of their mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..case.config import RunwaySpec

__all__ = ["RunwayModes", "runway_modes"]


@dataclass(frozen=True)
class RunwayModes:
    """Modal data of the runway beam; arrays have length ``n_modes``."""

    length: float
    wavenumber: np.ndarray  # j pi / L_p (rad/m)
    omega: np.ndarray  # undamped natural frequencies (rad/s)
    modal_mass: np.ndarray  # m_p L_p / 2 (kg)
    modal_damping: np.ndarray  # c_f L_p / 2 (N s/m)
    modal_stiffness: np.ndarray  # modal_mass * omega^2 (N/m)
    foundation_damping: float  # c_f (N s/m^2)

    @property
    def n_modes(self) -> int:
        return len(self.omega)

    def shape(self, x) -> np.ndarray:
        """psi_j(x), shape ``(n_modes,) + np.shape(x)``."""
        return np.sin(np.multiply.outer(self.wavenumber, np.asarray(x, dtype=float)))

    def slope(self, x) -> np.ndarray:
        """d psi_j / dx at ``x``, shape ``(n_modes,) + np.shape(x)``."""
        k = self.wavenumber
        return (k * np.cos(np.multiply.outer(k, np.asarray(x, dtype=float))).T).T


def runway_modes(spec: RunwaySpec) -> RunwayModes:
    """The first ``spec.n_modes`` modes of the runway beam on its foundation."""
    j = np.arange(1, spec.n_modes + 1, dtype=float)
    k = j * np.pi / spec.length
    m_p = spec.mass_per_length
    omega2 = (spec.bending_stiffness * k**4 + spec.foundation_stiffness) / m_p
    c_f = 2.0 * spec.foundation_damping_ratio * np.sqrt(spec.foundation_stiffness * m_p)
    modal_mass = np.full(spec.n_modes, 0.5 * m_p * spec.length)
    return RunwayModes(
        length=spec.length,
        wavenumber=k,
        omega=np.sqrt(omega2),
        modal_mass=modal_mass,
        modal_damping=np.full(spec.n_modes, 0.5 * c_f * spec.length),
        modal_stiffness=modal_mass * omega2,
        foundation_damping=c_f,
    )
