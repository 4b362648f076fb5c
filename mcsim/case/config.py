"""Case configuration: validated dataclasses, loaded from TOML on top of a built-in base case.

A case is the single description of an aircraft, a runway and a manoeuvre that both the
simulator (:mod:`mcsim`) and the closed forms (:mod:`analytic`) consume. It is plain data:
:func:`load_case` resolves a built-in name or a TOML file into a :class:`Case`, checking every
key, type and range in one place (the ``_check`` helpers below), and :func:`case_to_toml` writes
the fully resolved case back.

A TOML file names its base case and overrides any parameter::

    base = "taxi-60"
    duration = 10.0
    [aircraft]
    sprung_mass = 1.2e5
    [wing]               # both wings
    n_modes = 4
    [wing.right]         # one side only
    stores = [{ position = 0.5, mass = 120.0 }]

Unknown keys and sections are errors: a misspelt key that was silently ignored would be a wrong
result.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import tomli_w

from ..support.budget import CEILINGS
from ..support.errors import CaseError
from ..support.inputs import read_input
from .builtin import builtin_case_dict, builtin_case_names, deep_merge
from .kinematics import contact_kinematics
from .psd import ISO8608_CLASSES, psd_model

STANDARD_GRAVITY = 9.80665  # m/s^2
MAX_CASE_BYTES = 64 * 2**20  # a case file: keys and, at most, a few tables of 1e5 numbers
MAX_DURATION = 1e5  # s: a day of taxiing; a longer run is a unit mistake
MAX_MEAN_HEIGHT = 100.0  # m: the mean profile of a runway (a slope of 0.5 over 200 m)
MIN_MEAN_WAVELENGTH = 1.0  # m: shorter unevenness belongs to the random roughness, not the mean
SECTION_RATIO = (1e-4, 1e4)  # a wing section's mass or stiffness over the root's

# --------------------------------------------------------------------------------------------
# field declarations: every parameter carries its accepted range and unit, so that validation
# and the error messages come from one table.


def _param(default: Any = dataclasses.MISSING, *, check: str, unit: str = "", doc: str = "", bounds: tuple | None = None):
    """A case key: its type and sign (``check``), unit, meaning, and its physical range ``bounds``
    (inclusive ``(lo, hi)``; a value outside it is refused because the model's numbers stop
    meaning anything there, long before double precision breaks)."""
    kw = {} if default is dataclasses.MISSING else {"default": default}
    return field(metadata={"check": check, "unit": unit, "doc": doc, "bounds": bounds}, **kw)


def _list_param(default_factory, *, check: str, unit: str = "", doc: str = "", bounds: tuple | None = None):
    return field(default_factory=default_factory, metadata={"check": check, "unit": unit, "doc": doc, "bounds": bounds})


_RANGE_TEXT = {
    "positive": "a finite number > 0",
    "nonneg": "a finite number >= 0",
    "finite": "a finite number",
    "fraction": "a finite number in [0, 1]",
    "count": "an integer >= 0",
    "count1": "an integer >= 1",
    "bool": "true or false",
    "poly": "a non-empty array of finite numbers",
    "optional_nonneg": "a finite number >= 0 (omit for the default)",
    "polyx": "an array of finite numbers (may be empty)",
    "optional_positive": "a finite number > 0 (omit for the default)",
    "string": "a string",
    "optional_string": "a non-empty string (omit for none)",
    "optional_sha256": "64 hexadecimal digits (omit to record the file's digest when the case loads)",
}


def _fail(key: str, value: Any, accepted: str, unit: str = "") -> CaseError:
    unit_txt = f" ({unit})" if unit else ""
    return CaseError(f"case key '{key}' = {value!r}: accepted {accepted}{unit_txt}")


def _accepted(check: str, bounds: tuple | None) -> str:
    if bounds is None:
        return _RANGE_TEXT[check]
    lo, hi = bounds
    kind = "an integer" if check in ("count", "count1") else "a finite number"
    left = "(" if check in ("positive", "optional_positive") and lo == 0 else "["
    return f"{kind} in {left}{lo:g}, {hi:g}]"


def _check_number(key: str, value: Any, check: str, unit: str, bounds: tuple | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(key, value, _accepted(check, bounds), unit)
    try:
        v = float(value)
    except OverflowError:  # an integer beyond double precision
        raise _fail(key, value, _accepted(check, bounds), unit) from None
    if not math.isfinite(v) or (bounds is not None and not bounds[0] <= v <= bounds[1]):
        raise _fail(key, value, _accepted(check, bounds), unit)
    if check in ("positive", "optional_positive") and not v > 0:
        raise _fail(key, value, _RANGE_TEXT[check], unit)
    if check in ("nonneg", "optional_nonneg") and not v >= 0:
        raise _fail(key, value, _RANGE_TEXT[check], unit)
    if check == "fraction" and not 0.0 <= v <= 1.0:
        raise _fail(key, value, _RANGE_TEXT[check], unit)
    return v


def _check_value(key: str, value: Any, check: str, unit: str, bounds: tuple | None = None) -> Any:
    """Check one raw TOML value against its declared type and range and return it converted."""
    if check in ("count", "count1"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(key, value, _accepted(check, bounds), unit)
        if value < (1 if check == "count1" else 0) or (bounds is not None and not bounds[0] <= value <= bounds[1]):
            raise _fail(key, value, _accepted(check, bounds), unit)
        return int(value)
    if check == "bool":
        if not isinstance(value, bool):
            raise _fail(key, value, _RANGE_TEXT[check], unit)
        return value
    if check.startswith("choice:"):
        choices = check.split(":", 1)[1].split("|")
        if value not in choices:
            raise _fail(key, value, "one of " + ", ".join(f'"{c}"' for c in choices), unit)
        return value
    if check in ("poly", "polyx"):
        if not isinstance(value, list) or (check == "poly" and not value):
            raise _fail(key, value, _RANGE_TEXT[check], unit)
        if len(value) > _MAX_ARRAY:
            raise _fail(key, f"<array of {len(value)}>", f"at most {_MAX_ARRAY} numbers", unit)
        return tuple(_check_number(f"{key}[{i}]", v, "finite", unit, bounds) for i, v in enumerate(value))
    if check in ("optional_nonneg", "optional_positive") and value is None:
        return None
    if check == "optional_sha256":
        if value is None:
            return None
        if not (isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdef" for c in value)):
            raise _fail(key, value, _RANGE_TEXT[check], unit)
        return value
    if check in ("string", "optional_string"):
        if check == "optional_string" and value is None:
            return None
        if not isinstance(value, str) or not value:
            raise _fail(key, value, _RANGE_TEXT[check], unit)
        return value
    return _check_number(key, value, check, unit, bounds)


_MAX_ARRAY = 100_000  # numbers in one array key (a modulation table of a 100 km runway at 1 m)


def _build(cls, raw: dict, prefix: str, sub: dict | None = None):
    """Build dataclass ``cls`` from the raw table ``raw``; ``sub`` maps nested sections to builders."""
    sub = sub or {}
    if not isinstance(raw, dict):
        raise CaseError(f"case section '{prefix}' must be a table, got {raw!r}")
    names = {f.name for f in fields(cls)}
    for key in raw:
        if key not in names:
            accepted = ", ".join(sorted(names))
            where = f"{prefix}.{key}" if prefix else key
            raise CaseError(f"unknown case key '{where}': accepted keys here are {accepted}")
    kwargs = {}
    for f in fields(cls):
        key = f"{prefix}.{f.name}" if prefix else f.name
        if f.name in sub:
            kwargs[f.name] = sub[f.name](raw.get(f.name, {}), key)
            continue
        if f.name not in raw:
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            raise CaseError(f"case key '{key}' is missing")
        kwargs[f.name] = _check_value(key, raw[f.name], f.metadata["check"], f.metadata["unit"], f.metadata["bounds"])
    return cls(**kwargs)


# --------------------------------------------------------------------------------------------
# the sections of a case


@dataclass(frozen=True, kw_only=True)
class AircraftSpec:
    """Fuselage and landing gear (paper section 3; conventions §2)."""

    sprung_mass: float = _param(check="positive", unit="kg", doc="fuselage mass M_s, wings excluded", bounds=(1.0, 1e7))
    unsprung_mass: float = _param(check="positive", unit="kg", doc="landing-gear mass M_us", bounds=(0.1, 1e6))
    strut_stiffness: float = _param(check="positive", unit="N/m", doc="linearised strut K_s", bounds=(1.0, 1e11))
    strut_damping: float = _param(check="nonneg", unit="N s/m", doc="linearised strut C_s", bounds=(0, 1e10))
    tyre_stiffness: float = _param(check="positive", unit="N/m", doc="tyre K_us", bounds=(1.0, 1e11))
    tyre_damping: float = _param(check="nonneg", unit="N s/m", doc="tyre C_us", bounds=(0, 1e10))
    gravity: float = _param(
        STANDARD_GRAVITY,
        check="positive",
        unit="m/s^2",
        doc="gravity for the static gear load and the landing initial state",
        bounds=(0.1, 100.0),
    )


@dataclass(frozen=True, kw_only=True)
class MotionSpec:
    """Forward motion x_c(t) = a0 + V0 t + acceleration t^2 / 2 (paper eq. 1 with m = 2)."""

    a0: float = _param(check="nonneg", unit="m", doc="contact position at t = 0", bounds=(0, 1e5))
    speed_kmh: float = _param(check="nonneg", unit="km/h", doc="forward speed at t = 0", bounds=(0, 1500.0))
    acceleration: float = _param(0.0, check="finite", unit="m/s^2", doc="negative brakes", bounds=(-50.0, 50.0))

    @property
    def speed(self) -> float:
        """Initial forward speed in m/s (the one conversion from km/h)."""
        return self.speed_kmh / 3.6


@dataclass(frozen=True, kw_only=True)
class InitialSpec:
    """Initial state (conventions §5): ``static`` for taxi and take-off, ``touchdown`` for landing."""

    state: str = _param("static", check="choice:static|touchdown")
    sink_velocity: float = _param(
        0.0, check="nonneg", unit="m/s", doc="vertical speed at touchdown (state = touchdown)", bounds=(0, 30.0)
    )


@dataclass(frozen=True, kw_only=True)
class StoreSpec:
    """A concentrated mass on a wing."""

    position: float = _param(check="fraction", unit="fraction of semi-span")
    mass: float = _param(check="positive", unit="kg", bounds=(1e-3, 1e6))


@dataclass(frozen=True, kw_only=True)
class WingSpec:
    """One flexible, variable-section, clamped-free wing (conventions §2)."""

    n_modes: int = _param(check="count", doc="retained bending modes n_w; 0 is a rigid wing", bounds=(0, 40))
    semi_span: float = _param(check="positive", unit="m", doc="L_w", bounds=(0.1, 500.0))
    root_stiffness: float = _param(check="positive", unit="N m^2", doc="E_w I_w(0)", bounds=(1.0, 1e13))
    root_mass: float = _param(check="positive", unit="kg/m", doc="rho_w A_w(0)", bounds=(1e-3, 1e6))
    mass_poly: tuple = _list_param(
        lambda: (1.0,),
        check="poly",
        doc="Q(xi): m(s) = root_mass * Q(s / L_w), coefficients of xi^0, xi^1, ...",
        bounds=(-1e6, 1e6),
    )
    stiffness_poly: tuple = _list_param(
        lambda: (1.0,), check="poly", doc="P(xi): EI(s) = root_stiffness * P(s / L_w)", bounds=(-1e6, 1e6)
    )
    damping_rate: float = _param(check="nonneg", unit="1/s", doc="D = c_w(0) / (rho_w A_w(0))", bounds=(0, 1e4))
    stores: tuple = _list_param(tuple, check="stores")
    fe_elements: int = _param(160, check="count1", doc="cubic Hermite elements of the modal analysis", bounds=(8, 2000))


@dataclass(frozen=True, kw_only=True)
class RunwaySpec:
    """Euler-Bernoulli runway beam on a damped Winkler foundation, simply supported (conventions §3)."""

    n_modes: int = _param(check="count", doc="runway modes n_p; 0 is a rigid runway", bounds=(0, 20000))
    length: float = _param(check="positive", unit="m", doc="L_p", bounds=(1.0, 1e5))
    mass_per_length: float = _param(check="positive", unit="kg/m", doc="m_p", bounds=(1.0, 1e7))
    bending_stiffness: float = _param(check="positive", unit="N m^2", doc="E_p I_p", bounds=(1.0, 1e13))
    foundation_stiffness: float = _param(check="positive", unit="N/m^2", doc="k_f", bounds=(1.0, 1e13))
    foundation_damping_ratio: float = _param(check="nonneg", doc="xi_f: c_f = 2 xi_f sqrt(k_f m_p)", bounds=(0, 100.0))
    coupling: str = _param("moving", check="choice:moving|frozen")
    x_ref: float | None = _param(
        None,
        check="optional_nonneg",
        unit="m",
        doc="frozen contact point; default the contact position at mid-run",
        bounds=(0, 1e5),
    )
    moving_weight: bool = _param(True, check="bool", doc="include the static gear load on the runway")
    residual_flexibility: bool = _param(
        False,
        check="bool",
        doc="add the truncated modes' compliance at the contact, in series with the tyre (mcsim.model.residual)",
    )
    residual_pairs: int = _param(
        0,
        check="count",
        doc="pole pairs that carry the truncated modes' dynamics (mcsim.model.receptance); 0: quasi-static residual; "
        "at most 6, whose fit takes under 9 s on two cores",
        bounds=(0, 6),
    )


@dataclass(frozen=True, kw_only=True)
class GaussianPSD:
    """The paper's PSD Phi(W) = A_r exp(-k_r W^2), two-sided in W (rad/m) (conventions §4)."""

    kind: str = _param("gaussian", check="choice:gaussian")
    A_r: float = _param(check="nonneg", unit="m^3/rad", bounds=(0, 1.0))
    k_r: float = _param(check="positive", unit="m^2/rad^2", bounds=(1e-6, 1e8))

    @property
    def variance(self) -> float:
        """int_{-inf}^{inf} Phi dW = A_r sqrt(pi / k_r)."""
        return self.A_r * math.sqrt(math.pi / self.k_r)


