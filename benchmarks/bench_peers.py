"""Screens against the fastest peer, SPECULA, in the same run: ms per frame at 74 x 74, single thread.

SPECULA (``AtmoInfiniteEvolution``: infinite phase screens extruded row by row and shifted by
interpolation, single precision on the CPU) runs in a subprocess of the interpreter given by
``--peer-python`` (an environment with ``pip install specula``; it is not a dependency of
mcengine), interleaved with mcengine's rows, each ``--repeats`` times; the medians of the
per-run means (SPECULA's rare row extrusions are part of its cost, so every frame counts). The
settings are issue 23's: 12 m/s (three layers 12/8/20 m/s at 10/60/135 deg), L0 = 24 m, 0.5 m
pixels. mcengine runs R = 10 realisations in blocks of 16 frames (its cost per realisation-
frame), float32, one torch thread; its construction (the strip's FFT, the wind-frame sum's
fields) is timed apart, per realisation.

    python benchmarks/bench_peers.py --peer-python /path/to/venv/bin/python [--repeats 3]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))

SETTINGS = (("1 layer, 0 deg", [0.0], [12.0]), ("1 layer, 30 deg", [30.0], [12.0]),
            ("3 layers, 10/60/135 deg", [10.0, 60.0, 135.0], [12.0, 8.0, 20.0]))

_SPECULA = r"""
import json, os, sys, time
import numpy as np
import specula
specula.init(-1, precision=1)
from specula.base_value import BaseValue
from specula.data_objects.simul_params import SimulParams
from specula.processing_objects.atmo_infinite_evolution import AtmoInfiniteEvolution
import logging
logging.disable(logging.WARNING)
dirs, speeds, frames = json.loads(sys.argv[1]), json.loads(sys.argv[2]), int(sys.argv[3])
n = len(dirs)
atmo = AtmoInfiniteEvolution(SimulParams(pixel_pupil=74, pixel_pitch=0.5, time_step=0.001),
                             L0=[24.0] * n, heights=[0.0] * n, Cn2=[1.0 / n] * n, seed=1)
vals = [BaseValue(value=np.array(v, dtype=np.float32)) for v in ([0.8], speeds, dirs)]
for name, v in zip(("seeing", "wind_speed", "wind_direction"), vals):
    atmo.inputs[name].set(v)
atmo.setup()
step, total = atmo.seconds_to_t(0.001), 0.0
for k in range(frames + 20):
    t = (k + 1) * step
    for v in vals:
        v.generation_time = t
    a = time.perf_counter()
    atmo.check_ready(t); atmo.trigger(); atmo.post_trigger()
    if k >= 20:
        total += time.perf_counter() - a
print(json.dumps(total / frames * 1e3))
"""


def specula_ms(python, dirs, speeds, frames):
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([python, "-c", _SPECULA, json.dumps(dirs), json.dumps(speeds),
                          str(frames)], capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def mcengine_ms(dirs, speeds, frames, R=10, block=16):
    import torch
    from mcengine.turbulence import LayeredScreens, PhaseScreens

    t0 = time.perf_counter()
    if len(dirs) == 1:
        s = PhaseScreens(n=74, r0=0.769, L0=24.0, realisations=R, seed=0,
                         wind_direction=dirs[0], duration=frames / 1000 + 0.1,
                         max_speed=speeds[0], dtype=torch.float32)
        v = torch.full((R, block), speeds[0])
    else:
        n = len(dirs)
        s = LayeredScreens(n=74, r0=0.769, L0=24.0, realisations=R, seed=0,
                           fractions=[1.0 / n] * n, wind_direction=tuple(dirs),
                           dtype=torch.float32)
        v = torch.tensor(speeds)[None, :, None].expand(R, n, block)
    setup = (time.perf_counter() - t0) / R * 1e3
    s.steps(v)
    t = time.perf_counter()
    for _ in range(frames // block):
        s.steps(v)
    return (time.perf_counter() - t) / (frames // block * block * R) * 1e3, setup


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peer-python", required=True, help="a Python with specula installed")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=1000)
    args = ap.parse_args(argv)
    import torch

    from mcengine._alloc import keep_freed_memory
    keep_freed_memory()
    torch.set_num_threads(1)
    print(f"ms per frame, 74 x 74, one thread; medians of {args.repeats} interleaved runs")
    for label, dirs, speeds in SETTINGS:
        ours, setups, theirs = [], [], []
        for _ in range(args.repeats):
            ms, setup = mcengine_ms(dirs, speeds, args.frames)
            ours.append(ms)
            setups.append(setup)
            theirs.append(specula_ms(args.peer_python, dirs, speeds, args.frames))
        a, b = statistics.median(ours), statistics.median(theirs)
        print(f"  {label:<26} mcengine {a:.3f}   SPECULA {b:.3f}   SPECULA / mcengine {b / a:.2f} "
              f"(goal >= 3); mcengine's construction {statistics.median(setups):.1f} ms per "
              f"realisation")


if __name__ == "__main__":
    main()
