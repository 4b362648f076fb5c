"""The built-in cases: the nine of conventions §5 (the paper's aircraft and runway in taxi,
take-off and landing) and three variants on the oleo-pneumatic main gear.

All data are the paper's section 3. The wing is uniform (the paper gives only root values), with
two stores of 0.2 rho_w A_w(0) L_w at 0.46 L_w and 0.72 L_w on each wing. Three wing and three
runway modes, as plotted in the paper; users raise ``runway.n_modes`` (conventions §3 explains
why the contact deflection needs of the order of a thousand) or set
``runway.residual_flexibility`` (docs/model.md: the truncated modes as a compliance in series).
"""

from __future__ import annotations

import copy
import math
from typing import Any

_ROOT_MASS = 42.7  # kg/m
_SEMI_SPAN = 10.0  # m
_STORE_MASS = 0.2 * _ROOT_MASS * _SEMI_SPAN  # kg

_WING = {
    "n_modes": 3,
    "semi_span": _SEMI_SPAN,
    "root_stiffness": 7.174e6,
    "root_mass": _ROOT_MASS,
    "mass_poly": [1.0],
    "stiffness_poly": [1.0],
    "damping_rate": 0.16,
    "stores": [{"position": 0.46, "mass": _STORE_MASS}, {"position": 0.72, "mass": _STORE_MASS}],
    "fe_elements": 160,
}

_PAPER: dict[str, Any] = {
    "duration": 20.0,
    "dt": 6.25e-4,  # 1/1600 s: variances within 0.2 % of dt/4 (wing mode 3 is the limit; docs/engine.md)
    "aircraft": {
        "sprung_mass": 1.44e5,
        "unsprung_mass": 2.22e3,
        "strut_stiffness": 29.62e6,
        "strut_damping": 103e4,
        "tyre_stiffness": 16.92e6,
        "tyre_damping": 0.5e4,
        "gravity": 9.80665,
    },
    "motion": {"a0": 100.0, "speed_kmh": 60.0, "acceleration": 0.0},
    "initial": {"state": "static", "sink_velocity": 0.0},
    "wing": {"left": copy.deepcopy(_WING), "right": copy.deepcopy(_WING)},
    "runway": {
        "n_modes": 3,
        "length": 1400.0,
        "mass_per_length": 3620.0,
        "bending_stiffness": 1.38e7,
        "foundation_stiffness": 1.7e8,
        "foundation_damping_ratio": 0.04,
        "coupling": "moving",
        "moving_weight": True,
    },
    "profile": {
        "psd": {"kind": "gaussian", "A_r": 0.51e-5, "k_r": 0.102},
        "mean": {"slope": 0.001, "amplitude": 0.05, "wavelength": 100.0 * math.pi, "polynomial": []},
        "modulation": {"shape": "none"},
    },
    "aero": {"lift": True, "air_density": 1.20, "lift_coefficient": 0.8, "aspect_ratio": 7.08},
}

_TAKEOFF_SPEED_KMH = 216.0
_TOUCHDOWN_SPEED_KMH = 215.0
_LANDING_DECELERATION = 1.5


def _taxi(speed_kmh: float) -> tuple[str, dict]:
    return (
        f"taxi run at a constant {speed_kmh:g} km/h for 20 s",
        {"motion": {"speed_kmh": speed_kmh, "acceleration": 0.0}, "duration": 20.0},
    )


def _takeoff(acc: float) -> tuple[str, dict]:
    t_end = _TAKEOFF_SPEED_KMH / 3.6 / acc
    return (
        f"take-off from rest at {acc:g} m/s^2 until {_TAKEOFF_SPEED_KMH:g} km/h ({t_end:.4g} s)",
        {"motion": {"speed_kmh": 0.0, "acceleration": acc}, "duration": t_end},
    )


def _landing(sink: float) -> tuple[str, dict]:
    t_end = _TOUCHDOWN_SPEED_KMH / 3.6 / _LANDING_DECELERATION
    return (
        f"landing at {sink:g} m/s sink, touchdown at {_TOUCHDOWN_SPEED_KMH:g} km/h, "
        f"braking {_LANDING_DECELERATION:g} m/s^2 to a stop ({t_end:.4g} s)",
        {
            "motion": {"speed_kmh": _TOUCHDOWN_SPEED_KMH, "acceleration": -_LANDING_DECELERATION},
            "initial": {"state": "touchdown", "sink_velocity": sink},
            "duration": t_end,
        },
    )


_CASES: dict[str, tuple[str, dict]] = {
    "taxi-40": _taxi(40.0),
    "taxi-60": _taxi(60.0),
    "taxi-80": _taxi(80.0),
    "takeoff-1.6": _takeoff(1.6),
    "takeoff-1.8": _takeoff(1.8),
    "takeoff-2.0": _takeoff(2.0),
    "landing-0.6": _landing(0.6),
    "landing-0.9": _landing(0.9),
    "landing-1.2": _landing(1.2),
}

PAPER_CASES = tuple(_CASES)


# the paper's cases on the oleo-pneumatic strut of :data:`mcsim.case.config.OLEO_DESIGN`: its gas
# spring has the paper's K_s as its stiffness at the static closure under the aircraft's weight
def _oleo(paper: str) -> tuple[str, dict]:
    description, over = _CASES[paper]
    over = {**over, "gear": {"model": "oleo"}}
    if "initial" in over:
        # at touchdown the strut closes at about the sink speed, where the orifice's damping
        # gradient 2 c_q |s'| reaches 2e7 N s/m: -9500 1/s on the unsprung mass, which a step of
        # 1/6400 s keeps inside the tableaus' stability regions (1/1600 s does not)
        over["dt"] = _PAPER["dt"] / 4
    return f"{description}, on the oleo-pneumatic main gear", over


_CASES.update({f"{paper}-oleo": _oleo(paper) for paper in ("taxi-60", "takeoff-2.0", "landing-1.2")})

DEFAULT_CASE = "taxi-60"


def builtin_case_names() -> list[str]:
    """Names of the built-in cases: the paper's nine in its order, then the oleo variants."""
    return list(_CASES)


def paper_case_names() -> list[str]:
    """The paper's nine cases (its linear gear)."""
    return list(PAPER_CASES)


def builtin_case_description(name: str) -> str:
    """One-line description of a built-in case."""
    return _CASES[name][0]


def deep_merge(base: dict, over: dict) -> dict:
    """Merge ``over`` into a copy of ``base``: tables merge, everything else replaces."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def builtin_case_dict(name: str) -> dict:
    """The built-in case ``name`` as a fully resolved TOML-layout dictionary (a fresh copy)."""
    description, over = _CASES[name]
    data = deep_merge(_PAPER, over)
    data["description"] = description
    data["base"] = name
    return data