@dataclass(frozen=True, kw_only=True)
class ISO8608PSD:
    """ISO 8608 power law, one-sided in cycles/m: ``G_d(n) = G_d(n0) (n / n0)^-w`` on
    ``n_min <= n <= n_max``; converted to the two-sided rad/m convention in :mod:`mcsim.case.psd`.

    ``road_class`` A-H takes the class's geometric-mean ``G_d(n0)`` (16, 64, ..., 262144 x 1e-6 m^3);
    ``G0`` (m^3), when given, overrides it.
    """

    kind: str = _param("iso8608", check="choice:iso8608")
    road_class: str = _param("C", check="choice:" + "|".join(ISO8608_CLASSES))
    G0: float | None = _param(None, check="optional_positive", unit="m^3", doc="G_d(n0)", bounds=(1e-12, 10.0))
    waviness: float = _param(2.0, check="positive", doc="w", bounds=(0.1, 10.0))
    n0: float = _param(0.1, check="positive", unit="cycles/m", bounds=(1e-3, 10.0))
    n_min: float = _param(0.011, check="positive", unit="cycles/m", bounds=(1e-5, 100.0))
    n_max: float = _param(2.83, check="positive", unit="cycles/m", bounds=(1e-4, 1000.0))


@dataclass(frozen=True, kw_only=True)
class TablePSD:
    """A tabulated PSD read from a two-column CSV file (``#`` comments allowed).

    ``convention = "two-sided-rad"``: columns W (rad/m), Phi (m^3/rad), two-sided;
    ``"one-sided-cycles"``: columns n (cycles/m), G_d (m^3), one-sided as in ISO 8608.
    Interpolated as a power law between points, zero outside the tabulated band.
    """

    kind: str = _param("table", check="choice:table")
    file: str = _param(check="string", doc="path, relative to the case file")
    convention: str = _param("two-sided-rad", check="choice:two-sided-rad|one-sided-cycles")
    sha256: str | None = _param(
        None,
        check="optional_sha256",
        doc="SHA-256 of the file, recorded when the case loads (or pinned here); every later read must match it",
    )


