"""Screens benchmark: mcengine vs hcipy's InfiniteAtmosphericLayer, speed and fidelity.

Prints, in one run, ms per realisation-frame and D(2 ms)/theory at 12 m/s, L0 = 24 m, for
  * mcengine (R = 10, 74 x 74): per-frame cost, and cost amortised over a 5 s run including
    the strip generation;
  * hcipy at 74 x 74 pixels (0.5 m, the phase-point pitch) and at 4x oversampling (296 x 296).
Target: mcengine >= 20x hcipy's 74 x 74 throughput while D(2 ms)/theory stays at 1.

``--atmosphere`` adds the rows of issue 15 in the same run (ms per realisation-frame, 74 x 74,
R = 10, frames in blocks of 16 as the engine streams them): one layer at 0 deg (strip) and at
30 deg (spectral sum), three layers with different directions, a turning wind, and hcipy's
MultiLayerAtmosphere with three InfiniteAtmosphericLayers (74 x 74 pixels) for comparison.
``--blas`` adds, for each spectral row, the same frames from ``torch.bmm`` (the path taken
without a C compiler) in the same run; ``--threads 1`` is how the peers were compared
(issue 23: every generator single-threaded).

Usage: python benchmarks/bench_screens.py [--frames 5000] [--repeats 3] [--atmosphere]
    [--blas] [--threads 2]
"""
import argparse
import statistics
import time

import torch

from mcengine._alloc import keep_freed_memory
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


