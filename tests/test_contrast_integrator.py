"""The integrator's coronagraphic halo against its transfer-function theory, through the engine.

The integrator is a linear, time-invariant filter acting point by point, e = h ∗ φ − h_n ∗ n
(h the rejection and h_n the noise impulse response of H_rej = 1/(1 + G), H_noise = G/(1 + G),
docs/physics.md "Baselines"). Under frozen flow at velocity v each spatial frequency f of φ is
a temporal tone at f·v, so in the infinite aperture the halo is |H_rej(e^{iω})|² Φ(f) at
ω = 2π f·v dt plus the flat σ² N_g of the noise. The pupil is finite, and its diffraction is
not negligible along the axes of the square (tests/test_contrast.py), so the test uses the
same statement in the lag domain, exact for any pupil: the residual covariance is

    C_ε(Δ) = Σ_m A[m] C(Δ + m v dt) + σ² N_g δ_Δ0,

A = IFFT |H_rej|² the autocorrelation of h (computed from the transfer function on a fine
frequency grid, independently of the kind's recursion), N_g = (1/2π) ∫ |H_noise|² dω, and the
expected halo is contrast.expected_halo of that covariance (the finite-pupil formula, exact
e^{iε} form: ε is Gaussian). Its Fourier transform is Σ_m A[m] e^{2πi m f·v dt} = |H_rej|² at
the tone, convolved with the pupil's transfer function — the infinite-aperture form above.

Scale: a halo decorrelates as new screen enters the pupil, over about D of travel, so the
sample is the travel in pupil diameters, not the frames (and the cost is the strip's area).
42² at 0.5 m (D = 21 m, 3-20 λ/D inside the control radius 21 λ/D), v dt = 0.24 m per frame
(48 m/s at 200 Hz): 1200 frames carry each realisation 14 D, and 16 realisations give about
220 pupil diameters of screen. r0 = 3 m at the sensing wavelength keeps the residual near
0.2 rad², and f·v dt = 0.034-0.23 over 3-20 λ/D spans the loop's rejection (ω = 0.22 rad,
|H_rej|² = 0.20) to its overshoot (ω = 1.44 rad, |H_rej|² = 1.95). The screens step on a
1 cm lattice (``atmosphere.resolution``; 24 steps per frame), where the strip is as exact as
on the default 1 mm one at a tenth of the draws. Measured (seed 21, printed on failure): the
relative standard error over realisations of a ±30° band mean is 1.6-2.2 % in 3-5 λ/D and
≤ 1.0 % beyond, noise-free and with noise; the ratios came out 0.995-1.006 (0.985-1.014 and
0.986-1.007 on the 1 mm lattice). So ±5 % is ≥ 2.3 SE at the worst band and ≥ 5 SE beyond;
the test asserts SE < 2.5 % (±5 % ≥ 2 SE), so a tolerance the sample cannot resolve fails
instead of passing by luck. About 7 s on one core (33 s on the 1 mm lattice).
"""
import numpy as np
import pytest

from mcengine import contrast as C
from mcengine import engine
from mcengine.config import parse_config
from mcengine.plan import build_plan
from mcengine.turbulence import von_karman_covariance

pytestmark = pytest.mark.usefixtures("one_thread")

N, PITCH, PAD, D, GAIN = 42, 0.5, 2, 2, 0.5
RATE, V, R0, L0 = 200.0, 48.0, 3.0, 24.0
DT = 1.0 / RATE
TOL = 0.05
LO, HI = np.array([3.0, 5.0, 8.0, 12.0]), np.array([5.0, 8.0, 12.0, 20.0])


