"""A user's own closed form, checked by ``mcsim validate``: the stationary variance of a quarter car.

The case ``quarter-car.toml`` (next to this file) is the taxi-60 aircraft with rigid wings on a
rigid runway and no lift: a sprung mass ``M1`` (the fuselage and the wings riding on it) on the
strut, an unsprung mass ``M2`` on the tyre, driven at the speed ``V`` by the Gaussian roughness
``Phi(W) = A_r exp(-k_r W^2)`` (two-sided, W in rad/m). In the stationary state

    Var z(t) = 2 int_0^inf |H(W V)|^2 Phi(W) dW,

with ``H(omega)`` the frequency response of the two-mass system to the road height (times
``omega^2`` for a velocity, ``omega^4`` for an acceleration). This script evaluates that formula
and writes it as a reference CSV, together with a copy whose variances are 5 % too large:

    python docs/examples/quarter_car.py            # writes quarter_car.csv and quarter_car_5pc.csv
    mcsim validate docs/examples/quarter-car.toml --channels z1.disp,z1.vel,z1.acc,z2.disp \\
        --reference mine=quarter_car.csv --reference off=quarter_car_5pc.csv --compare-from 10 -o qc

The formula is stationary, so the comparison starts once the transient from rest has died out
(the slowest mode decays as exp(-0.46 t); by t = 10 s its share of the variance is 1e-4).
Nothing here comes from mcsim: the parameters are the case's (``mcsim show``), the wing mass is
what ``mcsim modes`` prints for each rigid wing.
"""

from __future__ import annotations

import math
import sys

import numpy as np
from scipy.integrate import quad

M1 = 144000.0 + 2 * 597.8  # sprung mass plus both rigid wings (kg)
M2 = 2220.0  # unsprung mass (kg)
KS, CS = 29620000.0, 1030000.0  # strut stiffness (N/m), damping (N s/m)
KT, CT = 16920000.0, 5000.0  # tyre stiffness (N/m), damping (N s/m)
V = 60.0 / 3.6  # speed (m/s)
A_R, K_R = 5.1e-6, 0.102  # Gaussian roughness


def frequency_response(omega: float) -> tuple[complex, complex]:
    """``(z1, z2)`` per unit road height at circular frequency ``omega`` (rad/s)."""
    iw = 1j * omega
    a11 = -(omega**2) * M1 + iw * CS + KS
    a12 = -(iw * CS + KS)
    a22 = -(omega**2) * M2 + iw * (CS + CT) + KS + KT
    road = KT + iw * CT
    det = a11 * a22 - a12 * a12
    return -a12 * road / det, a11 * road / det


def stationary_variance(which: int, power: int) -> float:
    """Variance of coordinate ``which`` (0: z1, 1: z2) differentiated ``power / 2`` times."""

    def integrand(W):
        omega = W * V
        return abs(frequency_response(omega)[which]) ** 2 * omega**power * A_R * math.exp(-K_R * W * W)

    top = 12.0 / math.sqrt(K_R)  # exp(-144): the tail carries nothing
    peaks = [8.66 / V, 48.8 / V]  # the resonances, for the quadrature
    return 2.0 * quad(integrand, 0.0, top, points=peaks, limit=500, epsabs=0.0, epsrel=1e-10)[0]


def write(path: str, factor: float = 1.0, t_start: float = 10.0, t_end: float = 20.0) -> None:
    """The reference CSV: ``t`` and the variance columns, constant in time from ``t_start``."""
    columns = {
        "z1.disp.var": stationary_variance(0, 0),
        "z1.vel.var": stationary_variance(0, 2),
        "z1.acc.var": stationary_variance(0, 4),
        "z2.disp.var": stationary_variance(1, 0),
    }
    with open(path, "w") as fh:
        fh.write("# stationary quarter-car variances, 2 int |H(W V)|^2 Phi(W) dW; units m^2, (m/s)^2, (m/s^2)^2, m^2\n")
        if factor != 1.0:
            fh.write(f"# every variance multiplied by {factor:g} (a wrong closed form)\n")
        fh.write("t," + ",".join(columns) + "\n")
        # every output time of the run (0.01 s): a reference is compared at its own times only
        for t in np.linspace(t_start, t_end, 1001):
            fh.write(f"{t:g}," + ",".join(f"{factor * v:.12e}" for v in columns.values()) + "\n")


if __name__ == "__main__":
    folder = sys.argv[1] if len(sys.argv) > 1 else "."
    write(f"{folder}/quarter_car.csv")
    write(f"{folder}/quarter_car_5pc.csv", factor=1.05)
    print(f"wrote {folder}/quarter_car.csv and {folder}/quarter_car_5pc.csv")
