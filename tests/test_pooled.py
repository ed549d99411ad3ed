"""Beyond the paper: pooled shift-invariant forgetting LMMSE and the wind-scheduled table."""
import numpy as np
import pytest
import torch

from mcengine.predictors import (PredictorContext, PooledPredictor, ScheduledPredictor,
                                 analytic_predictor)
from mcengine.predictors.analytic import pattern_index
from mcengine.predictors.regressors import regressor_block, spatial_taps, tap_points
from mcengine.turbulence import MeasurementNoise, PhaseGrid, PhaseScreens

R0, L0 = 0.769, 24.0


def ctx(n=10, R=2, noise=0.3, block=8, **kw):
    return PredictorContext(grid=PhaseGrid(n=n, **kw), realisations=R, noise_variance=noise,
                            block=block, r0=R0, L0=L0)


def test_pooled_moments_equal_brute_force_sums():
    c = ctx(n=7, R=2)
    p = PooledPredictor("p", 3, 2, c, forgetting=0.9)
    rng = torch.Generator().manual_seed(0)
    m = torch.randn((2, 4, 7, 7), generator=rng, dtype=torch.float64)   # Q - 1 + 3 frames
    w = regressor_block(m, 3, 2)                                         # (R, S, 3, n_reg)
    y = torch.randn((2, 49, 3), generator=rng, dtype=torch.float64)
    for xo in (None, tap_points(m, 3, 2, p.moments.others)):
        G, g, e = p.moments.frame_sums(spatial_taps(m, 3), y.transpose(1, 2).contiguous(),
                                       xo=xo)
        for cls in range(p.patterns.shape[0]):
            sel = (p.point_pattern == cls)
            wc, yc = w[:, sel], y[:, sel]
            torch.testing.assert_close(G[:, :, cls], torch.einsum("rskn,rskm->rknm", wc, wc))
            torch.testing.assert_close(g[:, :, cls], torch.einsum("rskn,rsk->rkn", wc, yc))
            torch.testing.assert_close(e[:, :, cls], (yc ** 2).sum(1))
    assert p.patterns.shape[0] == 9  # interior, 4 edges, 4 corners for s = 3


def test_pattern_classes_apply_taps_equal_per_point_products():
    """Per-class coefficients on spatial taps (lags as views) against a_class(p)ᵀ w_p."""
    c = ctx(n=7, R=2)
    p = PooledPredictor("p", 3, 2, c, forgetting=0.9)
    rng = torch.Generator().manual_seed(1)
    m = torch.randn((2, 6, 7, 7), generator=rng, dtype=torch.float64)   # 5 output frames
    A = torch.randn((2, 3, p.patterns.shape[0], p.n_reg), generator=rng, dtype=torch.float64)
    w = regressor_block(m, 3, 2)[:, :, -3:]                              # last 3 (R, S, 3, n)
    want = torch.einsum("rskn,rksn->rks", w, A[:, :, p.point_pattern])
    for xo in (None, tap_points(m, 3, 2, p.moments.others)):
        got = p.moments.classes.apply_taps(spatial_taps(m, 3), A, xo=xo)
        torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)


def stream(n, R, T, v, seed=0, noise=0.3):
    screens = PhaseScreens(n=n, r0=R0, L0=L0, realisations=R, seed=seed, duration=T / 1000,
                           max_speed=float(np.max(v)))
    vv = torch.as_tensor(np.broadcast_to(v, (R, T)).copy())
    phi = screens.steps(vv)
    m = phi + MeasurementNoise((n, n), noise ** 0.5, [(seed, r) for r in range(R)]).sample(T)
    return phi, m, vv


def test_pooled_with_lambda_one_is_least_squares_pooled_over_each_class():
    n, R, T = 8, 2, 60
    phi, m, _ = stream(n, R, T, 10.0)
    p = PooledPredictor("p", 3, 2, ctx(n=n, R=R), forgetting=1.0)
    p.step_block(m)
    # the same normal equations written out: pairs (w(t - d), m(t)) from t = d + Q - 1 on
    W = regressor_block(m, 3, 2)                       # (R, S, T - 1, n_reg), frame t at j = t - 1
    d = 2
    wu = W[:, :, : T - 1 - d]                          # w(t - d) for t = 3 .. T - 1
    y = m.reshape(R, T, -1).transpose(1, 2)[:, :, 1 + d:]
    for cls in range(p.patterns.shape[0]):
        sel = p.point_pattern == cls
        A = torch.einsum("rskn,rskm->rnm", wu[:, sel], wu[:, sel])
        b = torch.einsum("rskn,rsk->rn", wu[:, sel], y[:, sel])
        live = p.patterns[cls]
        A = A[:, live][:, :, live]
        a = torch.linalg.solve(A, b[:, live])
        # equal up to the documented relative ridge (rcond = 1e-10) times the condition number
        torch.testing.assert_close(p._a[:, cls][:, live], a, rtol=1e-6, atol=1e-8)


@pytest.mark.slow
def test_pooled_converges_to_analytic_interior_predictor():
    n, R, T, v = 24, 2, 600, 10.0
    phi, m, _ = stream(n, R, T, v, seed=3)
    c = ctx(n=n, R=R)
    p = PooledPredictor("p", 3, 3, c, forgetting=1.0)
    p.step_block(m)
    a_th, _ = analytic_predictor(3, 3, 0.5, R0, L0, [v], 1e-3, 2, 0.0, 0.3)
    a_main = p._a[:, p.moments.main]
    # 600 frames x 484 interior points: the estimate is within a few 1e-2 of theory
    err = (a_main - a_th[0, 0]).abs().max()
    assert float(err) < 0.05, float(err)
    assert float((a_main - a_th[0, 0]).norm() / a_th[0, 0].norm()) < 0.05


