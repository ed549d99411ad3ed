"""The predictor interface: timing convention, exact learning, block == step, edges, registry."""
import pytest
import torch

from mcengine.config import PREDICTOR_KINDS, parse_config
from mcengine.predictors import (PREDICTORS, RLS, Predictor, PredictorContext, build_predictor,
                                 own_index, regressor_index)
from mcengine.predictors.regressors import regressor_block
from mcengine.turbulence import PhaseGrid

f64 = torch.float64
N, R, D = 8, 2, 2


pytestmark = pytest.mark.usefixtures("one_thread")


def _ctx(n=N, block=32, aperture="square", **kw):
    grid = PhaseGrid(n=n, pitch=0.5, aperture=aperture)
    return PredictorContext(grid=grid, realisations=R, delay=D, dt=1e-3, r0=0.769, L0=24.0,
                            noise_variance=0.5, block=block, **kw)


def _cfg(kind, s=3, Q=1, **params):
    doc = {"name": "x", "predictors": [{"name": "p", "kind": kind, "spatial": s,
                                         "temporal": Q, **params}]}
    return parse_config(doc).predictors[0]


def _shifting(T, n=N, seed=0):
    """Frozen flow by exactly one column per frame toward +x: m(t)[i, j] = m(t−1)[i, j−1]."""
    g = torch.Generator().manual_seed(seed)
    wide = torch.randn(R, n, T + n, generator=g, dtype=f64)
    return torch.stack([wide[:, :, T - t:T - t + n] for t in range(T)], 1)   # (R, T, n, n)


def test_registry_matches_config_and_builds_every_kind():
    assert set(PREDICTORS) == set(PREDICTOR_KINDS)
    pointwise = ("hold", "integrator")          # their orders are fixed at s1t1
    for kind in PREDICTOR_KINDS:
        extra = {"speed": 10.0} if kind == "analytic" else {}
        p = build_predictor(_cfg(kind, *((1, 1) if kind in pointwise else (3, 2)), **extra),
                            _ctx())
        assert isinstance(p, Predictor) and p.kind == kind and p.name == "p"
        assert p.extra_outputs() == {}
        s = 1 if kind in ("classical", *pointwise) else 3
        Q = 1 if kind in ("classical", *pointwise) else 2
        assert p.coefficients.shape == (R, N * N, Q * s * s)


@pytest.mark.parametrize("kind,params", [
    ("rls", {"forgetting": 1.0, "delta": 1e6}),
    ("batch", {"train": 0.04}),
])
def test_learns_from_w_t_minus_d_and_m_t_only(kind, params):
    """Shift by one column a frame, d = 2: m(t)[i, j] = m(t − 2)[i, j − 2] exactly, so the
    pair (w(t − d), m(t)) is fitted exactly by 1 on the (0, centre row, −2 column) tap, and the
    prediction made at t must then equal m(t + 2) on every point that has that tap."""
    T = 120
    M = _shifting(T + D)
    p = build_predictor(_cfg(kind, 5, 1, **params), _ctx())
    Y = p.step_block(M[:, :T])
    tap = regressor_index(0, 2, 0, 5)
    a = p.coefficients.reshape(R, N, N, 25)[:, :, 2:]          # points with column j ≥ 2
    want = torch.zeros(25, dtype=f64)
    want[tap] = 1.0
    assert torch.allclose(a, want.expand_as(a), atol=1e-6)
    late = slice(60, T)
    assert torch.allclose(Y[:, late, :, 2:], M[:, D + 60:D + T, :, 2:], atol=1e-6)
    # edge columns 0, 1 cannot be predicted (new turbulence enters there): they must not be
    err_edge = (Y[:, late, :, :2] - M[:, D + 60:D + T, :, :2]).abs().mean()
    assert err_edge > 0.3


