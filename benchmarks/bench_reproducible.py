"""Cost of MKL's conditional numerical reproducibility (CNR) on each predictor kind.

mcengine runs MKL with ``MKL_CBWR=COMPATIBLE`` unless the environment says otherwise
(``mcengine/_reproducible.py``): a realisation's numbers then do not depend on the chunk, the
memory alignment or the CPU. This script times one paper-scale chunk per predictor kind (74 x 74,
R = 2, 250 frames of a 10 m/s constant wind, one thread) under each MKL setting, every setting
in its own process (MKL reads the setting once), the settings interleaved and repeated, and
prints the median CPU seconds per realisation-frame and the ratio to MKL's default (OFF).
Process CPU time with one thread is used instead of wall time, so other work on a shared host
moves the figures less.

    python benchmarks/bench_reproducible.py [--n 74] [--repeats 3] [--modes OFF,AUTO,COMPATIBLE]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, os.pardir)

# the same kinds as bench_kinds.py, so the two tables line up
sys.path.insert(0, HERE)
from bench_kinds import KINDS  # noqa: E402

_CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import torch
from mcengine._reproducible import mkl_mode
from mcengine.config import parse_config
from mcengine.engine import run_chunk
from mcengine.plan import build_plan
n, R, entries = int(sys.argv[2]), 2, json.loads(sys.argv[3])
torch.set_num_threads(1)
out = {"mode": mkl_mode()}
for label, entry in entries.items():
    doc = {"name": "k", "system": {"n": n},
           "wind": {"model": "constant", "speed": 10.0, "duration": 0.25},
           "ensemble": {"realisations": R}, "analysis": {"window": [0.0, 0.25]},
           "predictors": [{"name": "p", **entry}],
           "runtime": {"threads": 1, "progress": False}}
    case = build_plan(parse_config(doc)).cases[0]
    t = time.process_time()
    run_chunk(case, tuple(range(R)))
    out[label] = 1e3 * (time.process_time() - t) / (R * case.frames)
print(json.dumps(out))
"""


def _run(mode, n):
    env = dict(os.environ)
    # an empty MKL_CBWR is MKL's default (no CNR) and stops mcengine from setting its own
    env["MKL_CBWR"] = "" if mode == "OFF" else mode
    res = subprocess.run([sys.executable, "-c", _CHILD, ROOT, str(n), json.dumps(KINDS)],
                         env=env, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=74)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--modes", default="OFF,AUTO,COMPATIBLE")
    args = ap.parse_args(argv)
    modes = args.modes.split(",")
    got = {m: [] for m in modes}
    for _ in range(args.repeats):
        for m in modes:
            got[m].append(_run(m, args.n))
    print(f"CPU ms per realisation-frame, {args.n} x {args.n}, R = 2, one thread, "
          f"median of {args.repeats} (ratio to OFF)")
    print(f"  {'kind':32s}" + "".join(f"{m:>20s}" for m in modes))
    for label in KINDS:
        med = {m: statistics.median(r[label] for r in got[m]) for m in modes}
        base = med.get("OFF", med[modes[0]])
        print(f"  {label:32s}" + "".join(f"{med[m]:10.2f} ({med[m] / base:4.2f})" + " " * 3
                                          for m in modes))
    total = {m: sum(statistics.median(r[k] for r in got[m]) for k in KINDS) for m in modes}
    base = total.get("OFF", total[modes[0]])
    print(f"  {'sum':32s}" + "".join(f"{total[m]:10.2f} ({total[m] / base:4.2f})" + " " * 3
                                      for m in modes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
