"""Phase screens: exact lattice statistics, frozen-flow geometry, reproducibility, noise."""
import math

import numpy as np
import pytest
import torch

from mcengine.turbulence import (MeasurementNoise, PhaseGrid, PhaseScreens, noise_rms,
                                 von_karman_structure_function, von_karman_variance)
from mcengine.turbulence.screens import folded_spectrum, strip_shape

R0 = 0.769


@pytest.mark.parametrize("L0", [24.0, pytest.param(80.0, marks=pytest.mark.slow)])
def test_lattice_spectrum_gives_exact_structure_function(L0):
    """E[D] of the generated lattice field, from its own spectrum, equals theory.

    The covariance a periodic field with the folded spectrum has at lattice lags is
    Σ_n C(r + nL) (Poisson summation); with the strip's 2 L0 margins the wrapped copies are
    negligible, so this checks folding, its tail, discretisation and sizing to 0.3 %.
    """
    h, pitch = 1e-3, 0.5
    C, U, m, _ = strip_shape(24, pitch, L0, h, 0.5, 20.0)
    ku = np.fft.rfftfreq(U, d=h)
    kc = np.fft.fftfreq(C, d=pitch)
    S = folded_spectrum(ku, kc, R0, L0, h, pitch) / (U * h * C * pitch)
    # irfft2 = inverse DFT across (kc → c), then irfft along; only rows c = 0..4, 10, 20 are
    # tested, so the across transform is done for those rows alone (two real products): the
    # same numbers as the full (C, U) field without its 1 GB of temporaries at L0 = 80 m.
    rows = np.array([0, 1, 2, 3, 4, 10, 20])
    arg = 2 * np.pi * np.outer(rows, np.arange(C)) / C
    half = (np.cos(arg) @ S) + 1j * (np.sin(arg) @ S)
    del S
    cov = dict(zip(rows.tolist(), np.fft.irfft(half, n=U, axis=1, norm="forward")))
    along = np.array([1, 2, 5, 12, 24, 100, 500, 1000, 2000, 5000, 10000])  # lattice steps
    d_along = 2 * (cov[0][0] - cov[0][along])
    np.testing.assert_allclose(d_along, von_karman_structure_function(along * h, R0, L0),
                               rtol=3e-3)
    across = np.array([1, 2, 4, 10, 20])
    d_across = 2 * (cov[0][0] - np.array([cov[a][0] for a in across]))
    np.testing.assert_allclose(d_across, von_karman_structure_function(across * pitch, R0, L0),
                               rtol=3e-3)
    diag = 2 * (cov[0][0] - cov[3][2000])  # (1.5 m across, 2 m along)
    assert diag == pytest.approx(von_karman_structure_function(2.5, R0, L0), rel=3e-3)
    assert cov[0][0] == pytest.approx(von_karman_variance(R0, L0), rel=1e-3)


def small(**kw):
    args = dict(n=8, pitch=0.5, r0=R0, L0=24.0, dt=1e-3, realisations=2, seed=5,
                duration=0.2, max_speed=25.0)
    args.update(kw)
    return PhaseScreens(**args)


def test_same_seed_identical_and_batch_independent():
    keys = [(7, 1, r) for r in range(16)]
    v = torch.linspace(3.0, 20.0, 16)[:, None].expand(16, 30)
    big = small(realisations=16, seed=keys).steps(v)
    again = small(realisations=16, seed=keys).steps(v)
    assert torch.equal(big, again)
    for r in (0, 9, 15):
        one = small(realisations=1, seed=[keys[r]]).steps(v[r:r + 1])
        assert torch.equal(one[0], big[r])
    other = small(realisations=1, seed=[(7, 1, 99)]).steps(v[:1])
    assert not torch.allclose(other[0], big[0])
    # an int seed is key (seed, r)
    assert torch.equal(small(realisations=2, seed=7).steps(v[:2])[1],
                       small(realisations=1, seed=[(7, 1)]).steps(v[1:2])[0])


