"""The compiled kernels one by one at paper scale, against the floor their arithmetic sets.

74 × 74 points, s3t5 (45 taps), one realisation unless stated, one thread by default; each
figure the median of repeats. For each kernel: its time per realisation-frame (a training: per
realisation), the multiply-adds it must do, and the time those take at this CPU's peak (two
vector FMA or multiply + add pipes per core, ``--vector-bytes`` wide: 32 for AVX2, 64 for
AVX-512, and the clock ``--ghz``), so ``floor`` says how far from the arithmetic the kernel is:

- RLS: 2 (n + 1) (n + 1) multiply-adds per filter-frame (the rank-1 update of the bordered
  state fused with the next frame's product), float64 and float32, from a point-major block of
  regressors and from the padded frames (the engine's path: each filter's rows gathered);
- the lagged sums: 143 products per point-frame;
- a training (edge planes and the certified solves): n³/3 + 3 n² multiply-subtracts per filter,
  plus its n² divisions (not in the floor);
- the predictions from the frames and the ideal's stencil: 45 per point-frame;
- the spectral screens' fixed-order float32 products: 2 M P N flops per product.

``--code <checkout>`` runs another checkout's kernels (an older release, for a same-run A/B
in one session; what it lacks is left out) and prints which code ran.

    python benchmarks/bench_kernels.py [--threads 1] [--repeats 5] [--ghz 2.45]
        [--vector-bytes 32] [--code <checkout>]
"""
from __future__ import annotations

import argparse
import hashlib
import os
import statistics
import sys
import time

def _code_from_argv(argv):
    """The checkout ``--code DIR`` names (else this one's), read before mcengine is imported."""
    for i, a in enumerate(argv):
        if a == "--code" and i + 1 < len(argv):
            return os.path.abspath(argv[i + 1])
        if a.startswith("--code="):
            return os.path.abspath(a.split("=", 1)[1])
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir)


sys.path.insert(0, _code_from_argv(sys.argv[1:]))

import torch  # noqa: E402

from mcengine._alloc import keep_freed_memory  # noqa: E402
from mcengine.predictors import ckernel, framekernels  # noqa: E402
from mcengine.predictors import lagmoments as lm  # noqa: E402


