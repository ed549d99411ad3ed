"""The compiled kernels give the same bits whatever instruction set they are built for.

The kernels are compiled with ``-march=native``, so another CPU runs other machine code: wider
or narrower vectors (the solve, the lagged sums, the predictions and the stencil take the
widest the CPU has), other instruction choices. Their rounding is stated element by element
(sums in a stated order, each product rounded before its add), so none of that may move a bit.
CI has one CPU; ``MCENGINE_MARCH`` builds the kernels for another (``x86-64-v3``: an AVX2
machine, ``x86-64-v2``: one without AVX), and a subprocess per build digests every kernel's
output on fixed inputs (interior and edge points, vector remainders: 11 points across, 45
taps). Against the native build: every frame kernel identical on both stand-ins; the RLS
recursion (compiled with fused multiply-adds allowed) identical on the AVX2 stand-in (FMA3 is
part of x86-64-v3), and not compared on the one without FMA, where it rounds otherwise (the
README's "not covered").
"""
import json
import os
import platform
import subprocess
import sys

import pytest
import torch

_PROBE = r"""
import hashlib, json
import torch
from mcengine.predictors import ckernel, framekernels, lagmoments as lm

def digest(*ts):
    h = hashlib.sha256()
    for t in ts:
        h.update(t.contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:16]

torch.set_num_threads(2)
g = torch.Generator().manual_seed(7)
out = {}
n, R = 11, 2
lay = lm.LagLayout(3, 5, 2)
m = n + 2 * lay.pad
F = torch.zeros((R, 60, m, m), dtype=torch.float64)
F[:, :, 2:2 + n, 2:2 + n] = torch.randn((R, 60, n, n), generator=g, dtype=torch.float64)
G = torch.zeros((R, lay.combos.shape[0], n, n), dtype=torch.float64)
assert framekernels.lag_sums(F, G, lay.pad, 20, 60, lay.combos, 45)
out["lag_sums"] = digest(G)
start, end = F[0, 20 - lay.kept:20].contiguous(), F[0, 60 - lay.kept:].contiguous()
P = torch.empty((lay.Q, lay.K_C, m, m), dtype=torch.float64)
assert framekernels.edge_planes(G[0, :lay.K_C].contiguous(), start, end, P, lay.pad, lay.d,
                                lay.combos[:lay.K_C], 45)
out["edge_planes"] = digest(P)
c = G[0, lay.c_index].reshape(45, n * n).contiguous()
act = torch.ones_like(c)
act[20:, ::3] = 0
a, ok = framekernels.psd_solve_planes(P, lay.entry_offsets(m), c, act, 1e-10)
out["psd_solve_planes"] = digest(a, ok)
C = lm.gather_moments(lay, P[None], n)[0].contiguous()
out["psd_solve"] = digest(*framekernels.psd_solve(C, c, act, 1e-10))
A = torch.randn((R, 45, n, n), generator=g, dtype=torch.float64)
out["apply_frames"] = digest(framekernels.apply_frames(F, A, lay.pad, 3, 5, 30, 7))
coef = torch.randn((R, 7, 45), generator=g, dtype=torch.float64)
out["stencil"] = digest(framekernels.stencil(F, coef, lay.pad, 3, 5, 30, 7))
Ac = torch.randn((R, 7, 3, 45), generator=g, dtype=torch.float64)
pts, cls = torch.tensor([0, 5, 17, 120]), torch.tensor([2, 0, 1, 2])
out["apply_points"] = digest(framekernels.apply_points(F, Ac, pts, cls, lay.pad, 3, 5, 30, 7))
X = torch.randn((3, 37, 29), generator=g)
Y = torch.randn((3, 29, 45), generator=g)
out["gemm"] = digest(framekernels.gemm(X, Y))
Z = torch.randn((3, 19, 19), generator=g, dtype=torch.complex64)
out["gemm_complex"] = digest(framekernels.gemm_complex(Z, torch.randn((3, 38, 21), generator=g)))
for dt in (torch.float64, torch.float32):
    fn = ckernel.rls_kernel(45, dt)
    S = torch.eye(46, dtype=dt).repeat(13, 1, 1) * 10.0
    w = torch.randn((13, 40, 45), generator=g).to(dt)
    y = torch.randn((13, 40), generator=g).to(dt)
    pred = fn(S, w, y, w, [1.0] * 40, 0.999)
    out[f"rls {dt}"] = digest(S, pred)
    S = torch.eye(46, dtype=dt).repeat(2 * n * n, 1, 1) * 10.0
    Fr = F[:, 20:20 + 4 + 2 + 16, 1:1 + n + 2, 1:1 + n + 2].to(dt).contiguous()
    yf = torch.randn((2 * n * n, 16), generator=g).to(dt)
    pred = ckernel.rls_frames_kernel(45, dt)(S, Fr, yf, 0, 3, 5, 2, [1.0] * 16, 0.999)
    out[f"rls frames {dt}"] = digest(S, pred)
out["tag"] = ckernel.compiler_tag()
print(json.dumps(out))
"""

_FRAME_KERNELS = ("lag_sums", "edge_planes", "psd_solve_planes", "psd_solve", "apply_frames",
                  "stencil", "apply_points", "gemm", "gemm_complex")


def _flags():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def _digests(tmp_path, march):
    env = {k: v for k, v in os.environ.items() if k not in ("MCENGINE_MARCH",)}
    env["MCENGINE_CACHE"] = str(tmp_path / "cache")
    if march:
        env["MCENGINE_MARCH"] = march
    proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_frame_kernels_give_the_same_bits_for_other_instruction_sets(tmp_path):
    from mcengine.predictors import ckernel
    if platform.machine() not in ("x86_64", "AMD64") or ckernel.unavailable(45, torch.float64):
        pytest.skip("needs x86-64 and a working C compiler")
    native = _digests(tmp_path, None)
    assert "march" not in native["tag"]
    flags = _flags()
    ran = 0
    for march, needs, rls in (("x86-64-v3", {"avx2", "fma", "bmi2"}, True),
                              ("x86-64-v2", {"sse4_2", "popcnt"}, False)):
        if not needs <= flags:
            continue
        other = _digests(tmp_path, march)
        assert f"-march={march}" in other["tag"]     # in the code fingerprint, so datasets say
        rls_names = ("rls torch.float64", "rls torch.float32", "rls frames torch.float64",
                     "rls frames torch.float32")
        for name in _FRAME_KERNELS + (rls_names if rls else ()):
            assert other[name] == native[name], (march, name)
        ran += 1
    assert ran, "this CPU can run neither stand-in"


def test_a_march_that_is_not_a_name_is_refused(monkeypatch):
    from mcengine.predictors import ckernel
    monkeypatch.setenv("MCENGINE_MARCH", "native -fno-strict-aliasing")
    with pytest.raises(RuntimeError, match="MCENGINE_MARCH"):
        ckernel._march()
    assert "not a name" in ckernel.compiler_tag()       # the fingerprint still says what ran
    monkeypatch.setenv("MCENGINE_MARCH", "")
    assert ckernel._march() == "native"
