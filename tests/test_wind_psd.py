"""PSD estimation: Lomb–Scargle against astropy, against Welch on even data, normalisation."""
import numpy as np
import pytest
from astropy.timeseries import LombScargle
from scipy import signal

from mcengine.wind import ARTFIMA, average_psds, lomb_scargle, segment_psd, welch_psd


def uneven_times(rng, T, lo=10.0, hi=60.0):
    """Stamps whose rate drifts between lo and hi Hz, with jitter, like the TMT anemometer."""
    t, out = 0.0, []
    while t < T:
        rate = lo + (hi - lo) * (0.5 + 0.5 * np.sin(2 * np.pi * t / 97.0))
        t += rng.uniform(0.5, 1.5) / rate
        out.append(t)
    return np.array(out[:-1])


def test_lomb_scargle_matches_astropy_on_uneven_data():
    rng = np.random.default_rng(0)
    t = uneven_times(rng, 120.0)
    y = np.sin(2 * np.pi * 1.3 * t) + 0.5 * rng.standard_normal(t.size)
    y -= y.mean()
    f = np.linspace(0.01, 5.0, 700)
    ours = lomb_scargle(t, y, f)
    ref = LombScargle(t, y, fit_mean=False, center_data=False,
                      normalization="psd").power(f, method="slow")
    np.testing.assert_allclose(ours, ref, rtol=1e-8)


def test_block_factored_sums_match_direct_sums():
    """The fast grid evaluation used for uneven segments equals the direct trig sums."""
    rng = np.random.default_rng(5)
    t = uneven_times(rng, 2 * 100.0 + 1)
    y = rng.standard_normal(t.size)
    fast = segment_psd(t, y, segment=100.0, fmax=12.0, method="lombscargle")
    slow = segment_psd(t, y, segment=100.0, fmax=12.0, method="direct")
    np.testing.assert_allclose(fast.S, slow.S, rtol=1e-8)
    assert fast.S.size == 1200 and fast.n_segments == 2


def test_segment_lomb_scargle_equals_welch_on_even_data():
    """Boxcar, no overlap, linear detrend: the same numbers at the Fourier frequencies
    (the direct Lomb–Scargle sums and the FFT fast path both)."""
    rng = np.random.default_rng(1)
    fs, seg = 20.0, 30.0
    x = ARTFIMA().simulate(2400, 1, seed=rng.integers(1 << 30))[0] + 10.0
    t = np.arange(x.size) / fs
    ls = segment_psd(t, x, segment=seg, method="lombscargle")
    fast = segment_psd(t, x, segment=seg)
    f, S = signal.welch(x, fs, window="boxcar", nperseg=int(seg * fs), noverlap=0,
                        detrend="linear", scaling="density")
    assert ls.n_segments == 4
    np.testing.assert_allclose(ls.f, f[1:], rtol=1e-12)
    np.testing.assert_allclose(ls.S, S[1:], rtol=1e-9)
    np.testing.assert_allclose(fast.S, S[1:], rtol=1e-12)


def test_uneven_psd_estimates_white_noise_level():
    """White noise of variance s² sampled unevenly at a mean rate r has a flat one-sided PSD
    2 s²/r (the S = 2PT/N normalisation); averaged over 20 segments × 200 bins the mean level
    is within 4 standard errors (≈ 1/√(20·200) relative)."""
    rng = np.random.default_rng(2)
    t = uneven_times(rng, 20 * 60.0 + 2, 18.0, 22.0)
    y = 1.5 * rng.standard_normal(t.size)
    est = segment_psd(t, y, segment=60.0, fmax=4.0)
    rate = t.size / (t[-1] - t[0])
    level = est.S.mean() / (2 * 1.5 ** 2 / rate)
    assert est.n_segments == 20
    assert abs(level - 1) < 4 / np.sqrt(20 * est.f.size)


def test_welch_psd_integrates_to_variance():
    rng = np.random.default_rng(3)
    x = rng.standard_normal(48000) * 2.0
    est = welch_psd(x, 20.0, segment=120.0)
    df = est.f[1] - est.f[0]
    assert np.sum(est.S) * df == pytest.approx(4.0, rel=0.02)


def test_average_psds_weights_by_segments():
    rng = np.random.default_rng(4)
    t = np.arange(36000) / 20.0
    a = segment_psd(t, rng.standard_normal(t.size), segment=600.0)
    b = segment_psd(t[:24000], rng.standard_normal(24000), segment=600.0)
    avg = average_psds([a, b])
    assert avg.n_segments == a.n_segments + b.n_segments == 5
    np.testing.assert_allclose(avg.S, (3 * a.S + 2 * b.S) / 5)


def test_segment_psd_rejects_short_series():
    with pytest.raises(ValueError, match="600 s segment"):
        segment_psd(np.arange(100) / 20.0, np.zeros(100), segment=600.0)
