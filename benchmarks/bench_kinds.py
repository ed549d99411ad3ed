"""Cost of each predictor kind in the frame loop, beside the run plan's time model.

One predictor at a time on the full grid (74 x 74 by default), R = 2 realisations, 250 frames
of a constant 10 m/s wind, two threads: the steady-state milliseconds per realisation-frame
(from the fourth block on, so set-up and the first trainings are left out), and what
``mcengine.plan`` estimates for the same run. The plan's per-kind constants come from this
script on a quiet host; run it beside nothing else: on two shared cores torch's worker threads
spin against another process's and every figure grows many times.

``--baseline`` also times every kind with the compiled copies and products off (the regressor
gather of :func:`mcengine.predictors.regressors.regressor_block` and
:func:`mcengine.predictors.ckernel.matvec`: the torch paths, the same bits), interleaved with
the default runs in one process, and prints the same-run ratio. ``--dtypes float64 float32``
runs each kind in both precisions (same run) and prints float64 / float32; a float32 RLS runs
its first 10 n_reg frames in float64 (:class:`mcengine.predictors.RLS`), so compare it with
``--duration 0.75 --start 480``. The last column is issue 23's goal where it sets one.

``--device cuda`` runs the kinds there (the clock is read after ``torch.cuda.synchronize``
at each block's end, so it times the device's work, not the launches).

    python benchmarks/bench_kinds.py [--n 74] [--threads 2] [--repeats 3] [--baseline]
        [--dtypes float64 float32] [--duration 0.25] [--start 64] [--kinds rls batch ...]
        [--device cuda] [--realisations 2]
"""
from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))

from mcengine._alloc import keep_freed_memory  # noqa: E402
from mcengine._torch import torch  # noqa: E402
from mcengine.config import parse_config  # noqa: E402
from mcengine.engine import run_chunk  # noqa: E402
from mcengine.plan import build_plan  # noqa: E402
from mcengine.predictors import analytic, base, framekernels, regressors  # noqa: E402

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


#: issue 23's goals, ms per realisation-frame at 74², two threads
GOALS = {"analytic s1t1 (the loop alone)": 0.15, "hold": 0.15, "batch s3t5": 0.5,
         "reset_batch s3t5": 0.6, "rls s3t5": 1.0, "ideal s3t5": 0.3}


@contextlib.contextmanager
def torch_paths(on=True):
    """The regressor block and the batched matrix-vector products on their torch paths."""
    if not on:
        yield
        return
    saved = regressors._gathered_block, base.matvec, analytic.matvec, framekernels.lag_sums
    regressors._gathered_block = lambda *a, **k: None
    base.matvec = analytic.matvec = lambda *a, **k: None
    framekernels.lag_sums = lambda *a, **k: False
    try:
        yield
    finally:
        regressors._gathered_block, base.matvec, analytic.matvec, framekernels.lag_sums = saved


def _ms_per_realisation_frame(case, R, start=64, clock=time.perf_counter):
    """Steady-state ms per realisation-frame: from the first block that starts at or after
    frame ``start`` (set-up, the regressor fill and the first trainings left out)."""
    marks, done = [], [0]
    cuda = case.config.runtime.device == "cuda"

    def note(k):
        if cuda:
            torch.cuda.synchronize()
        done[0] += k
        marks.append((clock(), done[0]))

    run_chunk(case, tuple(range(R)), progress=note)
    first = next(i for i, (_, f) in enumerate(marks) if f >= start)
    frames = marks[-1][1] - marks[first][1]
    return 1e3 * (marks[-1][0] - marks[first][0]) / frames / R


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=74)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", action="store_true",
                    help="also time the torch paths (same run, interleaved)")
    ap.add_argument("--dtypes", nargs="+", default=["float64"], choices=["float64", "float32"])
    ap.add_argument("--duration", type=float, default=0.25, help="seconds simulated (1 kHz)")
    ap.add_argument("--start", type=int, default=64, help="first frame timed")
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                    help="cpu: the process's CPU time (all its threads), steadier than wall "
                         "time on a loaded host; with one thread it is the work a quiet host "
                         "would take as wall time")
    ap.add_argument("--kinds", nargs="+", default=None,
                    help="only the kinds whose label starts with one of these")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--realisations", type=int, default=2)
    args = ap.parse_args(argv)
    keep_freed_memory()                       # as the CLI runs
    R = args.realisations
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    kinds = {k: v for k, v in KINDS.items()
             if args.kinds is None or any(k.startswith(x) for x in args.kinds)}
    variants = [(dt, False) for dt in args.dtypes] + (
        [(dt, True) for dt in args.dtypes] if args.baseline else [])
    print(f"ms per realisation-frame, {args.n} x {args.n}, R = {R}, {args.threads} thread(s), "
          f"{args.device}"
          f"{' (' + torch.cuda.get_device_name() + ')' if args.device == 'cuda' else ''}, "
          f"median of {args.repeats}, frames {args.start}-{round(args.duration * 1e3)}, "
          f"{args.clock} time; load "
          f"{os.getloadavg()[0]:.2f}")
    rows = {}
    for label, entry in kinds.items():
        cases = {}
        for dt, _ in variants:
            doc = {"name": "k", "system": {"n": args.n},
                   "wind": {"model": "constant", "speed": 10.0, "duration": args.duration},
                   "ensemble": {"realisations": R}, "analysis": {"window": [0.0, args.duration]},
                   "predictors": [{"name": "p", **entry}],
                   "runtime": {"threads": args.threads, "progress": False, "dtype": dt,
                               "device": args.device}}
            cases[dt] = build_plan(parse_config(doc)).cases[0]
        times = {v: [] for v in variants}
        for _ in range(args.repeats):             # interleaved: load hits every variant alike
            for dt, old in variants:
                with torch_paths(old):
                    times[(dt, old)].append(_ms_per_realisation_frame(
                        cases[dt], R, args.start, clock))
        ms = {v: statistics.median(t) for v, t in times.items()}
        rows[label] = ms
        case = cases[args.dtypes[0]]
        model = 1e3 * case.resources.seconds / (R * case.frames)
        goal = GOALS.get(label)
        cols = "  ".join(f"{dt}{' torch paths' if old else ''} {m:6.2f}"
                         for (dt, old), m in ms.items())
        extra = ""
        if args.baseline:
            extra += "  " + "  ".join(f"{dt} after/before {ms[(dt, False)] / ms[(dt, True)]:4.2f}"
                                      for dt in args.dtypes)
        if len(args.dtypes) == 2:
            extra += f"  float64/float32 {ms[('float64', False)] / ms[('float32', False)]:4.2f}"
        print(f"  {label:32s} {cols}   plan {model:6.2f}{extra}   goal "
              f"{'-' if goal is None else f'{goal:.2f}'}", flush=True)
    print(f"load {os.getloadavg()[0]:.2f}")
    return rows


if __name__ == "__main__":
    main()