def test_zero_order_hold_before_first_model():
    M = torch.randn(R, 30, N, N, generator=torch.Generator().manual_seed(1), dtype=f64)
    p = build_predictor(_cfg("batch", 3, 2, train=0.02), _ctx())
    Y = p.step_block(M)
    # trained on the pairs of frames < 20, in force from the prediction at frame 19 on
    assert torch.equal(Y[:, :19], M[:, :19])
    assert (Y[:, 19:] - M[:, 19:]).abs().min(dim=-1).values.min(dim=-1).values.min() > 0
    assert not torch.allclose(p.coefficients[..., own_index(3)], torch.ones(1, dtype=f64))


def _pairs(M, s, Q, t_lo, t_hi):
    """Direct (w(t − d), m(t)) pairs for t in [t_lo, t_hi): (R, S, k, n_reg), (R, S, k)."""
    W = regressor_block(M[:, t_lo - D - Q + 1:t_hi - D], s, Q)
    y = M[:, t_lo:t_hi].reshape(R, t_hi - t_lo, -1).transpose(1, 2)
    return W, y


def test_batch_equals_direct_least_squares():
    M = torch.randn(R, 80, N, N, generator=torch.Generator().manual_seed(2), dtype=f64)
    p = build_predictor(_cfg("batch", 3, 2, train=0.06), _ctx(block=7))
    p.step_block(M)
    W, y = _pairs(M, 3, 2, D + 1, 60)                    # first usable pair t = d + Q − 1 = 3
    a = torch.linalg.lstsq(W, y.unsqueeze(-1)).solution.squeeze(-1)
    interior = p.available.all(1)
    assert torch.allclose(p.coefficients[:, interior], a[:, interior], rtol=1e-8, atol=1e-10)
    # edge filters: the minimum-norm solution, zero on the absent taps
    assert torch.all(p.coefficients[:, ~p.available] == 0)


def test_classical_is_s1t1_gain():
    g = torch.Generator().manual_seed(6)
    M = (torch.randn(R, 80, N, N, generator=g, dtype=f64)
         + 0.5 * torch.randn(R, 1, N, N, generator=g, dtype=f64))
    p = build_predictor(_cfg("classical", 3, 3), _ctx())       # orders ignored: s1t1
    p.step_block(M)
    x, y = M[:, 0:50 - D].reshape(R, -1, N * N), M[:, D:50].reshape(R, -1, N * N)
    gain = (x * y).sum(1) / (x * x).sum(1)
    assert p.coefficients.shape == (R, N * N, 1)
    assert torch.allclose(p.coefficients[..., 0], gain, rtol=1e-10)


def test_classical_pooled_gain_is_shared_per_realisation():
    g = torch.Generator().manual_seed(8)
    M = (torch.randn(R, 80, N, N, generator=g, dtype=f64)
         + 0.5 * torch.randn(R, 1, N, N, generator=g, dtype=f64))
    p = build_predictor(_cfg("classical", 1, 1, pool=True), _ctx())
    p.step_block(M)
    x, y = M[:, 0:50 - D].reshape(R, -1), M[:, D:50].reshape(R, -1)
    gain = (x * y).sum(1) / (x * x).sum(1)                   # (R,): all points and frames
    assert torch.allclose(p.coefficients[..., 0], gain[:, None].expand(R, N * N), rtol=1e-10)
    assert not torch.allclose(gain[0], gain[1])


def test_reset_batch_retrains_on_recent_window():
    M = torch.randn(R, 140, N, N, generator=torch.Generator().manual_seed(3), dtype=f64)
    cfg = _cfg("reset_batch", 3, 1, train=0.04, reset_every=0.03, window=0.05)
    p = build_predictor(cfg, _ctx(block=9))
    seen = []
    for t in range(140):
        p.step(M[:, t])
        seen.append(p.coefficients.clone())
    # retrainings at 40, 70, 100, 130; each on the pairs of [T − 50, T) (clipped to t ≥ 2)
    assert p.trainings == 4
    for T in (40, 70, 100, 130):
        W, y = _pairs(M, 3, 1, max(D, T - 50), T)
        a = torch.linalg.lstsq(W, y.unsqueeze(-1)).solution.squeeze(-1)
        interior = p.available.all(1)
        # the model trained on frames < T makes the prediction at T − 1 and after
        assert torch.allclose(seen[T - 1][:, interior], a[:, interior], rtol=1e-8, atol=1e-10)
        assert not torch.allclose(seen[T - 2][:, interior], a[:, interior], rtol=1e-3)


