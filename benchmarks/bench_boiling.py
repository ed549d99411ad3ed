"""Boiling's per-frame cost against frozen spectral screens at 74 × 74 (issue: ≤ 1.5×).

Both generators run in the same process, interleaved, on the same mode grid (L0 = 24 m, 4
modes per octave, k_max = 2000 m⁻¹: 17 689 modes), blocks of 16 frames at 12 m/s and 30°; the
figure is the median over repeats of the time per realisation-frame. Also prints the plan's
memory model for both (spectral_memory).

    python benchmarks/bench_boiling.py [--realisations 4] [--repeats 7] [--threads 1]
"""
import argparse
import statistics
import time

import torch

from mcengine.turbulence.spectral import SpectralScreens, spectral_memory


def per_frame(screens, R, block, repeats):
    v = torch.full((R, block), 12.0)
    screens.steps(v)                                  # warm-up (first-call allocations)
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        screens.steps(v)
        out.append((time.perf_counter() - t) / (R * block))
    return out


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
    tf, tb = [], []
    for _ in range(a.repeats):                        # interleaved: load drifts hit both
        tf += per_frame(frozen, R, a.block, 1)
        tb += per_frame(boiling, R, a.block, 1)
    mf, mb = statistics.median(tf), statistics.median(tb)
    print(f"n = {a.n}, modes = {frozen.modes}, R = {R}, block = {a.block}, threads = {a.threads}")
    print(f"frozen spectral : {mf * 1e3:.3f} ms per realisation-frame (median of {len(tf)})")
    print(f"boiling spectral: {mb * 1e3:.3f} ms per realisation-frame (median of {len(tb)})")
    print(f"ratio           : {mb / mf:.2f} (goal <= 1.5)")
    for b in (False, True):
        m = spectral_memory(a.n, 24.0, 1, block=a.block, boiling=b)
        print(f"plan memory per realisation, {'boiling' if b else 'frozen '}: {m / 2**20:.2f} MiB")


if __name__ == "__main__":
    main()
