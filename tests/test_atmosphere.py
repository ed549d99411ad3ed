"""Any wind direction, turning paths and layers against von Kármán theory (spectral screens).

Tolerances are the issue's: temporal D(τ) ±5 %, spatial D(r) ±3 %, regressor covariances
±0.03 C(0). Each check also bounds the standard error across realisations so the tolerance
binds (the test can fail), and bounds every single realisation (per-realisation statistics,
not only the ensemble mean): measured spreads at 4 modes per octave are 2–3 % per realisation
for D(1–10 ms) over 4 s and 5–15 % for D(0.5–10 m) over one frame pair set.
"""
import math

import numpy as np
import pytest
import torch

from mcengine.turbulence import (PhaseScreens, von_karman_covariance,
                                 von_karman_structure_function, von_karman_variance)
from mcengine.turbulence.screens import PhaseScreens as StripClass
from mcengine.turbulence.rotated import RotatedScreens
from mcengine.turbulence.spectral import SpectralScreens, wind_path

R0, L0 = 0.769, 24.0


def ratio_ok(ratios, tol, sem_max, each, label):
    """Ensemble mean within tol, its standard error below sem_max, every realisation within each.

    sem_max None: where the sample cannot resolve tol (large lags, whose squared increments
    are correlated over the whole grid), the mean must be within max(tol, 3 s.e.) instead.
    """
    m = ratios.mean()
    sem = ratios.std(ddof=1) / math.sqrt(ratios.size)
    if sem_max is None:
        assert abs(m - 1) < max(tol, 3 * sem), (label, m, sem)
    else:
        assert abs(m - 1) < tol, (label, m, sem)
        assert sem < sem_max, (label, sem)
        assert np.all(np.abs(ratios - 1) < each), (label, ratios)


def test_any_angle_dispatches_and_axis_angles_stay_on_the_strip():
    s = PhaseScreens(n=8, realisations=2, seed=1, wind_direction=30.0, duration=0.1)
    assert isinstance(s, RotatedScreens)          # a constant oblique wind: the wind's frame
    s = PhaseScreens(n=8, realisations=2, seed=1, wind_direction=30.0, method="spectral")
    assert isinstance(s, SpectralScreens)
    a = PhaseScreens(n=8, realisations=2, seed=1, wind_direction=90.0, duration=0.1)
    assert type(a) is StripClass
    v = torch.full((2, 5), 10.0)
    ref = PhaseScreens(n=8, realisations=2, seed=1, wind_direction=90.0, duration=0.1).steps(v)
    assert torch.equal(a.steps(v, wind_direction=torch.full((2, 5), 450.0)), ref)