PSD_KINDS = {"gaussian": GaussianPSD, "iso8608": ISO8608PSD, "table": TablePSD}


@dataclass(frozen=True, kw_only=True)
class ModulationSpec:
    """Uniform modulation ``h_R(x) = e(x) h_0(x)`` of the roughness (conventions §4).

    ``shape``: ``none`` (e = 1); ``patch`` (e = factor on start <= x <= end, raised-cosine tapers
    of length ``taper`` to 1 outside); ``touchdown`` (e = factor for x <= end, tapering to 1 over
    ``taper``); ``table`` (e(x) through the points ``x``, ``e``, monotone cubic, constant beyond).
    A spatially varying Gaussian amplitude ``A_r(x)`` is ``e(x)^2 = A_r(x) / A_r``.
    """

    shape: str = _param("none", check="choice:none|patch|touchdown|table")
    factor: float = _param(1.0, check="nonneg", doc="e inside the patch or zone", bounds=(0, 1000.0))
    start: float = _param(0.0, check="finite", unit="m", bounds=(-1e5, 1e5))
    end: float = _param(0.0, check="finite", unit="m", bounds=(-1e5, 1e5))
    taper: float = _param(10.0, check="positive", unit="m", bounds=(1e-3, 1e5))
    x: tuple = _list_param(tuple, check="polyx", unit="m", bounds=(-1e5, 1e5))
    e: tuple = _list_param(tuple, check="polyx", bounds=(0, 1000.0))


