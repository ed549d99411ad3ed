"""RLS against exact least-squares algebra; block == frame by frame; float32 stability.

Every algebra test runs both CPU kernels (``kernel``: the torch operators and the compiled
frame recursion); the block tests take the torch frame-by-frame recursion as the reference.
"""
import math

import pytest
import torch

from mcengine.predictors import RLS, ckernel

f64 = torch.float64


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(params=["torch", "compiled"])
def kernel(request):
    if request.param == "compiled" and ckernel._compiler() is None:
        pytest.skip("no C compiler on this machine: the compiled kernel cannot be built")
    return request.param


def _stream(B, T, n, seed=0, corr=0.9, noise=0.1, dtype=f64):
    """Correlated regressors (AR(1) across entries, like neighbouring phase points) and targets."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, T, n, generator=g, dtype=f64)
    for i in range(1, n):
        x[..., i] = corr * x[..., i - 1] + math.sqrt(1 - corr ** 2) * x[..., i]
    a = torch.randn(B, n, generator=g, dtype=f64)
    y = torch.einsum("btn,bn->bt", x, a) + noise * torch.randn(B, T, generator=g, dtype=f64)
    return x.to(dtype), y.to(dtype), a


def test_lambda_one_large_delta_is_batch_least_squares(kernel):
    B, T, n = 8, 400, 12
    w, y, _ = _stream(B, T, n)
    rls = RLS(B, n, forgetting=1.0, delta=1e6, dtype=f64, kernel=kernel)
    for t in range(T):
        rls.update(w[:, t], y[:, t])
    a_ls = torch.linalg.lstsq(w, y.unsqueeze(2)).solution.squeeze(2)
    rel = (rls.coefficients - a_ls).norm(dim=1) / a_ls.norm(dim=1)
    assert rel.max() < 1e-6, rel.max()
    # and it is not trivially so: the small-δ prior pulls visibly away from LS
    soft = RLS(B, n, forgetting=1.0, delta=1e-3, dtype=f64, kernel=kernel)
    soft.run_block(w, y, w)
    assert ((soft.coefficients - a_ls).norm(dim=1) / a_ls.norm(dim=1)).min() > 1e-3


@pytest.mark.parametrize("lam", [0.99, 0.9])
def test_forgetting_is_exponentially_weighted_least_squares(lam, kernel):
    B, T, n, delta = 6, 300, 10, 10.0
    w, y, _ = _stream(B, T, n, seed=1)
    a0 = torch.randn(B, n, dtype=f64)
    rls = RLS(B, n, forgetting=lam, delta=delta, dtype=f64, initial=a0, kernel=kernel)
    for t in range(T):
        rls.update(w[:, t], y[:, t])
    # argmin λ^T (a − a0)ᵀ(a − a0)/δ + Σ λ^(T−t) (y_t − w_tᵀ a)²  (t = 1 … T)
    wt = lam ** torch.arange(T - 1, -1, -1, dtype=f64)
    A = torch.einsum("btn,btm,t->bnm", w, w, wt) + lam ** T / delta * torch.eye(n, dtype=f64)
    c = torch.einsum("btn,bt,t->bn", w, y, wt) + lam ** T / delta * a0
    a = torch.linalg.solve(A, c)
    assert ((rls.coefficients - a).norm(dim=1) / a.norm(dim=1)).max() < 1e-10
    P = torch.linalg.inv(A)
    assert ((rls.P - P).norm(dim=(1, 2)) / P.norm(dim=(1, 2))).max() < 1e-9


@pytest.mark.parametrize("lam,k", [(1.0, 1), (1.0, 7), (0.999, 16), (0.95, 50), (0.98, 64)])
def test_block_equals_frame_by_frame(lam, k, kernel):
    B, T, n = 16, 256, 45
    w, y, _ = _stream(B, T + 1, n, seed=2)
    wu, yy, wp = w[:, :T], y[:, :T], w[:, 1:]
    ref = RLS(B, n, lam, 1e3, f64, kernel="torch")
    blk = RLS(B, n, lam, 1e3, f64, kernel=kernel)
    p_ref = ref.run_frames(wu, yy, wp)
    p_blk = torch.cat([blk.run_block(wu[:, i:i + k], yy[:, i:i + k], wp[:, i:i + k])
                       for i in range(0, T, k)], 1)
    rel = lambda a, b: ((a - b).abs().max() / b.abs().max()).item()
    assert rel(p_blk, p_ref) < 1e-10
    assert rel(blk.coefficients, ref.coefficients) < 1e-10
    assert rel(blk.P, ref.P) < 1e-10


def _blocks(rls, wu, yy, wp, k):
    return torch.cat([rls.run_block(wu[:, i:i + k], yy[:, i:i + k], wp[:, i:i + k])
                      for i in range(0, wu.shape[1], k)], 1)


def test_block_slices_and_threads_do_not_change_a_filter(kernel):
    """The CPU block path cuts the batch into slices run on torch's threads: any slicing and
    thread count give every filter the same numbers, bit for bit."""
    B, T, n, k = 300, 64, 45, 16
    w, y, _ = _stream(B, T + 1, n, seed=7)
    wu, yy, wp = w[:, :T], y[:, :T], w[:, 1:]
    old = torch.get_num_threads()
    runs = []
    try:
        for size, threads in [(10 ** 9, 1), (64, 1), (64, 2), (100, 2), (10 ** 9, 2)]:
            torch.set_num_threads(threads)
            rls = RLS(B, n, 0.999, 1e3, f64, kernel=kernel)
            rls.SLICE = size
            runs.append((_blocks(rls, wu, yy, wp, k), rls.coefficients, rls.P))
            assert torch.get_num_threads() == threads      # restored after each block
    finally:
        torch.set_num_threads(old)
    for pred, a, P in runs[1:]:
        assert torch.equal(pred, runs[0][0])
        assert torch.equal(a, runs[0][1]) and torch.equal(P, runs[0][2])


def test_the_fold_symmetrises_slice_by_slice_with_the_whole_batch_bits():
    """The periodic fold symmetrises the state a slice of filters at a time (a whole-batch
    temporary was another copy of the state): exactly (S + Sᵀ)/2 of the whole batch, and the
    scale folded in, whatever the slice."""
    B, n = 50, 45
    for size in (7, 50, 10 ** 6):
        rls = RLS(B, n, 0.99, 1e3, f64)
        rls.SLICE = size
        g = torch.Generator().manual_seed(3)
        rls._S.copy_(torch.randn(rls._S.shape, generator=g, dtype=f64))
        rls._scale = 1.5
        S = rls._S.clone()
        S[:, :n, :n] *= 1.5
        want = (S + S.mT).mul_(0.5)
        want[:, n, n] = 0.0
        rls._fold(True)
        assert torch.equal(rls._S, want) and rls._scale == 1.0


def test_block_falls_back_frame_by_frame_in_one_slice(monkeypatch):
    """Where the k × k factorisation fails (forced here in the first slice only) that slice
    runs frame by frame; the result still equals the frame-by-frame recursion."""
    import mcengine.predictors.rls as rls_mod

    B, T, n, k = 40, 48, 45, 16
    w, y, _ = _stream(B, T + 1, n, seed=8)
    wu, yy, wp = w[:, :T], y[:, :T], w[:, 1:]
    ref = RLS(B, n, 0.99, 1e3, f64, kernel="torch")
    p_ref = ref.run_frames(wu, yy, wp)
    real = rls_mod._block_update
    calls = []

    def first_slice_fails(S, *args):
        calls.append(S.shape[0])
        return None if len(calls) % 2 == 1 else real(S, *args)

    monkeypatch.setattr(rls_mod, "_block_update", first_slice_fails)
    blk = RLS(B, n, 0.99, 1e3, f64, kernel="torch")      # the factorisation is torch's
    blk.SLICE = 20
    p_blk = _blocks(blk, wu, yy, wp, k)
    assert calls == [20, 20] * (T // k)
    rel = lambda a, b: ((a - b).abs().max() / b.abs().max()).item()
    assert rel(p_blk, p_ref) < 1e-10
    assert rel(blk.coefficients, ref.coefficients) < 1e-10 and rel(blk.P, ref.P) < 1e-10


def test_predict_and_update_shapes(kernel):
    rls = RLS(batch=5, n=45, forgetting=0.999, delta=1e3, dtype=f64, kernel=kernel)
    w = torch.randn(5, 45, dtype=f64)
    assert rls.predict(w).shape == (5,)
    rls.update(w, torch.ones(5, dtype=f64))
    assert rls.coefficients.shape == (5, 45)
    out = rls.run_block(torch.randn(5, 3, 45, dtype=f64), torch.randn(5, 3, dtype=f64),
                        torch.randn(5, 3, 45, dtype=f64))
    assert out.shape == (5, 3)


def _float32_vs_64(T, k, lam=0.999, kernel="auto"):
    B, n = 8, 45
    w, y, _ = _stream(B, T + 1, n, seed=3, corr=0.95, noise=0.3)
    w, y = 5 * w, 5 * y            # phase-like amplitudes (C(0) ≈ 27 rad²): δ |w|² ≈ 10⁶
    res = {}
    for dt in (torch.float32, f64):
        rls = RLS(B, n, lam, 1e3, dt, kernel=kernel)
        wu, yy, wp = w[:, :T].to(dt), y[:, :T].to(dt), w[:, 1:].to(dt)
        # float32 takes the path under test; float64 is the reference, whose residuals do not
        # depend on the path to 1e-10 (test_block_equals_frame_by_frame): blocks of 50, a
        # fraction of the frame-by-frame path's time
        step = k if dt == torch.float32 else max(k, 50)
        if step == 1:
            pred = rls.run_frames(wu, yy, wp)
        else:
            pred = torch.cat([rls.run_block(wu[:, i:i + step], yy[:, i:i + step],
                                            wp[:, i:i + step]) for i in range(0, T, step)], 1)
        e = (y[:, 1:T + 1] - pred.to(f64))[:, T // 10:]        # a-priori residual of y(t+1)
        res[dt] = (e.pow(2).mean().sqrt().item(), rls.P.to(f64))
    return res


def _check_spd_and_agreement(res):
    P32 = res[torch.float32][1]
    assert torch.isfinite(P32).all()
    # Asymmetry from rounding stays at float32's few-ulp level instead of growing with the
    # steps (an unstable recursion reaches O(1)); how many ulps depends on the GEMM's summation
    # order, which MKL's reproducible mode (mcengine._reproducible) sets: 1.25e-5 there
    assert (P32 - P32.mT).abs().max() <= 3e-5 * P32.abs().max()
    assert torch.linalg.eigvalsh(0.5 * (P32 + P32.mT)).min() > 0
    r32, r64 = res[torch.float32][0], res[f64][0]
    assert abs(r32 / r64 - 1) < 0.01, (r32, r64)


def test_float32_stays_spd_block_1e4_steps(kernel):
    """Quick version: 10⁴ forgetting steps (λ = 0.99, 100 memory lengths), block path."""
    _check_spd_and_agreement(_float32_vs_64(10_000, 50, lam=0.99, kernel=kernel))


@pytest.mark.slow
def test_float32_stays_spd_block_1e5_steps(kernel):
    """10⁵ forgetting steps (λ = 0.999, ~100 memory lengths) through the block path."""
    _check_spd_and_agreement(_float32_vs_64(100_000, 50, kernel=kernel))


@pytest.mark.slow
def test_float32_stays_spd_frame_by_frame_1e5_steps(kernel):
    _check_spd_and_agreement(_float32_vs_64(100_000, 1, kernel=kernel))


def test_unexcited_entries_do_not_overflow_float32(kernel):
    """An always-zero regressor entry (edge neighbour) under forgetting stays at δ when marked."""
    B, n, T = 4, 6, 20000
    w, y, _ = _stream(B, T, n, seed=4)
    w[:, :, 0] = 0.0
    active = torch.ones(B, n, dtype=torch.bool)
    active[:, 0] = False
    rls = RLS(B, n, 0.99, 1e3, torch.float32, active=active, kernel=kernel)
    for i in range(0, T, 100):
        rls.run_block(w[:, i:i + 100].float(), y[:, i:i + 100].float(), w[:, i:i + 100].float())
    assert torch.isfinite(rls.P).all() and torch.isfinite(rls.coefficients).all()
    assert rls.P[:, 0, 0].max() <= 1e3 * 0.99 ** -RLS.FOLD_EVERY
    assert rls.coefficients[:, 0].abs().max() == 0


def test_float32_block_rank_deficient_huge_delta(kernel):
    """k > n with δ = 1e7 makes Λ + G nearly singular in float32; result must still equal the
    frame-by-frame float64 recursion (float32 accuracy)."""
    B, n, k, T = 64, 1, 50, 500
    w, y, _ = _stream(B, T + 1, n, seed=5, noise=0.5)
    ref = RLS(B, n, 0.999, 1e7, f64, kernel="torch")
    p64 = ref.run_frames(w[:, :T], y[:, :T], w[:, 1:])
    blk = RLS(B, n, 0.999, 1e7, torch.float32, kernel=kernel)
    wf, yf = w.float(), y.float()
    p32 = torch.cat([blk.run_block(wf[:, i:i + k], yf[:, i:i + k], wf[:, i + 1:i + 1 + k])
                     for i in range(0, T, k)], 1)
    assert torch.isfinite(p32).all()
    tail = slice(k, T)
    assert ((p32[:, tail].double() - p64[:, tail]).abs().max() / p64[:, tail].abs().max()) < 1e-4


def test_auto_uses_the_compiled_kernel_where_a_compiler_exists():
    """Guards against a silent fall-back: with a C compiler, "auto" must build and use it."""
    if ckernel._compiler() is None:
        pytest.skip("no C compiler on this machine")
    for dt in (torch.float32, f64):
        assert RLS(4, 45, dtype=dt).uses_compiled, ckernel.kernel_status(45, dt)
    assert not RLS(4, 45, kernel="torch").uses_compiled


def test_kernel_is_compiled_into_the_cache_once(tmp_path, monkeypatch):
    if ckernel._compiler() is None:
        pytest.skip("no C compiler on this machine")
    monkeypatch.setenv("MCENGINE_CACHE", str(tmp_path))
    monkeypatch.setattr(ckernel, "_CACHE", {})
    fn = ckernel.rls_kernel(7, f64)
    libs = list((tmp_path / "kernels").glob("rls_double_7_*.so"))
    assert fn is not None and len(libs) == 1
    assert list((tmp_path / "kernels").glob("*.so")) == libs      # no temporary left behind
    stamp = libs[0].stat().st_mtime_ns
    monkeypatch.setattr(ckernel, "_CACHE", {})
    assert ckernel.rls_kernel(7, f64) is not None
    assert libs[0].stat().st_mtime_ns == stamp                    # loaded, not rebuilt


def test_without_a_working_compiler_auto_falls_back_and_compiled_says_why(tmp_path, monkeypatch):
    monkeypatch.setenv("MCENGINE_CACHE", str(tmp_path))
    monkeypatch.setattr(ckernel, "_CACHE", {})
    monkeypatch.setattr(ckernel, "_ERRORS", {})
    monkeypatch.setattr(ckernel, "_COMPILER", [("/bin/false", "a compiler that always fails")])
    B, T, n = 6, 40, 5
    w, y, _ = _stream(B, T + 1, n, seed=9)
    with pytest.warns(RuntimeWarning, match="compiled RLS kernel unavailable"):
        auto = RLS(B, n, 0.99, 1e3, f64)
        assert not auto.uses_compiled
    ref = RLS(B, n, 0.99, 1e3, f64, kernel="torch")
    assert torch.equal(auto.run_block(w[:, :T], y[:, :T], w[:, 1:]),
                       ref.run_block(w[:, :T], y[:, :T], w[:, 1:]))
    with pytest.raises(RuntimeError, match="the C compiler failed to build _rls_kernel.c: '/bin/false .*' exited with status 1"):
        RLS(B, n, 0.99, 1e3, f64, kernel="compiled").update(w[:, 0], y[:, 0])
    assert list(tmp_path.rglob("*.so")) == []
    with pytest.raises(ValueError, match="kernel: expected one of auto, compiled, torch"):
        RLS(B, n, kernel="numba")


# s = 1, 3, 5 take the gather's inlined copies, s = 7 its general one
@pytest.mark.parametrize("s, Q, d, dtype", [(3, 5, 2, f64), (3, 2, 1, f64), (1, 3, 0, f64),
                                            (1, 3, 2, torch.float32), (5, 1, 1, f64),
                                            (7, 1, 2, f64)])
@pytest.mark.parametrize("threads, size", [(1, None), (2, 37)])
def test_frames_kernel_reads_the_regressors_of_the_gathered_block(s, Q, d, dtype, threads,
                                                                  size):
    """The compiled RLS that gathers each filter's regressors from the padded frames gives
    the bits of the same kernel fed the point-major block regressor_block builds: predictions,
    coefficients and P after several blocks, on slices of the batch (the offset b0 into the
    realisation-major points) and threads, and across a float32 filter's float64 warm-up
    (3 regressors: 30 frames)."""
    from mcengine.predictors.regressors import regressor_block

    if ckernel.rls_frames_kernel(Q * s * s, dtype) is None:
        pytest.skip("no C compiler on this machine: the compiled kernel cannot be built")
    R, N, k, blocks = 2, 9, 13, 4
    n, h, m, kept = Q * s * s, s // 2, N + s - 1, Q - 1 + d
    g = torch.Generator().manual_seed(11)
    frames = torch.randn(R, kept + k * blocks, N, N, generator=g, dtype=f64).to(dtype)
    frames[:, :kept] = 0                                  # the zero history before frame 0
    padded = torch.nn.functional.pad(frames, (h, h, h, h))
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        ref, new = (RLS(R * N * N, n, 0.99, 1e3, dtype, kernel="compiled") for _ in range(2))
        new.SLICE = ref.SLICE = size
        assert new.frames_kernel()
        for b in range(blocks):
            F = padded[:, b * k:b * k + kept + k].contiguous()
            y = frames[:, kept + b * k:kept + (b + 1) * k].reshape(R, k, N * N)
            y = y.transpose(1, 2).reshape(R * N * N, k) * 0.7
            W = regressor_block(F[:, :, h:h + N, h:h + N], s, Q).reshape(R * N * N, d + k, n)
            p_ref = ref.run_block(W[:, :k], y, W[:, d:])
            p_new = new.run_block_frames(F, y, s, Q, d)
            assert p_new.dtype == dtype and torch.equal(p_new, p_ref), b
            assert torch.equal(new.coefficients, ref.coefficients)
            assert torch.equal(new.P, ref.P)
    finally:
        torch.set_num_threads(old)
    if dtype == torch.float32:
        assert new._S.dtype == torch.float32          # the warm-up was crossed


def test_frames_kernel_refuses_frames_of_another_shape():
    if ckernel.rls_frames_kernel(45, f64) is None:
        pytest.skip("no C compiler on this machine: the compiled kernel cannot be built")
    rls = RLS(2 * 16, 45, 0.99, 1e3, f64, kernel="compiled")
    F = torch.zeros(2, 4 + 2 + 8 - 1, 6, 6, dtype=f64)          # one frame short
    with pytest.raises(ValueError, match=r"do not hold Q - 1 \+ d \+ k = 14 frames"):
        rls.run_block_frames(F, torch.zeros(32, 8, dtype=f64), 3, 5, 2)
    assert torch.equal(rls.coefficients, RLS(32, 45, 0.99, 1e3, f64).coefficients)
    with pytest.raises(ValueError, match=r"filters 0-31 outside the 1 x 4\^2 points"):
        rls.run_block_frames(torch.zeros(1, 14, 6, 6, dtype=f64), torch.zeros(32, 8, dtype=f64),
                             3, 5, 2)
