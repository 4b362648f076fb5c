"""The oleo-pneumatic strut: a polytropic gas spring, an orifice, and two stops.

At closure ``s`` from full extension (compression positive) and closure rate ``v = s'``, the
strut's force on the fuselage, upward, is::

    F(s, v) = A [p0 (V0 / (V0 - A s))^n - p_atm] + c(v) v |v| + c_l v,   0 <= s <= stroke,

``c(v)`` the orifice coefficient in compression (``v > 0``) or extension. The stops (docs/model.md):
beyond the stroke the piston cannot move, the gas force stays at its value there and the
bottoming stop adds ``k_stop (s - stroke)``; below full extension the top-out stop adds
``k_stop s`` (a pull: the strut cannot extend). So the force is finite and piecewise smooth for
every ``s``, which is what a Gaussian expectation over ``s`` needs (the gas law's singularity at
``V0 = A s`` lies beyond the stroke, where the stop has replaced it).

The model's coordinates are displacements from the equilibrium under gravity: ``s = s_g + z2 -
z1`` with ``s_g`` the closure under the weight above the strut, and the strut adds
``(e_z1 - e_z2) (F - W_s)`` to the generalised forces.

The scalar force law is compiled once (:func:`strut_force`) and read by the kernels, the model
and the statistical linearisation alike.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["OleoStrut", "strut_force", "strut_forces", "gas_force_from_table", "TOP_OUT", "BOTTOMING", "GAS_TABLE_NODES"]

TOP_OUT = 1  # stop codes (bits): the strut at full extension ...
BOTTOMING = 2  # ... or at the end of its stroke
# The kernels read the gas force from a cubic Hermite table of its values and slopes at this many
# uniform closures on [0, stroke] instead of evaluating the power law (one log and one exp) at
# every stage of every realisation: that alone cost as much as the rest of the stage kernel. The
# table's error is below 1e-10 of the force on the built-in design (tests/test_oleo.py), far
# below the integrators' errors.
GAS_TABLE_NODES = 8193


@njit(cache=True, nogil=True)
def strut_force(s, v, area, volume, p0, n, p_atm, c_comp, c_ext, c_lin, stroke, k_stop):
    """``(F, dF/ds, dF/dv, stop)`` of the strut at closure ``s`` and rate ``v`` (module
    docstring); ``stop`` is :data:`TOP_OUT`, :data:`BOTTOMING` or 0."""
    stop = 0
    sg = s
    if s < 0.0:
        sg, stop = 0.0, TOP_OUT
    elif s > stroke:
        sg, stop = stroke, BOTTOMING
    ratio = volume / (volume - area * sg)
    p = p0 * ratio**n
    f = area * (p - p_atm)
    k = 0.0 if stop else n * area * area * p / (volume - area * sg)
    if stop == TOP_OUT:
        f += k_stop * s
        k = k_stop
    elif stop == BOTTOMING:
        f += k_stop * (s - stroke)
        k = k_stop
    c = c_comp if v >= 0.0 else c_ext
    f += c * v * abs(v) + c_lin * v
    return f, k, 2.0 * c * abs(v) + c_lin, stop


@njit(cache=True, nogil=True)
def gas_force_from_table(s, v, law, gas, slope):
    """``(F, stop)`` of :func:`strut_force` with the gas force read from its Hermite table
    (:data:`GAS_TABLE_NODES` values ``gas`` and slopes ``slope`` on ``[0, stroke]``). Written
    without branches (clamps, comparisons as numbers): five times faster in the kernels' loops
    than the same law with them."""
    stroke, k_stop, c_comp, c_ext, c_lin = law[8], law[9], law[5], law[6], law[7]
    n = gas.size
    dx = stroke / (n - 1)
    sg = min(max(s, 0.0), stroke)
    u = sg / dx
    i = min(int(u), n - 2)
    x = u - i
    x2 = x * x
    x3 = x2 * x
    f = (2.0 * x3 - 3.0 * x2 + 1.0) * gas[i] + (x3 - 2.0 * x2 + x) * dx * slope[i]
    f += (3.0 * x2 - 2.0 * x3) * gas[i + 1] + (x3 - x2) * dx * slope[i + 1]
    f += k_stop * (s - sg)  # the stops: s - sg is s below full extension, s - stroke beyond the stroke
    c = c_ext + (c_comp - c_ext) * (v >= 0.0)
    return f + c * v * abs(v) + c_lin * v, TOP_OUT * (s < 0.0) + BOTTOMING * (s > stroke)


@njit(cache=True, nogil=True)
def strut_forces(s, v, area, volume, p0, n, p_atm, c_comp, c_ext, c_lin, stroke, k_stop, f, k, c):
    """:func:`strut_force` over arrays ``s``, ``v`` into ``f``, ``k``, ``c``."""
    for i in range(s.size):
        f[i], k[i], c[i], _ = strut_force(s[i], v[i], area, volume, p0, n, p_atm, c_comp, c_ext, c_lin, stroke, k_stop)


class OleoStrut:
    """The strut of a :class:`~mcsim.case.config.GearSpec` with ``model = "oleo"``, carrying
    ``strut_load`` (the weight above it) at its static closure ``s_g``."""

    def __init__(self, spec, strut_load: float):
        self.spec = spec
        self.area, self.volume, self.p0 = spec.piston_area, spec.gas_volume, spec.inflation_pressure
        self.n, self.p_atm = spec.polytropic_exponent, spec.atmospheric_pressure
        self.c_comp, self.c_ext, self.c_lin = spec.orifice_damping, spec.extension_damping, spec.linear_damping
        self.stroke = spec.stroke
        self.strut_load = float(strut_load)
        gas_at_stroke = self.n * self.area**2 * self.gas_pressure(self.stroke) / (self.volume - self.area * self.stroke)
        self.k_stop = float(spec.stop_stiffness if spec.stop_stiffness is not None else gas_at_stroke)
        self.s_g = self.closure_under(self.strut_load)

    @property
    def parameters(self) -> tuple:
        """The scalars :func:`strut_force` takes after ``s`` and ``v``."""
        return (self.area, self.volume, self.p0, self.n, self.p_atm, self.c_comp, self.c_ext, self.c_lin, self.stroke, self.k_stop)

    def gas_table(self) -> tuple[np.ndarray, np.ndarray]:
        """The gas force and its slope at :data:`GAS_TABLE_NODES` uniform closures on the stroke."""
        s = np.linspace(0.0, self.stroke, GAS_TABLE_NODES)
        F, k, _ = self.force(s, np.zeros_like(s))
        return np.ascontiguousarray(F), np.ascontiguousarray(k)

    def gas_pressure(self, s: float) -> float:
        return self.p0 * (self.volume / (self.volume - self.area * s)) ** self.n

    def force(self, s, v=0.0):
        """``(F, dF/ds, dF/dv)`` at arrays (or scalars) ``s``, ``v``."""
        s_arr, v_arr = np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(v, dtype=float))
        flat_s, flat_v = np.ascontiguousarray(s_arr).ravel(), np.ascontiguousarray(v_arr).ravel()
        f, k, c = np.empty(flat_s.size), np.empty(flat_s.size), np.empty(flat_s.size)
        strut_forces(flat_s, flat_v, *self.parameters, f, k, c)
        out = tuple(a.reshape(s_arr.shape) for a in (f, k, c))
        return tuple(float(a) for a in out) if np.ndim(s) == 0 and np.ndim(v) == 0 else out

    def preload(self) -> float:
        """The gas force at full extension."""
        return self.area * (self.p0 - self.p_atm)

    def closure_under(self, load: float) -> float:
        """The closure at which the gas spring carries ``load`` at rest (it lies within the
        stroke: :func:`check_oleo` refuses designs where it does not)."""
        lo, hi = 0.0, self.stroke
        if not self.preload() < load < float(self.force(self.stroke)[0]):
            raise ValueError(f"the gas spring carries {load:.6g} N outside its stroke")
        for _ in range(200):  # bisection: the gas force rises monotonically on the stroke
            mid = 0.5 * (lo + hi)
            if self.force(mid)[0] < load:
                lo = mid
            else:
                hi = mid
            if hi - lo <= 1e-15 * max(1.0, hi):
                break
        return 0.5 * (lo + hi)


def check_oleo(spec, strut_load: float, key: str = "gear") -> str | None:
    """Why an oleo design cannot carry ``strut_load`` (one sentence), or None."""
    if not spec.stroke < spec.gas_volume / spec.piston_area:
        return (
            f"{key}.stroke = {spec.stroke:g} m reaches the gas volume's end (gas_volume / piston_area = "
            f"{spec.gas_volume / spec.piston_area:.6g} m); accepted a stroke short of it"
        )
    if not spec.inflation_pressure > spec.atmospheric_pressure:
        return f"{key}.inflation_pressure = {spec.inflation_pressure:g} Pa: accepted an absolute pressure above atmospheric_pressure"
    strut = OleoStrut.__new__(OleoStrut)
    strut.area, strut.volume, strut.p0 = spec.piston_area, spec.gas_volume, spec.inflation_pressure
    strut.n, strut.p_atm, strut.stroke = spec.polytropic_exponent, spec.atmospheric_pressure, spec.stroke
    preload = strut.area * (strut.p0 - strut.p_atm)
    at_stroke = strut.area * (strut.gas_pressure(strut.stroke) - strut.p_atm)
    if not preload < strut_load:
        return (
            f"{key}: the gas preload at full extension, {preload:.6g} N, holds the static load {strut_load:.6g} N "
            "without compressing the strut; accepted a lower inflation_pressure or piston_area"
        )
    if not strut_load < at_stroke:
        return (
            f"{key}: the gas spring carries at most {at_stroke:.6g} N within its stroke, less than the static load "
            f"{strut_load:.6g} N; accepted a larger piston_area, gas_volume or inflation_pressure"
        )
    if not math.isfinite(at_stroke):
        return f"{key}: the gas force at the stroke is not finite; accepted a stroke short of the gas volume's end"
    return None