@dataclass(frozen=True, kw_only=True)
class MeanProfileSpec:
    """Mean runway profile h_m(x) = slope x + amplitude sin(2 pi x / wavelength) + sum_i c_i x^i,
    or a measured profile: ``table``, a CSV of distance and elevation (:mod:`mcsim.case.profile_table`),
    interpolated by a cubic spline (the other terms then start from zero)."""

    slope: float = _param(0.0, check="finite", unit="m/m", bounds=(-0.5, 0.5))
    amplitude: float = _param(0.0, check="finite", unit="m", bounds=(-10.0, 10.0))
    wavelength: float = _param(0.0, check="nonneg", unit="m", doc="required >= 1 m when amplitude != 0", bounds=(0, 1e6))
    polynomial: tuple = _list_param(
        tuple, check="polyx", doc="coefficients of x^1, x^2, ... (m^(1-i)); added to the above", bounds=(-1e6, 1e6)
    )
    table: str | None = _param(
        None, check="optional_string", doc="a measured profile: CSV of distance and elevation, relative to the case file"
    )
    table_sha256: str | None = _param(
        None,
        check="optional_sha256",
        doc="SHA-256 of the table, recorded when the case loads (or pinned here); every later read must match it",
    )


@dataclass(frozen=True, kw_only=True)
class ProfileSpec:
    psd: GaussianPSD | ISO8608PSD | TablePSD
    mean: MeanProfileSpec
    modulation: ModulationSpec = field(default_factory=ModulationSpec)


# the paper aircraft's oleo-pneumatic main gear (docs/model.md, "The oleo-pneumatic strut"): a
# polytropic gas spring whose stiffness at the static closure under the aircraft's weight is the
# paper's K_s, and an orifice whose statistically linearised damping at taxi-60's strut-velocity
# standard deviation is the paper's C_s (a fifth of it linear)
OLEO_DESIGN = {
    "piston_area": 0.14384576,  # m^2: the weight above the strut at 10 MPa
    "gas_volume": 0.045042832,  # m^3 at full extension: static closure 0.25 m, gas column 6.31 cm there
    "inflation_pressure": 1.2470526e6,  # Pa, absolute, at full extension
    "polytropic_exponent": 1.3,
    "orifice_damping": 8.81e6,  # N s^2/m^2
    "linear_damping": 2.06e5,  # N s/m
    "stroke": 0.30,  # m
}


@dataclass(frozen=True, kw_only=True)
class GearSpec:
    """The main gear's strut (conventions §6): ``model = "linear"`` is the paper's ``K_s``,
    ``C_s`` (``aircraft.strut_stiffness``, ``strut_damping``); ``"oleo"`` an oleo-pneumatic strut
    whose force on the fuselage, upward, at closure ``s`` from full extension (compression
    positive) is ``A [p0 (V0 / (V0 - A s))^n - p_atm] + c_q s'|s'| + c_l s'`` (``c_q`` in
    compression, ``orifice_damping_extension`` in extension), with stops at ``s = 0`` (top-out)
    and ``s = stroke`` (bottoming). The defaults are the paper aircraft's design
    (:data:`OLEO_DESIGN`)."""

    model: str = _param("linear", check="choice:linear|oleo")
    piston_area: float = _param(OLEO_DESIGN["piston_area"], check="positive", unit="m^2", doc="A", bounds=(1e-4, 10.0))
    gas_volume: float = _param(
        OLEO_DESIGN["gas_volume"], check="positive", unit="m^3", doc="V0, at full extension", bounds=(1e-6, 10.0)
    )
    inflation_pressure: float = _param(
        OLEO_DESIGN["inflation_pressure"], check="positive", unit="Pa", doc="p0, absolute, at full extension", bounds=(1e4, 1e9)
    )
    polytropic_exponent: float = _param(OLEO_DESIGN["polytropic_exponent"], check="positive", doc="n", bounds=(1.0, 1.67))
    atmospheric_pressure: float = _param(101325.0, check="positive", unit="Pa", doc="p_atm", bounds=(1e3, 1e6))
    orifice_damping: float = _param(
        OLEO_DESIGN["orifice_damping"], check="nonneg", unit="N s^2/m^2", doc="c_q in compression", bounds=(0, 1e12)
    )
    orifice_damping_extension: float | None = _param(
        None, check="optional_nonneg", unit="N s^2/m^2", doc="c_q in extension (s' < 0); default orifice_damping", bounds=(0, 1e12)
    )
    linear_damping: float = _param(OLEO_DESIGN["linear_damping"], check="nonneg", unit="N s/m", doc="c_l", bounds=(0, 1e10))
    stroke: float = _param(OLEO_DESIGN["stroke"], check="positive", unit="m", doc="the largest closure", bounds=(1e-3, 10.0))
    stop_stiffness: float | None = _param(
        None,
        check="optional_positive",
        unit="N/m",
        doc="the stops' stiffness beyond s = 0 and s = stroke; default the gas spring's stiffness at the stroke",
        bounds=(1.0, 1e13),
    )

    @property
    def extension_damping(self) -> float:
        return self.orifice_damping if self.orifice_damping_extension is None else self.orifice_damping_extension


@dataclass(frozen=True, kw_only=True)
class AeroSpec:
    """Aerodynamic lift L(s, t) = L0 V^2 sqrt(1 - s / L_w) (paper eq. 9)."""

    lift: bool = _param(True, check="bool")
    air_density: float = _param(1.20, check="nonneg", unit="kg/m^3", bounds=(0, 10.0))
    lift_coefficient: float = _param(0.8, check="nonneg", bounds=(0, 10.0))
    aspect_ratio: float = _param(7.08, check="positive", doc="A_T: total wing area (2 L_w)^2 / A_T", bounds=(0.1, 100.0))


