"""Batch LMMSE on long stationary frozen-flow simulations converges to the analytic predictor.

Set-up: 12 × 12 points at 0.5 m, r0 = 0.769 m, L0 = 24 m, 10 m/s toward +x, d = 2, 1 kHz,
white noise of variance C(0)/50 (the paper's), 8 realisations × 10 s (PhaseScreens).

Statistical error: the ensemble estimator pools the training moments Σ w wᵀ, Σ w m of all
realisations and of all points sharing one availability pattern (interior, each edge, each
corner) and solves once; its standard error is the delete-one-realisation jackknife. (Averaging
per-realisation *solutions* instead would carry a finite-window bias of about −0.01 on the
noise-filtering own-point weight: a ratio of sample moments, low-variance windows weigh
less — Jensen. The per-realisation coefficients the predictor uses are checked separately
against a stated 0.03 band.)
"""
import math

import pytest
import torch

from mcengine.config import PredictorConfig
from mcengine.predictors import PredictorContext, build_predictor, own_index, regressor_index
from mcengine.turbulence import PhaseGrid
from mcengine.turbulence.von_karman import von_karman_variance

N, R, T, V, D = 12, 8, 10_000, 10.0, 2
R0, L0 = 0.769, 24.0
NOISE = von_karman_variance(R0, L0) / 50
ORDERS = [(1, 1), (3, 1), (3, 5), (5, 1)]


@pytest.fixture(scope="module")
def run():
    from mcengine.turbulence import PhaseScreens

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    screens = PhaseScreens(n=N, pitch=0.5, r0=R0, L0=L0, dt=1e-3, realisations=R, seed=1,
                           wind_direction=0.0, dtype=torch.float64, duration=T * 1e-3 + 0.1,
                           max_speed=V)
    ctx = PredictorContext(grid=PhaseGrid(n=N, pitch=0.5), realisations=R, delay=D, dt=1e-3,
                           r0=R0, L0=L0, noise_variance=NOISE, block=250)
    batch, analytic = {}, {}
    for s, Q in ORDERS:
        p = build_predictor(PredictorConfig(f"s{s}t{Q}", "batch", s, Q,
                                            {"train": T * 1e-3, "rcond": 1e-10}), ctx)
        p.keep_moments = True
        batch[s, Q] = p
    for s, Q in [(1, 1), (3, 5)]:
        analytic[s, Q] = build_predictor(PredictorConfig(f"a{s}{Q}", "analytic", s, Q,
                                                         {"speed": V}), ctx)
    g = torch.Generator().manual_seed(5)
    sq = {k: torch.zeros(()) for k in analytic}
    count = 0
    pending = {k: None for k in analytic}
    for _ in range(0, T, 500):
        phi = screens.steps(torch.full((R, 500), V, dtype=torch.float64))
        m = phi + math.sqrt(NOISE) * torch.randn(phi.shape, generator=g, dtype=torch.float64)
        for p in batch.values():
            p.step_block(m)
        for k, p in analytic.items():
            y = p.step_block(m)                      # predictions of frames +2 … +501
            prev = pending[k]
            both = y if prev is None else torch.cat([prev, y], 1)
            # residual e(t) = φ(t) − ŷ(t): ŷ made at t − 2; skip the start
            if prev is not None:
                e = phi - both[:, :500]
                sq[k] = sq[k] + e[:, :, 2:-2, 2:-2].pow(2).sum()
                if k == (1, 1):
                    count += e[:, :, 2:-2, 2:-2].numel()
            pending[k] = both[:, -2:] if prev is not None else torch.cat(
                [torch.zeros_like(y[:, :0]), y[:, -2:]], 1)
    torch.set_num_threads(old)
    resid = {k: (sq[k] / count).item() for k in analytic}
    return batch, analytic, resid


def _pooled(p):
    """Pattern -> (pooled solution, jackknife SE, analytic coefficients, n points)."""
    C, c = p.moments
    n = p.n_reg
    C, c = C.reshape(R, -1, n, n), c.reshape(R, -1, n)
    an = build_predictor(PredictorConfig("a", "analytic", p.s, p.Q, {"speed": V}), p.ctx)
    out = {}
    pats, idx = torch.unique(p.available, dim=0, return_inverse=True)
    for j in range(len(pats)):
        sel = idx == j
        keep = pats[j]
        Cj = C[:, sel][..., keep[:, None] & keep[None, :]].reshape(R, -1, int(keep.sum()),
                                                                  int(keep.sum())).sum(1)
        cj = c[:, sel][..., keep].sum(1)
        a = torch.linalg.solve(Cj.sum(0), cj.sum(0))
        jk = torch.stack([torch.linalg.solve(Cj.sum(0) - Cj[r], cj.sum(0) - cj[r])
                          for r in range(R)])
        se = ((R - 1) / R * (jk - jk.mean(0)).pow(2).sum(0)).sqrt()
        want = an.coefficients[0, sel][0][keep]
        out[j] = (a, se, want, int(sel.sum()), keep)
    return out


