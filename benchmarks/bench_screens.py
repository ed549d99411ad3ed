"""Screens benchmark: mcengine vs hcipy's InfiniteAtmosphericLayer, speed and fidelity.

Prints, in one run, ms per realisation-frame and D(2 ms)/theory at 12 m/s, L0 = 24 m, for
  * mcengine (R = 10, 74 x 74): per-frame cost, and cost amortised over a 5 s run including
    the strip generation;
  * hcipy at 74 x 74 pixels (0.5 m, the phase-point pitch) and at 4x oversampling (296 x 296).
Target: mcengine >= 20x hcipy's 74 x 74 throughput while D(2 ms)/theory stays at 1.

Usage: python benchmarks/bench_screens.py [--frames 5000] [--repeats 3]
"""
import argparse
import statistics
import time

import torch

from mcengine.turbulence import PhaseScreens, von_karman_structure_function

R0, L0, V = 0.769, 24.0, 12.0


def d2ms_ratio(phi):
    d = float(((phi[:, 2:] - phi[:, :-2]) ** 2).mean())
    return d / von_karman_structure_function(2 * V * 1e-3, R0, L0)


def bench_mcengine(frames, repeats, R=10):
    per_frame, amortised, ratio = [], [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        s = PhaseScreens(n=74, r0=R0, L0=L0, realisations=R, seed=0, duration=frames / 1000,
                         max_speed=V)
        t1 = time.perf_counter()
        out = []
        for _ in range(frames // 100):
            out.append(s.steps(torch.full((R, 100), V))[:, :, ::4, ::4].clone())
        t2 = time.perf_counter()
        per_frame.append((t2 - t1) / (frames * R) * 1e3)
        amortised.append((t2 - t0) / (frames * R) * 1e3)
        ratio = d2ms_ratio(torch.cat(out, 1))
    return statistics.median(per_frame), statistics.median(amortised), ratio


def bench_hcipy(frames, repeats, oversampling, R=2):
    times, ratio = [], None
    for _ in range(repeats):
        s = PhaseScreens(n=74, r0=R0, L0=L0, realisations=R, seed=0, backend="hcipy",
                         oversampling=oversampling)
        s.steps(torch.full((R, 1), V))
        t0 = time.perf_counter()
        phi = s.steps(torch.full((R, frames), V))
        times.append((time.perf_counter() - t0) / (frames * R) * 1e3)
        ratio = d2ms_ratio(phi)
    return statistics.median(times), ratio


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5000)
    ap.add_argument("--hcipy-frames", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(2)
    mc_frame, mc_amort, mc_ratio = bench_mcengine(args.frames, args.repeats)
    h1, h1_ratio = bench_hcipy(args.hcipy_frames, args.repeats, 1)
    h4, h4_ratio = bench_hcipy(max(20, args.hcipy_frames // 8), max(1, args.repeats - 1), 4)
    print(f"{'simulator':<38}{'ms/realisation-frame':>22}{'D(2 ms)/theory':>16}")
    print(f"{'mcengine strip, per frame (R=10)':<38}{mc_frame:>22.4f}{mc_ratio:>16.3f}")
    print(f"{'mcengine strip, 5 s run incl. setup':<38}{mc_amort:>22.4f}{mc_ratio:>16.3f}")
    print(f"{'hcipy layer 74x74 (0.5 m pixels)':<38}{h1:>22.4f}{h1_ratio:>16.3f}")
    print(f"{'hcipy layer 296x296 (4x oversampled)':<38}{h4:>22.4f}{h4_ratio:>16.3f}")
    print(f"throughput vs hcipy 74x74: {h1 / mc_frame:.0f}x per frame, "
          f"{h1 / mc_amort:.1f}x including setup (target >= 20x)")


if __name__ == "__main__":
    main()