@dataclass(frozen=True, kw_only=True)
class Case:
    """A fully resolved case: aircraft, wings, runway, profile, manoeuvre and time grid."""

    name: str
    base: str
    description: str
    duration: float
    dt: float
    aircraft: AircraftSpec
    motion: MotionSpec
    initial: InitialSpec
    wing_left: WingSpec
    wing_right: WingSpec
    runway: RunwaySpec
    profile: ProfileSpec
    aero: AeroSpec
    gear: GearSpec = field(default_factory=GearSpec)

    @property
    def wings(self) -> tuple[tuple[str, WingSpec], tuple[str, WingSpec]]:
        """The two wings in coordinate order, with their channel prefixes."""
        return (("wingL", self.wing_left), ("wingR", self.wing_right))

    def contact_position(self, t):
        """x_c(t) in m (:func:`mcsim.case.kinematics.contact_kinematics`)."""
        m = self.motion
        return contact_kinematics(t, m.a0, m.speed, m.acceleration)[0]

    def forward_speed(self, t):
        """V(t) = dx_c/dt in m/s (:func:`mcsim.case.kinematics.contact_kinematics`)."""
        m = self.motion
        return contact_kinematics(t, m.a0, m.speed, m.acceleration)[1]

    def contact_range(self) -> tuple[float, float]:
        """``(min, max)`` of ``x_c(t)`` over the run (m): its ends and any turning point."""
        m = self.motion
        times = [0.0, self.duration]
        if m.acceleration != 0.0 and 0.0 < -m.speed / m.acceleration < self.duration:
            times.append(-m.speed / m.acceleration)
        xs = [float(self.contact_position(t)) for t in times]
        return min(xs), max(xs)

    @property
    def resolved_x_ref(self) -> float:
        """The frozen contact point: ``runway.x_ref`` or the contact position at mid-run."""
        if self.runway.x_ref is not None:
            return self.runway.x_ref
        return float(self.contact_position(0.5 * self.duration))


# --------------------------------------------------------------------------------------------
# building and cross-checking


def _build_stores(raw: Any, key: str) -> tuple:
    if not isinstance(raw, list):
        raise _fail(key, raw, "an array of tables {position = fraction of semi-span, mass = kg}")
    return tuple(_build(StoreSpec, s, f"{key}[{i}]") for i, s in enumerate(raw))


def _build_wing(raw: dict, key: str) -> WingSpec:
    if not isinstance(raw, dict):
        raise CaseError(f"case section '{key}' must be a table, got {raw!r}")
    raw = dict(raw)
    stores = _build_stores(raw.pop("stores", []), f"{key}.stores")
    wing = _build(WingSpec, raw, key)
    wing = dataclasses.replace(wing, stores=stores)
    for name in ("mass_poly", "stiffness_poly"):
        coeffs = getattr(wing, name)
        # positive on the closed span, and within a wing's range of section properties relative
        # to the root: sample densely and at both ends
        n = 2001
        for j in range(n):
            xi = j / (n - 1)
            value = _polyval(coeffs, xi)
            if value <= 0.0:
                raise CaseError(
                    f"case key '{key}.{name}' = {list(coeffs)!r}: accepted polynomial coefficients "
                    f"in s/L_w whose value is > 0 on the whole span 0 <= s/L_w <= 1 "
                    f"(it is {value:.6g} at s/L_w = {xi:.4g})"
                )
            if not SECTION_RATIO[0] <= value <= SECTION_RATIO[1]:
                raise CaseError(
                    f"case key '{key}.{name}' = {list(coeffs)!r}: accepted polynomials whose value (the section's "
                    f"property over the root's) lies in [{SECTION_RATIO[0]:g}, {SECTION_RATIO[1]:g}] on the whole span "
                    f"(it is {value:.6g} at s/L_w = {xi:.4g})"
                )
    if wing.fe_elements < 8:
        raise _fail(f"{key}.fe_elements", wing.fe_elements, "an integer >= 8")
    return wing


def _polyval(coeffs, x: float) -> float:
    acc = 0.0
    for c in reversed(coeffs):
        acc = acc * x + c
    return acc


def _check_case(case: Case) -> None:
    """Cross-field checks that no single key can make."""
    if not case.duration > 0 or not math.isfinite(case.duration):
        raise _fail("duration", case.duration, "a finite number > 0", "s")
    if not (0 < case.dt <= case.duration):
        raise _fail("dt", case.dt, f"a finite number in (0, duration = {case.duration:g}]", "s")
    steps = case.duration / case.dt
    if steps > CEILINGS["steps_per_realisation"]:
        raise _fail(
            "dt",
            case.dt,
            f"a step of at least duration / {CEILINGS['steps_per_realisation']:.0e} = "
            f"{case.duration / CEILINGS['steps_per_realisation']:.3g} s (it gives {steps:.3g} steps per realisation)",
            "s",
        )
    mean = case.profile.mean
    if mean.amplitude != 0.0 and not mean.wavelength >= MIN_MEAN_WAVELENGTH:
        raise _fail(
            "profile.mean.wavelength",
            mean.wavelength,
            f"a finite number >= {MIN_MEAN_WAVELENGTH:g} when profile.mean.amplitude != 0",
            "m",
        )
    _check_profile(case.profile)
    _check_mean_profile(case)
    m = case.motion
    L = case.runway.length
    T = case.duration
    if m.a0 > L:
        raise _fail("motion.a0", m.a0, f"a position on the runway, 0 <= a0 <= runway.length = {L:g}", "m")
    v_end = case.forward_speed(T)
    # a speed that changes sign would run the aircraft backwards: allow a stop exactly at the end
    if v_end < -1e-9 * max(1.0, m.speed):
        t_stop = m.speed / -m.acceleration
        raise CaseError(
            f"case key 'duration' = {T!r}: the aircraft stops at t = {t_stop:.6g} s and would reverse; "
            f"accepted 0 < duration <= {t_stop:.6g} s for this motion"
        )
    xs = case.contact_range()
    if max(xs) > L * (1 + 1e-12) or min(xs) < 0.0:
        t_out = (L - m.a0) / m.speed if m.acceleration == 0 and m.speed > 0 else None
        hint = f" (it reaches the far end at t = {t_out:.6g} s)" if t_out else ""
        raise CaseError(
            f"case key 'duration' = {T!r}: the run would leave the runway, x_c(t) reaches "
            f"{max(xs):.6g} m > runway.length = {L:g} m{hint}; accepted runs stay on 0 <= x_c <= {L:g} m"
        )
    if case.runway.residual_pairs and not case.runway.residual_flexibility:
        raise _fail(
            "runway.residual_pairs",
            case.runway.residual_pairs,
            "0 unless runway.residual_flexibility = true (the pairs are its dynamic part)",
            "",
        )
    if case.runway.x_ref is not None and case.runway.x_ref > L:
        raise _fail("runway.x_ref", case.runway.x_ref, f"a position 0 <= x_ref <= runway.length = {L:g}", "m")