def _bonferroni_t(n_tests, family_alpha=1e-3):
    """Two-sided Student-t threshold (R − 1 dof: jackknife over R realisations)."""
    from scipy import stats

    return float(stats.t.ppf(1 - family_alpha / (2 * n_tests), R - 1))


def _zscores(p):
    """z of all coefficients of patterns with ≥ 10 points; corner checks; interior SE."""
    pooled = _pooled(p)
    most = max(v[3] for v in pooled.values())
    zs, interior_se, interior_max = [], None, None
    for j, (a, se, want, npts, keep) in pooled.items():
        if npts >= 10:
            zs.append((a - want) / se)
        else:
            assert ((a - want).abs() < 5 * se + 0.02).all(), (j, npts, a - want, se)
        if npts == most:
            interior_se, interior_max = se.max(), want.abs().max()
    return torch.cat(zs), interior_se, interior_max


@pytest.mark.slow
@pytest.mark.parametrize("order", ORDERS, ids=[f"s{s}t{q}" for s, q in ORDERS])
def test_batch_converges_to_analytic(run, order):
    """Interior and edge patterns (≥ 10 points each): every |pooled − analytic| / SE below the
    Student-t (7 dof) Bonferroni threshold at family-wise 1e-3; the interior SE resolves 0.5 %
    of the largest weight (+1e-3), so the agreement is tight, not vacuous. Corners (one point
    per realisation; a jackknife of 8 ratios is unreliable there): within 5 SE + 0.02."""
    batch, _, _ = run
    p = batch[order]
    z, se, top = _zscores(p)
    assert z.abs().max() < _bonferroni_t(len(z)), z
    assert se < 0.005 * top + 1e-3
    # the per-realisation coefficients the predictor applies: interior within 0.03
    an = build_predictor(PredictorConfig("a", "analytic", p.s, p.Q, {"speed": V}), p.ctx)
    interior = p.available.all(1)
    diff = (p.coefficients[:, interior] - an.coefficients[:, interior]).abs()
    assert diff.mean(1).max() < 0.03


@pytest.mark.slow
def test_batch_zscores_are_unit_scale(run):
    """Jointly over all orders and patterns the z-scores have RMS ≈ 1 (t₇: √(7/5) ≈ 1.18);
    a bias of one SE anywhere systematic would push it past 1.6."""
    batch, _, _ = run
    z = torch.cat([_zscores(batch[o])[0] for o in ORDERS])
    rms = z.pow(2).mean().sqrt().item()
    assert 0.6 < rms < 1.6, rms


@pytest.mark.slow
def test_fig4_pattern_from_simulation(run):
    """s5t1 at 10 m/s (paper Fig. 4): own point largest, ≈ 0.1 on the upwind neighbour."""
    batch, _, _ = run
    p = batch[5, 1]
    interior = p.available.all(1)
    per_real = p.coefficients[:, interior].mean(1).reshape(R, 5, 5)
    for a in per_real:                      # each 10 s run, like the paper's single solution
        own, up = a[2, 2], a[2, 1]
        rest = a.clone()
        rest[2, 2] = -1
        assert own == a.max() and own > 3 * rest.max()
        assert 0.07 < up < 0.15
    a = per_real.mean(0)
    # along the wind the weights are asymmetric (upwind > downwind); across it they are not
    assert a[2, 1] - a[2, 3] > 0.01
    assert abs(a[1, 2] - a[3, 2]) < 0.01
    assert a[2, 1] == max(a[2, 1], a[2, 3], a[1, 2], a[3, 2])


@pytest.mark.slow
def test_analytic_residual_variance_matches_simulation(run):
    """The analytic predictor's stated residual variance C(0) − c_wyᵀa against the measured
    mean-square error of the true phase on the same frozen-flow stream (interior points):
    within 5 %, for s1t1 and s3t5; their RMS ratio ≈ 2.1 (docs/physics.md)."""
    _, analytic, resid = run
    for k, p in analytic.items():
        centre = (N // 2) * N + N // 2
        want = p.residual_variance[0, centre].item()
        assert resid[k] == pytest.approx(want, rel=0.05), (k, resid[k], want)
    ratio = math.sqrt(resid[1, 1] / resid[3, 5])
    assert 1.95 < ratio < 2.3
