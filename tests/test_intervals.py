"""Confidence intervals (mcengine.stats): coverage on synthetic data with known answers.

Each coverage test draws M = 4000 synthetic datasets at once (vectorised) and counts how
many 95 % intervals contain the truth. The binomial standard error of that fraction is
sqrt(0.95 · 0.05 / 4000) = 0.0034, so the tolerance 0.95 ± 0.012 is 3.5 standard errors:
a correct interval fails it about once in 2000 runs (the seeds are fixed, so never here),
while the normal-quantile interval at n = 3 (coverage ≈ 0.80) or an unpaired ratio
interval fails it by far.
"""
import numpy as np
import pytest

from mcengine.stats import (bootstrap_interval, mean_interval, ratio_interval, t_quantile,
                            verdict)

M = 4000
TOL = 0.012


def _covered(lo, hi, truth):
    return float(np.mean((lo <= truth) & (truth <= hi)))


@pytest.mark.parametrize("n", [3, 6, 20])
def test_mean_interval_coverage(n):
    rng = np.random.default_rng(100 + n)
    x = rng.normal(0.4, 0.03, size=(M, n))          # e.g. time-mean RMS of n realisations
    m, se, lo, hi = mean_interval(x)
    assert _covered(lo, hi, 0.4) == pytest.approx(0.95, abs=TOL)
    np.testing.assert_allclose(se, x.std(axis=-1, ddof=1) / np.sqrt(n))
    # the z interval undercovers at small n: the test can tell
    if n == 3:
        assert _covered(m - 1.96 * se, m + 1.96 * se, 0.4) < 0.95 - 3 * TOL


@pytest.mark.parametrize("n", [3, 6, 20])
def test_paired_ratio_interval_coverage(n):
    """Predictor and reference RMS share the realisation (common random numbers): strongly
    correlated pairs. Truth: the ratio of the expected values."""
    rng = np.random.default_rng(200 + n)
    mu = np.array([0.36, 0.33])                      # ratio 1.0909...
    sd = np.array([0.012, 0.011])
    rho = 0.9
    cov = np.array([[sd[0] ** 2, rho * sd[0] * sd[1]], [rho * sd[0] * sd[1], sd[1] ** 2]])
    z = rng.multivariate_normal(mu, cov, size=(M, n))
    r, se, lo, hi = ratio_interval(z[..., 0], z[..., 1])
    truth = mu[0] / mu[1]
    assert _covered(lo, hi, truth) == pytest.approx(0.95, abs=TOL)
    assert np.all(np.isfinite(lo)) and np.all(lo <= r) and np.all(r <= hi)
    # pairing matters: intervals ignoring the correlation are far too wide (cover ~ 1)
    se_unpaired = np.abs(r) * np.sqrt((z[..., 0].var(-1, ddof=1) / z[..., 0].mean(-1) ** 2
                                       + z[..., 1].var(-1, ddof=1) / z[..., 1].mean(-1) ** 2) / n)
    assert np.median(se_unpaired / se) > 2.5
    if n == 20:  # the delta-method standard error matches the spread of the estimates
        assert np.sqrt(np.mean(se ** 2)) == pytest.approx(r.std(), rel=0.05)


def test_difference_of_ratios_coverage():
    """(x̄₁ − x̄₂)/ȳ — forgetting minus reset batch, both over the ideal — is a paired ratio
    of means with x = x₁ − x₂; n = 6."""
    rng = np.random.default_rng(7)
    n = 6
    common = rng.normal(0.0, 0.02, size=(M, n))     # the realisation's turbulence, shared
    y = 0.33 + common + rng.normal(0, 0.003, (M, n))
    x1 = 0.36 + 1.05 * common + rng.normal(0, 0.004, (M, n))
    x2 = 0.37 + 1.10 * common + rng.normal(0, 0.004, (M, n))
    r, se, lo, hi = ratio_interval(x1 - x2, y)
    assert _covered(lo, hi, (0.36 - 0.37) / 0.33) == pytest.approx(0.95, abs=TOL)


def test_edge_cases():
    assert np.isnan(mean_interval(np.array([1.0]))[1])              # n = 1: no error bar
    r, se, lo, hi = ratio_interval(2 * np.arange(1.0, 5.0), np.arange(1.0, 5.0))
    assert (r, se, lo, hi) == (2.0, 0.0, 2.0, 2.0)                   # x ≡ 2 y exactly
    r, se, lo, hi = ratio_interval(np.array([1.0, 1.1, 0.9]), np.array([-1.0, 1.0, 0.1]))
    assert lo == -np.inf and hi == np.inf          # the denominator may be zero: unbounded
    x = np.array([0.3, np.nan, 0.5, 0.4])
    assert mean_interval(x)[0] == pytest.approx(0.4)                 # NaN left out
    assert t_quantile(3) == pytest.approx(4.302653, rel=1e-6)
    assert [verdict(0.1, 0.2), verdict(-0.2, -0.1), verdict(-0.1, 0.1)] == \
        ["yes", "no", "not resolved"]


def test_bootstrap_is_paired_and_reproducible():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(2, 3, 8))                  # (case, predictor, realisation)
    x[:, 1] = x[:, 0] + 0.5                         # predictor 1 = predictor 0 + 0.5, paired

    def diff(b):  # (B, case, predictor, realisation) -> (B, case)
        m = b.mean(-1)
        return m[..., 1] - m[..., 0]
    se, lo, hi = bootstrap_interval(diff, x, axis=-1)
    np.testing.assert_allclose([lo, hi], 0.5, atol=1e-12)  # pairing: no spread at all
    np.testing.assert_allclose(se, 0.0, atol=1e-12)
    again = bootstrap_interval(diff, x, axis=-1)
    np.testing.assert_array_equal(again[1], lo)
    se, lo, hi = bootstrap_interval(lambda b: b.mean(-1), x, axis=-1)
    assert se.shape == (2, 3) and np.all(lo < x.mean(-1)) and np.all(x.mean(-1) < hi)
