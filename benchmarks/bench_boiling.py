"""Boiling's per-frame cost against frozen spectral screens at 74 × 74 (issue: ≤ 1.5×).

Both generators run in the same process, interleaved, on the same mode grid (L0 = 24 m, 4
modes per octave, k_max = 2000 m⁻¹: 17 689 modes), blocks of 16 frames at 12 m/s and 30°; the
figure is the median over repeats of the time per realisation-frame, wall clock and this
thread's CPU time (which leaves out the time other processes hold the core on a shared host;
memory-bandwidth contention still shows). Also prints the plan's memory model for both
(spectral_memory).

    python benchmarks/bench_boiling.py [--realisations 4] [--repeats 7] [--threads 1]
"""
import argparse
import statistics
import time

import torch

from mcengine.turbulence.spectral import SpectralScreens, spectral_memory


def per_frame(screens, R, block, repeats):
    """Wall and thread CPU seconds per realisation-frame of each repeat (lists)."""
    v = torch.full((R, block), 12.0)
    screens.steps(v)                                  # warm-up (first-call allocations)
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.thread_time()
        screens.steps(v)
        cpu.append((time.thread_time() - c) / (R * block))
        wall.append((time.perf_counter() - t) / (R * block))
    return wall, cpu


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=74)
    ap.add_argument("--realisations", type=int, default=4)
    ap.add_argument("--block", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    R, kw = a.realisations, dict(n=a.n, realisations=a.realisations, seed=1, wind_direction=30.0,
                                 dtype=torch.float32)
    frozen = SpectralScreens(**kw)
    boiling = SpectralScreens(boiling_timescale=0.1, boiling_exponent=2.0 / 3.0, **kw)
    tf, tb, cf, cb = [], [], [], []
    for _ in range(a.repeats):                        # interleaved: load drifts hit both
        w, c = per_frame(frozen, R, a.block, 1)
        tf, cf = tf + w, cf + c
        w, c = per_frame(boiling, R, a.block, 1)
        tb, cb = tb + w, cb + c
    mf, mb = statistics.median(tf), statistics.median(tb)
    print(f"n = {a.n}, modes = {frozen.modes}, R = {R}, block = {a.block}, threads = {a.threads}")
    print(f"frozen spectral : {mf * 1e3:.3f} ms per realisation-frame (median of {len(tf)})")
    print(f"boiling spectral: {mb * 1e3:.3f} ms per realisation-frame (median of {len(tb)})")
    print(f"ratio           : {mb / mf:.2f} (goal <= 1.5)")
    # thread CPU time leaves out the time other processes hold the core (a shared host)
    print(f"ratio, CPU time : {statistics.median(cb) / statistics.median(cf):.2f} "
          f"({statistics.median(cf) * 1e3:.3f} and {statistics.median(cb) * 1e3:.3f} ms)")
    for b in (False, True):
        m = spectral_memory(a.n, 24.0, 1, block=a.block, boiling=b)
        print(f"plan memory per realisation, {'boiling' if b else 'frozen '}: {m / 2**20:.2f} MiB")


if __name__ == "__main__":
    main()