def _check_mean_profile(case: Case) -> None:
    """The mean profile stays a runway's: heights within +-MAX_MEAN_HEIGHT over the runway; a
    measured one covers the stretch the wheel rolls over."""
    mean = case.profile.mean
    L = case.runway.length
    if mean.table is not None:
        from .profile_table import read_mean_table

        tx, th, _ = read_mean_table(mean.table, mean.table_sha256)
        lo, hi = case.contact_range()
        if tx[0] > lo + 1e-9 or tx[-1] < hi - 1e-9:
            raise CaseError(
                f"case key 'profile.mean.table' = {mean.table!r}: covers x in [{tx[0]:g}, {tx[-1]:g}] m; "
                f"the wheel rolls over [{lo:g}, {hi:g}] m"
            )
        rel = np.abs(th - th[0])
        if not float(rel.max()) <= MAX_MEAN_HEIGHT:
            raise CaseError(
                f"case key 'profile.mean.table': the profile rises {float(rel.max()):.3g} m from its start; "
                f"accepted mean profiles within +-{MAX_MEAN_HEIGHT:g} m"
            )
    worst, at = 0.0, 0.0
    for j in range(2001):
        x = L * j / 2000
        h = mean.slope * x + sum(c * x ** (i + 1) for i, c in enumerate(mean.polynomial))
        if mean.amplitude:
            h += mean.amplitude * math.sin(2 * math.pi * x / mean.wavelength)
        if not abs(h) <= worst:
            worst, at = abs(h), x
    if not worst <= MAX_MEAN_HEIGHT:
        raise CaseError(
            f"case section 'profile.mean': the mean profile reaches |h_m| = {worst:.3g} m at x = {at:.4g} m; "
            f"accepted mean profiles within +-{MAX_MEAN_HEIGHT:g} m over the runway (0 <= x <= runway.length = {L:g} m)"
        )


def _check_profile(profile: ProfileSpec) -> None:
    psd = profile.psd
    if isinstance(psd, ISO8608PSD) and not psd.n_min < psd.n_max:
        raise _fail("profile.psd.n_max", psd.n_max, f"a number > profile.psd.n_min = {psd.n_min:g}", "cycles/m")
    mod = profile.modulation
    if mod.shape == "patch" and not mod.start < mod.end:
        raise _fail("profile.modulation.end", mod.end, f"a position > profile.modulation.start = {mod.start:g}", "m")
    if mod.shape == "table":
        if len(mod.x) < 2 or len(mod.x) != len(mod.e):
            raise _fail("profile.modulation.x", list(mod.x), "at least two positions, as many as profile.modulation.e", "m")
        if any(b <= a for a, b in zip(mod.x, mod.x[1:])):
            raise _fail("profile.modulation.x", list(mod.x), "strictly increasing positions", "m")
        if any(v < 0 for v in mod.e):
            raise _fail("profile.modulation.e", list(mod.e), "values >= 0")
    # the PSD itself (a table file is read here, so a bad one fails when the case loads)
    model = psd_model(psd)
    if not (math.isfinite(model.variance) and model.variance >= 0.0):
        raise CaseError(
            f"case section 'profile.psd': its variance {model.variance!r} m^2 is not a finite number; accepted PSDs of finite variance"
        )


def _bind_mean_table(mean):
    """A measured mean profile with the digest of its file recorded (as :func:`_bind_table`)."""
    if mean.table is None:
        return mean
    from .profile_table import read_mean_table

    return dataclasses.replace(mean, table_sha256=read_mean_table(mean.table, mean.table_sha256)[2])


def _bind_table(psd):
    """A table PSD with the digest of its file recorded: a case's numbers are bound to the
    table's content, not its path (results, checkpoints and caches key on the resolved case)."""
    if isinstance(psd, TablePSD):
        return dataclasses.replace(psd, sha256=psd_model(psd).sha256)
    return psd


_TOP_KEYS = {
    "name",
    "base",
    "description",
    "duration",
    "dt",
    "aircraft",
    "motion",
    "initial",
    "wing",
    "runway",
    "profile",
    "aero",
    "gear",
}


