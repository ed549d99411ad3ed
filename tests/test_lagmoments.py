"""The batch kinds' training moments from lagged frame products (mcengine/predictors/lagmoments.py).

Reference: the definition, C = Σ_t w(t − d) w(t − d)ᵀ and c = Σ_t w(t − d) m(t) over the
window's pairs, with the regressors w gathered by ``regressor_block`` (an independent code path:
shifted copies of the frames, no lag algebra). On random frames (unit variance, 60–90 frames,
9–10 points across, so every window mixes interior, edge and corner points and windows that
start at the first usable pair or later) the two agree to 1e-12 of the largest entry: both are
sums of the same ≤ 90 products per entry in float64, so rounding is ~1e-15 relative; a wrong
shift, lag or edge correction is an O(1) error. The sums run frame by frame in order, so the
compiled and torch paths and every blocking of the frames give the same bits.
"""
import math

import pytest
import torch

from mcengine.config import PredictorConfig
from mcengine.predictors import PredictorContext, build_predictor, ckernel, framekernels, lagmoments
from mcengine.predictors.analytic import solve_psd
from mcengine.predictors.lagmoments import (FrameTail, LagLayout, _psd_solve_torch, filter_major,
                                            lag_sums, psd_solve, window_moments)
from mcengine.predictors.regressors import regressor_block
from mcengine.turbulence import PhaseGrid

TOL = 1e-12


def _frames(R, T, n, seed=3, mask=None):
    g = torch.Generator().manual_seed(seed)
    m = torch.randn((R, T, n, n), generator=g, dtype=torch.float64)
    return m if mask is None else m * mask


def _direct(m, s, Q, d, ta, tb):
    """C (R·S, n_reg, n_reg), c (R·S, n_reg) over the pairs t ∈ [ta, tb) by definition."""
    R, T, n, _ = m.shape
    hist = torch.cat([torch.zeros((R, Q - 1, n, n), dtype=m.dtype), m], 1)
    W = regressor_block(hist, s, Q)                    # (R, S, T, n_reg): w(t) at [.., t, :]
    w = W[:, :, ta - d:tb - d]                         # w(t − d)
    y = m[:, ta:tb].reshape(R, tb - ta, n * n).transpose(1, 2)
    C = torch.einsum("rpti,rptj->rpij", w, w)
    c = torch.einsum("rpti,rpt->rpi", w, y)
    N = W.shape[-1]
    return C.reshape(-1, N, N), c.reshape(-1, N)


def _lagged(m, s, Q, d, ta, tb, block=7):
    """The same window through FrameTail / lag_sums / window_moments, in blocks (filter-major)."""
    R, T, n, _ = m.shape
    lay = LagLayout(s, Q, d)
    tail = FrameTail(lay.pad, lay.kept, R, n, m.dtype, m.device)
    G = torch.zeros((R, lay.combos.shape[0], n, n), dtype=m.dtype)
    start = end = None
    edges = sorted({0, ta, tb, T} | set(range(0, T, block)))
    for t0, t1 in zip(edges[:-1], edges[1:]):
        F = tail.extend(m[:, t0:t1])
        if t0 == ta:
            start = F[:, :lay.kept].clone()
        if ta <= t0 < tb:
            lag_sums(lay, F, G, lay.kept, lay.kept + t1 - t0)
        if t1 == tb:
            end = F[:, t1 - t0:].clone()
    return filter_major(*window_moments(lay, G, start, end, n))


@pytest.mark.parametrize("s,Q,d", [(1, 1, 2), (3, 1, 1), (3, 2, 2), (3, 5, 2), (5, 2, 3),
                                   (1, 4, 0), (3, 3, 4)])
@pytest.mark.parametrize("window", ["first", "later"])
def test_window_moments_equal_the_definition(s, Q, d, window):
    n, T = 9, 70
    m = _frames(2, T, n)
    f = d + Q - 1                                      # the first usable pair
    ta, tb = (f, 45) if window == "first" else (23, 61)
    C, c = _lagged(m, s, Q, d, ta, tb)
    Cr, cr = _direct(m, s, Q, d, ta, tb)
    scale = float(Cr.abs().max())
    assert float((C - Cr).abs().max()) <= TOL * scale
    assert float((c - cr).abs().max()) <= TOL * scale
    assert torch.equal(C, C.mT)                        # symmetric by construction, exactly


