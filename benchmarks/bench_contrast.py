"""What ``outputs.contrast`` adds to a paper-scale run, and what sub-sampling frames does to it.

The Table 2 predictors (classical s1t1, reset batch, forgetting RLS and ideal s3t5) on the full
74 x 74 grid at 10 m/s, the paper's noise, R realisations: the steady-state milliseconds per
realisation-frame of the frame loop (from the fourth block on, as bench_kinds.py) without the
halo, and with it on every k-th frame together with the time spent in the halo inside that same
run (so that a shared host's load moves both alike): the halo's added fraction. Then, on the
same realisations (common random numbers), the contrast of every k-th frame against that of
every frame: the band means' relative difference per realisation beside their spread across
realisations. Run it beside nothing else.

    python benchmarks/bench_contrast.py [--n 74] [--threads 1] [--every 1 10] [--R 2]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))

from mcengine._alloc import keep_freed_memory  # noqa: E402
from mcengine.config import parse_config  # noqa: E402
from mcengine.engine import run_chunk  # noqa: E402
from mcengine.plan import build_plan  # noqa: E402

PREDICTORS = [
    {"name": "classical", "kind": "batch", "spatial": 1, "temporal": 1, "train": 0.05},
    # table2's solves (at the end of training, then every reset) scaled into a short run
    {"name": "batch", "kind": "reset_batch", "spatial": 3, "temporal": 5, "train": 0.1,
     "reset_every": 1.0},
    {"name": "forgetting", "kind": "rls", "spatial": 3, "temporal": 5, "forgetting": 0.999},
    {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 5},
]


def _case(n, R, duration, threads, contrast):
    doc = {"name": "bench", "system": {"n": n, "noise_ratio": 0.02},
           "wind": {"model": "constant", "speed": 10.0, "duration": duration},
           "ensemble": {"realisations": R, "seed": 3}, "predictors": PREDICTORS,
           # after the batch's training and the worst of the RLS start-up: a halo averaged
           # over a transient depends on which frames are kept
           "analysis": {"window": [0.2, duration], "reference": "ideal"},
           "outputs": {"figures": False, "contrast": contrast},
           "runtime": {"threads": threads, "progress": False}}
    return build_plan(parse_config(doc)).cases[0]


def _timed(case, R):
    """ms per realisation-frame of the steady-state loop and of the halo inside it (timed in
    the same run, so a shared host's load moves both alike), and run_chunk's arrays."""
    from mcengine import contrast

    marks, spent = [], [0.0]
    add = contrast.HaloAccumulator.add

    def timed_add(self, *a):
        t = time.perf_counter()
        add(self, *a)
        if len(marks) >= 4:
            spent[0] += time.perf_counter() - t

    contrast.HaloAccumulator.add = timed_add
    try:
        out = run_chunk(case, tuple(range(R)),
                        progress=lambda k: marks.append((time.perf_counter(), k)))
    finally:
        contrast.HaloAccumulator.add = add
    frames = sum(k for _, k in marks[4:]) * R
    return (1e3 * (marks[-1][0] - marks[3][0]) / frames, 1e3 * spent[0] / frames, out)


def _bands(halo, n, pad):
    from mcengine.contrast import profiles
    lo, hi = np.array([2.0, 5.0, 10.0, 20.0]), np.array([5.0, 10.0, 20.0, n / 2])
    return (lo, hi), profiles(halo, n, pad, (lo + hi) / 2, width=hi - lo)["contrast"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=74)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--R", type=int, default=2)
    ap.add_argument("--duration", type=float, default=0.6)
    ap.add_argument("--every", type=int, nargs="+", default=[1, 10])
    ap.add_argument("--pad", type=int, default=2)
    args = ap.parse_args(argv)
    keep_freed_memory()                       # as the CLI runs
    n, R, P = args.n, args.R, len(PREDICTORS)
    base, _, _ = _timed(_case(n, R, args.duration, args.threads, None), R)
    print(f"{n} x {n}, R = {R}, {P} predictors, {args.threads} thread(s), pad {args.pad}")
    print(f"  no halo (a separate run):  {base:7.2f} ms per realisation-frame")
    halos = {}
    for k in args.every:
        t, h, out = _timed(_case(n, R, args.duration, args.threads,
                                 {"every": k, "pad": args.pad}), R)
        halos[k] = out["contrast_halo"]                  # (P, R, N, N)
        print(f"  halo every {k:3d}: loop {t:7.2f} ms per realisation-frame, of which the halo "
              f"{h:6.3f} = +{100 * h / (t - h):5.1f} % of the rest ({h * k / P:5.2f} ms per "
              f"predictor-frame it is computed)")
    if 1 in halos and len(halos) > 1:
        (lo, hi), ref = _bands(halos[1], n, args.pad)               # (P, R, S)
        for k, h in halos.items():
            if k == 1:
                continue
            _, sub = _bands(h, n, args.pad)
            diff = np.abs(sub / ref - 1).max(axis=1)                # (P, S)
            spread = (ref.std(axis=1, ddof=1) / ref.mean(axis=1)) if R > 1 \
                else np.full(diff.shape, np.nan)
            print(f"  every {k} against every frame, band means: largest relative difference "
                  f"over realisations / spread across realisations, per predictor")
            bands = "  ".join(f"{a:.0f}-{b:.0f}" for a, b in zip(lo, hi))
            print(f"    {'':12s} {bands} lambda/D")
            for p, d, s in zip(PREDICTORS, diff, spread):
                cells = "  ".join(f"{100 * x:4.1f}/{100 * y:4.1f}%" for x, y in zip(d, s))
                print(f"    {p['name']:12s} {cells}")


if __name__ == "__main__":
    main()