@pytest.mark.parametrize("kind,params", [
    ("rls", {"forgetting": 0.98, "delta": 100.0}),
    ("rls", {"forgetting": 1.0, "delta": 1e3}),
    ("batch", {"train": 0.03}),
    ("classical", {}),
    # windows hold more pairs (≥ 25) than regressors (18): well-posed least squares
    ("reset_batch", {"train": 0.03, "reset_every": 0.011, "window": 0.025}),
    ("ideal", {"speed_step": 0.5}),
    ("analytic", {"speed": 12.0}),
])
def test_step_block_equals_repeated_step(kind, params):
    T = 70
    g = torch.Generator().manual_seed(7)
    M = torch.randn(R, T, N, N, generator=g, dtype=f64).cumsum(1) * 0.2
    ws = torch.linspace(2.0, 20.0, T, dtype=f64).expand(R, T) + torch.tensor([[0.0], [1.3]])
    p = build_predictor(_cfg(kind, 3, 2, **params), _ctx(block=6))
    Y1 = torch.stack([p.step(M[:, t], ws[:, t]) for t in range(T)], 1)
    c1 = p.coefficients.clone()
    p.reset()
    Y2 = torch.cat([p.step_block(M[:, i:i + 17], ws[:, i:i + 17]) for i in range(0, T, 17)], 1)
    scale = Y1.abs().max()
    assert ((Y1 - Y2).abs().max() / scale) < 1e-10
    assert ((c1 - p.coefficients).abs().max() / c1.abs().max()) < 1e-10


def test_shared_regressors_give_the_same_predictions():
    """The engine builds the regressors of one sNtM order once and hands them to every
    predictor of that order; with retraining boundaries inside the blocks (chunks are cut
    there) each predictor must still produce exactly what it produces on its own."""
    T = 70
    g = torch.Generator().manual_seed(3)
    M = torch.randn(R, T, N, N, generator=g, dtype=f64).cumsum(1) * 0.2
    ws = torch.linspace(2.0, 20.0, T, dtype=f64).expand(R, T).contiguous()
    cfgs = [_cfg("rls", 3, 2, forgetting=0.99),
            _cfg("reset_batch", 3, 2, train=0.03, reset_every=0.011, window=0.025),
            _cfg("ideal", 3, 2, speed_step=0.5)]
    alone = [build_predictor(c, _ctx(block=6)) for c in cfgs]
    shared = [build_predictor(c, _ctx(block=6)) for c in cfgs]
    for i in range(0, T, 17):
        m, v = M[:, i:i + 17], ws[:, i:i + 17]
        W = shared[0].regressors(m)
        assert W.shape == (R, N * N, D + m.shape[1], 18)
        for a, b in zip(alone, shared):
            assert torch.equal(a.step_block(m, v), b.step_block(m, v, regressors=W))
    with pytest.raises(ValueError, match="expected regressors"):
        shared[0].step_block(M[:, :3], ws[:, :3], regressors=W)


