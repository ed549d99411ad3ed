"""A two-thread run beside busy processes: fixed threads with OpenMP's default wait policy or
PASSIVE, against ``runtime.threads: auto`` (the default), whose threads follow the free cores.

torch's OpenMP runtime (libgomp) lets an idle worker spin before it sleeps; on cores that other
processes keep busy the spinning takes the time the working threads need, while a passive wait
makes every parallel region wake a sleeping worker, which costs an idle host. An ``auto`` run
keeps libgomp's default and steps down to one thread while other work takes a core
(:class:`mcengine._threads.Governor`, a look every two seconds). This script times the
quickstart experiment at 32² (every chunk through :func:`mcengine.engine.run_chunk`, the
compute alone: no imports, no files), each timing in its own process, quiet and beside
``--busy`` processes that spin (``python -c 'while True: pass'``): ``default`` and ``PASSIVE``
on ``--threads`` fixed threads, ``auto`` with that many as its ceiling (libgomp's default
policy), the six settings interleaved and repeated. It prints the median wall and CPU seconds
of each and the ratios the goal is stated in (busy / quiet wall time of the same setting; each
quiet time over the default's). The host is shared, so look at the spread too: every timing is
printed.

    python benchmarks/bench_load.py [--repeats 3] [--busy 2] [--n 32] [--threads 2]
        [--seconds 1] [--realisations 2]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, os.pardir))
EXPERIMENT = os.path.join(ROOT, "experiments", "quickstart.yaml")

# The child decides the policy before torch loads libgomp (which reads it once): "default"
# removes the variable and imports torch first, so mcengine's own setting comes too late.
_CHILD = r"""
import json, os, sys, time
sys.path.insert(0, sys.argv[1])
policy = sys.argv[2]
if policy in ("default", "auto"):
    os.environ.pop("OMP_WAIT_POLICY", None)
    import torch
else:
    os.environ["OMP_WAIT_POLICY"] = policy
from mcengine.config import load_config
from mcengine.engine import run_chunk
from mcengine.plan import build_plan
n, threads = int(sys.argv[4]), int(sys.argv[5])
cfg = load_config(sys.argv[3], [f"system.n={n}", f"runtime.threads={threads}",
                                "runtime.progress=false", f"wind.section={sys.argv[6]}",
                                f"ensemble.realisations={sys.argv[7]}",
                                f"analysis.window=[0.6, {sys.argv[6]}]"])
plan = build_plan(cfg)
if policy == "auto":        # the governor, with the fixed count as its ceiling
    import dataclasses
    plan = dataclasses.replace(plan, cases=tuple(dataclasses.replace(c, follow_load=True)
                                                 for c in plan.cases))
run_chunk(plan.cases[0], plan.cases[0].chunks[0].realisations[:1])   # warm: kernels, caches
t, c = time.perf_counter(), time.process_time()
for case, reals in plan.chunks:
    run_chunk(plan.cases[case], reals)
print(json.dumps({"wall": time.perf_counter() - t, "cpu": time.process_time() - c,
                  "policy": policy}))
"""

_SPIN = "while True: pass"


def _time(policy: str, args) -> dict:
    res = subprocess.run([sys.executable, "-c", _CHILD, ROOT, policy, EXPERIMENT, str(args.n),
                          str(args.threads), str(args.seconds), str(args.realisations)],
                         capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def _busy(k: int) -> list:
    return [subprocess.Popen([sys.executable, "-c", _SPIN]) for _ in range(k)]


def _stop(procs) -> None:
    for p in procs:
        p.kill()
        p.wait()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--busy", type=int, default=2, help="spinning processes beside the run")
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated seconds (frames)")
    ap.add_argument("--realisations", type=int, default=2)
    args = ap.parse_args(argv)
    policies = ("default", "PASSIVE", "auto")
    settings = [(load, policy) for load in ("quiet", "busy") for policy in policies]
    got = {s: [] for s in settings}
    for rep in range(args.repeats):
        # the order rotates so that no setting always follows another (cache, turbo, drift)
        order = settings[rep % len(settings):] + settings[:rep % len(settings)]
        for load, policy in order:
            procs = _busy(args.busy) if load == "busy" else []
            try:
                if procs:
                    time.sleep(0.5)      # let the spinners reach the cores
                r = _time(policy, args)
            finally:
                _stop(procs)
            got[(load, policy)].append(r)
            print(f"  repeat {rep}: {load:5s} {policy:8s} wall {r['wall']:6.2f} s, "
                  f"cpu {r['cpu']:6.2f} s", flush=True)
    try:
        load1 = os.getloadavg()[0]
    except OSError:
        load1 = float("nan")
    print(f"\n{args.n}² quickstart ({args.seconds:g} s, R = {args.realisations}), "
          f"{args.threads} threads, {args.busy} busy processes, median "
          f"of {args.repeats} (1-min load at the end {load1:.2f}, this script's spinners "
          f"included while they ran)")
    med = {s: {k: statistics.median(r[k] for r in got[s]) for k in ("wall", "cpu")}
           for s in settings}
    for s in settings:
        walls = ", ".join(f"{r['wall']:.2f}" for r in got[s])
        print(f"  {s[0]:5s} {s[1]:8s} wall {med[s]['wall']:6.2f} s  cpu {med[s]['cpu']:6.2f} s"
              f"  (walls {walls})")
    for policy in policies:
        print(f"  busy / quiet, {policy:8s}: "
              f"{med[('busy', policy)]['wall'] / med[('quiet', policy)]['wall']:.2f}x")
    for policy in policies[1:]:
        print(f"  quiet {policy} / quiet default: "
              f"{med[('quiet', policy)]['wall'] / med[('quiet', 'default')]['wall']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
