"""Cost of each predictor kind in the frame loop, beside the run plan's time model.

One predictor at a time on the full grid (74 x 74 by default), R = 2 realisations, 250 frames
of a constant 10 m/s wind, two threads: the steady-state milliseconds per realisation-frame
(from the fourth block on, so set-up and the first trainings are left out), and what
``mcengine.plan`` estimates for the same run. The plan's per-kind constants come from this
script on a quiet host; run it beside nothing else: on two shared cores torch's worker threads
spin against another process's and every figure grows many times.

    python benchmarks/bench_kinds.py [--n 74] [--threads 2] [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))

from mcengine._alloc import keep_freed_memory  # noqa: E402
from mcengine.config import parse_config  # noqa: E402
from mcengine.engine import run_chunk  # noqa: E402
from mcengine.plan import build_plan  # noqa: E402

KINDS = {
    "analytic s1t1 (the loop alone)": {"kind": "analytic", "spatial": 1, "temporal": 1},
    "classical s1t1": {"kind": "classical", "spatial": 1, "temporal": 1, "train": 0.05},
    "batch s3t5": {"kind": "batch", "spatial": 3, "temporal": 5, "train": 0.1},
    "reset_batch s3t5": {"kind": "reset_batch", "spatial": 3, "temporal": 5, "train": 0.1,
                         "reset_every": 0.1},
    "rls s3t5": {"kind": "rls", "spatial": 3, "temporal": 5, "forgetting": 0.999},
    "pooled s3t5": {"kind": "pooled", "spatial": 3, "temporal": 5},
    "scheduled s3t5": {"kind": "scheduled", "spatial": 3, "temporal": 5},
    "ideal s3t5": {"kind": "ideal", "spatial": 3, "temporal": 5},
    "analytic s3t5": {"kind": "analytic", "spatial": 3, "temporal": 5},
    "hold": {"kind": "hold"},
    "integrator, gain 0.4": {"kind": "integrator", "gain": 0.4},
    # a search longer than the run: every frame runs the bank of candidate loops
    "integrator, auto (searching)": {"kind": "integrator", "gain": "auto", "train": 1.0},
}


def _ms_per_realisation_frame(case, R):
    marks = []
    run_chunk(case, tuple(range(R)), progress=lambda k: marks.append((time.perf_counter(), k)))
    frames = sum(k for _, k in marks[4:])
    return 1e3 * (marks[-1][0] - marks[3][0]) / frames / R


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=74)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    keep_freed_memory()                       # as the CLI runs
    R = 2
    print(f"ms per realisation-frame, {args.n} x {args.n}, R = {R}, {args.threads} thread(s), "
          f"median of {args.repeats}")
    for label, entry in KINDS.items():
        doc = {"name": "k", "system": {"n": args.n},
               "wind": {"model": "constant", "speed": 10.0, "duration": 0.25},
               "ensemble": {"realisations": R}, "analysis": {"window": [0.0, 0.25]},
               "predictors": [{"name": "p", **entry}],
               "runtime": {"threads": args.threads, "progress": False}}
        case = build_plan(parse_config(doc)).cases[0]
        ms = statistics.median(_ms_per_realisation_frame(case, R) for _ in range(args.repeats))
        model = 1e3 * case.resources.seconds / (R * case.frames)
        print(f"  {label:32s} measured {ms:6.2f}   plan {model:6.2f}   plan/measured "
              f"{model / ms:4.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
