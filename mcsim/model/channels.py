"""Output channels, named identically in every result file of the project.

* Coordinate channels: for each generalised coordinate (``z1``, ``z2``, ``wingL.k``, ``wingR.k``,
  ``runway.k``) the suffixes ``.disp`` (m), ``.vel`` (m/s), ``.acc`` (m/s^2). Wing modal
  coordinates are tip-normalised (``phi_k(L_w) = 1``): ``wingL.k.disp`` is the tip deflection
  mode k contributes. Runway modal coordinates multiply ``sin(k pi x / L_p)``: ``runway.k.disp``
  is the deflection at that mode's antinodes.
* Physical outputs, linear in ``(q, q', q'', h_c, h_c')``:

  ``tyre.force``  dynamic tyre force ``F_t = K_us delta + C_us delta'`` (N), ``delta = z2 - y_c - h_c``;
                  positive when the tyre is *less* compressed than at rest (conventions §3): the
                  total tyre load on the runway is ``W_g - F_t``.
  ``strut.force`` ``K_s (z1 - z2) + C_s (z1' - z2')`` (N), positive when the strut is less
                  compressed than at rest.
  ``wingL.tip.disp``, ``wingR.tip.disp``  tip deflection relative to the root (m).
  ``wingL.root_moment``, ``wingR.root_moment``  ``EI(0) w''(0, t)`` (N m) by the mode-displacement
                  method; positive sagging the tip up.
  ``runway.contact.disp``  runway deflection at the contact point (m): at ``x_c(t)`` for moving
                  coupling, at ``x_ref`` for frozen coupling (the point the model couples).

  With ``runway.residual_flexibility`` (:mod:`mcsim.model.residual`) ``K_us``, ``C_us`` above are the
  series pair's ``K_eff(t)``, ``C_eff(t)`` acting on ``delta + R W`` and its rate, and
  ``runway.contact.disp`` adds the truncated modes' ``R (F_t - W)``; the constant parts are the
  rows' ``offset``.

  A rigid wing (``n_modes = 0``) has no tip or root-moment channels.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass

import numpy as np

from ..support.errors import MCSimError

__all__ = [
    "channel_unit",
    "channel_long_name",
    "product_unit",
    "OutputMap",
    "OutputRows",
    "channel_names",
    "coordinate_channels",
    "physical_outputs",
    "output_map",
    "parse_pairs",
    "default_channels",
    "select_channels",
    "SUFFIXES",
]

SUFFIXES = ("disp", "vel", "acc")
_SUFFIX_UNITS = {"disp": "m", "vel": "m/s", "acc": "m/s^2"}
_PHYSICAL = {
    "tyre.force": ("N", "dynamic tyre force"),
    "strut.force": ("N", "strut force"),
    "wingL.tip.disp": ("m", "left wing tip deflection relative to the root"),
    "wingR.tip.disp": ("m", "right wing tip deflection relative to the root"),
    "wingL.root_moment": ("N m", "left wing root bending moment"),
    "wingR.root_moment": ("N m", "right wing root bending moment"),
    "runway.contact.disp": ("m", "runway deflection at the contact point"),
}
_COORDINATE_NAMES = {
    "z1": "fuselage heave",
    "z2": "landing-gear heave",
    "wingL": "left wing mode",
    "wingR": "right wing mode",
    "runway": "runway mode",
}
_SUFFIX_NAMES = {"disp": "displacement", "vel": "velocity", "acc": "acceleration"}


def channel_unit(name: str) -> str:
    """The SI unit of channel ``name`` (``m``, ``m/s``, ``m/s^2``, ``N``, ``N m``), as written in
    the ``units`` attributes of every result file."""
    if name in _PHYSICAL:
        return _PHYSICAL[name][0]
    suffix = name.rsplit(".", 1)[-1]
    if suffix in _SUFFIX_UNITS:
        return _SUFFIX_UNITS[suffix]
    raise ValueError(f"channel {name!r} has no known unit")


def channel_long_name(name: str) -> str:
    """A readable description of channel ``name`` (the files' ``long_name``)."""
    if name in _PHYSICAL:
        return _PHYSICAL[name][1]
    parts = name.split(".")
    what = _COORDINATE_NAMES.get(parts[0], parts[0])
    if len(parts) == 3:
        what = f"{what} {parts[1]}"
    return f"{what} {_SUFFIX_NAMES.get(parts[-1], parts[-1])}"


def product_unit(a: str, b: str) -> str:
    """The unit of a product of two channels' values (covariances): ``m^2``, ``m N``, ..."""
    if a == b:
        return f"({a})^2" if " " in a or "/" in a else f"{a}^2"
    wrap = lambda u: f"({u})" if " " in u or "/" in u else u  # noqa: E731
    return f"{wrap(a)} {wrap(b)}"


# what the kernels record per channel (:meth:`OutputMap.program`)
CH_DISP, CH_VEL, CH_ACC, CH_TYRE, CH_STRUT, CH_WEIGHTED, CH_CONTACT = range(7)
_SUFFIX_KIND = {"disp": CH_DISP, "vel": CH_VEL, "acc": CH_ACC}


def coordinate_channels(model) -> list[str]:
    """``<coordinate>.<disp|vel|acc>`` for every coordinate, coordinate-major."""
    return [f"{c}.{s}" for c in model.coordinates for s in SUFFIXES]


def physical_outputs(model) -> list[str]:
    """Names of the physical outputs present in ``model``."""
    names = ["tyre.force", "strut.force"]
    for side, wm in model.wing_modes.items():
        if wm.n_modes:
            names.append(f"{side}.tip.disp")
    for side, wm in model.wing_modes.items():
        if wm.n_modes:
            names.append(f"{side}.root_moment")
    names.append("runway.contact.disp")
    return names


def default_channels(model) -> list[str]:
    """What a run records unless told: every vehicle coordinate's disp, vel, acc; the first three
    runway modes'; all physical outputs."""
    out = []
    keep = set(model.coordinates[: model.n_vehicle]) | set(model.coordinates[model.n_vehicle :][:3])
    for c in model.coordinates:
        if c in keep:
            out += [f"{c}.disp", f"{c}.vel", f"{c}.acc"]
    return out + physical_outputs(model)


def channel_names(model) -> list[str]:
    """Every channel of ``model``: coordinate channels, then physical outputs."""
    return coordinate_channels(model) + physical_outputs(model)


def select_channels(model, patterns) -> list[str]:
    """Channels of ``model`` matching ``patterns`` (exact names or shell patterns such as
    ``wingL.*``), in the order given, without repeats. A pattern matching nothing is an error."""
    names = channel_names(model)
    chosen = []
    for pat in patterns:
        hits = [c for c in names if fnmatch.fnmatchcase(c, pat)]
        if not hits:
            raise MCSimError(f"channel {pat!r} matches no channel; accepted: {', '.join(names)}")
        chosen += [c for c in hits if c not in chosen]
    return chosen


def parse_pairs(pairs, names, what: str = "covariance") -> tuple:
    """Channel pairs given as ``"a:b"`` or ``(a, b)``, checked against ``names``; a bad pair is
    an :class:`~mcsim.support.errors.MCSimError` naming the accepted channels."""
    out = []
    for p in pairs:
        if isinstance(p, str):
            p = tuple(p.split(":"))
        if len(p) != 2 or p[0] not in names or p[1] not in names:
            raise MCSimError(f"{what} pair {p!r}: accepted 'a:b' with a, b among the channels ({', '.join(names)})")
        out.append((p[0], p[1]))
    return tuple(out)


@dataclass(frozen=True)
class OutputRows:
    """Output channels in first-order form: ``y = C x + D h_c + E h_c' + y0``, ``x = [q; q']``."""

    names: list
    C: np.ndarray  # (n_out, 2n)
    D: np.ndarray  # (n_out,)
    E: np.ndarray  # (n_out,)
    y0: np.ndarray  # (n_out,) from the constant loads (accelerations only)


@dataclass(frozen=True)
class OutputMap:
    """``y = disp q + vel q' + acc q'' + road h_c + road_rate h_c'`` for the named outputs."""

    names: list
    disp: np.ndarray  # (n_out, n)
    vel: np.ndarray  # (n_out, n)
    acc: np.ndarray  # (n_out, n)
    road: np.ndarray  # (n_out,)
    road_rate: np.ndarray  # (n_out,)
    kinds: tuple = ()  # per name (kind code, coordinate index), from the one parse below
    offset: np.ndarray | float = 0.0  # (n_out,): residual flexibility's static parts, else 0

    def program(self, n_vehicle: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The kernels' recording program ``(kind, index, weights)``: coordinate channels by
        index, the tyre, strut and contact forms by kind, and tip deflections and root moments
        as weight rows on the ``n_vehicle`` vehicle coordinates (``weights[index]``)."""
        kind: list[int] = []
        index: list[int] = []
        rows: list[np.ndarray] = []
        for row, (code, coord) in enumerate(self.kinds):
            kind.append(code)
            if code == CH_WEIGHTED:
                index.append(len(rows))
                rows.append(self.disp[row, :n_vehicle])
            else:
                index.append(coord)
        W = np.array(rows) if rows else np.zeros((0, n_vehicle))
        return (np.array(kind, dtype=np.int64), np.array(index, dtype=np.int64), W.reshape(-1, n_vehicle))

    def state_space(self, ss) -> OutputRows:
        """The outputs in first-order form, ``y = C x + D h_c + E h_c' + y0`` with ``x = [q; q']``,
        for the model's :class:`~mcsim.model.coupled.StateSpace` ``ss`` at the same time (``q''``
        eliminated through the equations of motion)."""
        n = ss.n
        A = ss.A
        C = np.hstack([self.disp + self.acc @ A[n:, :n], self.vel + self.acc @ A[n:, n:]])
        acc_u = self.acc @ ss.tyre_input[n:]
        return OutputRows(
            names=self.names,
            C=C,
            D=ss.tyre_stiffness * acc_u + self.road,
            E=ss.tyre_damping * acc_u + self.road_rate,
            y0=self.acc @ ss.load[n:] + self.offset if np.any(self.offset) else self.acc @ ss.load[n:],
        )

    def state_space_over_time(self, model, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`state_space` at every time of the array ``t`` at once, for a map built with
        the same times: ``(C (n_t, n_out, 2n), D (n_t, n_out), E (n_t, n_out))``. The tyre enters
        ``A(t)`` as rank-one terms in ``b(t)``, so only those are evaluated per time. The constant
        parts (``y0``) are left out: the maps carry the random part only."""
        n = model.n
        free = model.contact_free_state_space().A  # [[0, I], [-M^-1 K_0, -M^-1 C_0]]
        b, db = model.contact_vector(t)
        mb = model.tyre_input(t)  # M^-1 d(t)
        kt, ct = (np.asarray(v)[..., None] for v in model.tyre_coefficients(t))  # per time, per row
        acc_u = np.einsum("...kn,...n->...k", self.acc, mb)
        Cq = self.disp + self.acc @ free[n:, :n] - acc_u[..., :, None] * (kt * b + ct * db)[..., None, :]
        Cv = self.vel + self.acc @ free[n:, n:] - (ct * acc_u)[..., :, None] * b[..., None, :]
        if model.residual_pairs is not None:
            Cv = Cv - acc_u[..., :, None] * model.tyre_velocity_extra(t)[..., None, :]
        return np.concatenate([Cq, Cv], axis=-1), kt * acc_u + self.road, ct * acc_u + self.road_rate

    def __call__(self, q, qd, qdd, h=0.0, h_dot=0.0):
        """Evaluate for states of shape ``(n,)`` or ``(n, B)``."""
        out = self.disp @ q + self.vel @ qd + self.acc @ qdd
        out = out + np.multiply.outer(self.road, np.asarray(h)) + np.multiply.outer(self.road_rate, np.asarray(h_dot))
        if np.any(self.offset):
            out = out + np.reshape(self.offset, np.shape(self.offset) + (1,) * (np.ndim(out) - np.ndim(self.offset)))
        return out


