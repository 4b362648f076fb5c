"""Which analytical method applies to which case: one rule, asked by the closed forms, the
pseudo-excitation method, ``mcsim validate`` and ``mcsim converge``.

:func:`applicability` returns ``None`` when the method's assumptions hold, otherwise the reason
in one line, naming the case key to change.
"""

from __future__ import annotations

__all__ = ["ANALYTIC_METHODS", "applicability", "applicable_methods", "is_nonlinear", "modal_reason"]

ANALYTIC_METHODS = ("exact", "published", "pem", "eqlin")


def _frozen(case):
    if case.runway.coupling != "frozen":
        return (
            f"case '{case.name}' has runway.coupling = \"moving\": the closed forms need the frozen "
            '(time-invariant) coupling; set runway.coupling = "frozen"'
        )
    return None


def _constant_speed(case):
    if case.motion.acceleration != 0.0:
        return (
            f"case '{case.name}' accelerates (motion.acceleration = {case.motion.acceleration:g}): "
            'method = "exact" holds at constant speed; use "pem" (or "published" for the '
            "paper's local-speed mapping)"
        )
    return None


def _gaussian(case):
    if case.profile.psd.kind != "gaussian":
        return (
            f"case '{case.name}' has profile.psd.kind = \"{case.profile.psd.kind}\": the closed forms "
            'hold for the Gaussian PSD; use "pem"'
        )
    return None


def _analytic_mean(case):
    if case.profile.mean.table is not None:
        return (
            f"case '{case.name}' has a measured mean profile (profile.mean.table): the closed-form mean holds for the "
            'slope, sine and polynomial; use "pem"'
        )
    return None


def _homogeneous(case):
    mod = case.profile.modulation
    if mod.shape != "none" and not (mod.shape in ("patch", "touchdown") and mod.factor == 1.0):
        return f"case '{case.name}' has a modulated profile ({mod.shape}): the stationary closed forms do not apply; use \"pem\""
    return None


def _moving_aircraft(case):
    m = case.motion
    if m.acceleration != 0.0:
        for t in (0.0, case.duration):  # V is linear in t: its extremes are the ends
            if case.forward_speed(t) <= 0.0:
                return (
                    'method = "published" with the local-speed mapping has no finite value where the '
                    f"aircraft stands still (V = 0 at t = {t:.6g} s): exp(k_r alpha^2 / V^2) overflows"
                )
    elif m.speed <= 0.0:
        return f"case '{case.name}' stands still (motion.speed_kmh = 0): the closed forms need V > 0; use \"pem\""
    return None


def _eqlin_psd(case):
    if case.profile.psd.kind != "gaussian":
        kind = case.profile.psd.kind
        return f'case \'{case.name}\' has profile.psd.kind = "{kind}": method = "eqlin" is implemented for the Gaussian PSD'
    return None


def _no_residual(case):
    if case.runway.residual_flexibility:
        return f"case '{case.name}' has runway.residual_flexibility: method = \"eqlin\" is not implemented with it yet"
    return None


_REQUIRES = {
    "exact": (_gaussian, _homogeneous, _frozen, _constant_speed, _moving_aircraft, _analytic_mean),
    "published": (_gaussian, _homogeneous, _frozen, _moving_aircraft, _analytic_mean),
    "pem": (),  # any linear case, any motion, coupling, PSD and modulation
    "eqlin": (_eqlin_psd, _no_residual),  # any motion, coupling and modulation; the nonlinear elements linearised
}


def is_nonlinear(case, contact: str = "linear") -> bool:
    """The case has an element the linear closed forms replace by a linear twin: the oleo strut,
    or the unilateral tyre."""
    return case.gear.model == "oleo" or contact == "unilateral"


def applicability(case, method: str) -> str | None:
    """``None`` if ``method`` applies to ``case``; otherwise why not, in one line."""
    if method not in _REQUIRES:
        raise ValueError(f"method = {method!r}: accepted one of {', '.join(ANALYTIC_METHODS)}")
    for need in _REQUIRES[method]:
        reason = need(case)
        if reason:
            return reason
    return None


def applicable_methods(case, contact: str = "linear") -> list[str]:
    """The analytical methods whose assumptions the case meets, in :data:`ANALYTIC_METHODS` order;
    on a nonlinear case (:func:`is_nonlinear`) the linear ones are its linear twin's, and eqlin
    is listed only there (elsewhere it gives pem's numbers)."""
    found = [m for m in ANALYTIC_METHODS if applicability(case, m) is None]
    return found if is_nonlinear(case, contact) else [m for m in found if m != "eqlin"]


def modal_reason(case, *, variable_speed: bool = False) -> str | None:
    """Why the complex modal decoupling of the frozen system does not apply (``None`` if it
    does): it needs the frozen coupling, and a constant speed unless ``variable_speed``."""
    return _frozen(case) or (None if variable_speed else _constant_speed(case))