@pytest.mark.parametrize("direction,shift", [(0, (0, 1)), (90, (1, 0)), (180, (0, -1)),
                                             (270, (-1, 0))])
def test_frozen_flow_moves_along_the_wind_direction(direction, shift):
    """At exactly one pitch of travel, φ(x + Δ ê, t) = φ(x, 0) for every point."""
    s = small(wind_direction=direction, max_speed=500.0, duration=0.01)
    phi = s.steps(torch.full((2, 2), 500.0))  # 0.5 m per frame
    a, b = phi[:, 0], phi[:, 1]
    dy, dx = shift
    n = a.shape[-1]
    src = a[:, max(0, -dy):n - max(0, dy), max(0, -dx):n - max(0, dx)]
    dst = b[:, max(0, dy):n - max(0, -dy), max(0, dx):n - max(0, -dx)]
    assert torch.equal(src, dst)
    assert not torch.allclose(a, b)


def test_displacement_is_integral_of_speed_under_jump_and_arbitrary_series():
    dt = 1e-3
    t = np.arange(400) * dt
    jump = np.where(t < 0.2, 5.0, 12.0)
    rng = np.random.default_rng(0)
    arbitrary = np.abs(10 + np.cumsum(rng.normal(0, 0.3, t.size)))
    v = torch.tensor(np.stack([jump, arbitrary]))
    s = small(duration=0.4)
    frames = [s.steps(v[:, i:i + 37]) for i in range(0, 400, 37)]  # uneven blocks
    expected = np.array([np.trapezoid(jump, dx=dt), np.trapezoid(arbitrary, dx=dt)])
    np.testing.assert_allclose(s.displacement.numpy(), expected, atol=1e-12)
    # the frame shown sits within half a lattice step (0.5 mm) of that displacement
    ref = small(duration=0.4)
    steps = torch.round(s.displacement / ref.resolution).numpy()
    assert np.all(np.abs(steps * ref.resolution - expected) <= 0.5 * ref.resolution + 1e-12)
    assert ref.resolution * 0.5 < 1e-3
    # the same screen moved to that lattice step in one frame (trapezoid of 0 and 2s/dt)
    last = torch.cat(frames, dim=1)[:, -1]
    move = torch.tensor(steps * ref.resolution * 2 / dt)
    got = ref.steps(torch.stack([torch.zeros(2, dtype=torch.float64), move], 1))[:, 1]
    assert torch.equal(got, last)


def test_outgrowing_the_strip_is_a_clear_error():
    s = small(duration=0.01, max_speed=10.0)
    s.steps(torch.full((2, 10), 10.0))
    with pytest.raises(RuntimeError, match="beyond its strip"):
        s.steps(torch.full((2, 20), 10.0))
    with pytest.raises(ValueError, match="wind_direction"):
        small(wind_direction=45.0, method="strip")
    with pytest.raises(ValueError, match="method='spectral'"):
        small().steps(torch.full((2, 3), 5.0), wind_direction=torch.full((2, 3), 10.0))
    with pytest.raises(ValueError, match="wind_speed"):
        small().steps(torch.full((2, 3), -1.0))


