"""Benchmark: ARTFIMA-driven wind for 1000 realisations × 30 s at 1 kHz.

Times ``wind_series`` (model ``artfima``, the paper's Eq. 3 at 20 Hz: exact circulant-
embedding draws, one seeded generator per realisation, reflection, linear interpolation to
the loop rate → a (1000, 30000) float64 tensor) and, in the same run, a plain
``numpy.fft.rfft`` of a (1000, 30000) float64 array. Prints the medians of the repeats and
their ratio (target ≤ 3).

Usage: ``python benchmarks/bench_wind.py [--repeats 7] [--realisations 1000]``
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--realisations", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    args = ap.parse_args(argv)

    from mcengine.wind import wind_series

    R, T = args.realisations, int(round(args.seconds * args.rate))
    wind = {"model": "artfima", "mean": 10.0, "std": 2.0}
    keys = [(0, 0, r) for r in range(R)]

    t0 = time.perf_counter()
    v = wind_series(wind, args.rate, T, keys)
    cold = time.perf_counter() - t0
    assert v.shape == (R, T) and float(v.min()) >= 0

    x = np.random.default_rng(0).standard_normal((R, T))
    np.fft.rfft(x, axis=-1)
    t_wind, t_fft = [], []
    for _ in range(args.repeats):
        # interleaved so that load from other processes hits both alike
        t0 = time.perf_counter()
        wind_series(wind, args.rate, T, keys)
        t_wind.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        np.fft.rfft(x, axis=-1)
        t_fft.append(time.perf_counter() - t0)
    mw, mf = statistics.median(t_wind), statistics.median(t_fft)
    ratios = [a / b for a, b in zip(t_wind, t_fft)]
    print(f"wind_series artfima {R} x {args.seconds:g} s at {args.rate:g} Hz "
          f"({R} x {T} float64, torch {torch.__version__}, threads {torch.get_num_threads()})")
    print(f"  first call (embedding eigenvalues not yet cached): {cold:.3f} s")
    print(f"  wind_series median of {args.repeats}: {mw:.3f} s  (min {min(t_wind):.3f})")
    print(f"  numpy rfft ({R}, {T}) median:        {mf:.3f} s  (min {min(t_fft):.3f})")
    print(f"  ratio of medians: {mw / mf:.2f}x   median per-repeat ratio: "
          f"{statistics.median(ratios):.2f}x   (target <= 3x)")


if __name__ == "__main__":
    main()