def case_from_dict(data: dict, *, name: str | None = None) -> Case:
    """Validate a fully merged case dictionary (as produced by :func:`resolve_dict`)."""
    unknown = set(data) - _TOP_KEYS
    if unknown:
        key = sorted(unknown)[0]
        raise CaseError(f"unknown case key '{key}': accepted top-level keys and sections are " + ", ".join(sorted(_TOP_KEYS)))
    for key in ("duration", "dt"):
        if key not in data:
            raise CaseError(f"case key '{key}' is missing")
    duration = _check_value("duration", data["duration"], "positive", "s", (0, MAX_DURATION))
    dt = _check_value("dt", data["dt"], "positive", "s")
    for key in ("name", "base", "description"):
        if key in data and not isinstance(data[key], str):
            raise _fail(key, data[key], "a string")
    wing = data.get("wing", {})
    if not isinstance(wing, dict) or set(wing) - {"left", "right"}:
        raise CaseError("case section 'wing' must be resolved into 'wing.left' and 'wing.right'")
    profile = data.get("profile", {})
    if not isinstance(profile, dict):
        raise CaseError(f"case section 'profile' must be a table, got {profile!r}")
    for key in profile:
        if key not in ("psd", "mean", "modulation"):
            raise CaseError(f"unknown case key 'profile.{key}': accepted sections are profile.psd, profile.mean, profile.modulation")
    psd_raw = profile.get("psd", {})
    if not isinstance(psd_raw, dict):
        raise CaseError(f"case section 'profile.psd' must be a table, got {psd_raw!r}")
    kind = psd_raw.get("kind", "gaussian")
    if kind not in PSD_KINDS:
        raise _fail("profile.psd.kind", kind, "one of " + ", ".join(f'"{k}"' for k in PSD_KINDS))
    case = Case(
        name=name or data.get("name", data.get("base", "case")),
        base=data.get("base", ""),
        description=data.get("description", ""),
        duration=duration,
        dt=dt,
        aircraft=_build(AircraftSpec, data.get("aircraft", {}), "aircraft"),
        motion=_build(MotionSpec, data.get("motion", {}), "motion"),
        initial=_build(InitialSpec, data.get("initial", {}), "initial"),
        wing_left=_build_wing(wing.get("left", {}), "wing.left"),
        wing_right=_build_wing(wing.get("right", {}), "wing.right"),
        runway=_build(RunwaySpec, data.get("runway", {}), "runway"),
        profile=ProfileSpec(
            psd=_bind_table(_build(PSD_KINDS[kind], psd_raw, "profile.psd")),
            mean=_bind_mean_table(_build(MeanProfileSpec, profile.get("mean", {}), "profile.mean")),
            modulation=_build(ModulationSpec, profile.get("modulation", {}), "profile.modulation"),
        ),
        aero=_build(AeroSpec, data.get("aero", {}), "aero"),
        gear=_build(GearSpec, data.get("gear", {}), "gear"),
    )
    _check_case(case)
    return case


def loads_case(text: str, *, name: str | None = None) -> Case:
    """Load a case from TOML text (for example a result file's ``case_toml`` attribute)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"case text is not valid TOML: {exc}") from None
    except RecursionError:
        raise CaseError("case text: arrays or tables nested too deeply") from None
    if "name" in data and not (isinstance(data["name"], str) and data["name"]):
        raise _fail("name", data["name"], "a non-empty string")
    merged = resolve_dict(data)
    name = name or merged.pop("name", None)
    merged.pop("name", None)
    return case_from_dict(merged, name=name)


def _apply_layer(full: dict, layer: dict) -> dict:
    """Merge one override layer onto a fully resolved case dictionary.

    ``[wing]`` keys apply to both wings; ``[wing.left]`` and ``[wing.right]`` then override one side.
    """
    layer = copy.deepcopy(layer)
    wing_over = layer.pop("wing", {})
    if not isinstance(wing_over, dict):
        raise CaseError(f"case section 'wing' must be a table, got {wing_over!r}")
    sides = {s: wing_over.pop(s, {}) for s in ("left", "right")}
    full = copy.deepcopy(full)
    prof = layer.get("profile")
    if isinstance(prof, dict):
        # a new PSD kind or envelope shape starts from its own defaults, not the base's keys
        for sec, tag in (("psd", "kind"), ("modulation", "shape"), ("mean", "table")):
            new, old = prof.get(sec), full.get("profile", {}).get(sec)
            if isinstance(new, dict) and isinstance(old, dict) and tag in new and new[tag] != old.get(tag):
                full["profile"][sec] = {}  # a measured mean profile drops the base's slope and sine too
    merged = deep_merge(full, layer)
    for side in ("left", "right"):
        if not isinstance(sides[side], dict):
            raise CaseError(f"case section 'wing.{side}' must be a table, got {sides[side]!r}")
        merged["wing"][side] = deep_merge(deep_merge(merged["wing"][side], wing_over), sides[side])
    return merged


def resolve_dict(over: dict, *, where: str = "case") -> dict:
    """Merge a user dictionary onto its named built-in ``base`` case (see :func:`_apply_layer`)."""
    if "base" not in over:
        raise CaseError(f"{where}: key 'base' is missing; accepted: a built-in case name ({', '.join(builtin_case_names())})")
    base_name = over["base"]
    if base_name not in builtin_case_names():
        raise CaseError(f"case key 'base' = {base_name!r}: accepted a built-in case name (" + ", ".join(builtin_case_names()) + ")")
    merged = _apply_layer(builtin_case_dict(base_name), over)
    merged["base"] = base_name
    return merged


def load_case(spec: str | os.PathLike, overrides: dict | None = None) -> Case:
    """Load a case from a built-in name or a TOML file path.

    Parameters
    ----------
    spec : str or path-like
        A built-in case name (see ``mcsim cases``) or the path of a TOML file that names its
        ``base`` case and overrides any of its parameters.
    overrides : dict, optional
        A further layer in the TOML layout, merged last (tests and studies use it to vary one
        parameter).

    Returns
    -------
    Case
        The validated, fully resolved case.

    Raises
    ------
    CaseError
        For an unknown name, an unreadable or malformed file, an unknown key or section, or a
        value outside its accepted range; the message names the key and the range.
    """
    spec = os.fspath(spec)
    if spec in builtin_case_names():
        data = {"base": spec}
        name = spec
    elif spec.endswith(".toml") or os.path.exists(spec):
        if not os.path.exists(spec):
            raise CaseError(
                f"case file '{spec}' does not exist; accepted: a built-in case name ({', '.join(builtin_case_names())}) or a TOML file"
            )
        raw = read_input(spec, "case file", MAX_CASE_BYTES)
        try:
            data = tomllib.loads(raw.decode("utf-8-sig"))
        except tomllib.TOMLDecodeError as exc:
            raise CaseError(f"case file '{spec}' is not valid TOML: {exc}") from None
        except UnicodeDecodeError:
            raise CaseError(f"case file '{spec}' is not valid TOML: not UTF-8 text") from None
        except RecursionError:
            raise CaseError(f"case file '{spec}': arrays or tables nested too deeply; accepted a case file") from None
        if "name" in data and not (isinstance(data["name"], str) and data["name"]):
            raise _fail("name", data["name"], "a non-empty string")
        name = data.get("name") or os.path.splitext(os.path.basename(spec))[0]
        profile: dict = data["profile"] if isinstance(data.get("profile"), dict) else {}
        for section, key in (("psd", "file"), ("mean", "table")):  # files named relative to the case file
            sec = profile.get(section)
            if isinstance(sec, dict) and isinstance(sec.get(key), str) and sec[key] and not os.path.isabs(sec[key]):
                sec[key] = os.path.join(os.path.dirname(os.path.abspath(spec)), sec[key])
    else:
        raise CaseError(f"case '{spec}' is neither a built-in case (" + ", ".join(builtin_case_names()) + ") nor a TOML file")
    merged = resolve_dict(data, where=spec)
    if spec not in builtin_case_names() and "description" not in data:
        # the base's description no longer describes a case that overrides it
        merged["description"] = f"derived from the built-in case {merged['base']}"
    if overrides:
        merged = _apply_layer(merged, overrides)
    merged.pop("name", None)
    return case_from_dict(merged, name=name)


# --------------------------------------------------------------------------------------------
# writing back


def case_to_dict(case: Case) -> dict:
    """The resolved case as a TOML-ready dictionary (``x_ref`` resolved, identical wings folded)."""

    def section(obj) -> dict:
        out = {}
        for f in fields(obj):
            v = getattr(obj, f.name)
            if f.name == "stores":
                v = [section(s) for s in v]
            elif isinstance(v, tuple):
                v = list(v)
            if v is not None:  # TOML has no null: an omitted optional key means its default
                out[f.name] = v
        return out

    runway = section(case.runway)
    runway["x_ref"] = case.resolved_x_ref
    left, right = section(case.wing_left), section(case.wing_right)
    wing = {"left": left, "right": right}
    if left == right:
        wing = dict(left)
    return {
        "name": case.name,
        "base": case.base,
        "description": case.description,
        "duration": case.duration,
        "dt": case.dt,
        "aircraft": section(case.aircraft),
        "motion": section(case.motion),
        "initial": section(case.initial),
        "wing": wing,
        "runway": runway,
        "profile": {
            "psd": section(case.profile.psd),
            "mean": section(case.profile.mean),
            "modulation": section(case.profile.modulation),
        },
        "aero": section(case.aero),
    } | _gear_section(case, section)


def _gear_section(case: Case, section) -> dict:
    """``{"gear": ...}``, or nothing for the paper's gear on a base that has it too: the section
    is written wherever omitting it would load the base's gear back (a linear strut on an oleo
    base), and nowhere else, so the linear built-ins' text is what it always was."""
    if case.gear == GearSpec() and "gear" not in builtin_case_dict(case.base):
        return {}
    return {"gear": section(case.gear)}


