"""Statistics of simulated screens against von Kármán theory at AO time scales (slow).

Tolerances are the issue's: spatial D(r) ±3 %, temporal D(τ) ±5 %, regressor covariances
±0.03 C(0), temporal-predictor gain ±5 %. Samples are sized so that the tolerance is about
3 standard errors (measured across realisations, i.e. a false-failure rate near 0.3 %).
Squared increments of von Kármán turbulence are correlated over long distances, so at the
largest lags (D(5–10 m) at L0 = 80 m, D(100 ms) at 5 m/s) that would need 10–20x the sample
of a CI run; there the test asserts |ratio − 1| < 3 standard errors instead, and the
deterministic lattice-spectrum test (test_screens.py) carries the accuracy claim (±0.3 %).
"""
import numpy as np
import pytest
import torch

from mcengine.turbulence import (PhaseScreens, von_karman_covariance,
                                 von_karman_structure_function, von_karman_variance)

pytestmark = [pytest.mark.slow, pytest.mark.exclusive]
R0 = 0.769


def spatial_d(phi, lags):
    """Mean squared increments along both grid axes; phi (R, T, n, n) -> (R, len(lags))."""
    out = []
    for k in lags:
        dx = ((phi[..., k:] - phi[..., :-k]) ** 2).mean(dim=(1, 2, 3))
        dy = ((phi[..., k:, :] - phi[..., :-k, :]) ** 2).mean(dim=(1, 2, 3))
        out.append(0.5 * (dx + dy))
    return torch.stack(out, 1).numpy()


@pytest.fixture(scope="module", params=[24.0, 80.0])
def spatial_sample(request):
    """30 realisations of 60 m of travel, one 64 x 64 frame per metre (a frame every 40 ms at
    25 m/s): 1800 frames. Many short independent strips rather than a few long ones: frames of
    one strip share its large scales, so at equal frame count the expected standard errors are
    smaller (estimated over seeds: 10-20 % at 0.5-2 m and at every lag for L0 = 80 m; equal
    within the estimates' errors at 5-10 m for L0 = 24 m). Frames 1 m apart need no 1 mm
    lattice (the default, for per-frame displacements of millimetres): on a 1 cm one the
    grid points are still lattice points, where the folded spectrum makes the strip's
    covariance exact, and the strips take a tenth of the draws (4 s instead of 37 s, 0.55
    instead of 1.1 GB). A realisation's screen depends only on its key, so drawing them 10
    at a time gives the numbers of one 30-realisation PhaseScreens. Over seeds 11-13 the
    ratios came out 0.97-1.02 (0.92 at 10 m, L0 = 80 m, within its 3 s.e. of 0.12) and the
    smallest lag's s.e. 0.004-0.011."""
    L0 = request.param
    R, batch, duration, v, dt = 30, 10, 2.4, 25.0, 0.04
    parts = []
    for lo in range(0, R, batch):
        s = PhaseScreens(n=64, r0=R0, L0=L0, dt=dt, realisations=batch,
                         seed=[(11, r) for r in range(lo, lo + batch)], duration=duration,
                         max_speed=v, dtype=torch.float32, resolution=0.01)
        parts.append(s.steps(torch.full((batch, round(duration / dt)), v)))
        del s  # before the next batch's strip is drawn
    return L0, torch.cat(parts).double()


def check_ratio(ratios, tol, label):
    """ratios (R,) of simulated over theory: within tol, or 3 s.e. where tol < 3 s.e."""
    m = ratios.mean()
    sem = ratios.std(ddof=1) / np.sqrt(ratios.size)
    assert abs(m - 1) < max(tol, 3 * sem), (label, m, sem)
    return sem


def test_spatial_structure_function(spatial_sample):
    L0, phi = spatial_sample
    r = np.array([0.5, 1.0, 2.0, 5.0, 10.0])
    d = spatial_d(phi, (r / 0.5).astype(int)) / von_karman_structure_function(r, R0, L0)
    sems = [check_ratio(d[:, i], 0.03, (L0, ri)) for i, ri in enumerate(r)]
    # the sample is large enough that ±3 % is what binds at the smallest lag
    assert sems[0] < 0.012


@pytest.fixture(scope="module", params=[5.0, 12.0, 20.0])
def temporal_sample(request):
    v = request.param
    R, T, block = 8, 8000, 500
    s = PhaseScreens(n=24, r0=R0, L0=24.0, realisations=R, seed=12, duration=T / 1000,
                     max_speed=v)
    # in blocks, as the engine steps: the same frames (the displacement is one running sum
    # whatever the blocks) without 8000 frames' gather indices and copies at once (0.9 GB)
    phi = torch.empty((R, T, 24, 24), dtype=torch.float64)
    for t in range(0, T, block):
        phi[:, t:t + block] = s.steps(torch.full((R, block), v))
    return v, phi


def test_temporal_structure_function(temporal_sample):
    v, phi = temporal_sample
    for tau_ms in (1, 2, 5, 10, 100):
        # one realisation at a time: a (T, n, n) temporary, not the whole sample's
        d = np.array([float(((x[tau_ms:] - x[:-tau_ms]) ** 2).mean()) for x in phi])
        theory = von_karman_structure_function(v * tau_ms * 1e-3, R0, 24.0)
        sem = check_ratio(d / theory, 0.05, (v, tau_ms))
        if tau_ms <= 10:
            assert sem < 0.05 / 3 + 0.002


