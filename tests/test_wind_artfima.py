"""ARTFIMA spectrum and exact autocovariance against independent computations.

References used here share no code with the implementation:
* Φ(k) written out from the definition with complex polynomials;
* γ(h) = (σ²/π) ∫_0^π Φ(k) cos(hk) dk by adaptive quadrature on geometric break points;
* γ(h) = σ² Σ_j ψ_j ψ_(j+h) with ψ the MA(∞) weights (tempered weights w_j filtered by the
  ARMA part), summed until the weights are below 1e-14 of their peak;
* mpmath's ₂F₁ for the tempered part where scipy's fails.
Tolerance 1e-8 relative, as the issue asks (the agreement seen is ~1e-11).
"""
import math

import mpmath
import numpy as np
import pytest
from scipy import integrate, signal

from mcengine.wind import ARTFIMA, arma_acvf, tempered_acvf

PAPER = dict(d=0.91, lam=0.016, phi=(0.999,), theta=(1.0047,))
# λ < 0.005, where the R package's 0.99 cap on e^(−2λ) would be wrong
SMALL_LAM = dict(d=0.4, lam=0.003, phi=(0.5,), theta=(-0.3,))
# AR(2), invertible MA, d > 1
AR2 = dict(d=1.3, lam=0.05, phi=(0.6, -0.2), theta=(0.4,))
SETS = {"paper": PAPER, "small_lam": SMALL_LAM, "ar2": AR2}
LAGS = [0, 1, 2, 7, 50, 200]


def phi_reference(k, d, lam, phi, theta):
    z = np.exp(-1j * k)
    th = 1 - sum(c * z ** (j + 1) for j, c in enumerate(theta))
    ph = 1 - sum(c * z ** (j + 1) for j, c in enumerate(phi))
    return np.abs(th) ** 2 / np.abs(ph) ** 2 * np.abs(1 - np.exp(-lam - 1j * k)) ** (-2 * d)


def gamma_quadrature(m, h):
    pts = np.r_[0.0, np.geomspace(1e-6, np.pi, 60)]
    total = 0.0
    for a, b in zip(pts[:-1], pts[1:]):
        total += integrate.quad(lambda k: m.spectral_shape(k) * math.cos(h * k), a, b,
                                epsabs=0, epsrel=1e-12, limit=400)[0]
    return m.sigma2 * total / math.pi


def psi_weights(d, lam, phi, theta, tol=1e-14):
    rho = math.exp(-lam)
    # enough weights that the slowest geometric factor has died to tol
    rate = max([rho] + [abs(r) for r in np.roots(np.r_[1.0, -np.asarray(phi)])] if phi else [rho])
    J = int(math.log(tol) / math.log(rate)) + 2000
    j = np.arange(1, J)
    w = np.r_[1.0, np.cumprod(rho * (j - 1 + d) / j)]
    return signal.lfilter(np.r_[1.0, -np.asarray(theta)], np.r_[1.0, -np.asarray(phi)], w)


@pytest.mark.parametrize("name", SETS)
def test_spectral_shape_matches_definition(name):
    m = ARTFIMA(**SETS[name])
    k = np.r_[np.geomspace(1e-7, 1e-2, 30), np.linspace(0.01, np.pi, 200)]
    np.testing.assert_allclose(m.spectral_shape(k), phi_reference(k, **SETS[name]),
                               rtol=1e-10)


def test_paper_defaults():
    m = ARTFIMA()
    assert (m.d, m.lam, m.phi, m.theta, m.sigma2, m.fs) == (0.91, 0.016, (0.999,), (1.0047,),
                                                            1.0, 20.0)


@pytest.mark.parametrize("name", SETS)
def test_psd_units_and_integral(name):
    """S(f) = (2σ²/fs) Φ(2πf/fs) and ∫_0^{fs/2} S df = γ(0)."""
    m = ARTFIMA(**SETS[name], sigma2=2.5, fs=20.0)
    f = np.array([0.001, 0.1, 3.0, 9.9])
    np.testing.assert_allclose(m.psd(f), 2 * 2.5 / 20 * phi_reference(2 * np.pi * f / 20,
                                                                      **SETS[name]), rtol=1e-12)
    pts = np.r_[0.0, np.geomspace(1e-8, 10.0, 60)]
    area = sum(integrate.quad(m.psd, a, b, epsabs=0, epsrel=1e-12, limit=400)[0]
               for a, b in zip(pts[:-1], pts[1:]))
    assert area == pytest.approx(m.autocovariance(0)[0], rel=1e-8)


# quad asks for 1e-12 and may warn that rounding stops it there; the check is at 1e-8
@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
@pytest.mark.parametrize("name", SETS)
def test_autocovariance_vs_quadrature(name):
    m = ARTFIMA(**SETS[name], sigma2=1.7)
    g = m.autocovariance(max(LAGS))
    ref = np.array([gamma_quadrature(m, h) for h in LAGS])
    np.testing.assert_allclose(g[LAGS], ref, rtol=1e-8)


@pytest.mark.parametrize("name", SETS)
def test_autocovariance_vs_ma_weights(name):
    pars = SETS[name]
    m = ARTFIMA(**pars, sigma2=0.3)
    psi = psi_weights(**pars)
    ref = np.array([0.3 * np.dot(psi[:psi.size - h], psi[h:]) for h in LAGS])
    np.testing.assert_allclose(m.autocovariance(max(LAGS))[LAGS], ref, rtol=1e-8)


