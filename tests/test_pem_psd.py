"""The pseudo-excitation method for ISO 8608 and tabulated PSDs (composite Gauss-Legendre in W)."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from mcsim import build_model, load_case
from mcsim.analytic import analytic_statistics, modal_system
from mcsim.case.psd import psd_model
from mcsim.engine import make_plan, run_ensemble

ISO = {"profile": {"psd": {"kind": "iso8608", "road_class": "C"}}}


def _spectral_variance(ms, Phi, band, c, t):
    """int S(w) |Y_c(w, t)|^2 dw with S(w) = Phi(w / V) / V, by adaptive quadrature of the
    transient frequency response (paper eq. 21): independent of the pem."""
    V, lam = ms.speed, ms.lam

    def Y(w):
        s = 1j * w
        N = ms.g + ms.e * s
        return (ms.C_modal[c] * N * (np.exp(s * t) - np.exp(lam * t)) / (s - lam)).sum() + (ms.D[c] + ms.E[c] * s) * np.exp(s * t)

    lo, hi = band[0] * V, band[1] * V
    edges = np.linspace(lo, hi, 41)
    total = sum(
        quad(lambda w: Phi(w / V) / V * abs(Y(w)) ** 2, a, b, limit=400, epsabs=0, epsrel=1e-11)[0]
        for a, b in zip(edges[:-1], edges[1:])
    )
    return 2.0 * total


def test_iso8608_pem_equals_spectral_quadrature_on_a_frozen_quarter_car():
    case = load_case("taxi-60", {**ISO, "duration": 4.0, "wing": {"n_modes": 0}, "runway": {"n_modes": 0, "coupling": "frozen"}})
    chans = ["z1.disp", "z1.acc", "z2.vel", "tyre.force", "strut.force"]
    pem = analytic_statistics(case, "pem", channels=chans)
    assert pem.attrs["quadrature"].startswith("Gauss-Legendre") and pem.attrs["quadrature_changes"][-1] < 1e-4
    ms = modal_system(build_model(case), chans)
    psd = psd_model(case.profile.psd)
    (band,) = psd.segments()
    for k in (70, 250, 400):
        for c in range(len(chans)):
            ref = _spectral_variance(ms, psd, band, c, pem.t[k])
            assert pem.var[c, k] == pytest.approx(ref, rel=1e-7), (chans[c], pem.t[k])


@pytest.mark.parametrize("kind", ["iso8608", "table"])
def test_pem_for_iso_and_table_psds_agrees_with_monte_carlo(tmp_path, kind):
    """Moving coupling at 60 km/h: MC (N = 2000) within 5 standard errors of pem."""
    if kind == "table":
        csv = tmp_path / "psd.csv"
        W = np.array([0.1, 0.5, 2.0, 6.0, 15.0])
        csv.write_text("\n".join(f"{w},{2e-6 * w**-2.2}" for w in W))
        over = {"profile": {"psd": {"kind": "table", "file": str(csv)}}}
    else:
        over = ISO
    case = load_case("taxi-60", {**over, "duration": 3.0})
    chans = ["z1.disp", "z2.acc", "tyre.force", "wingL.1.disp", "wingL.3.acc", "runway.1.disp"]
    pem = analytic_statistics(case, "pem", channels=chans)
    mc = run_ensemble(make_plan(case, n=2000, seed=7, channels=chans), workers=2, progress=False)
    N = mc.n_realizations
    sel = np.arange(10, mc.t.size, 10)
    z = (mc.var[:, sel] - pem.var[:, sel]) / (pem.var[:, sel] * math.sqrt(2 / (N - 1)))
    assert np.abs(z).max() < 5, dict(zip(chans, np.abs(z).max(axis=1)))
    zm = (mc.mean[:, sel] - pem.mean[:, sel]) / np.sqrt(pem.var[:, sel] / N)
    assert np.abs(zm).max() < 5
