"""Per-frame cost of the pooled shift-invariant predictor vs per-point forgetting RLS.

Both run s3t5 on 74 x 74 points through the same Predictor interface (regressor building
included), measured side by side in one run: RLS frame by frame (block = 1) and with the
exact block update (block = 16, the engine's default; the compiled RLS kernel where a C compiler
builds it, and the torch block update beside it), pooled solving every frame and every 10
frames, scheduled.
Target: pooled <= 1/5 of the per-point forgetting RLS of the same order.

Usage: python benchmarks/bench_pooled.py [--realisations 1 6] [--frames 40] [--repeats 3]
"""
import argparse
import statistics
import time

import torch

from mcengine._alloc import keep_freed_memory
from mcengine.predictors import PredictorContext, build_predictor
from mcengine.config import PredictorConfig
from mcengine.turbulence import PhaseGrid


def per_frame_ms(kind, params, R, block, frames, repeats, dtype=torch.float64, kernel="auto"):
    ctx = PredictorContext(grid=PhaseGrid(n=74), realisations=R, noise_variance=0.53,
                           block=block, dtype=dtype, kernel=kernel)
    pred = build_predictor(PredictorConfig("p", kind, 3, 5, params), ctx)
    g = torch.Generator().manual_seed(0)
    M = torch.randn((R, frames, 74, 74), generator=g, dtype=dtype)
    pred.step_block(M[:, :10])  # past the zero-order-hold start-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        pred.step_block(M)
        times.append((time.perf_counter() - t0) / frames * 1e3)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--realisations", type=int, nargs="+", default=[1, 6])
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    # as the engine runs (run_chunk): freed large blocks stay in the heap, no page faults
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    block = 16
    rows = [("rls λ=0.999, frame by frame", "rls", {"forgetting": 0.999}, 1, "auto"),
            (f"rls λ=0.999, block of {block}", "rls", {"forgetting": 0.999}, block, "auto"),
            (f"rls, block of {block}, torch kernel", "rls", {"forgetting": 0.999}, block,
             "torch"),
            ("pooled, solve every frame", "pooled", {"forgetting": 0.95}, block, "auto"),
            ("pooled, solve every 10 frames", "pooled", {"forgetting": 0.95, "solve_every": 10},
             block, "auto"),
            ("scheduled, estimate every frame", "scheduled", {"forgetting": 0.95}, block, "auto")]
    for R in args.realisations:
        print(f"\nR = {R} (B = {5476 * R} filters for the per-point kinds), s3t5, float64")
        res = {label: per_frame_ms(k, p, R, b, args.frames, args.repeats, kernel=kern)
               for label, k, p, b, kern in rows}
        base_f, base_b = res[rows[0][0]], res[rows[1][0]]
        print(f"{'predictor':<34}{'ms/frame':>10}{'/ rls frame':>13}{'/ rls block':>13}")
        for label, ms in res.items():
            print(f"{label:<34}{ms:>10.2f}{ms / base_f:>13.3f}{ms / base_b:>13.3f}")


if __name__ == "__main__":
    main()