def test_torch_path_and_blocking_give_the_same_bits(monkeypatch):
    m = _frames(2, 60, 10)
    ref = _lagged(m, 3, 5, 2, 30, 55, block=16)
    for block in (1, 5):
        got = _lagged(m, 3, 5, 2, 30, 55, block=block)
        assert all(torch.equal(a, b) for a, b in zip(ref, got)), block
    monkeypatch.setattr(framekernels, "lag_sums", lambda *a, **k: False)
    got = _lagged(m, 3, 5, 2, 30, 55, block=16)
    assert all(torch.equal(a, b) for a, b in zip(ref, got))


def test_the_compiled_path_is_the_one_that_runs():
    """Where a compiler works the kernel must be taken (else the speed claims are the torch
    path's); the no-compiler case is the monkeypatched test above."""
    if ckernel.unavailable(45, torch.float64):
        pytest.skip("no compiled kernel on this machine")
    lay = LagLayout(3, 5, 2)
    F = torch.zeros((1, lay.kept + 3, 13, 13), dtype=torch.float64)
    acc = torch.zeros((1, lay.combos.shape[0], 9, 9), dtype=torch.float64)
    assert framekernels.lag_sums(F, acc, lay.pad, lay.kept, lay.kept + 3, lay.combos, 45)
    planes = torch.empty((lay.Q, lay.K_C, 13, 13), dtype=torch.float64)
    assert framekernels.edge_planes(acc[0, :lay.K_C].contiguous(), F[0, :lay.kept],
                                    F[0, 3:], planes, lay.pad, lay.d, lay.combos[:lay.K_C], 45)
    off = lay.entry_offsets(13)
    c = torch.ones((45, 81), dtype=torch.float64)
    assert framekernels.psd_solve_planes(planes, off, c, c, 1e-10) is not None


def _ctx(n, R, aperture="square", block=16):
    grid = PhaseGrid(n=n, pitch=0.5, aperture=aperture)
    return PredictorContext(grid=grid, realisations=R, delay=2, dt=1e-3, r0=0.2, L0=24.0,
                            noise_variance=0.0, block=block)


@pytest.mark.parametrize("pool", [False, True])
def test_batch_predictor_moments_and_coefficients(pool):
    """A batch fit's kept moments are the definition's; its coefficients solve them (with
    ``pool``: summed over the points of each availability pattern)."""
    n, R, train = 9, 2, 0.04
    m = _frames(R, 60, n, seed=8)
    p = build_predictor(PredictorConfig("b", "batch", 3, 2, {"train": train, "rcond": 1e-10}),
                        _ctx(n, R, block=16))
    p.pool = pool
    p.keep_moments = True
    p.step_block(m)
    assert p.trained
    Cr, cr = _direct(m, 3, 2, 2, p.first_update, 40)
    C, c = p.moments
    if pool:
        C2, c2 = [], []
        S = n * n
        for r in range(R):
            a, b = p._pool_moments(Cr[r * S:(r + 1) * S].permute(1, 2, 0),
                                   cr[r * S:(r + 1) * S].T)
            C2.append(a.permute(2, 0, 1))
            c2.append(b.T)
        Cr, cr = torch.cat(C2), torch.cat(c2)
    scale = float(Cr.abs().max())
    assert float((C - Cr).abs().max()) <= TOL * scale
    assert float((c - cr).abs().max()) <= TOL * scale
    a = solve_psd(Cr, cr, 1e-10) * p._active
    assert float((p.a - a).abs().max()) <= 1e-8 * float(a.abs().max())


def test_reset_batch_windows_against_the_definition():
    """Overlapping windows (W = 30, retrained every 12 frames, the first at 20 starting before
    the first usable pair) on a circular aperture: each model solves its window's moments."""
    n, R = 10, 2
    mask = PhaseGrid(n=n, pitch=0.5, aperture="circular").mask
    assert 0 < mask.sum() < n * n
    m = _frames(R, 70, n, seed=11, mask=torch.tensor(mask, dtype=torch.float64))
    p = build_predictor(PredictorConfig("r", "reset_batch", 3, 3,
                                        {"train": 0.02, "reset_every": 0.012, "window": 0.03,
                                         "rcond": 1e-10}), _ctx(n, R, "circular", block=5))
    seen = []
    for t in range(0, 70, 5):
        p.step_block(m[:, t:t + 5])
        if p.trainings > len(seen):
            seen.append((p.t, p.a.clone()))
    assert len(seen) >= 4
    for j, (tb, a) in enumerate(seen):
        tb = p.retrain_time(j)
        Cr, cr = _direct(m, 3, 3, 2, max(p.first_update, tb - p.Tw), tb)
        ref = solve_psd(Cr, cr, 1e-10) * p._active
        assert float((a - ref).abs().max()) <= 1e-8 * float(ref.abs().max()), j


