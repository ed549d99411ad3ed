#!/bin/sh
# Issue 23, goal 6: what a session lent a GPU runs, in one call of the device tool, from the
# repository root (the device image has torch with CUDA, numpy, scipy, xarray, PyYAML):
#
#   sh benchmarks/device_check.sh          # about 6-8 minutes on an H100; logs under $OUT
#
# 1. a small case with every built-in kind on cuda and on the CPU, the largest relative
#    difference per predictor (CUDA's kernels round differently: expect ~1e-12 in float64
#    for the oracles, more for the learning kinds right after a training);
# 2. the s3t5 RLS alone at 74² (benchmarks/bench_rls.py, torch kernel: CUDA has no other);
# 3. each Table 2 kind in the frame loop at 74², R = 6 (bench_kinds.py --device cuda);
# 4. one Table 2 case for 0.5 s, extrapolated to the table (bench_table2.py).
# The numbers go to the README's benchmark table and issue 23's note, with the device's name.
set -u
O=${OUT:-/tmp/device_check}
mkdir -p "$O"
export PYTHONUNBUFFERED=1 PYTHONPATH=$(pwd) MCENGINE_CACHE=/tmp/mcengine-kernels MPLBACKEND=Agg
python3 -c "import torch; print('torch', torch.__version__, torch.cuda.get_device_name())" \
    2>&1 | tee "$O/device.txt"
python3 - <<'PY' 2>&1 | tee "$O/agree.txt"
import dataclasses, sys
import numpy as np
sys.path.insert(0, "tests")
from _standin_run import _case
from mcengine.engine import run_chunk
for label in ("strip", "layers", "turning"):
    case = _case(label, 32)
    cfg = case.config
    on = dataclasses.replace(case, config=dataclasses.replace(
        cfg, runtime=dataclasses.replace(cfg.runtime, device="cuda")))
    ref, got = run_chunk(case, [0, 1]), run_chunk(on, [0, 1])
    a, b = ref["residual_rms"], got["residual_rms"]
    for j, e in enumerate(case.predictors):
        rel = np.nanmax(np.abs(a[j] - b[j]) / np.abs(a[j]))
        print(f"{label:8s} {e.name:11s} max relative difference cuda/cpu {rel:.2e}")
PY
timeout 150 python3 benchmarks/bench_rls.py --device cuda --repeats 3 --realisations 1 6 \
    2>&1 | tee "$O/rls.txt"
timeout 200 python3 benchmarks/bench_kinds.py --device cuda --realisations 6 --repeats 3 \
    --kinds "analytic s1t1" classical reset_batch rls ideal 2>&1 | tee "$O/kinds.txt"
timeout 120 python3 benchmarks/bench_table2.py --seconds 0.5 --set runtime.device=cuda \
    2>&1 | tee "$O/table2.txt"
