"""How long a command takes before it answers: ``--help``, ``--version``, ``validate``.

Each command runs as the console script does (``python -m mcengine ...``, this checkout first on
the path), ``--repeats`` times interleaved; the script prints the median wall time and the
median user + system CPU time of each (the CPU time moves less on a shared host), the modules
that cost most to import in one ``-X importtime`` run of ``validate``, and what building the
plan itself costs once everything is imported (``build_plan`` and the plugin trials, median
of in-process repeats).

    python benchmarks/bench_commands.py [--repeats 5] [--experiment experiments/paper/table2.yaml]
"""
from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, os.pardir))

_PLAN = r"""
import statistics, sys, time
sys.path.insert(0, sys.argv[1])
import argparse
from mcengine.runs import try_plugins
from mcengine.plan import build_plan
from mcengine.runner_cli import _load
args = argparse.Namespace(file=sys.argv[2], set=None, smoke=False)
t = time.perf_counter(); cfg = _load(args); first_load = time.perf_counter() - t
t = time.perf_counter(); plan = build_plan(cfg); try_plugins(plan); first = time.perf_counter() - t
times = []
for _ in range(int(sys.argv[3])):
    t = time.perf_counter()
    try_plugins(build_plan(_load(args)))
    times.append(time.perf_counter() - t)
print(f"{first_load:.3f} {first:.3f} {statistics.median(times):.3f}")
"""


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _once(args) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of one command in a fresh interpreter."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mcengine", *args], cwd=ROOT, env=_env(),
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _importtime(args, top: int = 12) -> list:
    """The ``top`` top-level imports by cumulative time, µs, in one run of ``args``."""
    res = subprocess.run([sys.executable, "-X", "importtime", "-m", "mcengine", *args],
                         cwd=ROOT, env=_env(), capture_output=True, text=True, check=True)
    rows = []
    for line in res.stderr.splitlines():
        m = re.match(r"import time:\s+\d+ \|\s+(\d+) \|( *)(\S+)", line)
        if m and len(m.group(2)) <= 3:        # the module and its direct imports
            rows.append((int(m.group(1)), m.group(3)))
    return sorted(rows, reverse=True)[:top]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--experiment", default=os.path.join("experiments", "paper", "table2.yaml"))
    args = ap.parse_args(argv)
    commands = {"--help": ["--help"], "--version": ["--version"],
                f"validate {args.experiment}": ["validate", args.experiment]}
    got = {k: [] for k in commands}
    for _ in range(args.repeats):
        for label, cmd in commands.items():
            got[label].append(_once(cmd))
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    print(f"median of {args.repeats}, seconds (1-min load {load:.2f} at the end)")
    for label, runs in got.items():
        wall = statistics.median(w for w, _ in runs)
        cpu = statistics.median(c for _, c in runs)
        print(f"  {label:45s} wall {wall:5.2f}  cpu {cpu:5.2f}  "
              f"(walls {', '.join(f'{w:.2f}' for w, _ in runs)})")
    print(f"\nimports of validate by cumulative time (one -X importtime run), ms")
    for us, name in _importtime(["validate", args.experiment]):
        print(f"  {us / 1e3:8.0f}  {name}")
    res = subprocess.run([sys.executable, "-c", _PLAN, ROOT, args.experiment,
                          str(args.repeats)], cwd=ROOT, capture_output=True, text=True,
                         check=True)
    load_s, first, again = (float(x) for x in res.stdout.split())
    print(f"\nthe plan itself (everything imported): parsing {load_s:.2f} s, build_plan + "
          f"plugin trials {first:.2f} s the first time (wind series drawn, caches filled), "
          f"{again:.2f} s again")
    return 0


if __name__ == "__main__":
    sys.exit(main())