_SECTIONS = (
    ("aircraft", AircraftSpec),
    ("motion", MotionSpec),
    ("initial", InitialSpec),
    ("wing", WingSpec),
    ("wing.stores[i]", StoreSpec),
    ("runway", RunwaySpec),
    ("profile.psd (gaussian)", GaussianPSD),
    ("profile.psd (iso8608)", ISO8608PSD),
    ("profile.psd (table)", TablePSD),
    ("profile.modulation", ModulationSpec),
    ("profile.mean", MeanProfileSpec),
    ("aero", AeroSpec),
    ("gear", GearSpec),
)


def case_keys() -> list:
    """Every case key with its unit, accepted values and meaning: ``(key, unit, accepted, doc)``
    rows, the one table ``docs/reliability.md`` shows (a test keeps the two equal)."""
    rows = [
        ("duration", "s", f"a finite number in (0, {MAX_DURATION:g}]", "simulated time"),
        (
            "dt",
            "s",
            f"a finite number in (0, duration], at most {CEILINGS['steps_per_realisation']:.0e} steps per realisation",
            "integration step (and the pem time step)",
        ),
    ]
    for prefix, cls in _SECTIONS:
        section = prefix.split(" ")[0]
        for f in fields(cls):
            check = f.metadata["check"]
            if check == "stores":
                continue
            if check.startswith("choice:"):
                accepted = "one of " + ", ".join(f'"{c}"' for c in check.split(":", 1)[1].split("|"))
            elif check in ("poly", "polyx"):
                lo, hi = f.metadata["bounds"]
                accepted = f"{_RANGE_TEXT[check]}, each in [{lo:g}, {hi:g}]"
            else:
                accepted = _accepted(check, f.metadata["bounds"])
            key = f"{section}.{f.name}" + (f" {prefix.split(' ', 1)[1]}" if " " in prefix else "")
            rows.append((key, f.metadata["unit"], accepted, f.metadata["doc"]))
    return rows


def case_keys_markdown() -> str:
    """:func:`case_keys` as a Markdown table."""
    lines = ["| key | unit | accepted | meaning |", "|---|---|---|---|"]
    for key, unit, accepted, doc in case_keys():
        lines.append(f"| `{key}` | {unit} | {accepted} | {doc} |")
    return "\n".join(lines) + "\n"


def case_to_toml(case: Case) -> str:
    """The fully resolved case as TOML text; loading it back gives the same case."""
    return tomli_w.dumps(case_to_dict(case))
