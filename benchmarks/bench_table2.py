"""Benchmark of the paper-scale ``experiments/paper/table2.yaml`` (74 x 74, 6 cases x 6
realisations x 5 s, four predictors).

By default it runs one case (first night, L0 = 24 m) for ``--seconds`` of the section at full
grid size and realisation count, reports the set-up time and the per-frame cost, and
extrapolates to the whole experiment (6 cases x 5000 frames). ``--full`` runs the experiment
itself (the README's wall-time number; about a 20-minute target on 2 cores).

    python benchmarks/bench_table2.py --seconds 0.5 --threads 2
    python benchmarks/bench_table2.py --full --out outputs/table2
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))

from mcengine._torch import torch  # noqa: E402
from mcengine.config import load_config  # noqa: E402
from mcengine.engine import run_chunk  # noqa: E402
from mcengine.plan import build_plan  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
TABLE2 = os.path.join(HERE, os.pardir, "experiments", "paper", "table2.yaml")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.5, help="section length to time")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--full", action="store_true", help="run the whole experiment")
    ap.add_argument("--out", default="outputs/table2-bench")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override, as for mcengine run (e.g. runtime.dtype=float32)")
    args = ap.parse_args(argv)
    if args.full:
        from mcengine.cli import main as cli
        t0 = time.perf_counter()
        sets = [x for kv in [f"runtime.threads={args.threads}", *args.set] for x in ("--set", kv)]
        rc = cli(["run", TABLE2, "--out", args.out, *sets])
        print(f"table2 (paper scale): {time.perf_counter() - t0:.0f} s wall, "
              f"threads={args.threads}, rc={rc}")
        return rc
    full = build_plan(load_config(TABLE2, [f"runtime.threads={args.threads}", *args.set]))
    full_T = full.cases[0].frames
    short = build_plan(load_config(TABLE2, [f"runtime.threads={args.threads}", *args.set,
                                            f"wind.section={args.seconds}",
                                            # trainings outlast a short section: score it all
                                            f"analysis.window=[0, {args.seconds}]"]))
    case = short.cases[0]
    R = int(short.config.ensemble.realisations)

    cuda = case.config.runtime.device == "cuda"

    def note(k):
        if cuda:            # time the device's work, not the launches
            torch.cuda.synchronize()
        marks.append((time.perf_counter(), k))

    t0 = time.perf_counter()
    marks = []
    run_chunk(case, list(range(R)), progress=note)
    total = time.perf_counter() - t0
    T = sum(k for _, k in marks)
    # Set-up = time to the first block minus that block's share; loop = the rest per frame.
    loop = marks[-1][0] - marks[0][0]
    per_frame = loop / max(T - marks[0][1], 1)
    setup = total - per_frame * T
    n_cases = len(full.cases)
    est = n_cases * (setup + per_frame * full_T)
    print(f"one case, {R} realisations, 74x74, {T} frames: {total:.1f} s "
          f"(set-up ~{setup:.1f} s, {1e3 * per_frame:.1f} ms/frame = "
          f"{1e3 * per_frame / R:.2f} ms per realisation-frame), threads={args.threads}")
    print(f"extrapolated paper-scale table2 ({n_cases} cases x {full_T} frames): "
          f"~{est / 60:.1f} min serial")
    return 0


if __name__ == "__main__":
    sys.exit(main())
