"""Whittle fits of the ARTFIMA model."""
import numpy as np
import pytest

from mcengine.wind import ARTFIMA, PSDEstimate, segment_psd, whittle_fit_psd

PAPER = ARTFIMA()


@pytest.mark.slow
def test_whittle_recovers_paper_model_from_two_hours():
    """2 h at 20 Hz of the paper's model (seed fixed in advance, not tuned).

    * d and λ within 2 standard errors (a correct fit fails this for ≈ 5 % of seeds each);
    * the fitted Φ within 10 % of the paper's over 0.002–10 Hz wherever the fit's own
      1σ of log Φ is below 5 % (from ≈ 0.01–0.05 Hz up) — below that two hours cannot pin Φ
      to 10 % (the AR pole and the MA zero near 1 nearly cancel there, and their difference
      has a ≈ 15 % error), so there the check is that Φ is within 3σ of its delta-method error;
    * θ1 > 1 is reported, as in the paper."""
    x = PAPER.simulate(2 * 3600 * 20, 1, seed=20240601)[0]
    fit = ARTFIMA.fit(x, fs=20.0)
    for name in ("d", "lam"):
        se = fit.stderr[name]
        assert 0 < se < 0.2 * getattr(PAPER, name)
        assert abs(getattr(fit, name) - getattr(PAPER, name)) < 2 * se, (name, fit, se)
    assert fit.theta[0] > 1 and 0 < fit.phi[0] < 1
    f = np.geomspace(0.002, 10, 300)
    k = 2 * np.pi * f / 20.0
    log_ratio = np.log(fit.spectral_shape(k) / PAPER.spectral_shape(k))
    se = fit.shape_log_stderr(k)
    sharp = se < 0.05
    assert f[sharp].min() < 0.05 and f[sharp].max() > 9.9
    assert np.all(np.abs(np.expm1(log_ratio[sharp])) < 0.10)
    assert np.all(np.abs(log_ratio) < 3 * se + 1e-3)
    # σ² of the non-invertible form: the innovation variance is 1 for the paper model
    assert abs(fit.sigma2 - 1) < 3 * fit.stderr["sigma2"]


def test_fit_psd_recovers_exact_spectrum():
    """Fed the exact one-sided PSD of a non-paper model, the weighted Whittle fit returns it
    (the contrast log f + S/f is minimal at f = S), θ1 > 1 branch and σ² included."""
    truth = ARTFIMA(d=0.7, lam=0.03, phi=(0.99,), theta=(1.01,), sigma2=0.4, fs=20.0)
    f = np.arange(1, 6000) / 600.0
    f = f[f < 10]
    fit = ARTFIMA.fit_psd(f, truth.psd(f), fs=20.0, dof=200)
    assert fit.d == pytest.approx(truth.d, rel=1e-4)
    assert fit.lam == pytest.approx(truth.lam, rel=1e-3)
    assert fit.phi[0] == pytest.approx(truth.phi[0], abs=1e-5)
    assert fit.theta[0] == pytest.approx(truth.theta[0], abs=1e-5)
    assert fit.sigma2 == pytest.approx(truth.sigma2, rel=1e-3)
    np.testing.assert_allclose(fit.psd(f), truth.psd(f), rtol=1e-3)


def test_misleading_start_does_not_trap_the_fit():
    """The Whittle surface has a second mode without the AR/MA near-cancellation; a user start
    near it must not stop the multi-start search from reaching the paper model's optimum."""
    f = np.arange(1, 6000) / 600.0
    f = f[f < 10]
    fit = ARTFIMA.fit_psd(f, PAPER.psd(f), fs=20.0, dof=200,
                          start=ARTFIMA(d=0.5, lam=0.05, phi=(0.5,), theta=(0.3,)))
    assert fit.d == pytest.approx(PAPER.d, rel=1e-4)
    assert fit.theta[0] == pytest.approx(PAPER.theta[0], abs=1e-5)


@pytest.mark.slow
def test_invertible_and_noninvertible_branches_agree():
    """Same likelihood optimum: θ' = 1/θ, σ'² = θ²σ², errors by the delta method."""
    x = PAPER.simulate(20 * 60 * 20, 1, seed=3)[0]
    a = ARTFIMA.fit(x, fs=20.0, noninvertible=False)
    b = ARTFIMA.fit(x, fs=20.0, noninvertible=True)
    assert abs(a.theta[0]) < 1 < b.theta[0]
    assert b.theta[0] == pytest.approx(1 / a.theta[0], rel=1e-9)
    assert b.sigma2 == pytest.approx(a.sigma2 * a.theta[0] ** 2, rel=1e-9)
    assert b.stderr["theta1"] == pytest.approx(a.stderr["theta1"] / a.theta[0] ** 2, rel=1e-6)
    assert (a.d, a.lam, a.phi[0]) == pytest.approx((b.d, b.lam, b.phi[0]))
    f = np.geomspace(1e-3, 10, 50)
    np.testing.assert_allclose(a.psd(f), b.psd(f), rtol=1e-9)


@pytest.mark.slow
def test_fit_of_segment_averaged_psd_the_papers_way():
    """Four synthetic 2 h nights → 10-minute detrended LS segments → average → weighted
    Whittle: d within 3 of its standard errors plus 0.02 (the detrending and boxcar leakage
    bias the lowest bins a little; measured bias ≈ 0.005)."""
    x = PAPER.simulate(2 * 3600 * 20, 4, seed=77)
    t = np.arange(x.shape[1]) / 20.0
    from mcengine.wind import average_psds
    est = average_psds(segment_psd(t, xi, segment=600.0) for xi in x)
    assert isinstance(est, PSDEstimate) and est.n_segments == 48
    fit = whittle_fit_psd(est, fs=20.0)
    assert abs(fit.d - PAPER.d) < 3 * fit.stderr["d"] + 0.02
    f = np.geomspace(0.01, 9, 100)
    np.testing.assert_allclose(fit.psd(f), PAPER.psd(f), rtol=0.15)


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="series"):
        ARTFIMA.fit(np.r_[np.ones(100), np.nan])
    with pytest.raises(ValueError, match="series"):
        ARTFIMA.fit(np.ones(10))