def test_aperture_mask_zeroes_outside_points():
    ctx = _ctx(n=10, aperture="circular")
    mask = torch.tensor(ctx.grid.mask)          # a copy: the grid's mask is read-only
    M = torch.randn(R, 40, 10, 10, generator=torch.Generator().manual_seed(4), dtype=f64)
    p = build_predictor(_cfg("rls", 3, 1, forgetting=0.99), ctx)
    Y = p.step_block(M)
    assert torch.all(Y[:, :, ~mask] == 0)
    assert torch.isfinite(Y).all() and Y[:, :, mask].abs().mean() > 0.1
    # an inside point next to the rim has no taps on outside points
    assert torch.all(p.coefficients[:, ~p.available] == 0)


def test_rls_kind_is_the_low_level_filter():
    M = torch.randn(R, 25, N, N, generator=torch.Generator().manual_seed(5), dtype=f64)
    p = build_predictor(_cfg("rls", 3, 1, forgetting=0.995, delta=50.0), _ctx())
    p.step_block(M)
    ref = RLS(R * N * N, 9, 0.995, 50.0, f64, initial=p.zoh_coefficients())
    W = regressor_block(M, 3, 1).reshape(R * N * N, 25, 9)
    y = M.reshape(R, 25, -1).transpose(1, 2).reshape(-1, 25)
    for t in range(D, 25):
        ref.update(W[:, t - D], y[:, t])
    assert torch.allclose(p.coefficients.reshape(-1, 9), ref.coefficients, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("s,Q,lam", [(3, 5, 0.999), (3, 1, 0.99), (1, 1, 1.0)])
def test_rls_float32_matches_float64_at_phase_amplitudes(s, Q, lam):
    """Phase-like data (a 5 rad static part, drift, noise): float32 within 1 % residual RMS."""
    g = torch.Generator().manual_seed(0)
    M = (torch.randn(R, 1500, N, N, generator=g, dtype=f64).cumsum(1) * 0.1
         + 0.7 * torch.randn(R, 1500, N, N, generator=g, dtype=f64)
         + 5 * torch.randn(R, 1, N, N, generator=g, dtype=f64))
    rms = {}
    for dt in (torch.float32, f64):
        ctx = PredictorContext(grid=PhaseGrid(n=N), realisations=R, delay=D, dt=1e-3,
                               noise_variance=0.5, block=10, dtype=dt)
        p = build_predictor(_cfg("rls", s, Q, forgetting=lam), ctx)
        Y = p.step_block(M.to(dt)).double()
        assert torch.isfinite(Y).all()
        rms[dt] = (Y[:, 300:-D] - M[:, 300 + D:]).pow(2).mean().sqrt().item()
    assert abs(rms[torch.float32] / rms[f64] - 1) < 0.01


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("B,r,c", [(2, 16, 45), (5476, 16, 45), (7, 3, 45), (4, 1, 9), (6, 40, 45)])
def test_compiled_matvec_rounds_as_bmm(B, r, c, dtype):
    """The batch kinds' predictions (A a) and moments (Aᵀ y) run through the compiled matvec
    on CPU; with a compiler it must be used and give torch.bmm's bits exactly (sums in order,
    no fused multiply-add), on strided regressor views and with two threads."""
    from mcengine.predictors import ckernel
    if ckernel._compiler() is None:
        pytest.skip("no C compiler on this machine: the matvec cannot be built")
    g = torch.Generator().manual_seed(B + r)
    W = (torch.randn(B, r + 2, c, generator=g) * 3).to(dtype)
    A, x, y = W[:, 2:], torch.randn(B, c, generator=g).to(dtype), torch.randn(B, r, generator=g).to(dtype)
    threads = torch.get_num_threads()
    for t in (1, 2):
        torch.set_num_threads(t)
        try:
            got, got_t = ckernel.matvec(A, x), ckernel.matvec(A, y, transpose=True)
        finally:
            torch.set_num_threads(threads)
        assert got is not None and got_t is not None, "a C compiler exists but matvec was not used"
        assert torch.equal(got, torch.bmm(A, x.unsqueeze(2)).squeeze(2))
        assert torch.equal(got_t, torch.bmm(A.mT, y.unsqueeze(2)).squeeze(2))