def output_map(model, t: float, names: list[str] | None = None) -> OutputMap:
    """The linear map from state and road input to the named channels at time ``t``.

    Parameters
    ----------
    model : AircraftRunwayModel
    t : float
        Time (s); the contact point moves with it under moving coupling.
    names : list of str, optional
        Channels to map (default: all of :func:`channel_names`). Unknown names raise
        :class:`~mcsim.support.errors.MCSimError` listing the accepted ones.
    """
    all_names = channel_names(model)
    names = list(all_names if names is None else names)
    unknown = [c for c in names if c not in all_names]
    if unknown:
        raise MCSimError(f"unknown channel '{unknown[0]}': accepted channels are " + ", ".join(all_names))
    n = model.n
    k = len(names)
    lead = np.shape(t)  # an array of times gives rows with a leading time axis
    D, V, A = np.zeros(lead + (k, n)), np.zeros(lead + (k, n)), np.zeros(lead + (k, n))
    residual = model.residual is not None
    # with residual flexibility the tyre's coefficients vary along the run: per-time rows
    road, road_rate = (np.zeros(lead + (k,)), np.zeros(lead + (k,))) if residual else (np.zeros(k), np.zeros(k))
    offset = np.zeros(lead + (k,))
    coord_index = {c: i for i, c in enumerate(model.coordinates)}
    ac = model.case.aircraft
    b, db = model.contact_vector(t)
    weights = model.contact_weights(t)  # the runway's deflection under the tyre
    psi, psi_vel = weights.disp, weights.disp_vel
    psi, psi_vel = np.moveaxis(psi, 0, -1), np.moveaxis(psi_vel, 0, -1)
    kt, ct = (np.asarray(v)[..., None] for v in model.tyre_coefficients(t))
    R, _ = model.residual_compliance(t)
    s, sd = model.road_depression(t)
    # the tyre force F_t = K (delta + s) + C (delta' + s'), one row shared by the contact's
    tyre_disp, tyre_vel = kt * b + ct * db, ct * b
    if model.residual_pairs is not None:
        tyre_vel = tyre_vel + model.tyre_velocity_extra(t)
    tyre_offset = kt[..., 0] * s + ct[..., 0] * sd
    kinds = []
    for row, name in enumerate(names):
        head, _, suffix = name.rpartition(".")
        kinds.append((CH_WEIGHTED, 0))
        if head in coord_index and suffix in SUFFIXES:
            {"disp": D, "vel": V, "acc": A}[suffix][..., row, coord_index[head]] = 1.0
            kinds[-1] = (_SUFFIX_KIND[suffix], coord_index[head])
        elif name == "tyre.force":
            kinds[-1] = (CH_TYRE, 0)
            D[..., row, :] = tyre_disp
            V[..., row, :] = tyre_vel
            road[..., row] = -kt[..., 0] if residual else -model.tyre_stiffness
            road_rate[..., row] = -ct[..., 0] if residual else -model.tyre_damping
            offset[..., row] = tyre_offset
        elif name == "strut.force":
            kinds[-1] = (CH_STRUT, 0)
            D[..., row, 0], D[..., row, 1] = ac.strut_stiffness, -ac.strut_stiffness
            V[..., row, 0], V[..., row, 1] = ac.strut_damping, -ac.strut_damping
        elif name.endswith(".tip.disp"):
            side = name.split(".")[0]
            D[..., row, model.wing_slices[side]] = model.wing_modes[side].tip_value
        elif name.endswith(".root_moment"):
            side = name.split(".")[0]
            wm = model.wing_modes[side]
            D[..., row, model.wing_slices[side]] = wm.root_stiffness * wm.root_curvature
        elif name == "runway.contact.disp":
            kinds[-1] = (CH_CONTACT, 0)
            D[..., row, model.runway_slice] = psi
            if model.residual_pairs is not None:
                V[..., row, model.runway_slice] = psi_vel
            if residual:  # plus the truncated modes' R (F_t - W): R times the tyre row, less R W
                Rr = np.asarray(R)[..., None]
                D[..., row, :] += Rr * tyre_disp
                V[..., row, :] += Rr * tyre_vel
                road[..., row] = -R * kt[..., 0]
                road_rate[..., row] = -R * ct[..., 0]
                offset[..., row] = R * tyre_offset - s
    return OutputMap(
        names=names, disp=D, vel=V, acc=A, road=road, road_rate=road_rate, kinds=tuple(kinds), offset=offset if residual else 0.0
    )