def _run(R, duration, noise_rms=0.0):
    noise = {"noise_rms": noise_rms} if noise_rms else {"noise_ratio": 0.0}
    doc = {"name": "integrator-halo",
           "system": {"n": N, "pitch": PITCH, "delay": D, "loop_rate": RATE, **noise},
           "atmosphere": {"r0": R0, "r0_wavelength": 2.2e-6, "L0": L0, "resolution": 0.01},
           "wind": {"model": "constant", "speed": V, "duration": duration},
           "ensemble": {"realisations": R, "seed": 21},
           "predictors": [{"name": "int", "kind": "integrator", "gain": GAIN, "leak": 0.0}],
           "analysis": {"reference": "int"},
           "runtime": {"threads": 1, "progress": False},
           "outputs": {"figures": False, "contrast": {"every": 4, "pad": PAD}}}
    case = build_plan(parse_config(doc)).cases[0]
    return case, engine.run_chunk(case, list(range(R)))


def _transfer(gain, d=D, M=1 << 14):
    """|H_rej|² and |H_noise|² on M frequencies of G = g z^-d / (1 − z^-1)."""
    z1 = np.exp(-2j * np.pi * np.arange(M) / M)
    den = 1 - z1 + gain * z1 ** d
    return np.abs((1 - z1) / den) ** 2, np.abs(gain * z1 ** d / den) ** 2


def _covariance(sigma2):
    """C_ε(dy, dx) in rad² at lags in points: Σ_m A[m] C(Δ + m v dt) + σ² N_g δ."""
    rej, noi = _transfer(GAIN)
    a = np.fft.ifft(rej).real
    lags = np.fft.fftfreq(a.size, 1.0 / a.size).astype(int)
    keep = np.abs(a) > 1e-13
    A = dict(zip(lags[keep], a[keep]))
    Ng = noi.mean()

    def C_eps(dy, dx):
        out = np.zeros(np.broadcast(dy, dx).shape)
        for m, w in A.items():          # a few dozen lags; the grid of offsets is batched
            out += w * von_karman_covariance(np.hypot(dx * PITCH + m * V * DT, dy * PITCH),
                                             R0, L0)
        return out + sigma2 * Ng * ((dy == 0) & (dx == 0))

    return C_eps


def _bands(halo):
    return C.profiles(halo, N, PAD, (LO + HI) / 2, half_width=30.0, width=HI - LO)


def _check(halo, sigma2, label):
    theory = _bands(C.expected_halo(_covariance(sigma2), N, PAD))
    got = _bands(halo)
    for k in ("contrast_along", "contrast_across"):
        ratio = got[k] / theory[k]                      # (R, bands)
        m = ratio.mean(0)
        se = ratio.std(0, ddof=1) / np.sqrt(ratio.shape[0]) / m
        assert np.all(se < TOL / 2), (label, k, m, se)
        assert np.all(np.abs(m - 1) < TOL), (label, k, m, se)
    return theory


@pytest.mark.slow
def test_integrator_halo_is_the_rejection_at_the_tone_times_turbulence_plus_noise():
    """Noise-free, then with σ = 0.3 rad white noise per point and frame (N_g = 0.6 at g = 0.5,
    d = 2: its flat σ² N_g term then carries most of the halo across the wind at 20 λ/D): each
    ±5 % along and across the wind over 3-20 λ/D. The theories without the loop's rejection
    and without the noise term are far outside that."""
    case, out = _run(16, 6.0)
    assert case.r0 == pytest.approx(R0)                # r0 at the sensing wavelength
    halo = out["contrast_halo"][0]                      # (R, N, N)
    theory = _check(halo, 0.0, "noise-free")
    # the wind-driven halo: brighter along the wind in these bands
    assert np.all(theory["contrast_along"] > 1.2 * theory["contrast_across"])
    # the rejection matters: the turbulence term alone (no loop) is off by far more than 5 %
    open_loop = _bands(C.expected_halo(
        lambda dy, dx: von_karman_covariance(np.hypot(dx, dy) * PITCH, R0, L0), N, PAD))
    assert np.max(np.abs(open_loop["contrast_along"] / theory["contrast_along"] - 1)) > 0.5
    _, out = _run(16, 6.0, noise_rms=0.3)
    noisy = out["contrast_halo"][0]
    with_noise = _check(noisy, 0.09, "noise")
    assert np.max(with_noise["contrast_across"] / theory["contrast_across"]) > 1.5
