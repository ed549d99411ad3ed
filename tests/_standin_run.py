"""Run by tests/test_device_standin.py in a subprocess: each case on the CPU and on the stand-in
device (tests/_standin_device.py), every output compared, and the host round trips of the
stand-in run printed as one JSON line per case.

The environment has no compiler (``CC`` names none, a fresh kernel cache), so the CPU run
takes torch's paths too: the two runs do the same arithmetic and must agree bit for bit.
"""
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from _standin_device import NAME, standin
from mcengine.config import parse_config
from mcengine.engine import run_chunk
from mcengine.plan import build_plan

_KINDS = [{"name": "classical", "kind": "classical", "spatial": 1, "temporal": 1, "train": 0.01},
          {"name": "batch", "kind": "batch", "spatial": 3, "temporal": 2, "train": 0.02},
          {"name": "reset", "kind": "reset_batch", "spatial": 3, "temporal": 2, "train": 0.02,
           "reset_every": 0.04},
          {"name": "rls", "kind": "rls", "spatial": 3, "temporal": 2, "forgetting": 0.99},
          {"name": "scheduled", "kind": "scheduled", "spatial": 3, "temporal": 2,
           "speed_step": 1.0},
          {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 2, "speed_step": 1.0},
          {"name": "analytic", "kind": "analytic", "spatial": 3, "temporal": 2}]

CASES = {
    # strip screens under ARTFIMA speeds, every built-in learning kind, probes, snapshots
    "strip": {"system": {"n": 10, "delay": 2}, "atmosphere": {"L0": 24.0},
              "wind": {"model": "artfima", "mean": 10.0, "std": 3.0, "duration": 0.08},
              "predictors": _KINDS + [{"name": "pooled", "kind": "pooled", "spatial": 3,
                                       "temporal": 2}],
              "outputs": {"probes": [[4, 5]], "snapshots": [0.05], "figures": False},
              "analysis": {"window": [0.02, 0.08]}},
    # two layers of spectral screens, boiling, r0(t), the baselines and the halo
    "layers": {"system": {"n": 10, "delay": 2},
               "atmosphere": {"L0": 24.0, "r0_model": {"timescale": 0.05, "spread": 0.2},
                              "boiling": {"timescale": 0.1, "exponent": 0.0},
                              "layers": [{"fraction": 0.6, "wind": {"model": "artfima",
                                                                    "mean": 8.0, "std": 2.0,
                                                                    "direction": 0.0}},
                                         {"fraction": 0.4, "L0": 40.0,
                                          "wind": {"model": "constant", "speed": 20.0,
                                                   "direction": 120.0}}]},
               "wind": {"duration": 0.08},
               "predictors": [{"name": "hold", "kind": "hold"},
                              {"name": "integrator", "kind": "integrator", "gain": "auto",
                               "leak": 0.0, "train": 0.02},
                              {"name": "rls", "kind": "rls", "spatial": 3, "temporal": 2,
                               "forgetting": 0.99},
                              {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 2}],
               "outputs": {"figures": False, "contrast": {"every": 2}},
               "analysis": {"window": [0.03, 0.08], "reference": "integrator"}},
    # the example plugins (examples/): a predictor from outside is device-agnostic too
    "plugins": {"system": {"n": 10, "delay": 2}, "atmosphere": {"L0": 24.0},
                "wind": {"model": "constant", "speed": 10.0, "duration": 0.08},
                "predictors": [{"name": "eof", "kind": "eof_predictor:EOFPredictor",
                                "spatial": 3, "temporal": 2, "history": 0.04,
                                "retrain": 0.02, "ridge": 1.0e-3},
                               {"name": "fls", "kind": "minimal_predictor:ForgettingLS",
                                "spatial": 3, "temporal": 2, "forgetting": 0.99,
                                "every": 5}],
                "outputs": {"figures": False},
                "analysis": {"window": [0.03, 0.08]}},
    # a turning wind on the axis grid, float32
    "turning": {"system": {"n": 10, "delay": 2}, "atmosphere": {"L0": 24.0},
                "wind": {"model": "constant", "speed": 12.0, "duration": 0.08,
                         "direction_model": "turn", "direction": 0.0, "direction_end": 90.0,
                         "t_turn": 0.02, "turn_time": 0.04},
                "predictors": _KINDS,
                "outputs": {"figures": False},
                "analysis": {"window": [0.03, 0.08]},
                "runtime": {"dtype": "float32"}},
}


def _case(label, block):
    doc = {"name": label, "ensemble": {"seed": 5, "realisations": 2}, **CASES[label]}
    doc["runtime"] = {"progress": False, "threads": 1, "kernel": "torch", "block": block,
                      **doc.get("runtime", {})}
    examples = Path(__file__).resolve().parent.parent / "examples" / "standin.yaml"
    return build_plan(parse_config(doc, source=str(examples))).cases[0]


def main(labels, block):
    for label in labels:
        case = _case(label, block)
        ref = run_chunk(case, [0, 1])
        cfg = case.config
        on = dataclasses.replace(case, config=dataclasses.replace(
            cfg, runtime=dataclasses.replace(cfg.runtime, device=NAME)))
        rec, marks = standin(), []
        with rec:
            out = run_chunk(on, [0, 1], progress=lambda k: marks.append(rec.mark()))
        differ = sorted(k for k in ref if not np.array_equal(np.asarray(ref[k]),
                                                             np.asarray(out[k]),
                                                             equal_nan=True))
        steady = rec.since(marks[0])
        steady.subtract(rec.since(marks[-1]))
        print(json.dumps({"case": label, "block": block, "blocks": len(marks) - 1,
                          "differ": differ, "keys": sorted(ref),
                          "events": [[k, w, c] for (k, w), c in steady.items() if c],
                          "all": len(rec.events)}), flush=True)


if __name__ == "__main__":
    main(sys.argv[2:], int(sys.argv[1]))
