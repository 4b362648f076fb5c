"""Wing modal analysis against independent references (conventions §2)."""

import dataclasses

import numpy as np
import pytest
from scipy.optimize import brentq

from mcsim import load_case, wing_modes
from mcsim.model.wing import _solve, beam_fe_matrices

P = np.polynomial.polynomial

# beta_n L of the uniform clamped-free beam: roots of 1 + cos x cosh x = 0
UNIFORM_BETA_L = [1.875104068711961, 4.694091132974175, 7.854757438237613, 10.99554073487547]


@pytest.fixture(scope="module")
def wing():
    return load_case("taxi-60").wing_left


def scale(w):
    """omega = lambda * sqrt(EI0 / (m0 L^4)): the frequency parameter's unit."""
    return np.sqrt(w.root_stiffness / (w.root_mass * w.semi_span**4))


def test_uniform_beam_matches_beta_l(wing):
    bare = dataclasses.replace(wing, stores=(), n_modes=4)
    modes = wing_modes(bare)
    ref = np.array(UNIFORM_BETA_L) ** 2 * scale(wing)
    assert np.max(np.abs(modes.omega / ref - 1)) < 1e-9
    # tip-normalised modes of a uniform beam: M_g = m L / 4, phi''(0) = beta^2 (signs alternate)
    assert np.allclose(modes.generalised_mass, wing.root_mass * wing.semi_span / 4, rtol=1e-6)
    beta = np.array(UNIFORM_BETA_L) / wing.semi_span
    assert np.allclose(np.abs(modes.root_curvature), beta**2, rtol=1e-6)
    # effective masses of the uniform cantilever's modes: 61.3, 18.8, 6.5, 3.3 % of its mass
    eff = modes.participation**2 / modes.generalised_mass / modes.total_mass
    assert np.allclose(eff, [0.6131, 0.1883, 0.0647, 0.0331], atol=6e-5)


def test_tip_mass_frequency_equation(wing):
    ratio = 0.7  # tip mass / beam mass
    m_tip = ratio * wing.root_mass * wing.semi_span
    spec = dataclasses.replace(wing, stores=(dataclasses.replace(wing.stores[0], position=1.0, mass=m_tip),), n_modes=3)

    def freq_eq(x):
        return 1 + np.cos(x) * np.cosh(x) + ratio * x * (np.cos(x) * np.sinh(x) - np.sin(x) * np.cosh(x))

    grid = np.linspace(0.5, 12.0, 4000)
    vals = freq_eq(grid)
    roots = [brentq(freq_eq, a, b, xtol=1e-14) for a, b, fa, fb in zip(grid[:-1], grid[1:], vals[:-1], vals[1:]) if fa * fb < 0][:3]
    modes = wing_modes(spec)
    ref = np.array(roots) ** 2 * scale(wing)
    assert np.max(np.abs(modes.omega / ref - 1)) < 1e-7


@pytest.mark.parametrize(
    "taper, stiffness, mass, published, tol",
    [
        # Kirchhoff's exact (Bessel-function) solutions, as tabulated e.g. by Naguleswaran and Blevins:
        # wedge (constant breadth, depth tapering linearly to zero) and cone
        ("wedge", P.polypow([1, -1], 3), [1, -1], [5.3151, 15.2072, 30.0198], 2e-5),
        ("cone", P.polypow([1, -1], 4), P.polypow([1, -1], 2), [8.7193, 21.1457, 38.4538], 2e-5),
    ],
)
def test_tapered_beams_exact(wing, taper, stiffness, mass, published, tol):
    # a sharp tip is outside what a case accepts (P > 0 on the span), so build the spec directly
    spec = dataclasses.replace(wing, stores=(), n_modes=3, stiffness_poly=tuple(stiffness), mass_poly=tuple(mass))
    omega = _solve(spec, 3, 320)[4]
    lam = omega / scale(wing)
    assert np.max(np.abs(lam / np.array(published) - 1)) < tol


