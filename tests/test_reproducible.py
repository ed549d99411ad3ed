"""Numbers that hold on any CPU: MKL's conditional numerical reproducibility (mcengine sets
MKL_CBWR before MKL starts, mcengine/_reproducible.py) and the realisation-invariance tests rerun
under stand-ins for other CPUs.

A realisation's numbers may depend on its seed, case and index only. On a CPU whose MKL picks
its code path by batch size and memory alignment (AMD EPYC with AVX-512: the pooled and ideal
predictors' residuals moved by 1e-8 with the chunking) the default path breaks that; CI's CPU is
only one CPU, so the subprocess tests below run the whole invariance file under other settings
of MKL's and ATen's instruction sets and another thread count, and compare the numbers across
them: MKL_ENABLE_INSTRUCTIONS=AVX2 with ATEN_CPU_CAPABILITY=avx2 is an AVX2-only machine.
"""
import json
import os
import subprocess
import sys

import pytest

_PROBE = r"""
import json
import mcengine  # noqa: F401  (asks MKL for reproducibility unless the environment says)
import torch
from mcengine._reproducible import mkl_mode

g = torch.Generator().manual_seed(1)
A = torch.randn(8, 45, 300, generator=g, dtype=torch.float64)
C = A @ A.mT / 300
c = torch.randn(8, 45, generator=g, dtype=torch.float64)
x = torch.randn(8, 300, 45, generator=g, dtype=torch.float64)


def ops(C, c, x):
    L = torch.linalg.cholesky(C)
    return {"cholesky": L, "solve_triangular": torch.linalg.solve_triangular(
                L, c.unsqueeze(-1), upper=False),
            "bmm": torch.bmm(x.mT, x), "eigh": torch.linalg.eigh(C)[0],
            "solve": torch.linalg.solve(C, c), "fft": torch.fft.rfft(x, dim=1)}


full = ops(C, c, x)
moved = sorted({name for k in (2, 3, 5) for name, v in ops(C[1:1 + k].clone(), c[1:1 + k].clone(),
                x[1:1 + k].clone()).items() if not torch.equal(v, full[name][1:1 + k])})
print(json.dumps({"mode": mkl_mode(), "moved": moved}))
"""

# Stand-ins for other machines: (label, environment changes).
_MACHINES = (("this CPU, two threads", {"MCENGINE_INVARIANCE_THREADS": "2"}),
             ("an AVX2-only CPU", {"MKL_ENABLE_INSTRUCTIONS": "AVX2",
                                   "ATEN_CPU_CAPABILITY": "avx2"}))


def _env(**changes):
    env = {k: v for k, v in os.environ.items()
           if k not in ("MKL_CBWR", "MKL_ENABLE_INSTRUCTIONS", "ATEN_CPU_CAPABILITY",
                        "MCENGINE_DIGESTS", "MCENGINE_INVARIANCE_THREADS")}
    env.update(changes)
    return env


def _probe(**changes):
    out = subprocess.run([sys.executable, "-c", _PROBE], env=_env(**changes),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("label, changes", (("this CPU", {}),) + _MACHINES)
def test_a_matrix_rounds_the_same_in_any_batch(label, changes):
    """Under mcengine's MKL setting a factorisation, solve, product or FFT of a matrix gives
    the same bits whether it is computed among 2, 3, 5 or 8 (a chunk's realisations). A batch
    of one is another MKL call (gemm, not a batched gemm) and may round differently even so:
    mcengine's batched kernels compute a lone matrix as the first of two
    (mcengine.predictors.analytic._matvec)."""
    got = _probe(**changes)
    assert got["mode"] == "COMPATIBLE", got
    assert got["moved"] == [], f"{label}: {got['moved']} depend on the batch"


def test_the_probe_sees_mkl_default_rounding_where_the_cpu_has_it():
    """The control: with MKL's default (an empty MKL_CBWR opts out of mcengine's setting) the
    same probe finds batch-dependent rounding on CPUs like AMD EPYC with AVX-512, where the
    realisation-invariance tests failed before mcengine set MKL_CBWR. On a CPU whose default
    path happens not to depend on the batch there is nothing to see: skipped, saying so."""
    got = _probe(MKL_CBWR="")
    assert got["mode"] == "OFF", got
    if not got["moved"]:
        pytest.skip("MKL's default path does not depend on the batch on this CPU")
    assert {"solve", "bmm"} & set(got["moved"]), got


def _invariance_runs(tmp_path, machines):
    """The invariance file under each stand-in, the subprocesses side by side (each is mostly
    one core's work; a realisation's numbers do not depend on the load or the threads)."""
    runs = {}
    for label, changes in machines:
        digests = tmp_path / f"{label.replace(' ', '_')}.jsonl"
        # the whole file, fast tests too: the boiling run records its digest from a fast test
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
               os.path.join(os.path.dirname(__file__), "test_realisation_invariance.py")]
        runs[label] = (digests, subprocess.Popen(
            cmd, env=_env(MCENGINE_DIGESTS=str(digests), **changes), stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, cwd=os.path.dirname(os.path.dirname(__file__))))
    found = {}
    try:
        for label, (digests, proc) in runs.items():
            stdout, _ = proc.communicate(timeout=900)
            tail = "\n".join(stdout.strip().splitlines()[-15:])
            assert proc.returncode == 0, f"the invariance tests fail on {label}:\n{tail}"
            found[label] = {}
            for line in digests.read_text().splitlines():
                found[label].update(json.loads(line))
    finally:
        for _, proc in runs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return found


@pytest.mark.slow
@pytest.mark.exclusive
def test_invariance_holds_and_agrees_on_other_machines(tmp_path):
    """tests/test_realisation_invariance.py's end-to-end tests (every built-in kind under five
    chunkings and ensemble sizes, two dask workers, the layered and the turning experiment,
    boiling screens and a changing r0) pass on each stand-in machine, and give the same digests of their numbers on each: across
    chunks, CPUs and thread counts alike."""
    runs = _invariance_runs(tmp_path, _MACHINES)
    first, *others = runs
    assert set(runs[first]) == {"every kind", "dask", "layers", "direction", "boiling",
                                "seeing"}, runs[first]
    for label in others:
        assert runs[label] == runs[first], f"{label} gives other numbers than {first}"


@pytest.mark.parametrize("given,spin", [(None, "300000"), ("PASSIVE", "0")])
def test_openmp_wait_policy_is_left_to_the_environment(given, spin):
    """mcengine no longer asks libgomp to wait passively (an idle host then pays for every
    parallel region's wake-up; an auto run steps down to one thread under load instead):
    importing it leaves OMP_WAIT_POLICY as the environment has it, and libgomp keeps its own
    default (spin 300000 times, then sleep) or what the user set (OMP_DISPLAY_ENV makes it
    print what it read)."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    env["OMP_DISPLAY_ENV"] = "VERBOSE"
    if given is not None:
        env["OMP_WAIT_POLICY"] = given
    code = ("import os, sys, mcengine; assert 'torch' not in sys.modules; import torch; "
            "torch.ones(2); print(os.environ.get('OMP_WAIT_POLICY'))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True)
    assert res.stdout.strip() == str(given)
    if "OPENMP DISPLAY ENVIRONMENT" not in res.stderr:
        pytest.skip("this torch's OpenMP runtime is not libgomp (it prints nothing)")
    assert f"GOMP_SPINCOUNT = '{spin}'" in res.stderr
