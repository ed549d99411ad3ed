"""Exact ARTFIMA simulation: statistical tests against the exact autocovariance.

Every test below is a two-sided test at a stated level; with the fixed seeds they are
deterministic, and the false-failure rate quoted is what a correct simulator would suffer over
random seeds. A wrong covariance (e.g. σ² where σ belongs, a truncated γ, a wrong embedding)
shows up as a χ² many standard deviations off.
"""
import math

import numpy as np
import pytest
from scipy import linalg, stats

from mcengine.wind import ARTFIMA, EmbeddingError, segment_psd
from mcengine.wind import artfima as artfima_mod

ALPHA = 1e-3  # per-test false-failure rate


def toeplitz_cov(m, n):
    return linalg.toeplitz(m.autocovariance(n - 1))


def whiten(m, x):
    """Z = L⁻¹ x (Γ = L Lᵀ): i.i.d. N(0, 1) exactly when x ~ N(0, Γ)."""
    L = linalg.cholesky(toeplitz_cov(m, x.shape[1]), lower=True)
    return linalg.solve_triangular(L, x.T, lower=True)          # (n, R)


def two_sided_chi2_p(q, dof):
    c = stats.chi2.cdf(q, dof)
    return 2 * min(c, 1 - c)


@pytest.mark.parametrize("pars,n,R", [
    (dict(), 128, 400),                                           # paper model
    (dict(d=0.4, lam=0.003, phi=(0.5,), theta=(-0.3,)), 128, 400),
    # needs a 15360-point embedding for n = 32: exercises the doubling fallback
    (dict(d=1.5, lam=0.002, phi=(0.9,), theta=()), 32, 400),
])
def test_whitened_samples_are_iid_standard_normal(pars, n, R):
    """χ² of all whitened samples (dof nR), KS against N(0,1), and the whitened cross-
    correlation of neighbouring realisations (independence), each at level ALPHA/3."""
    m = ARTFIMA(**pars, sigma2=2.0)
    x = m.simulate(n, R, seed=11)
    assert x.shape == (R, n)
    Z = whiten(m, x)
    assert two_sided_chi2_p(np.sum(Z ** 2), Z.size) > ALPHA / 3
    assert stats.kstest(Z.ravel(), "norm").pvalue > ALPHA / 3
    cross = np.sum(Z[:, :-1] * Z[:, 1:]) / math.sqrt(n * (R - 1))   # ~ N(0, 1) if independent
    assert 2 * stats.norm.sf(abs(cross)) > ALPHA / 3


def test_whitening_detects_a_wrong_variance():
    """The χ² test has power: σ instead of σ² (the R package's flaw) fails it by far."""
    m = ARTFIMA(sigma2=2.0)
    # scaled by σ = √2 where σ² = 2 belongs: the standard deviation is off by 2^(−1/4)
    x = m.simulate(128, 400, seed=11) * 2.0 ** -0.25
    Z = whiten(m, x)
    assert two_sided_chi2_p(np.sum(Z ** 2), Z.size) < 1e-12


def test_sample_autocovariance_mean_and_variance():
    """R = 2000 × 30 s at 20 Hz of the paper model: γ̂(h) at h = 0, 1, 10, 100 within
    z = 3.9 standard errors (Bonferroni over 4 lags: ≈ 4e-4 in all); the mean at t = 0
    (z-test), the variance at t = 0 (χ²_(R−1)) and the variance of the time average
    (χ²_(R−1) against (1/n²) Σ Σ γ(|i−j|)) at level ALPHA each."""
    m = ARTFIMA(sigma2=0.5)
    R, n = 2000, 600
    x = m.simulate(n, R, seed=5)
    g = m.autocovariance(n - 1)
    for h in (0, 1, 10, 100):
        c = np.mean(x[:, :n - h] * x[:, h:], axis=1)
        z = (c.mean() - g[h]) / (c.std(ddof=1) / math.sqrt(R))
        assert abs(z) < 3.9, (h, c.mean(), g[h])
    z0 = x[:, 0].mean() / math.sqrt(g[0] / R)
    assert 2 * stats.norm.sf(abs(z0)) > ALPHA
    assert two_sided_chi2_p((R - 1) * x[:, 0].var(ddof=1) / g[0], R - 1) > ALPHA
    lags = np.arange(1 - n, n)
    var_mean = np.sum((n - np.abs(lags)) * g[np.abs(lags)]) / n ** 2
    xbar = x.mean(axis=1)
    assert two_sided_chi2_p((R - 1) * np.var(xbar, ddof=1) / var_mean, R - 1) > ALPHA


def test_segment_averaged_psd_matches_exact_expectation():
    """The paper's pipeline (detrended Lomb–Scargle segments) on R = 300 one-segment series
    of 1024 samples, against its exact expectation 2/(N fs) · aᴴ Γ a, a = (I − P) e^(−iωt)
    (P: projection on the fitted line). Twelve log-spaced bands, z < 3.8 each (Bonferroni:
    ≈ 2e-3 in all), standard errors from the spread over realisations."""
    m = ARTFIMA()
    R, N, fs = 300, 1024, 20.0
    x = m.simulate(N, R, seed=8)
    t = np.arange(N) / fs
    est = np.array([segment_psd(t, xi, segment=N / fs).S for xi in x])   # (R, N/2)
    j = np.arange(1, N // 2 + 1)
    E = np.exp(-2j * np.pi * np.outer(np.arange(N), j) / N)
    A = np.c_[np.ones(N), t - t.mean()]
    P = A @ np.linalg.pinv(A)
    Ea = E - P @ E
    G = toeplitz_cov(m, N)
    expect = 2 / (N * fs) * np.real(np.sum(Ea.conj() * (G @ Ea), axis=0))
    expect[-1] /= 2                                   # Nyquist bin is not doubled
    ratio = est / expect
    edges = np.unique(np.geomspace(1, N // 2 + 1, 13).astype(int))
    for a, b in zip(edges[:-1], edges[1:]):
        band = ratio[:, a - 1:b - 1].mean(axis=1)
        z = (band.mean() - 1) / (band.std(ddof=1) / math.sqrt(R))
        assert abs(z) < 3.8, (a, b, band.mean())
    # and the expectation is the model PSD up to the known leakage of a boxcar segment
    mid = (j / (N / fs) > 0.5) & (j / (N / fs) < 8)
    assert np.allclose(expect[mid] / m.psd(j[mid] / (N / fs)), 1, atol=0.05)


def test_realisation_depends_only_on_its_generator():
    m = ARTFIMA()
    gens = lambda keys: [np.random.default_rng(np.random.SeedSequence(7, spawn_key=(k,)))
                         for k in keys]
    a = m.simulate(300, 4, seed=gens([0, 1, 2, 3]))
    b = m.simulate(300, 2, seed=gens([3, 1]))
    np.testing.assert_array_equal(a[3], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.allclose(a[0], a[1])


def test_embedding_error_when_not_non_negative(monkeypatch):
    m = ARTFIMA(d=1.5, lam=0.002, phi=(0.9,), theta=())
    monkeypatch.setattr(artfima_mod, "_MAX_EMBED", 1024)
    artfima_mod._embedding_cached.cache_clear()
    try:
        with pytest.raises(EmbeddingError, match="non-negative"):
            m.simulate(32, 1)
    finally:
        artfima_mod._embedding_cached.cache_clear()