def test_double_tapered_beam_mabie_rogers(wing):
    # Mabie & Rogers (JASA 51, 1972), Code_Aster benchmark SDLL09: root depth and breadth 4x the
    # tip's, both linear; lambda referred to the tip section. Published to 4-5 digits, which our
    # converged values match to 3e-4 (their own precision; the exact cone above agrees to 1e-6).
    r = [1.0, -0.75]
    spec = dataclasses.replace(wing, stores=(), n_modes=5, stiffness_poly=tuple(P.polypow(r, 4)), mass_poly=tuple(P.polypow(r, 2)))
    lam_tip = wing_modes(spec).omega / scale(wing) * 4.0
    published = np.array([23.289, 73.9, 165.23, 299.7, 478.1])
    assert np.max(np.abs(lam_tip / published - 1)) < 5e-4


def test_convergence_order_four_with_stores(wing):
    """Frequencies converge like h^4 with the stores on nodes; the adaptive result is within its
    own error estimate of a far finer mesh."""
    for spec in (dataclasses.replace(wing, n_modes=3, stores=()), dataclasses.replace(wing, n_modes=3)):
        fine = _solve(spec, 3, 1280)[4]
        errs = [np.abs(_solve(spec, 3, ne)[4] / fine - 1) for ne in (16, 32, 64)]
        orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
        assert np.all((orders > 3.6) & (orders < 4.4)), orders
        modes = wing_modes(spec)
        assert np.all(np.abs(modes.omega / fine - 1) < 1e-8)
        assert np.all(modes.error_estimate < 1e-8)


def test_stores_lower_frequencies_and_break_damping_orthogonality(wing):
    bare = wing_modes(dataclasses.replace(wing, stores=()))
    loaded = wing_modes(wing)
    assert np.all(loaded.omega < bare.omega)
    # stores carry no damping: int m phi_i phi_j is full with stores, diagonal without
    off = loaded.damping_overlap - np.diag(np.diag(loaded.damping_overlap))
    assert np.max(np.abs(off)) > 1e-3 * np.max(np.diag(loaded.damping_overlap))
    off_bare = bare.damping_overlap - np.diag(np.diag(bare.damping_overlap))
    assert np.max(np.abs(off_bare)) < 1e-9 * np.max(np.diag(bare.damping_overlap))
    assert loaded.total_mass == pytest.approx(wing.root_mass * wing.semi_span + 2 * wing.stores[0].mass)


def test_root_curvature_equilibrium_matches_element_curvature(wing):
    """phi''(0) from the mode's equilibrium against the FE curvature at the root, extrapolated."""
    spec = dataclasses.replace(wing, n_modes=3, mass_poly=(1.0, -0.4), stiffness_poly=(1.0, -0.6, 0.1))
    modes = wing_modes(spec)

    def element_curvature(ne):
        nodes, K, Md, Ms = beam_fe_matrices(spec, ne)
        omega, vec = _solve(spec, 3, ne)[4:]
        vec = vec / vec[-2]
        h = nodes[1] - nodes[0]
        # curvature of the first element at s = 0 (root DOFs are zero)
        return (6 * vec[0] - 2 * h * vec[1]) / h**2

    c1, c2 = element_curvature(400), element_curvature(800)
    extrapolated = c2 + (c2 - c1) / 3.0  # element curvature converges like h^2
    assert np.allclose(modes.root_curvature, extrapolated, rtol=2e-4)


def test_lift_participation_against_quadrature(wing):
    from scipy.integrate import quad

    modes = wing_modes(wing)
    L = wing.semi_span
    for i in range(modes.n_modes):
        ref = quad(
            lambda s: modes.shape(s)[i] * np.sqrt(1 - s / L),
            0,
            L,
            limit=400,
            points=[st.position * L for st in wing.stores],
            epsabs=1e-13,
        )[0]
        assert modes.lift_participation[i] == pytest.approx(ref, rel=1e-7, abs=1e-10)
    assert np.allclose(modes.shape(L), 1.0)
    assert np.allclose(modes.shape(0.0), 0.0)


def test_rigid_wing_keeps_mass(wing):
    rigid = wing_modes(dataclasses.replace(wing, n_modes=0))
    assert rigid.n_modes == 0
    assert rigid.total_mass == pytest.approx(wing.root_mass * wing.semi_span + sum(s.mass for s in wing.stores))