def test_no_cap_and_no_truncation():
    """The R package caps e^(−2λ) at 0.99 and truncates at 2·max(128, maxlag) lags; we do not."""
    lam, d = 0.002, 0.91
    g = tempered_acvf(d, lam, 100)
    capped = tempered_acvf(d, -0.5 * math.log(0.99), 100)
    assert abs(g[0] / capped[0] - 1) > 0.5          # the cap would be grossly wrong here
    # truncation check for the paper model: the R-style sum over 2·max(128,100) = 256 lags
    m = ARTFIMA()
    psi = psi_weights(**PAPER)
    exact = np.dot(psi[:-100], psi[100:])
    assert m.autocovariance(100)[100] == pytest.approx(exact, rel=1e-8)
    assert abs(np.dot(psi[:257 - 100], psi[100:257]) / exact - 1) > 1e-3


@pytest.mark.parametrize("d,lam,k", [(1.9, 0.001, 5000), (1.9, 0.001, 12000), (0.91, 0.0001, 3000)])
def test_tempered_tail_where_scipy_fails(d, lam, k):
    """Large lags with e^(−2λ) near 1, where scipy's hyp2f1 returns NaN: exact recurrence."""
    mpmath.mp.dps = 30
    ref = (mpmath.gamma(d + k) / (mpmath.gamma(d) * mpmath.factorial(k))
           * mpmath.e ** (-lam * k)
           * mpmath.hyp2f1(d, d + k, k + 1, mpmath.e ** (-2 * mpmath.mpf(lam))))
    assert tempered_acvf(d, lam, k)[k] == pytest.approx(float(ref), rel=1e-8)


def test_arma_acvf_closed_form():
    """ARMA(1,1): γ(0) = (1 + θ² − 2φθ)/(1 − φ²) (σ² = 1, Box–Jenkins signs), γ(h) = φ^(h−1)γ(1)."""
    ph, th = 0.999, 1.0047
    g = arma_acvf((ph,), (th,), 5)
    g0 = (1 + th * th - 2 * ph * th) / (1 - ph * ph)
    g1 = (1 - ph * th) * (ph - th) / (1 - ph * ph)
    np.testing.assert_allclose(g, np.r_[g0, g1 * ph ** np.arange(5)], rtol=1e-10)


def test_noninvertible_ma_equivalence():
    """θ1 and 1/θ1 with σ² scaled by θ1² give the same spectrum and autocovariance."""
    a = ARTFIMA(theta=(1.0047,), sigma2=1.0)
    b = ARTFIMA(theta=(1 / 1.0047,), sigma2=1.0047 ** 2)
    f = np.geomspace(1e-4, 10, 50)
    np.testing.assert_allclose(a.psd(f), b.psd(f), rtol=1e-12)
    np.testing.assert_allclose(a.autocovariance(30), b.autocovariance(30), rtol=1e-10)


def test_log_phi_integral_not_zero_for_theta_above_one():
    """(1/2π)∫ log Φ = log θ1² for θ1 > 1 (Jensen), 0 for the invertible twin: the Whittle
    term the usual simplification drops is not zero for the paper's θ1."""
    for th, want in [(1.0047, 2 * math.log(1.0047)), (1 / 1.0047, 0.0)]:
        m = ARTFIMA(theta=(th,))
        pts = np.r_[0.0, np.geomspace(1e-7, np.pi, 40)]
        val = sum(integrate.quad(lambda k: math.log(m.spectral_shape(k)), a, b, epsabs=1e-15,
                                 limit=400)[0] for a, b in zip(pts[:-1], pts[1:])) / math.pi
        assert val == pytest.approx(want, abs=1e-9)


def test_invalid_parameters():
    with pytest.raises(ValueError, match="phi"):
        ARTFIMA(phi=(1.0,))
    with pytest.raises(ValueError, match="lam"):
        ARTFIMA(lam=0.0, d=0.91)
    with pytest.raises(ValueError, match="lam"):
        ARTFIMA(lam=-0.1)


def test_arfima_limit_lambda_zero():
    """λ = 0, d < 1/2: the ARFIMA closed form Γ(1−2d)/Γ(1−d)², ratios (k+d)/(k+1−d)."""
    d = 0.3
    g = ARTFIMA(d=d, lam=0.0, phi=(), theta=()).autocovariance(3)
    g0 = math.gamma(1 - 2 * d) / math.gamma(1 - d) ** 2
    np.testing.assert_allclose(g, g0 * np.cumprod(np.r_[1, [(k + d) / (k + 1 - d)
                                                             for k in range(3)]]), rtol=1e-12)
    # and the tempered formula tends to it, slowly: the gap is O((2λ)^(1−2d)) ≈ 2e-5 here
    assert tempered_acvf(d, 1e-12, 3)[3] == pytest.approx(g[3], rel=2e-4)
    assert tempered_acvf(d, 1e-7, 3)[3] != pytest.approx(g[3], rel=1e-3)


@pytest.mark.parametrize("phi,theta", [((0.6, -0.2), (0.4,)), ((0.5, 0.3), (0.2, -0.4, 0.1)),
                                       ((), (0.3, 0.2)), ((0.3, 0.2, 0.1), ())])
def test_arma_acvf_general_orders(phi, theta):
    """Exact ARMA(p, q) autocovariance against Σ ψ_j ψ_(j+h) for several orders."""
    psi = signal.lfilter(np.r_[1.0, -np.asarray(theta, float)],
                         np.r_[1.0, -np.asarray(phi, float)], np.r_[1.0, np.zeros(5000)])
    ref = np.array([np.dot(psi[:psi.size - h], psi[h:]) for h in range(40)])
    np.testing.assert_allclose(arma_acvf(phi, theta, 39), ref, rtol=1e-10, atol=1e-14 * ref[0])