def test_memory_estimate_counts_the_sums():
    """The plan's bytes for s3t5 at 74², R = 6: the sums (K = 143 per point and live set), not
    n_reg² moments per point; within 1 % of the count written out here."""
    from mcengine.predictors.batch import BatchPredictor, ResetBatchPredictor, _sums_per_point
    assert _sums_per_point(45, 3, 2) == len(LagLayout(3, 5, 2).combos) == 143
    assert _sums_per_point(1, 1, 2) == len(LagLayout(1, 1, 2).combos) == 2
    S, R = 74 * 74, 6
    got = ResetBatchPredictor.memory_bytes(S, R, 45, 8, {"train": 2.5, "reset_every": 1.0},
                                           spatial=3, delay=2)
    want = S * R * (45 + 4 * 143) * 8 + S * (45 * 45 + 45) * 8
    assert math.isclose(got, want, rel_tol=0.01)
    assert BatchPredictor.memory_bytes(S, R, 45, 8, {}, spatial=3, delay=2) < got


def _systems(S=37, N=12, seed=4):
    """S random SPD systems (tap-major), a third with structurally absent taps (zero rows and
    columns), one rank-deficient with every tap active, one indefinite."""
    g = torch.Generator().manual_seed(seed)
    W = torch.randn((S, 3 * N, N), generator=g, dtype=torch.float64)
    act = torch.ones((S, N), dtype=torch.float64)
    act[::3, N // 2:] = 0
    W = W * act[:, None, :]
    C = W.mT @ W
    C[5] = W[5, :4].mT @ W[5, :4]                     # rank 4 of 12, all taps active
    C[6] = C[6] - 2 * torch.linalg.eigvalsh(C[6])[-1] * torch.eye(N, dtype=torch.float64) * \
        (torch.arange(N) == 3).double()                # one negative eigenvalue
    c = torch.einsum("sij,sj->si", C, torch.randn((S, N), generator=g, dtype=torch.float64))
    return C.permute(1, 2, 0).contiguous(), c.T.contiguous(), act.T.contiguous()


def test_psd_solve_is_the_pseudo_inverse_solution():
    """Against analytic.solve_psd (Cholesky or eigh by MKL): the same solutions to 1e-9 of
    their size (condition numbers here ~1e3–1e5); the rank-deficient and indefinite systems
    go to the eigen-path (compared exactly as solve_psd's own fallback does)."""
    C, c, act = _systems()
    a = psd_solve(C, c, act, 1e-10)
    ref = solve_psd(C.permute(2, 0, 1), c.T, 1e-10) * act.T
    err = (a - ref).abs().max(1).values / ref.abs().max(1).values
    assert float(err.max()) < 1e-9
    assert torch.all(a[act.T == 0] == 0)


@pytest.mark.parametrize("N", [12, 13, 45])           # factorisation panels of 4: whole, short
def test_psd_solve_paths_lanes_and_threads_give_the_same_bits(N):
    C, c, act = _systems(S=37, N=N)
    got = framekernels.psd_solve(C, c, act, 1e-10)
    ref = _psd_solve_torch(C.clone(), c, act, 1e-10)
    if got is not None:
        assert torch.equal(got[0], ref[0]) and torch.equal(got[1], ref[1])
    assert not bool(ref[1][5]) and not bool(ref[1][6])     # left for the eigen-path
    whole = psd_solve(C, c, act, 1e-10)
    for lo, hi in ((0, 1), (3, 20), (29, 37)):             # other lanes, groups and S
        part = psd_solve(C[:, :, lo:hi], c[:, lo:hi], act[:, lo:hi], 1e-10)
        assert torch.equal(part, whole[lo:hi])
    old = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        assert torch.equal(psd_solve(C, c, act, 1e-10), whole)
    finally:
        torch.set_num_threads(old)


def _window_pieces(m, s, Q, d, ta, tb):
    """The sums and edge frames of the window [ta, tb) (whole frames at once)."""
    R, T, n, _ = m.shape
    lay = LagLayout(s, Q, d)
    tail = FrameTail(lay.pad, lay.kept, R, n, m.dtype, m.device)
    tail.extend(m[:, :ta])
    F = tail.extend(m[:, ta:tb])
    G = torch.zeros((R, lay.combos.shape[0], n, n), dtype=m.dtype)
    lag_sums(lay, F, G, lay.kept, lay.kept + tb - ta)
    return lay, G, F[:, :lay.kept].clone(), F[:, tb - ta:].clone()


@pytest.mark.parametrize("s,Q,d,n", [(3, 5, 2, 11), (3, 2, 2, 9), (1, 3, 2, 13), (5, 1, 1, 10)])
def test_solves_read_from_the_planes_are_those_of_the_assembled_moments(monkeypatch, s, Q, d, n):
    """window_planes' planes compiled and in torch are the same; psd_solve_planes reads C in
    place from them (groups of 8 points that
    cross a row of the grid, the last group short, taps 45 % 4 ≠ 0 so a short factorisation
    panel): the bits of psd_solve on the moments gather_moments assembles, compiled and in
    torch; and solve_window (which takes it) gives keep=True's (assembled) coefficients. Two
    windows: one long enough to certify the interior filters, one shorter than the taps (every
    filter to the eigen-path)."""
    T = 130
    m = _frames(2, T, n, seed=11)
    N = s * s * Q
    act = torch.ones((2 * n * n, N), dtype=torch.float64)
    act[::5, N // 3:] = 0
    for ta, tb in ((d + Q, T), (T - max(1, N - 3), T)):
        lay, G, start, end = _window_pieces(m, s, Q, d, ta, tb)
        planes, c = lagmoments.window_planes(lay, G, start, end, n)
        with monkeypatch.context() as mp:                 # the planes' torch path
            mp.setattr(framekernels, "edge_planes", lambda *a, **k: False)
            assert torch.equal(lagmoments.window_planes(lay, G, start, end, n)[0], planes)
        C = lagmoments.gather_moments(lay, planes, n)
        assert torch.equal(C, window_moments(lay, G, start, end, n)[0])
        for r in range(2):
            A = act[r * n * n:(r + 1) * n * n].T
            ref = psd_solve(C[r], c[r], A, 1e-10)
            got = lagmoments.psd_solve_planes(lay, planes[r], c[r], n, A, 1e-10)
            assert torch.equal(got, ref) and torch.equal(torch.signbit(got), torch.signbit(ref))
        a, _ = lagmoments.solve_window(lay, G, start, end, n, 1e-10, act, keep=True)
        assert torch.equal(lagmoments.solve_window(lay, G, start, end, n, 1e-10, act), a)
        if tb - ta > 3 * N and s > 1:                   # edge points' absent taps: uncertified
            ok = framekernels.psd_solve_planes(planes[0].contiguous(), lay.entry_offsets(
                planes.shape[-1]), c[0].contiguous(), act[:n * n].T.contiguous(), 1e-10)
            assert ok is None or 0 < int(ok[1].sum()) < n * n   # both kinds of filter
    with monkeypatch.context() as mp:                     # no compiler: the torch path
        mp.setattr(framekernels, "psd_solve_planes", lambda *a, **k: None)
        mp.setattr(framekernels, "psd_solve", lambda *a, **k: None)
        assert torch.equal(lagmoments.solve_window(lay, G, start, end, n, 1e-10, act), a)


def test_solves_from_the_planes_refuse_offsets_outside_them():
    lay = LagLayout(3, 2, 2)
    n = 9
    planes = torch.zeros((2, lay.K_C, n + 4, n + 4), dtype=torch.float64)
    off = lay.entry_offsets(n + 4).clone()
    c = torch.zeros((lay.n_reg, n * n), dtype=torch.float64)
    off[3, 2] = planes.numel()
    with pytest.raises(ValueError, match="outside the planes"):
        framekernels.psd_solve_planes(planes, off, c, torch.ones_like(c), 1e-10)
    with pytest.raises(ValueError, match="not a square grid"):
        framekernels.psd_solve_planes(planes, lay.entry_offsets(n + 4), c[:, :80],
                                      torch.ones_like(c[:, :80]), 1e-10)


def test_predictions_from_frames_are_the_gathered_products(monkeypatch):
    """The batch kinds predict from the frames (no regressor block): the same bits as
    apply_coefficients on the block regressor_block gathers, compiled and torch paths."""
    from mcengine.predictors.base import apply_coefficients
    from mcengine.predictors.regressors import regressor_block

    n, R, k = 11, 2, 9
    p = build_predictor(PredictorConfig("b", "batch", 3, 5, {"train": 0.03}), _ctx(n, R))
    g = torch.Generator().manual_seed(2)
    p.a = torch.randn((R * n * n, p.n_reg), generator=g, dtype=torch.float64) * p._active
    m = _frames(R, 40, n, seed=5)
    F = p._tail.extend(m[:, :31])
    F = p._tail.extend(m[:, 31:31 + k])
    hist = m[:, 31 - (p.Q - 1):31 + k]
    ref = apply_coefficients(regressor_block(hist, 3, 5).reshape(R * n * n, k, p.n_reg), p.a)
    assert torch.equal(p._predict(F, k, p.a), ref)
    assert torch.equal(p._predict(F, k, p.a, last=True), ref[:, -1:])
    monkeypatch.setattr(framekernels, "apply_frames", lambda *a, **kw: None)
    assert torch.equal(p._predict(F, k, p.a), ref)


def test_the_ideal_predicts_from_the_frames(monkeypatch):
    """The ideal's interior class as one stencil per frame, its edge points from their own
    regressors: against the per-class application to the gathered regressor block (the
    rounding of a different summation order only, 1e-13 of the prediction's scale); the
    compiled stencil against its torch path, and the compiled edge points against their
    einsum, bit for bit."""
    from mcengine.predictors import ideal
    from mcengine.predictors.regressors import frame_stencil, regressor_block

    n, R, k = 12, 2, 9
    ctx = _ctx(n, R, "circular")
    m = _frames(R, 40, n, seed=21, mask=torch.tensor(ctx.grid.mask, dtype=torch.float64))
    S = n * n

    def predicted():
        p = build_predictor(PredictorConfig("i", "ideal", 3, 4, {"max_speed": 20.0}), ctx)
        A = p.table.lookup(torch.full((R, k), 9.3, dtype=torch.float64), p._a_table)
        p._from_frames(m[:, :31].reshape(R, 31, S).transpose(1, 2).reshape(R * S, 31),
                       p.table.lookup(torch.full((R, 31), 9.3, dtype=torch.float64),
                                      p._a_table))
        blk = m[:, 31:31 + k]
        return p, A, p._from_frames(blk.reshape(R, k, S).transpose(1, 2).reshape(R * S, k), A)

    p, A, got = predicted()
    N = p.n_reg
    assert p.classes.others.numel() > 0
    W = regressor_block(m[:, 31 - (p.Q - 1):31 + k], 3, 4)               # (R, S, k, N)
    ref = p.classes.apply(W, A).reshape(R * S, k)
    assert float((got - ref).abs().max()) <= 1e-13 * float(ref.abs().max())
    if framekernels.apply_points(torch.zeros(1, 4, 3, 3, dtype=torch.float64),
                                 torch.zeros(1, 1, 1, N, dtype=torch.float64),
                                 torch.zeros(1, dtype=torch.long),
                                 torch.zeros(1, dtype=torch.long), 1, 3, 4, 3, 1) is not None:
        monkeypatch.setattr(ideal, "apply_points", lambda *x, **kw: None)
        assert torch.equal(predicted()[2], got)
        monkeypatch.undo()
    h = 1
    F = torch.nn.functional.pad(m[:, 20:31 + k], (h, h, h, h)).contiguous()
    a = torch.randn((R, k, N), dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    fast = frame_stencil(F, a, h, 3, 4, 11, k)
    monkeypatch.setattr(framekernels, "stencil", lambda *x, **kw: None)
    assert torch.equal(frame_stencil(F, a, h, 3, 4, 11, k), fast)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_compiled_edge_points_are_the_einsum_of_their_regressors(dtype):
    """A few points with per-class coefficients straight from the padded frames: the bits of
    the ideal's einsum over their gathered regressors (its sums in tap order, each product
    rounded), for several orders and paddings; a point outside the grid is refused."""
    from mcengine.predictors.regressors import tap_points

    g = torch.Generator().manual_seed(1)
    for R, k, n, s, Q, P in [(2, 7, 9, 3, 4, 3), (1, 5, 6, 1, 2, 2), (3, 4, 8, 5, 3, 4)]:
        h = s // 2
        F = torch.nn.functional.pad(torch.randn(R, Q - 1 + k, n, n, generator=g,
                                                dtype=torch.float64), (h, h, h, h)).to(dtype)
        points = torch.randperm(n * n, generator=g)[:7]
        classes = torch.randint(0, P, (7,), generator=g)
        A = torch.randn(R, k, P, Q * s * s, generator=g, dtype=torch.float64).to(dtype)
        got = framekernels.apply_points(F, A, points, classes, h, s, Q, Q - 1, k)
        if got is None:
            pytest.skip("no C compiler on this machine: the compiled kernel cannot be built")
        w = tap_points(F[:, :, h:h + n, h:h + n], s, Q, points)       # (R, k, n_reg, E)
        ref = torch.einsum("rekn,rken->rek", w.permute(0, 3, 1, 2), A[:, :, classes])
        assert torch.equal(got, ref), (R, k, n, s, Q)
    with pytest.raises(ValueError, match="1 points of 8\\^2 in 4 classes"):
        framekernels.apply_points(F, A, torch.tensor([n * n]), classes[:1], h, s, Q, Q - 1, k)