@pytest.mark.slow
def test_scheduled_estimates_the_speed_and_matches_the_ideal():
    n, R, T = 24, 2, 400
    v = np.where(np.arange(T) < 200, 6.0, 14.0)
    phi, m, vv = stream(n, R, T, v, seed=4)
    c = ctx(n=n, R=R, block=16)
    s = ScheduledPredictor("s", 3, 3, c, forgetting=0.95)
    est = []
    for b in range(0, T, 16):
        s.step_block(m[:, b:b + 16])
        est.append(s.extra_outputs()["estimated_speed"])
    est = torch.cat(est, 1)
    assert est.shape == (R, T)
    assert torch.isnan(est[:, 0]).all()
    # the error surface is shallow under noise (σ² = 0.3 rad² against a 0.02 rad² lag error):
    # on 484 interior points with a 20-frame memory the estimate is within ±0.5 m/s on
    # average and 2 m/s at worst in the settled part of both halves
    for sl, true in ((slice(100, 200), 6.0), (slice(300, None), 14.0)):
        err = (est[:, sl] - true).abs()
        assert float(err.mean()) < 0.5 and float(err.max()) < 2.0, (true, float(err.mean()))
    ideal_a = s.table.lookup(torch.tensor([14.0], dtype=torch.float64), s._table)[0]
    got = s._a[:, s.moments.main]
    assert float((got - ideal_a[s.moments.main]).abs().max()) < 0.05


def test_block_equals_frame_by_frame():
    n, R, T = 8, 2, 30
    _, m, _ = stream(n, R, T, 9.0, seed=5)
    for cls, kw in ((PooledPredictor, {"solve_every": 3}),
                    (ScheduledPredictor, {"speed_step": 0.5, "max_speed": 20.0})):
        a = cls("a", 3, 2, ctx(n=n, R=R, block=7), **kw)
        b = cls("b", 3, 2, ctx(n=n, R=R, block=1), **kw)
        ya = a.step_block(m)
        yb = torch.stack([b.step(m[:, t]) for t in range(T)], 1)
        torch.testing.assert_close(ya, yb, rtol=1e-9, atol=1e-9)


def test_frame_sums_from_the_shift_equal_the_full_sums():
    """Consecutive frames: the all-point sums at lags q, q' >= 1 are last frame's at q - 1,
    q' - 1, so only s² rows are new per frame (``consecutive``); the result must not change."""
    n, R, T = 9, 2, 40
    _, m, _ = stream(n, R, T, 7.0)
    p = PooledPredictor("p", 3, 3, ctx(n=n, R=R), forgetting=0.9)
    taps = spatial_taps(m, 3)                             # (R, T, 9, S)
    y = m.reshape(R, T, -1)[:, 2:]
    full = p.moments.frame_sums(taps, y)
    parts = [p.moments.frame_sums(taps[:, i:i + 9], y[:, i:i + 7], consecutive=True)
             for i in range(0, T - 2, 7)]
    for a, b in zip(full, (torch.cat(z, 1) for z in zip(*parts))):
        torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-10)


def test_a_failed_solve_gives_the_same_predictions_read_once_per_block(monkeypatch):
    """The solves' failures are read once per block and the block rerun from its start with
    each solve checked when one failed: the predictions are those of checking every solve at
    once. Failures are forced on about a third of the solves, chosen by the data (the same
    solves fail in both runs), so blocks with and without a failure both occur."""
    from mcengine.predictors import pooled as pooled_mod

    real = torch.linalg.cholesky_ex

    def flaky(A, *args, **kw):
        L, info = real(A, *args, **kw)
        fail = (A.sum() * 1e3).floor().remainder(3) == 0
        return L, torch.where(fail, torch.ones_like(info), info)

    n, R, T = 8, 2, 40
    _, m, _ = stream(n, R, T, 9.0, seed=3)
    fallbacks = []
    real_eigen = pooled_mod.eigen_solve
    monkeypatch.setattr(torch.linalg, "cholesky_ex", flaky)
    monkeypatch.setattr(pooled_mod, "eigen_solve",
                        lambda *a, **k: fallbacks.append(1) or real_eigen(*a, **k))
    deferred = PooledPredictor("a", 3, 2, ctx(n=n, R=R, block=8))
    at_once = PooledPredictor("b", 3, 2, ctx(n=n, R=R, block=8))
    at_once._frames = lambda *a: pooled_mod._PooledBase._frames(at_once, *a)   # every solve read
    ya = torch.cat([deferred.step_block(m[:, t:t + 8]) for t in range(0, T, 8)], 1)
    checked = len(fallbacks)
    yb = torch.cat([at_once.step_block(m[:, t:t + 8]) for t in range(0, T, 8)], 1)
    assert 0 < len(fallbacks) - checked == checked            # the fallback ran, as often
    assert torch.equal(ya, yb)
    torch.testing.assert_close(deferred.moments.Rww, at_once.moments.Rww, rtol=0, atol=0)