def test_memory_budget_of_paper_scale_strip():
    """R = 10 at 74² for 30 s (up to 25 m/s, L0 = 24 m) fits in 4 GB."""
    C, U, m, start = strip_shape(74, 0.5, 24.0, 1e-3, 30.0, 25.0)
    strip_bytes = 10 * 74 * (start + 73 * m + 1) * 4
    transient = C * (U // 2 + 1) * 8 + C * (U // 2 + 1) * 4 + 74 * (U // 2 + 1) * 8
    assert strip_bytes + transient < 4 * 2 ** 30


@pytest.mark.slow
def test_subaperture_sampling_variance_matches_box_average_theory():
    from scipy import integrate

    from mcengine.turbulence import von_karman_psd

    s = PhaseScreens(n=16, r0=R0, L0=24.0, realisations=6, seed=2, duration=2.0,
                     max_speed=25.0, sampling="subaperture")
    phi = s.steps(torch.full((6, 2000), 25.0))[:, ::50]
    emp = float(((phi[..., 1:] - phi[..., :-1]) ** 2).mean())
    # D of box averages at one pitch: ∫ W sinc²sinc² 2(1 - cos 2π kx Δ)
    f = lambda ky, kx: (von_karman_psd(np.hypot(kx, ky), R0, 24.0) * np.sinc(0.5 * kx) ** 2
                        * np.sinc(0.5 * ky) ** 2 * 2 * (1 - np.cos(np.pi * kx)))
    theory = 4 * integrate.dblquad(f, 0, 60, 0, 60, epsabs=1e-6)[0]
    assert emp == pytest.approx(theory, rel=0.05)
    assert theory < von_karman_structure_function(0.5, R0, 24.0)


def test_noise_level_independence_and_reference():
    grid = PhaseGrid(n=10)
    keys = [(1, 0, r) for r in range(4)]
    sys = {"noise_ratio": 0.02, "noise_reference": "point", "noise_rms": None}
    sigma = noise_rms(sys, R0, 24.0, grid)
    assert sigma == pytest.approx(math.sqrt(0.02 * von_karman_variance(R0, 24.0)))
    sys_p = dict(sys, noise_reference="pupil")
    assert noise_rms(sys_p, R0, 24.0, grid) ** 2 == pytest.approx(
        0.02 * grid.pupil_variance(R0, 24.0))
    assert noise_rms(dict(sys, noise_rms=0.3), R0, 24.0, grid) == 0.3
    noise = MeasurementNoise((10, 10), sigma, keys)
    x = torch.cat([noise.sample(500), noise.sample(500)], dim=1)  # (4, 1000, 10, 10)
    # variance within 3 % (4e5 samples: 5.6 sigma), realisations and frames uncorrelated
    assert float(x.var()) == pytest.approx(sigma ** 2, rel=0.03)
    flat = x.reshape(4, -1)
    corr = torch.corrcoef(flat)
    assert float((corr - torch.eye(4)).abs().max()) < 0.02
    lag = float((x[:, 1:] * x[:, :-1]).mean() / x.var())
    assert abs(lag) < 0.02
    # batch independence and its own stream
    one = MeasurementNoise((10, 10), sigma, keys[2:3]).sample(1000)
    assert torch.equal(one[0], x[2])


def test_noise_does_not_depend_on_how_many_frames_each_call_draws():
    """The engine asks for one block at a time; a 74² frame (5476 values, not a multiple of
    16) made torch's sampler consume its generator differently for different block sizes."""
    keys = [(1, 0, r) for r in range(2)]
    ref = MeasurementNoise((74, 74), 0.7, keys).sample(40)
    for sizes in ([16, 16, 8], [7, 3, 1, 29], [1] * 40):
        noise = MeasurementNoise((74, 74), 0.7, keys)
        assert torch.equal(torch.cat([noise.sample(k) for k in sizes], 1), ref)


def test_pupil_variance_equals_brute_force_double_sum():
    from mcengine.turbulence import von_karman_covariance

    for grid in (PhaseGrid(n=9), PhaseGrid(n=9, aperture="circular", obstruction=0.3)):
        x, y = grid.coords
        pts = np.stack([x[grid.mask], y[grid.mask]], 1)
        r = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
        brute = von_karman_variance(R0, 24.0) - von_karman_covariance(r, R0, 24.0).mean()
        assert grid.pupil_variance(R0, 24.0) == pytest.approx(brute, rel=1e-10)


def test_hcipy_backend_interface():
    pytest.importorskip("hcipy")
    s = PhaseScreens(n=8, r0=R0, L0=24.0, realisations=2, seed=1, backend="hcipy")
    phi = s.steps(torch.full((2, 3), 10.0))
    assert phi.shape == (2, 3, 8, 8) and phi.dtype == torch.float64
    assert not torch.allclose(phi[0], phi[1])
    assert float(s.displacement[0]) == pytest.approx(0.02)
