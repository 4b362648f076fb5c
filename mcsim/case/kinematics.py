"""The aircraft's forward motion, written once for Python and for the Numba kernels.

``x_c(t) = a0 + V0 t + acceleration t^2 / 2`` (the paper's eq. 1 with m = 2) and
``V(t) = V0 + acceleration t``. The same source is compiled for the kernels, so the contact
position the closed forms, the sampler and the engine use is one expression, bit for bit.
"""

from __future__ import annotations

from numba import njit

__all__ = ["contact_kinematics", "contact_kinematics_kernel"]


def contact_kinematics(t, a0, speed, acceleration):
    """``(x_c(t), V(t))`` for scalars or arrays ``t`` (s); positions in m, speeds in m/s."""
    return a0 + speed * t + 0.5 * acceleration * t * t, speed + acceleration * t


contact_kinematics_kernel = njit(cache=True, nogil=True)(contact_kinematics)
