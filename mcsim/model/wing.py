"""Modal analysis of a variable-section clamped-free wing carrying stores (conventions §2).

The wing is an Euler-Bernoulli beam, ``EI(s) = EI(0) P(s/L_w)``, ``m(s) = rho_w A_w(0) Q(s/L_w)``,
clamped at the root and free at the tip, with point masses (stores) at ``s_r``. Its natural
modes, *stores included*, come from a cubic Hermite finite-element model whose element integrals
are exact Gauss quadratures of the polynomials and which has a node at every store. Frequencies
of cubic Hermite elements converge as ``h^4``; the mesh is doubled until a Richardson estimate of
the relative error of every retained frequency is below ``rtol`` (1e-8 by default), so the
returned frequencies meet the 1e-6 of conventions §2 whatever the taper and stores.

Mode shapes are normalised to unit tip deflection, ``phi_i(L_w) = 1``: a wing modal coordinate
is then the tip deflection (m) that mode contributes.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields

import numpy as np
import scipy.linalg
from numpy.polynomial import polynomial as npoly
from scipy.special import roots_jacobi, roots_legendre

from ..case.config import WingSpec
from ..support.blas import with_pinned_blas
from ..support.errors import MCSimError

__all__ = ["WingModes", "wing_modes", "beam_fe_matrices"]


@dataclass(frozen=True)
class WingModes:
    """Modal data of one wing; arrays have length ``n_modes`` (matrices ``n_modes x n_modes``).

    Attributes
    ----------
    omega : natural frequencies (rad/s) of the clamped wing with its stores, ascending.
    generalised_mass : ``int m phi_i^2 ds + sum_r M_r phi_i(s_r)^2`` (kg), the paper's M_i^g
        with the stores included.
    participation : ``int m phi_i ds + sum_r M_r phi_i(s_r)`` (kg), inertial coupling to ``z1``.
    damping_participation : ``int m phi_i ds`` (kg), distributed mass only (stores carry no damping).
    damping_overlap : ``int m phi_i phi_j ds`` (kg), distributed only: full, not diagonal.
    lift_participation : ``int phi_i sqrt(1 - s/L_w) ds`` (m).
    root_curvature : ``phi_i''(0)`` (1/m^2); the root bending moment is ``EI(0) sum phi_i''(0) eta_i``.
    tip_value : ``phi_i(L_w)`` (1 by normalisation).
    total_mass : distributed plus store mass (kg). distributed_mass : ``int m ds`` (kg).
    semi_span, root_stiffness : copied from the spec.
    nodes, shapes, slopes : FE nodes (m) and the nodal values and slopes of each mode
        (``n_modes x n_nodes``), used by :meth:`shape`.
    n_elements : elements of the final mesh; error_estimate : estimated relative frequency error.
    """

    omega: np.ndarray
    generalised_mass: np.ndarray
    participation: np.ndarray
    damping_participation: np.ndarray
    damping_overlap: np.ndarray
    lift_participation: np.ndarray
    root_curvature: np.ndarray
    tip_value: np.ndarray
    total_mass: float
    distributed_mass: float
    semi_span: float
    root_stiffness: float
    nodes: np.ndarray
    shapes: np.ndarray
    slopes: np.ndarray
    n_elements: int
    error_estimate: np.ndarray

    @property
    def n_modes(self) -> int:
        return len(self.omega)

    @property
    def stiffness(self) -> np.ndarray:
        """Modal stiffness ``omega_i^2 M_i^g`` (N/m)."""
        return self.omega**2 * self.generalised_mass

    def shape(self, s) -> np.ndarray:
        """Mode shapes at span positions ``s`` (m), by the elements' Hermite interpolation.

        Returns an array of shape ``(n_modes,) + np.shape(s)``.
        """
        s = np.asarray(s, dtype=float)
        flat = s.ravel()
        if np.any(flat < -1e-12) or np.any(flat > self.semi_span * (1 + 1e-12)):
            raise MCSimError(f"span position outside 0 <= s <= {self.semi_span:g} m")
        e = np.clip(np.searchsorted(self.nodes, flat, side="right") - 1, 0, len(self.nodes) - 2)
        h = self.nodes[e + 1] - self.nodes[e]
        xi = (flat - self.nodes[e]) / h
        N = _hermite(xi, h)
        out = self.shapes[:, e] * N[0] + self.slopes[:, e] * N[1] + self.shapes[:, e + 1] * N[2] + self.slopes[:, e + 1] * N[3]
        return out.reshape((self.n_modes,) + s.shape)


def _hermite(xi, h):
    """Cubic Hermite shape functions (value, slope, value, slope) at local coordinate xi."""
    xi2, xi3 = xi * xi, xi * xi * xi
    return np.array([1 - 3 * xi2 + 2 * xi3, h * (xi - 2 * xi2 + xi3), 3 * xi2 - 2 * xi3, h * (xi3 - xi2)])


def _hermite_dd(xi, h):
    """Second derivatives in s of the Hermite shape functions."""
    return np.array([(-6 + 12 * xi), h * (-4 + 6 * xi), (6 - 12 * xi), h * (-2 + 6 * xi)]) / (h * h)


def _mesh(length: float, n_elements: int, store_positions) -> np.ndarray:
    """Uniform nodes with a node at every store; a uniform node too close to a store moves onto it."""
    nodes = np.linspace(0.0, length, n_elements + 1)
    h = length / n_elements
    for s in sorted(set(store_positions)):
        k = int(np.argmin(np.abs(nodes - s)))
        if abs(nodes[k] - s) < 0.25 * h or s in (0.0, length):
            nodes[k] = s
        else:
            nodes = np.sort(np.append(nodes, s))
    return np.unique(nodes)


def beam_fe_matrices(spec: WingSpec, n_elements: int):
    """Assemble the clamped-free beam's FE matrices.

    Returns ``(nodes, K, M_distributed, M_stores)`` with the root's two DOFs already removed;
    DOF order is (w, w') at nodes 1..n.
    """
    L = spec.semi_span
    nodes = _mesh(L, n_elements, [st.position * L for st in spec.stores])
    n_dof = 2 * len(nodes)
    P = np.asarray(spec.stiffness_poly, dtype=float)
    Q = np.asarray(spec.mass_poly, dtype=float)
    # exact Gauss quadrature: mass integrand degree 6 + deg Q, stiffness 2 + deg P
    ng = max(8, (7 + max(len(P), len(Q))) // 2 + 2)
    gx, gw = roots_legendre(ng)
    xi = 0.5 * (gx + 1.0)
    gw = 0.5 * gw
    K = np.zeros((n_dof, n_dof))
    M = np.zeros((n_dof, n_dof))
    for e in range(len(nodes) - 1):
        a, b = nodes[e], nodes[e + 1]
        h = b - a
        s = a + h * xi
        EI = spec.root_stiffness * npoly.polyval(s / L, P)
        m = spec.root_mass * npoly.polyval(s / L, Q)
        N = _hermite(xi, h)
        B = _hermite_dd(xi, h)
        idx = np.arange(2 * e, 2 * e + 4)
        K[np.ix_(idx, idx)] += (B * (gw * h * EI)) @ B.T
        M[np.ix_(idx, idx)] += (N * (gw * h * m)) @ N.T
    Ms = np.zeros(n_dof)
    for st in spec.stores:
        k = int(np.argmin(np.abs(nodes - st.position * L)))
        Ms[2 * k] += st.mass
    keep = slice(2, None)
    return nodes, K[keep, keep], M[keep, keep], np.diag(Ms[keep])


def _lift_weights(nodes: np.ndarray, length: float) -> np.ndarray:
    """Load vector of sqrt(1 - s/L) against the Hermite DOFs (root DOFs removed).

    The square root's singular slope at the tip is integrated by Gauss-Jacobi on the last element.
    """
    n_dof = 2 * len(nodes)
    f = np.zeros(n_dof)
    gx, gw = roots_legendre(12)
    jx, jw = roots_jacobi(12, 0.5, 0.0)
    for e in range(len(nodes) - 1):
        a, b = nodes[e], nodes[e + 1]
        h = b - a
        if e < len(nodes) - 2:
            xi = 0.5 * (gx + 1.0)
            w = 0.5 * h * gw * np.sqrt(np.maximum(1.0 - (a + h * xi) / length, 0.0))
        else:
            xi = 0.5 * (jx + 1.0)
            # 1 - s/L = (1 - x) h / (2 L) on the last element, with the (1 - x)^1/2 in the weights
            w = 0.5 * h * jw * np.sqrt(h / (2.0 * length))
        f[2 * e : 2 * e + 4] += _hermite(xi, h) @ w
    return f[2:]


def _solve(spec: WingSpec, n_modes: int, n_elements: int):
    nodes, K, Md, Mst = beam_fe_matrices(spec, n_elements)
    M = Md + Mst
    # flexibility form M v = mu K v, mu = 1/omega^2: the lowest frequencies are its largest
    # eigenvalues and come out to machine precision, whereas eigh(K, M) loses their relative
    # accuracy as the conditioning of K grows like n_elements^4
    n_dof = K.shape[0]
    mu, vec = scipy.linalg.eigh(M, K, subset_by_index=[n_dof - n_modes, n_dof - 1])
    vec = vec[:, ::-1]
    # The assembled K itself carries rounding errors of order eps * n_elements^4 relative to the
    # lowest modes' stiffness. The Rayleigh quotient with the strain energy summed element by
    # element from local curvatures cancels only like eps * n_elements^2, and is stationary, so
    # it restores the frequencies to near machine precision.
    strain = _strain_energy(spec, nodes, vec)
    omega = np.sqrt(strain / np.einsum("ki,kl,li->i", vec, M, vec))
    return nodes, K, Md, Mst, omega, vec


def _strain_energy(spec: WingSpec, nodes: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """``int EI (w'')^2 ds`` of each column of ``vec`` (root DOFs removed), element by element."""
    L = spec.semi_span
    gx, gw = roots_legendre(max(8, len(spec.stiffness_poly) + 4))
    xi = 0.5 * (gx + 1.0)
    full = np.vstack([np.zeros((2, vec.shape[1])), vec])
    a, h = nodes[:-1], np.diff(nodes)
    w1, t1 = full[0:-2:2], full[1:-2:2]  # (n_el, n_modes): value and slope at element start
    w2, t2 = full[2::2], full[3::2]
    c = (6.0 - 12.0 * xi)[None, :, None]  # shared factor of the value difference
    hh = h[:, None, None]
    curv = (
        c * (w2 - w1)[:, None, :]
        + hh * ((-4.0 + 6.0 * xi)[None, :, None] * t1[:, None, :] + (-2.0 + 6.0 * xi)[None, :, None] * t2[:, None, :])
    ) / hh**2
    s = a[:, None] + h[:, None] * xi[None, :]
    EI = spec.root_stiffness * npoly.polyval(s / L, np.asarray(spec.stiffness_poly, dtype=float))
    return np.einsum("eg,g,e,egm->m", EI, 0.5 * gw, h, curv**2)


def wing_modes(spec: WingSpec, *, rtol: float = 1e-8, max_elements: int = 2560) -> WingModes:
    """Natural modes of one wing with its stores (:func:`_wing_modes`), computed once per
    wing, tolerance and mesh limit in a process: both wings of a case are usually the same,
    and a validation builds its case's model several times. The arrays are read-only, and
    computed on the pinned BLAS count, so a cached answer is the one a fresh process gives."""
    return _cached_wing_modes(spec, rtol, max_elements)


@functools.lru_cache(maxsize=64)
@with_pinned_blas
def _cached_wing_modes(spec: WingSpec, rtol: float, max_elements: int) -> WingModes:
    modes = _wing_modes(spec, rtol=rtol, max_elements=max_elements)
    for f in fields(modes):
        value = getattr(modes, f.name)
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return modes


def _wing_modes(spec: WingSpec, *, rtol: float = 1e-8, max_elements: int = 2560) -> WingModes:
    """Natural modes of one wing with its stores.

    Parameters
    ----------
    spec : WingSpec
        The wing; ``spec.n_modes`` modes are returned (none for a rigid wing) and
        ``spec.fe_elements`` is the starting mesh.
    rtol : float
        Target relative error of every returned frequency, estimated by Richardson extrapolation
        between the mesh and its halving (order 4).
    max_elements : int
        Refinement stops with an error beyond this mesh.

    Returns
    -------
    WingModes
    """
    L = spec.semi_span
    m_dist = spec.root_mass * L * float(npoly.polyval(1.0, npoly.polyint(spec.mass_poly)))
    m_total = m_dist + sum(st.mass for st in spec.stores)
    n = spec.n_modes
    if n == 0:
        empty = np.zeros(0)
        return WingModes(
            omega=empty,
            generalised_mass=empty,
            participation=empty,
            damping_participation=empty,
            damping_overlap=np.zeros((0, 0)),
            lift_participation=empty,
            root_curvature=empty,
            tip_value=empty,
            total_mass=m_total,
            distributed_mass=m_dist,
            semi_span=L,
            root_stiffness=spec.root_stiffness,
            nodes=np.array([0.0, L]),
            shapes=np.zeros((0, 2)),
            slopes=np.zeros((0, 2)),
            n_elements=0,
            error_estimate=empty,
        )
    ne = max(spec.fe_elements, 2 * n + 8)
    prev = _solve(spec, n, max(ne // 2, 4))[4]
    while True:
        nodes, K, Md, Mst, omega, vec = _solve(spec, n, ne)
        err = np.abs(prev - omega) / 15.0 / omega  # Richardson, order 4 in frequency
        if np.all(err <= rtol):
            break
        if 2 * ne > max_elements:
            raise MCSimError(
                f"wing modal analysis did not reach a relative frequency error of {rtol:g} with "
                f"{ne} elements (estimate {err.max():.2g}); reduce wing.n_modes"
            )
        prev, ne = omega, 2 * ne
    # unit tip deflection; a cantilever bending mode always moves its tip
    tip = vec[-2, :]
    vec = vec / tip
    M = Md + Mst
    ones = np.zeros(K.shape[0])
    ones[0::2] = 1.0  # rigid translation, exact in Hermite elements
    lin = np.zeros(K.shape[0])
    lin[0::2] = nodes[1:]
    lin[1::2] = 1.0  # the function s, also exact
    gen_mass = np.einsum("ki,kl,li->i", vec, M, vec)
    participation = vec.T @ M @ ones
    damping_participation = vec.T @ Md @ ones
    damping_overlap = vec.T @ Md @ vec
    lift = vec.T @ _lift_weights(nodes, L)
    # root moment from the mode's own equilibrium: EI(0) phi''(0) = omega^2 int s mu(s) phi(s) ds,
    # which converges like the frequencies (an element curvature would converge only as h^2)
    root_curv = omega**2 * (lin @ M @ vec) / spec.root_stiffness
    shapes = np.zeros((n, len(nodes)))
    slopes = np.zeros((n, len(nodes)))
    shapes[:, 1:] = vec[0::2, :].T
    slopes[:, 1:] = vec[1::2, :].T
    damping_overlap = 0.5 * (damping_overlap + damping_overlap.T)
    return WingModes(
        omega=omega,
        generalised_mass=gen_mass,
        participation=participation,
        damping_participation=damping_participation,
        damping_overlap=damping_overlap,
        lift_participation=lift,
        root_curvature=root_curv,
        tip_value=vec[-2, :].copy(),
        total_mass=m_total,
        distributed_mass=m_dist,
        semi_span=L,
        root_stiffness=spec.root_stiffness,
        nodes=nodes,
        shapes=shapes,
        slopes=slopes,
        n_elements=len(nodes) - 1,
        error_estimate=err,
    )