def _median(fn, repeats, setup=None):
    """Median seconds of ``fn()`` (after an untimed ``setup()`` each time), and its output."""
    ts = []
    for _ in range(repeats):
        if setup is not None:
            setup()
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def _digest(*ts):
    h = hashlib.sha256()
    for t in ts:
        if t is not None:
            h.update(t.contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:10]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ghz", type=float, default=2.45, help="core clock for the floor")
    ap.add_argument("--vector-bytes", type=int, default=32, choices=(16, 32, 64))
    ap.add_argument("--code", default=None, help="checkout whose mcengine to run")
    args = ap.parse_args(argv)
    keep_freed_memory()                       # as the CLI runs
    torch.set_num_threads(args.threads)
    n, N, k = 74, 45, 32
    S = n * n
    lanes = {8: args.vector_bytes // 8, 4: args.vector_bytes // 4}
    peak = {b: 2 * lanes[b] * args.ghz * 1e9 * args.threads for b in lanes}  # multiply-adds/s
    print(f"74 x 74, s3t5, {args.threads} thread(s), median of {args.repeats}; floor at "
          f"{args.ghz} GHz, two {args.vector_bytes}-byte multiply-add pipes per core; "
          f"load {os.getloadavg()[0]:.2f}; code "
          f"{os.path.dirname(os.path.dirname(ckernel.__file__))}")

    def row(label, seconds, madds, itemsize, unit, digest):
        floor = madds / peak[itemsize]
        print(f"  {label:44s} {seconds * 1e3:9.3f} ms {unit:24s} floor {floor * 1e3:8.3f} ms "
              f"({seconds / floor:5.1f}x)  [{digest}]", flush=True)

    g = torch.Generator().manual_seed(5)
    for dt in (torch.float64, torch.float32):
        fn = ckernel.rls_kernel(N, dt)
        if fn is None:
            print(f"  RLS {dt}: no compiled kernel ({ckernel.unavailable(N, dt)})")
            continue
        S0 = (torch.eye(N + 1, dtype=dt) * 10.0).repeat(S, 1, 1)
        w = torch.randn((S, k, N), generator=g).to(dt)
        y = torch.randn((S, k), generator=g).to(dt)
        state = [None]

        def fresh():
            state[0] = S0.clone()
        t, out = _median(lambda: fn(state[0], w, y, w, [1.0] * k, 0.999), args.repeats, fresh)
        row(f"RLS block, {str(dt)[6:]}", t / k, S * 2 * (N + 1) ** 2, dt.itemsize,
            "per realisation-frame", _digest(state[0], out))
        frames = getattr(ckernel, "rls_frames_kernel", lambda *a: None)(N, dt)
        if frames is None:
            continue
        # the engine's path: each filter's regressor rows gathered from the padded frames
        s, Q, d = 3, 5, 2
        F = torch.zeros((1, Q - 1 + d + k, n + s - 1, n + s - 1), dtype=dt)
        F[:, :, 1:1 + n, 1:1 + n] = torch.randn((1, Q - 1 + d + k, n, n), generator=g).to(dt)
        t, out = _median(lambda: frames(state[0], F, y, 0, s, Q, d, [1.0] * k, 0.999),
                         args.repeats, fresh)
        row(f"RLS from the frames, {str(dt)[6:]}", t / k, S * 2 * (N + 1) ** 2, dt.itemsize,
            "per realisation-frame", _digest(state[0], out))

    lay = lm.LagLayout(3, 5, 2)
    m = n + 2 * lay.pad
    T = 200
    F = torch.zeros((1, T, m, m), dtype=torch.float64)
    F[:, :, lay.pad:lay.pad + n, lay.pad:lay.pad + n] = torch.randn(
        (1, T, n, n), generator=g, dtype=torch.float64)
    K = lay.combos.shape[0]
    G = torch.zeros((1, K, n, n), dtype=torch.float64)
    lm.lag_sums(lay, F, G, 20, T)
    block = F[:, :lay.kept + k].contiguous()

    def sums():
        acc = torch.zeros((1, K, n, n), dtype=torch.float64)
        lm.lag_sums(lay, block, acc, lay.kept, lay.kept + k)
        return acc
    t, acc = _median(sums, args.repeats)
    row("lagged sums (143 per point)", t / k, S * K, 8, "per realisation-frame", _digest(acc))

    D = lay.kept
    start, end = F[:, 20 - D:20].contiguous(), F[:, T - D:T].contiguous()
    # the structurally available taps (inside the square grid), as the predictors pass them
    yy, xx = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    act = torch.stack([((yy + oy >= 0) & (yy + oy < n) & (xx + ox >= 0) & (xx + ox < n))
                       .reshape(-1) for _, oy, ox in lay.taps], 1).to(torch.float64)
    train_madds = S * (N ** 3 / 3 + 3 * N * N)
    if hasattr(lm, "window_planes"):
        t, planes = _median(lambda: lm.window_planes(lay, G, start, end, n), args.repeats)
        row("training: edge planes", t,
            S * lay.K_C * sum(2 * (lay.d + q) for q in range(lay.Q)), 8, "per realisation",
            _digest(planes[0]))
        t, a = _median(lambda: lm.solve_window(lay, G, start, end, n, 1e-10, act),
                       args.repeats)
        row("training: planes + certified solves", t, train_madds, 8, "per realisation",
            _digest(a))
    else:
        t, a = _median(lambda: lm.solve_window(lay, G, start, end, n, 1e-10, act),
                       args.repeats)
        row("training: moments + certified solves", t, train_madds, 8, "per realisation",
            _digest(a))

    A = torch.randn((1, N, n, n), generator=g, dtype=torch.float64)
    t, out = _median(lambda: framekernels.apply_frames(F, A, lay.pad, 3, 5, 40, k),
                     args.repeats)
    row("predictions from the frames", t / k, S * N, 8, "per realisation-frame", _digest(out))
    coef = torch.randn((1, k, N), generator=g, dtype=torch.float64)
    t, out = _median(lambda: framekernels.stencil(F, coef, lay.pad, 3, 5, 40, k), args.repeats)
    row("ideal's stencil", t / k, S * N, 8, "per realisation-frame", _digest(out))

    E, Km = 10, 74
    Z = torch.randn((E, Km, Km), generator=g, dtype=torch.complex64)
    B = torch.randn((E, 2 * Km, n), generator=g)
    t, out = _median(lambda: framekernels.gemm_complex(Z, B), args.repeats)
    row("spectral product (complex, 10 x 148^2 x 74)", t, E * (2 * Km) ** 2 * n, 4,
        "per call", _digest(out))
    A32 = torch.randn((E, 2 * Km, Km), generator=g)
    B32 = torch.randn((E, Km, n), generator=g)
    t, out = _median(lambda: framekernels.gemm(A32, B32), args.repeats)
    row("spectral product (real, 10 x 148 x 74 x 74)", t, E * 2 * Km * Km * n, 4, "per call",
        _digest(out))


if __name__ == "__main__":
    main()
