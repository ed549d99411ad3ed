"""``device: cuda`` without a GPU: the engine on a stand-in device (tests/_standin_device.py).

The stand-in's tensors are not the CPU's, so the device-agnostic paths run (no compiled
kernel, no numpy on device data, CUDA's refusal of host tensors beside device ones), while
their values are computed by the CPU: every output must equal a CPU run's bit for bit, and
each host round trip (a value read back, a copy between host and device) is recorded with the
line that asked for it. The budget: in the steady state at most two of each per block of
frames (one per layer for the screens' checks) — a round trip per frame would be 8 per block
here — with one stated exception, a batch kind's certified solves (one read per training),
so that a real device is never made to wait for the host inside a block.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch.utils.backend_registration as _registration

HERE = Path(__file__).resolve().parent

# a Python backend for PrivateUse1 needs a recent torch (older ones within the project's
# torch>=2.2 lack the registration helper): skip there rather than fail
pytestmark = pytest.mark.skipif(
    not hasattr(_registration, "_setup_privateuseone_for_python_backend"),
    reason="this torch cannot register a Python backend (torch.utils.backend_registration)")
BLOCK = 8

#: round trips a block may make more than twice, and why
EXEMPT = {
    "mcengine/predictors/lagmoments.py": "_uncertified",   # once per training
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    env = dict(os.environ)
    env.update({"CC": str(tmp_path_factory.mktemp("nocc") / "cc"),    # no compiler: torch paths
                "MCENGINE_CACHE": str(tmp_path_factory.mktemp("cache")),
                "PYTHONPATH": os.pathsep.join([str(HERE.parent), env.get("PYTHONPATH", "")])})
    proc = subprocess.run([sys.executable, str(HERE / "_standin_run.py"), str(BLOCK),
                           "strip", "layers", "turning", "plugins"],
                          cwd=HERE, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {r["case"]: r for r in map(json.loads, proc.stdout.splitlines())}


@pytest.mark.parametrize("case", ["strip", "layers", "turning", "plugins"])
def test_a_run_on_the_device_equals_the_cpu_run(runs, case):
    r = runs[case]
    assert "residual_rms" in r["keys"]
    assert r["differ"] == [], f"{case}: differs from the CPU run in {r['differ']}"


@pytest.mark.parametrize("case", ["strip", "layers", "turning", "plugins"])
def test_no_round_trip_per_frame(runs, case):
    r = runs[case]
    blocks = r["blocks"]
    assert blocks >= 8
    over = [(kind, where, count) for kind, where, count in r["events"]
            if count > 2 * blocks
            and EXEMPT.get(where.split(":")[0]) != where.rsplit(" ", 1)[-1]]
    assert not over, f"{case}: more than two host round trips per block of {BLOCK} frames " \
                     f"over {blocks} blocks: {over}"


def test_the_table2_kinds_wait_for_the_device_a_few_times_per_block(runs):
    """classical, reset batch, forgetting RLS and the ideal (Table 2's kinds) with the strip
    screens: the speeds' check, the noise's copy, the RLS block's factorisation check, the
    ideal's wind and designs, the predictions' finiteness — a handful per block, stated."""
    per_block = {}
    for case in ("strip", "turning"):
        r = runs[case]
        total = sum(c for kind, where, c in r["events"]
                    if EXEMPT.get(where.split(":")[0]) != where.rsplit(" ", 1)[-1])
        per_block[case] = total / r["blocks"]
    assert all(v <= 7 for v in per_block.values()), per_block


def test_the_stand_in_refuses_what_cuda_refuses():
    code = """
import sys; sys.path.insert(0, %r)
import torch
from _standin_device import standin, NAME
rec = standin()
with rec:
    d = torch.ones(3, device=NAME)
    ok = d + torch.tensor(2.0)                  # a 0-d host tensor is a scalar: CUDA allows it
    try:
        d + torch.ones(3)
    except RuntimeError as e:
        print("mixed:", "same device" in str(e))
    for f in (d.numpy, d.data_ptr):
        try:
            f()
        except (RuntimeError, TypeError):
            print("refused:", f.__name__)
    float(d.sum()); d.cpu(); torch.ones(2).to(NAME)
print([k for k, _, _ in rec.events])
""" % str(HERE)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    assert "mixed: True" in lines
    assert "refused: numpy" in lines and "refused: data_ptr" in lines
    assert lines[-1] == "['sync', 'to host', 'to device']"


def test_the_recipe_in_docs_predictors_runs(tmp_path):
    """docs/predictors.md's "check a plugin without a GPU" block, run as written."""
    text = (HERE.parent / "docs" / "predictors.md").read_text(encoding="utf-8")
    block = text.split("To check a plugin without a GPU", 1)[1].split("```python\n", 1)[1]
    code = block.split("```", 1)[0]
    env = dict(os.environ)
    env.update({"CC": str(tmp_path / "cc"), "MCENGINE_CACHE": str(tmp_path / "cache"),
                "PYTHONPATH": os.pathsep.join([str(HERE.parent), env.get("PYTHONPATH", "")])})
    out = subprocess.run([sys.executable, "-c", code], cwd=HERE.parent, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "sync examples/minimal_predictor.py" in out.stdout, out.stdout