def test_regressor_covariances(temporal_sample):
    """cov(φ(x, t+2), φ(x+δ, t−k)) for δ in 3×3, k = 0..4 against C(|δ + s ê|).

    The raw sample covariance carries a common outer-scale error of about ±0.2 C(0) per
    realisation (the piston and tilt of each 8 m screen; measured), so the covariance is
    estimated as C(0) − D̂/2 from the empirical increment (exact for a stationary field), and
    D̂ itself is held to ±5 % of theory.
    """
    v, phi = temporal_sample
    if v != 12.0:
        pytest.skip("the regressor check runs at the paper's 12 m/s")
    c0 = von_karman_variance(R0, 24.0)
    T = phi.shape[1]
    y = phi[:, 7:, 1:-1, 1:-1]
    for k in range(5):
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                w = phi[:, 5 - k:T - 2 - k, 1 + dy:phi.shape[2] - 1 + dy,
                        1 + dx:phi.shape[3] - 1 + dx]
                d_emp = np.array([float(torch.sub(y[r], w[r]).square_().mean())
                                  for r in range(len(y))])
                # φ(x, t+2) = φ0(x − s(t+2)), φ(x+δ, t−k) = φ0(x + δ − s(t−k)): they are
                # |δ + (s(t+2) − s(t−k)) ê| apart (docs/physics.md, with δ = x_j − x_i)
                sep = np.hypot(dx * 0.5 + v * 1e-3 * (2 + k), dy * 0.5)
                cov_emp = c0 - d_emp.mean() / 2
                assert abs(cov_emp - von_karman_covariance(sep, R0, 24.0)) < 0.03 * c0
                check_ratio(d_emp / von_karman_structure_function(sep, R0, 24.0), 0.05,
                            (k, dy, dx))


def analytic_temporal_gain(v, lags=10, delay=2, dt=1e-3, L0=24.0):
    """ZOH error variance over the optimal own-point predictor's, from C(r) alone.

    The normal equations in C are solved in float64; their condition number (~1e7 at
    12 m/s) leaves ~1e-9 relative error in the residual variance.
    """
    tau = np.arange(lags)
    C = von_karman_covariance(v * dt * (tau[:, None] - tau[None, :]), R0, L0)
    c = von_karman_covariance(v * dt * (delay + tau), R0, L0)
    resid = von_karman_variance(R0, L0) - c @ np.linalg.solve(C, c)
    return von_karman_structure_function(v * dt * delay, R0, L0) / resid


def test_temporal_predictor_gain_matches_theory(temporal_sample):
    v, phi = temporal_sample
    if v != 12.0:
        pytest.skip("docs/physics.md quotes 1.44x at 12 m/s")
    gain = analytic_temporal_gain(v)
    assert gain == pytest.approx(1.44, abs=0.02)
    Q, d = 10, 2
    T = phi.shape[1]
    # The least-squares fit of y on its Q lagged copies, from their (Q, Q) Gram matrix in
    # float64: the same solution as lstsq on the (37 M, Q) regressor matrix, whose copies
    # (W, lstsq's workspace, W @ a) took 4.5 GB. Each lagged copy of a realisation is a
    # contiguous run of its frames, so every Gram entry is one dot product of two views (no
    # copy); the residual is still summed point by point, in one (4.6 M) buffer.
    R = phi.shape[0]

    def lag(r, q):                  # the regressor w(t − q): a view
        return phi[r, Q - 1 - q:T - d - q].reshape(-1)

    def target(r):
        return phi[r, Q - 1 + d:].reshape(-1)

    G = torch.zeros((Q, Q), dtype=torch.float64)
    b = torch.zeros(Q, dtype=torch.float64)
    for r in range(R):
        for q in range(Q):
            b[q] += torch.dot(lag(r, q), target(r))
            for p in range(q + 1):
                G[q, p] += torch.dot(lag(r, q), lag(r, p))
    G = torch.tril(G) + torch.tril(G, -1).T
    a = torch.linalg.solve(G, b)
    resid = zoh = 0.0
    for r in range(R):
        e = target(r).clone()
        zoh += float(torch.dot(e - lag(r, 0), e - lag(r, 0)))
        for q in range(Q):
            e.sub_(lag(r, q), alpha=float(a[q]))
        resid += float(torch.dot(e, e))
    assert zoh / resid == pytest.approx(gain, rel=0.05)


def test_statistics_right_just_after_a_jump():
    R, T, tj = 6, 1200, 1000
    v = torch.full((R, T), 5.0)
    v[:, tj:] = 12.0
    s = PhaseScreens(n=16, r0=R0, L0=24.0, realisations=R, seed=13, duration=T / 1000,
                     max_speed=12.0)
    phi = s.steps(v)
    after = phi[:, tj + 1:]  # the 200 frames right after the jump, all at 12 m/s
    for tau_ms in (1, 2, 5):
        d = ((after[:, tau_ms:] - after[:, :-tau_ms]) ** 2).mean().item()
        theory = von_karman_structure_function(12.0 * tau_ms * 1e-3, R0, 24.0)
        assert d / theory == pytest.approx(1.0, abs=0.05)
    before = phi[:, 1:tj]
    d = ((before[:, 2:] - before[:, :-2]) ** 2).mean().item()
    assert d / von_karman_structure_function(0.010, R0, 24.0) == pytest.approx(1.0, abs=0.05)