def bench_atmosphere(frames, repeats, R=10, block=16, blas=False):
    """Rows of issue 15: (label, ms per realisation-frame, D(2 ms)/theory or None)."""
    from mcengine.turbulence import LayeredScreens, rotated, spectral

    rows = []
    real_kernels, real_product = spectral._kernels, rotated._product
    fr = (0.5, 0.3, 0.2)
    layered_theory = sum(von_karman_structure_function(v * 2e-3, R0 * f ** -0.6, L0)
                         for f, v in zip(fr, (12.0, 8.0, 20.0)))

    def timed(make, step, theory, bmm=False):
        spectral._kernels = (lambda: None) if bmm else real_kernels
        rotated._product = torch.bmm if bmm else real_product
        try:
            return _timed(make, step, theory)
        finally:
            spectral._kernels, rotated._product = real_kernels, real_product

    def _timed(make, step, theory):
        best, ratio = [], None
        for _ in range(repeats):
            s = make()
            out = []
            t0 = time.perf_counter()
            for i in range(0, frames, block):
                out.append(step(s, i)[:, :, ::4, ::4].clone())
            best.append((time.perf_counter() - t0) / (frames * R) * 1e3)
            phi = torch.cat(out, 1)
            ratio = float(((phi[:, 2:] - phi[:, :-2]) ** 2).mean()) / theory
        return statistics.median(best), ratio

    d12 = von_karman_structure_function(2 * V * 1e-3, R0, L0)
    const = torch.full((R, block), V)
    def both(label, make, step, theory, spectral_sum=True):
        rows.append((label, *timed(make, step, theory)))
        if blas and spectral_sum:
            rows.append((label + " torch.bmm", *timed(make, step, theory, bmm=True)))

    for label, theta, method in (("1 layer, 0 deg (strip)", 0.0, "auto"),
                                 ("1 layer, 30 deg (rotated)", 30.0, "auto"),
                                 ("1 layer, 30 deg (spectral, axis grid)", 30.0, "spectral")):
        both(label, lambda: PhaseScreens(n=74, r0=R0, L0=L0, realisations=R, seed=0,
                                         wind_direction=theta, duration=frames / 1000,
                                         max_speed=V, dtype=torch.float32, method=method),
             lambda s, i: s.steps(const), d12, spectral_sum=theta != 0.0)
    turn = torch.clamp(torch.arange(frames, dtype=torch.float64) / frames, 0, 1) * 90.0
    both("1 layer, turning 0->90 deg (spectral)",
         lambda: PhaseScreens(n=74, r0=R0, L0=L0, realisations=R, seed=0, method="spectral",
                              dtype=torch.float32),
         lambda s, i: s.steps(const, turn[None, i:i + block].expand(R, block)), d12)
    v3 = torch.tensor([12.0, 8.0, 20.0])[None, :, None].expand(R, 3, block)
    for label, method in (("3 layers, 10/60/135 deg (rotated)", "auto"),
                          ("3 layers, 10/60/135 deg (spectral, axis grid)", "spectral")):
        both(label, lambda: LayeredScreens(n=74, r0=R0, L0=L0, realisations=R, seed=0,
                                           fractions=fr, wind_direction=(10.0, 60.0, 135.0),
                                           dtype=torch.float32, method=method),
             lambda s, i: s.steps(v3), layered_theory)
    rows.append(("hcipy layer 74x74, 1 layer 0 deg", *bench_hcipy(max(20, frames // 25), repeats,
                                                                 1)))
    rows.append(("hcipy MultiLayerAtmosphere, 3 layers 74x74", *bench_hcipy_layers(
        max(20, frames // 25), repeats, fr, layered_theory)))
    return rows


def bench_hcipy_layers(frames, repeats, fractions, theory, R=1):
    """hcipy's MultiLayerAtmosphere (3 infinite layers, 74 x 74 pixels at 0.5 m), phase_for."""
    import hcipy
    import numpy as np

    grid = hcipy.make_pupil_grid(74, 74 * 0.5)
    wl = 500e-9
    cn2 = hcipy.Cn_squared_from_fried_parameter(R0, wl)
    vel = [(12.0, 10.0), (8.0, 60.0), (20.0, 135.0)]
    times, ratio = [], None
    for _ in range(repeats):
        layers = [hcipy.InfiniteAtmosphericLayer(
            grid, f * cn2, L0, velocity=v * np.array([np.cos(np.radians(a)), np.sin(np.radians(a))]))
            for f, (v, a) in zip(fractions, vel)]
        atm = hcipy.MultiLayerAtmosphere(layers)
        out = []
        t0 = time.perf_counter()
        for k in range(frames):
            atm.evolve_until(k * 1e-3)
            out.append(np.asarray(atm.phase_for(wl)).reshape(74, 74)[::4, ::4].copy())
        times.append((time.perf_counter() - t0) / frames * 1e3)
        phi = torch.as_tensor(np.stack(out))
        ratio = float(((phi[2:] - phi[:-2]) ** 2).mean()) / theory
    return statistics.median(times), ratio


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5000)
    ap.add_argument("--hcipy-frames", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--atmosphere", action="store_true", help="issue 15 rows (layers, angles)")
    ap.add_argument("--only-atmosphere", action="store_true", help="just those rows")
    ap.add_argument("--blas", action="store_true", help="spectral rows from torch.bmm too")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    keep_freed_memory()                 # as a run does (the engine's allocation settings)
    torch.set_num_threads(args.threads)
    if args.atmosphere or args.only_atmosphere:
        rows = bench_atmosphere(args.frames, args.repeats, blas=args.blas)
        print(f"{'atmosphere (R=10 mcengine, 74x74)':<44}{'ms/realisation-frame':>22}"
              f"{'D(2 ms)/theory':>16}")
        for label, ms, ratio in rows:
            print(f"{label:<44}{ms:>22.4f}{ratio:>16.3f}")
        base, hc1, hc3 = rows[0][1], rows[-2][1], rows[-1][1]
        for label, ms, _ in rows[1:-2]:
            if label.endswith("torch.bmm"):
                fast = next(m for lab, m, _ in rows if lab == label[:-len(" torch.bmm")])
                print(f"{label}: {ms / fast:.2f}x the fixed-order products' time")
                continue
            layers = 3 if label.startswith("3 layers") else 1
            print(f"{label}: {ms / base / layers:.1f}x the strip per layer, "
                  f"{(hc3 if layers == 3 else hc1) / ms:.1f}x faster than hcipy's "
                  f"{layers}-layer atmosphere")
        if args.only_atmosphere:
            return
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
