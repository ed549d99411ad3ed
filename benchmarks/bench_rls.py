"""Benchmark of the batched RLS: frame-by-frame and block updates against the memory roofline.

Prints, in one run (medians of repeats):

(a) ms per frame for B = 5476 × R filters (R = 1 and 6; the paper's 74 × 74 points), n = 45
    (s3t5), float32 and float64, frame by frame (update + predict) and in exact blocks of k;
(b) that time relative to a same-run ``torch`` copy of P (read + write of every P once: the
    frame-by-frame roofline; frame-by-frame RLS has to read P twice and write it once, so
    2/3 ≈ 67 % is its ceiling); for blocks, the multiple of the roofline per frame;
(c) the same work through padasip's ``FilterRLS`` on a subset of filters, scaled to B;
(d) peak resident memory of the process after each configuration, and the state size.

Both CPU kernels of :class:`~mcengine.predictors.RLS` run side by side on the same filters:
``torch`` (operators: the frame update, and the exact block update with a k × k Cholesky) and
``compiled`` (the frame recursion with each filter's state in cache, C, built on first use);
the last lines give their same-run time ratios.

Run: ``python benchmarks/bench_rls.py [--threads N] [--block K] [--repeats N] [--device cuda]``.
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time

import numpy as np
import torch

from mcengine._alloc import keep_freed_memory
from mcengine.predictors import RLS
from mcengine.predictors.ckernel import kernel_status

POINTS, N_REG = 74 * 74, 45
KERNELS = ("torch", "compiled")


def _median_ms(fn, repeats, sync):
    times = []
    for _ in range(repeats):
        sync()
        t = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def _peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _padasip_ms_per_filter_frame(lam, filters=8, frames=60, repeats=5):
    """padasip FilterRLS: one Python object per filter, one adapt() per frame (median of
    ``repeats`` timings: a single 10 ms timing on a shared host can be twice too slow)."""
    import padasip as pa

    rng = np.random.default_rng(0)
    x = rng.standard_normal((filters, frames, N_REG))
    d = rng.standard_normal((filters, frames))
    times = []
    for _ in range(repeats):
        objs = [pa.filters.FilterRLS(N_REG, mu=lam, eps=1e-3, w="zeros") for _ in range(filters)]
        t = time.perf_counter()
        for f in range(filters):
            for j in range(frames):
                objs[f].adapt(d[f, j], x[f, j])
                objs[f].predict(x[f, j])
        times.append(1e3 * (time.perf_counter() - t) / (filters * frames))
    return statistics.median(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--block", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--realisations", type=int, nargs="+", default=[1, 6])
    args = ap.parse_args(argv)
    # as the engine runs (run_chunk): freed large blocks stay in the heap, no page faults
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    sync = (lambda: torch.cuda.synchronize()) if dev.type == "cuda" else (lambda: None)
    lam, k = 0.999, args.block
    print(f"bench_rls: n = {N_REG}, λ = {lam}, block k = {k}, threads = {args.threads}, "
          f"device = {dev}, torch {torch.__version__}, medians of {args.repeats}")
    print(f"kernels: torch, and compiled = {kernel_status(N_REG, torch.float64)}")
    pad = _padasip_ms_per_filter_frame(lam)
    print(f"(c) padasip FilterRLS: {pad * 1e3:.1f} µs per filter-frame (8 filters × 60 frames, "
          f"float64, median of 5), scaled below to B filters")
    hdr = (f"{'R':>2} {'B':>6} {'dtype':>8} {'kernel':>8} {'P MB':>7} | {'copy ms':>8} | {'frame ms':>9} "
           f"{'%roof':>6} | {'block ms/fr':>11} {'x roof':>7} | {'padasip ms':>11} "
           f"{'x frame':>8} {'x block':>8} | {'peak MB':>8}")
    print(hdr)
    print("-" * len(hdr))
    g = torch.Generator(device="cpu").manual_seed(0)
    rows = []
    for R in args.realisations:
        for dtype in (torch.float32, torch.float64):
            B = POINTS * R
            w = torch.randn(B, k + 1, N_REG, generator=g).to(dev, dtype)
            y = torch.randn(B, k, generator=g).to(dev, dtype)
            # warmup=0: time the steady-state float32 path (not the float64 start-up frames)
            filters = {kern: RLS(B, N_REG, lam, 1e3, dtype, dev, warmup=0, kernel=kern)
                       for kern in KERNELS}
            for rls in filters.values():
                rls.run_block(w[:, :k], y, w[:, 1:])       # a realistic (non-diagonal) P
            # the roofline copies a contiguous (B, n, n) tensor of P's size (the filter's state
            # borders P with a, (B, n + 1, n + 1), and streams all of it)
            src = filters["torch"]._P.contiguous()
            P_bytes = src.numel() * src.element_size()
            dst = torch.empty_like(src)

            def frame(rls):
                rls.update(w[:, 0], y[:, 0])
                rls.predict(w[:, 1])

            # Interleaved repeats (copy, then each kernel's frame and block, copy, …) so that
            # load from other processes on shared cores hits all alike; medians of each.
            t_copy, t_frame, t_block = [], {kern: [] for kern in filters}, {kern: [] for kern in filters}
            for _ in range(args.repeats):
                t_copy.append(_median_ms(lambda: dst.copy_(src), 1, sync))
                for kern, rls in filters.items():
                    t_frame[kern].append(_median_ms(lambda: frame(rls), 1, sync))
                    t_block[kern].append(_median_ms(
                        lambda: rls.run_block(w[:, :k], y, w[:, 1:]), 1, sync) / k)
            copy = statistics.median(t_copy)
            del dst, src
            scaled = pad * B
            peak = _peak_mb()
            for kern in filters:
                fr, blk = statistics.median(t_frame[kern]), statistics.median(t_block[kern])
                rows.append((R, B, dtype, kern, P_bytes, copy, fr, blk, scaled, peak))
                print(f"{R:>2} {B:>6} {str(dtype)[6:]:>8} {kern:>8} {P_bytes / 2**20:>7.0f} | "
                      f"{copy:>8.2f} | {fr:>9.2f} {100 * copy / fr:>5.0f}% | {blk:>11.2f} "
                      f"{copy / blk:>7.2f} | {scaled:>11.0f} {scaled / fr:>8.0f} "
                      f"{scaled / blk:>8.0f} | {peak:>8.0f}", flush=True)
            del filters, w, y
    print("(a) frame ms: update + predict of all B filters; block ms/fr: one exact block of "
          f"k = {k} frames divided by k")
    print("(b) %roof = copy / frame (target ≥ 60 %; torch's ceiling 67 %: it reads P twice, the "
          "compiled kernel once); x roof = copy / block-per-frame (target ≥ 2)")
    print("(d) peak MB: process peak RSS so far (monotone; configurations run smallest first)")
    by = {(r[0], r[2], r[3]): r for r in rows}
    for R, dtype, kern in by:
        if kern == "compiled":
            t, c = by[(R, dtype, "torch")], by[(R, dtype, kern)]
            print(f"compiled / torch, R = {R} {str(dtype)[6:]}: frame {c[6] / t[6]:.2f}, "
                  f"block {c[7] / t[7]:.2f} of the time")
    # issue 23's goal: float32 at least 1.6x faster than float64 (same run, same kernel)
    for R, dtype, kern in by:
        if dtype == torch.float32 and (R, torch.float64, kern) in by:
            s, d = by[(R, dtype, kern)], by[(R, torch.float64, kern)]
            print(f"float64 / float32, R = {R} {kern}: frame {d[6] / s[6]:.2f}, block "
                  f"{d[7] / s[7]:.2f} (goal >= 1.6)")
    print(f"load {os.getloadavg()[0]:.2f} (1 min)")
    return rows


if __name__ == "__main__":
    main(sys.argv[1:])