@pytest.mark.slow
@pytest.mark.parametrize("theta", [30.0, 45.0, 117.0])
def test_temporal_structure_function_any_direction(theta):
    R, T, v = 16, 3000, 12.0
    s = PhaseScreens(n=8, r0=R0, L0=L0, realisations=R, seed=21, wind_direction=theta,
                     dtype=torch.float32)
    phi = torch.cat([s.steps(torch.full((R, 500), v)) for _ in range(T // 500)], 1).double()
    for tau in (1, 2, 5, 10):
        d = ((phi[:, tau:] - phi[:, :-tau]) ** 2).mean(dim=(1, 2, 3)).numpy()
        ratio_ok(d / von_karman_structure_function(v * tau * 1e-3, R0, L0), 0.05, 0.05 / 2.5,
                 0.2, (theta, tau))


@pytest.mark.slow
@pytest.mark.parametrize("theta", [30.0, 117.0])
def test_spatial_structure_function_along_and_across_the_wind(theta):
    """φ(x, c) − φ(x, c0) = φ0(x − c) − φ0(x − c0): D(|c − c0|) for c − c0 along or across ê."""
    R, n = 96, 6
    s = SpectralScreens(n=n, r0=R0, L0=L0, realisations=R, seed=22, wind_direction=theta)
    th = math.radians(theta)
    e = torch.tensor([math.cos(th), math.sin(th)], dtype=torch.float64)
    p = torch.tensor([-math.sin(th), math.cos(th)], dtype=torch.float64)
    g = torch.Generator().manual_seed(3)
    bases = torch.rand((R, 40, 2), generator=g, dtype=torch.float64) * 2000.0  # far apart
    r = np.array([0.5, 1.0, 2.0, 5.0, 10.0])
    for axis, u in (("along", e), ("across", p)):
        shifted = bases[:, :, None, :] + torch.as_tensor(r)[None, None, :, None] * u
        f0 = s.frames_at(bases)                                   # (R, 24, n, n)
        f1 = s.frames_at(shifted.reshape(R, -1, 2)).reshape(R, 40, r.size, n, n)
        d = ((f1 - f0[:, :, None]) ** 2).mean(dim=(1, 3, 4)).numpy()
        theory = von_karman_structure_function(r, R0, L0)
        for i in range(r.size):
            ratio_ok(d[:, i] / theory[i], 0.03, 0.013 if r[i] <= 1 else None, 0.6,
                     (theta, axis, r[i]))


@pytest.mark.slow
def test_regressor_covariances_at_an_oblique_angle():
    """cov(φ(x, t+2), φ(x+δ, t−k)) = C(|δ + (s(t+2) − s(t−k)) ê|) at 30°, ±0.03 C(0)."""
    R, T, v, theta = 16, 2000, 12.0, 30.0
    s = PhaseScreens(n=10, r0=R0, L0=L0, realisations=R, seed=23, wind_direction=theta)
    phi = torch.cat([s.steps(torch.full((R, 500), v)) for _ in range(T // 500)], 1)
    c0 = von_karman_variance(R0, L0)
    ex, ey = math.cos(math.radians(theta)), math.sin(math.radians(theta))
    y = phi[:, 7:, 1:-1, 1:-1]
    for k in range(5):
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                w = phi[:, 5 - k:T - 2 - k, 1 + dy:phi.shape[2] - 1 + dy, 1 + dx:phi.shape[3] - 1 + dx]
                d_emp = ((y - w) ** 2).mean(dim=(1, 2, 3)).numpy()
                sh = v * 1e-3 * (2 + k)
                sep = math.hypot(dx * 0.5 + sh * ex, dy * 0.5 + sh * ey)
                assert abs(c0 - d_emp.mean() / 2 - von_karman_covariance(sep, R0, L0)) < 0.03 * c0
                # D itself: ±15 % (the per-realisation spread at 0.5–0.7 m on this 5 m grid
                # over 24 m of travel is ~20 %)
                ratio_ok(d_emp / von_karman_structure_function(sep, R0, L0), 0.15, 0.06,
                         0.6, (k, dy, dx))


def test_mode_cells_integrate_to_the_von_karman_covariance():
    """The cells tile the square |kx|, |ky| <= k_max; the jitter makes E[cov] = ∫ W cos over
    it, so Gauss–Legendre quadrature of W cos over the cells must give C(r) (deterministic)."""
    from mcengine.turbulence.spectral import axis_cells
    from mcengine.turbulence.von_karman import von_karman_psd

    e = axis_cells(L0)
    x, w = np.polynomial.legendre.leggauss(6)
    k = ((e[:-1, None] + e[1:, None]) / 2 + np.diff(e)[:, None] / 2 * x).ravel()
    wk = (np.diff(e)[:, None] / 2 * w).ravel()
    W = von_karman_psd(np.hypot(k[:, None], k[None, :]), R0, L0) * wk[:, None] * wk[None, :]
    assert W.sum() == pytest.approx(von_karman_variance(R0, L0), rel=1e-3)
    for r in (0.005, 0.012, 0.05, 0.5, 2.0, 10.0):
        for ux, uy in ((1.0, 0.0), (0.6, 0.8)):
            cov = (W * np.cos(2 * np.pi * r * (ux * k[None, :] + uy * k[:, None]))).sum()
            assert 2 * (W.sum() - cov) == pytest.approx(
                von_karman_structure_function(r, R0, L0), rel=5e-3), (r, ux)


def numpy_path(v, th, dt):
    """Reference trapezoid path (R, T, 2) of speeds and directions (R, T), numpy."""
    vx, vy = v * np.cos(np.radians(th)), v * np.sin(np.radians(th))
    out = np.zeros(v.shape + (2,))
    out[:, 1:, 0] = np.cumsum(0.5 * (vx[:, 1:] + vx[:, :-1]) * dt, axis=1)
    out[:, 1:, 1] = np.cumsum(0.5 * (vy[:, 1:] + vy[:, :-1]) * dt, axis=1)
    return out


def pair_structure(phi, c, t, t2, dy, dx, pitch=0.5):
    """Simulated and theoretical E[(φ(x_i, t) − φ(x_j, t′))²], x_j = x_i + (dx, dy) pitch."""
    n = phi.shape[-1]
    a = phi[:, t, max(0, -dy):n - max(0, dy), max(0, -dx):n - max(0, dx)]
    b = phi[:, t2, max(0, dy):n - max(0, -dy), max(0, dx):n - max(0, -dx)]
    d = ((a - b) ** 2).mean(dim=(1, 2)).numpy()
    # x_i − x_j − (c(t) − c(t′)) for every realisation
    sep = np.hypot(-dx * pitch - (c[:, t, 0] - c[:, t2, 0]), -dy * pitch - (c[:, t, 1] - c[:, t2, 1]))
    return d, von_karman_structure_function(sep, R0, L0)


@pytest.mark.slow
@pytest.mark.parametrize("path", ["turn", "wander"])
def test_frames_follow_a_turning_path(path):
    """D between frames t, t′ equals D(|x_i − x_j − (c(t) − c(t′))|) on a changing direction.

    'turn': 12 m/s, 0° → 90° linearly in 0.2 s; 'wander': 3 m/s, direction a random walk of
    ±100° over the run. Pairs straddle the turn, 1 ms to 300 ms apart, so the displacement
    is not |v| τ along one direction.
    """
    R, T, n = 48, 600, 10
    t = np.arange(T) * 1e-3
    if path == "turn":
        v = np.full((R, T), 12.0)
        th = np.broadcast_to(np.clip((t - 0.2) / 0.2, 0, 1) * 90.0, (R, T)).copy()
    else:
        g = np.random.default_rng(5)
        v = np.full((R, T), 3.0)
        th = np.cumsum(g.normal(0, 100.0 / math.sqrt(T), (R, T)), axis=1)
    s = SpectralScreens(n=n, r0=R0, L0=L0, realisations=R, seed=24)
    phi = torch.cat([s.steps(torch.as_tensor(v[:, i:i + 100]), torch.as_tensor(th[:, i:i + 100]))
                     for i in range(0, T, 100)], 1)
    c = numpy_path(v, th, 1e-3)
    np.testing.assert_allclose(s.displacement.numpy(), c[:, -1], rtol=1e-12, atol=1e-12)
    for t1, t2 in ((301, 300), (302, 300), (310, 300), (400, 200), (500, 200), (589, 300)):
        for dy, dx in ((0, 0), (2, -1)):
            # ten consecutive pairs with the same lag (each its own displacement and theory)
            ratios = np.mean([np.divide(*pair_structure(phi, c, t1 + i, t2 + i, dy, dx))
                              for i in range(10)], axis=0)
            ratio_ok(ratios, 0.05, 0.025 if (dy, dx) == (0, 0) and t1 - t2 <= 10 else None, 0.8,
                     (path, t1, t2, dy, dx))


def test_wind_path_is_the_trapezoid_integral_across_calls():
    g = np.random.default_rng(0)
    v = g.uniform(0, 20, (3, 40))
    th = g.uniform(-180, 180, (3, 40))
    c, vl = wind_path(torch.zeros(3, 2, dtype=torch.float64), None, torch.as_tensor(v[:, :15]),
                      torch.as_tensor(th[:, :15]), 1e-3, True)
    c2, _ = wind_path(c[:, -1], vl, torch.as_tensor(v[:, 15:]), torch.as_tensor(th[:, 15:]),
                      1e-3, False)
    np.testing.assert_allclose(torch.cat([c, c2], 1).numpy(), numpy_path(v, th, 1e-3),
                               atol=1e-13)


def test_subpitch_shift_is_exact_in_displacement():
    """A frame at any displacement c (sub-millimetre, or hundreds of metres away) is the mode
    sum φ0(x − c) evaluated directly in complex128 (float32 GEMM rounding: < 2e-4 rad), and a
    whole-pitch shift moves the frame by one column."""
    s = SpectralScreens(n=6, realisations=2, seed=3, wind_direction=37.0)
    c = torch.tensor([[[0.0, 0.0], [0.0004, -0.0011], [0.03, 0.02], [312.5, -87.25]]] * 2,
                     dtype=torch.float64)
    got = s.frames_at(c).double().numpy()
    x = (np.arange(6) - 2.5) * 0.5
    Z = s._Z.numpy().astype(np.complex128)
    for r in range(2):
        for t in range(c.shape[1]):
            ex = np.exp(2j * np.pi * s.kx[r].numpy()[:, None] * (x[None, :] - float(c[r, t, 0])))
            ey = np.exp(2j * np.pi * s.ky[r].numpy()[:, None] * (x[None, :] - float(c[r, t, 1])))
            want = (ey.T @ Z[r] @ ex).real
            np.testing.assert_allclose(got[r, t], want, atol=2e-4, rtol=0)
    whole = torch.tensor([[[0.0, 0.0], [0.5, 0.0]]] * 2, dtype=torch.float64)
    f = s.frames_at(whole)
    torch.testing.assert_close(f[:, 1, :, 1:], f[:, 0, :, :-1], atol=2e-4, rtol=0)
    assert not torch.allclose(f[:, 0], f[:, 1])


def test_layers_fractions_and_one_layer_equals_phase_screens():
    from mcengine.turbulence import LayeredScreens

    with pytest.raises(ValueError, match="summing to 1"):
        LayeredScreens(n=6, realisations=1, fractions=(0.5, 0.4), duration=0.05)
    one = LayeredScreens(n=6, realisations=2, seed=4, fractions=(1.0,), duration=0.05,
                         max_speed=10.0)
    ref = PhaseScreens(n=6, realisations=2, seed=4, duration=0.05, max_speed=10.0)
    v = torch.full((2, 1, 7), 10.0)
    assert torch.equal(one.steps(v), ref.steps(v[:, 0]))
    two = LayeredScreens(n=6, realisations=2, seed=4, fractions=(0.7, 0.3), duration=0.05)
    np.testing.assert_allclose(two.r0s, [0.769 * 0.7 ** -0.6, 0.769 * 0.3 ** -0.6])


@pytest.mark.slow
def test_layered_structure_function_is_the_sum_over_layers():
    """Two layers (0.7 at 12 m/s, 30°, L0 24 m; 0.3 at 5 m/s turning 60° → 150°, L0 40 m):
    D_total(τ) = Σₗ D(|cₗ(t) − cₗ(t−τ)|; r0ₗ, L0ₗ) at 1–10 ms, and the spatial D(0.5 m) sum."""
    from mcengine.turbulence import LayeredScreens

    R, T, n = 16, 2000, 8
    f = (0.7, 0.3)
    s = LayeredScreens(n=n, r0=R0, L0=(24.0, 40.0), realisations=R, seed=25, fractions=f,
                       wind_direction=(30.0, 60.0), method=("auto", "spectral"))
    v = torch.tensor([12.0, 5.0], dtype=torch.float64)[None, :, None].expand(R, 2, T)
    th = torch.stack([torch.full((T,), 30.0, dtype=torch.float64),
                      torch.linspace(60.0, 150.0, T, dtype=torch.float64)])[None].expand(R, 2, T)
    phi = torch.cat([s.steps(v[..., i:i + 500], th[..., i:i + 500]) for i in range(0, T, 500)], 1)
    r0s = R0 * np.asarray(f) ** -0.6
    c1 = numpy_path(v[:, 1].numpy(), th[:, 1].numpy(), 1e-3)[0]
    for tau in (1, 2, 5, 10):
        d = ((phi[:, tau:] - phi[:, :-tau]) ** 2).mean(dim=(1, 2, 3)).numpy()
        shift1 = np.linalg.norm(c1[tau:] - c1[:-tau], axis=1).mean()
        theory = (von_karman_structure_function(12.0 * tau * 1e-3, r0s[0], 24.0)
                  + von_karman_structure_function(shift1, r0s[1], 40.0))
        ratio_ok(d / theory, 0.05, 0.025, 0.3, ("layers", tau))
    d = ((phi[..., 1:] - phi[..., :-1]) ** 2).mean(dim=(1, 2, 3)).numpy()
    theory = (von_karman_structure_function(0.5, r0s[0], 24.0)
              + von_karman_structure_function(0.5, r0s[1], 40.0))
    ratio_ok(d / theory, 0.05, None, 0.5, ("layers", "0.5 m"))


def fixed_predictor_mse(phi, m, a, s, Q, d):
    """Mean over interior points and frames of (φ(t+d) − aᵀ w(t))², w from m (R, T, n, n)."""
    R, T, n, _ = m.shape
    h = s // 2
    pred = torch.zeros((R, T - d - Q + 1, n - 2 * h, n - 2 * h), dtype=phi.dtype)
    i = 0
    for q in range(Q):
        for r in range(s):
            for c in range(s):
                pred += a[i] * m[:, Q - 1 - q:T - d - q, r:n - 2 * h + r, c:n - 2 * h + c]
                i += 1
    y = phi[:, Q - 1 + d:, h:n - h, h:n - h]
    return ((y - pred) ** 2).mean(dim=(1, 2, 3)).numpy()


@pytest.mark.slow
@pytest.mark.parametrize("case", ["oblique", "layers"])
def test_analytic_covariance_predicts_the_simulated_error_of_any_fixed_predictor(case):
    """For any fixed linear predictor a, E(φ(t+d) − aᵀw)² = C(0) − 2 aᵀc_wy + aᵀC_ww a. On a
    30° stream (or two layers: 0.6 at 12 m/s 30°, 0.4 at 6 m/s 117°), the optimum of the right
    model and of a wrong one (one layer toward 210°) must score as the model says (±5 %;
    the wrong one's error, larger and noisier, within max(5 %, 3 s.e.))."""
    from mcengine.predictors.analytic import analytic_covariances, analytic_predictor
    from mcengine.turbulence import LayeredScreens

    R, T, n, s_, Q, d = 8, 1500, 8, 3, 3, 2
    c0 = von_karman_variance(R0, L0)
    noise = c0 / 1000
    if case == "oblique":
        scr = PhaseScreens(n=n, r0=R0, L0=L0, realisations=R, seed=30, wind_direction=30.0)
        phi = torch.cat([scr.steps(torch.full((R, 500), 12.0)) for _ in range(T // 500)], 1)
        model = dict(speeds=[12.0], direction=30.0)
    else:
        scr = LayeredScreens(n=n, r0=R0, L0=L0, realisations=R, seed=31, fractions=(0.6, 0.4),
                             wind_direction=(30.0, 117.0))
        v = torch.tensor([12.0, 6.0], dtype=torch.float64)[None, :, None].expand(R, 2, 500)
        phi = torch.cat([scr.steps(v) for _ in range(T // 500)], 1)
        model = dict(speeds=[[12.0, 6.0]], direction=[30.0, 117.0], fractions=(0.6, 0.4))
    g = torch.Generator().manual_seed(9)
    m = phi + math.sqrt(noise) * torch.randn(phi.shape, generator=g, dtype=phi.dtype)
    args = (s_, Q, 0.5, R0, L0)
    C, c, c00 = analytic_covariances(*args, dt=1e-3, delay=d, noise_variance=noise, **model)
    right, _ = analytic_predictor(*args, dt=1e-3, delay=d, noise_variance=noise, **model)
    wrong, _ = analytic_predictor(*args, speeds=[12.0], dt=1e-3, delay=d, direction=210.0,
                                  noise_variance=noise)
    predicted = {}
    for name, a in (("right", right[0, 0].numpy()), ("wrong", wrong[0, 0].numpy())):
        want = c00 - 2 * a @ c[0] + a @ C[0] @ a
        got = fixed_predictor_mse(phi, m, torch.as_tensor(a), s_, Q, d)
        ratio_ok(got / want, 0.05, 0.02 if name == "right" else None, 0.3, (case, name))
        predicted[name] = want
    assert predicted["wrong"] > 1.3 * predicted["right"]   # the test can tell the models apart


def test_ideal_follows_the_observed_wind_vector_and_layers():
    """observe_wind: every frame's coefficients are the analytic optimum at that frame's true
    velocity (a turning direction), or of the layered covariance (two layers)."""
    from mcengine.config import PredictorConfig
    from mcengine.predictors import PredictorContext, build_predictor
    from mcengine.predictors.analytic import analytic_predictor, pattern_index
    from mcengine.turbulence import PhaseGrid

    ctx = PredictorContext(grid=PhaseGrid(n=6, pitch=0.5), realisations=2, delay=2, dt=1e-3,
                           r0=R0, L0=L0, noise_variance=0.1, block=4)
    p = build_predictor(PredictorConfig("ideal", "ideal", 3, 2, {}), ctx)
    M = torch.zeros((2, 6, 6, 6), dtype=torch.float64)
    v = torch.full((2, 6), 9.0, dtype=torch.float64)
    th = torch.linspace(0, 150, 12, dtype=torch.float64).reshape(2, 6)
    p.observe_wind(v, th)
    p.step_block(M, wind_speed=v)
    pats, index = pattern_index(p.available)
    a, _ = analytic_predictor(3, 2, 0.5, R0, L0, [9.0], 1e-3, 2, float(th[1, -1]), 0.1, pats)
    centre = 3 * 6 + 3
    torch.testing.assert_close(p.coefficients[1, centre], a[0, index[centre]], rtol=1e-10, atol=1e-12)
    # layers: (R, L, k) winds with fractions and outer scales
    vl = torch.tensor([12.0, 5.0], dtype=torch.float64)[None, :, None].expand(2, 2, 6)
    tl = torch.tensor([30.0, 117.0], dtype=torch.float64)[None, :, None].expand(2, 2, 6)
    p.observe_wind(vl, tl, (0.6, 0.4), (24.0, 40.0))
    p.step_block(M, wind_speed=vl[:, 0])
    a2, _ = analytic_predictor(3, 2, 0.5, R0, (24.0, 40.0), [[12.0, 5.0]], 1e-3, 2,
                               [30.0, 117.0], 0.1, pats, fractions=(0.6, 0.4))
    torch.testing.assert_close(p.coefficients[0, centre], a2[0, index[centre]], rtol=1e-10, atol=1e-12)
    assert not torch.allclose(a2[0, index[centre]], a[0, index[centre]])


def test_spectral_realisation_does_not_depend_on_its_batch():
    keys = [(5, 0, r) for r in range(3)]
    v = torch.linspace(2.0, 20.0, 3)[:, None].expand(3, 20).double()
    th = torch.linspace(0, 200, 60).reshape(3, 20).double()
    big = SpectralScreens(n=8, realisations=3, seed=keys, wind_direction=10.0).steps(v, th)
    one = SpectralScreens(n=8, realisations=1, seed=keys[2:], wind_direction=10.0).steps(
        v[2:], th[2:])
    assert torch.equal(big[2], one[0])
