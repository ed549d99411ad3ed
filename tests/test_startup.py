"""What a command loads before it answers, and what ``import mcengine`` sets up first.

Tests on what is imported, not on timing (the host is shared): ``--help`` and ``--version``
load no numerical library, ``validate`` none of the plotting, netCDF or signal-processing
ones; the public names still resolve.
"""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import mcengine

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(mcengine.__file__)))
HEAVY = ("torch", "xarray", "matplotlib", "netCDF4", "scipy", "dask", "hcipy", "numpy")

# Runs the command line as the console script does, then lists the heavy modules it loaded.
_PROBE = r"""
import json, runpy, sys
heavy = json.loads(sys.argv[2])
sys.argv = ["mcengine"] + json.loads(sys.argv[1])
code = 0
try:
    runpy.run_module("mcengine", run_name="__main__")
except SystemExit as exc:
    code = exc.code
loaded = sorted({m for m in sys.modules if m.split(".")[0] in heavy
                 and (m.count(".") == 0 or m.startswith("scipy."))})
print(json.dumps({"code": code, "loaded": loaded}))
"""


def _loaded(args, env=None):
    res = subprocess.run([sys.executable, "-c", _PROBE, json.dumps(args), json.dumps(HEAVY)],
                         capture_output=True, text=True, cwd=ROOT, env=env)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["wind", "--help"],
                                  ["run", "--help"]])
def test_help_and_version_load_no_numerical_library(args):
    out = _loaded(args)
    assert out["code"] == 0
    assert out["loaded"] == [], out["loaded"]


def test_validate_loads_no_torch_plotting_netcdf_or_signal_library():
    """validate builds the plan (the predictor kinds, the wind series the tables follow),
    nothing that only a run, a fit or a report needs: torch's import alone is a second."""
    out = _loaded(["validate", "experiments/paper/table2.yaml"])
    assert out["code"] == 0
    assert "scipy.fft" in out["loaded"]      # the probe sees what validate does load
    for name in ("torch", "xarray", "matplotlib", "netCDF4", "dask", "hcipy", "scipy.signal",
                 "scipy.stats", "scipy.optimize"):
        assert name not in out["loaded"], out["loaded"]


# Validates every experiment in one interpreter, then says whether torch was ever imported.
_EVERY = r"""
import glob, json, sys
from mcengine.cli import main
codes = {}
for path in sorted(glob.glob("experiments/**/*.yaml", recursive=True)):
    try:
        main(["validate", path])
        codes[path] = 0
    except SystemExit as exc:
        codes[path] = exc.code
print(json.dumps({"codes": codes, "torch": "torch" in sys.modules}))
"""


def test_no_experiment_needs_torch_to_validate():
    """Every wind model, direction model, screen generator and predictor kind the experiments
    use is declared and planned without torch (a module that imports torch at its top, or a
    default argument that reads a torch dtype, fails this)."""
    res = subprocess.run([sys.executable, "-c", _EVERY], capture_output=True, text=True,
                         cwd=ROOT)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert len(out["codes"]) >= 10 and set(out["codes"].values()) == {0}, out["codes"]
    assert out["torch"] is False


def test_import_mcengine_is_lazy_and_the_public_names_resolve():
    code = ("import sys, mcengine; before = 'torch' in sys.modules; "
            "from mcengine import *; names = [n for n in mcengine.__all__ if n not in globals()];"
            "print(before, names, mcengine.turbulence.PhaseGrid is mcengine.PhaseGrid, "
            "mcengine.run.__module__, mcengine.Predictor.__module__)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert res.stdout.split() == ["False", "[]", "True", "mcengine.api",
                                  "mcengine.predictors.base"]
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        mcengine.nope
    assert set(mcengine.__all__) <= set(dir(mcengine))
    import mcengine.wind as wind
    assert set(wind.__all__) <= set(dir(wind))
    assert all(getattr(wind, n) is not None for n in wind.__all__)


@pytest.mark.parametrize("n,m", [(9, 9), (1000, 7), (12345, 321), (50001, 2047)])
def test_the_autocovariance_convolution_matches_scipy_bit_for_bit(n, m):
    """The ARTFIMA autocovariance convolves by scipy.fft without importing scipy.signal; the
    wind series (and every residual after them) depend on its bits."""
    from scipy import signal

    from mcengine.wind.artfima import _fftconvolve_valid

    rng = np.random.default_rng(n)
    a, b = rng.standard_normal(n), rng.standard_normal(m)
    np.testing.assert_array_equal(_fftconvolve_valid(a, b),
                                  signal.fftconvolve(a, b, mode="valid"))


def test_the_package_torch_is_torch_once_used():
    """``mcengine._torch.torch`` imports torch on its first attribute read and is then torch's
    namespace: the same objects, and names torch sets on itself later are still found."""
    code = ("import sys, mcengine._torch as T; a = 'torch' in sys.modules; "
            "t = T.torch; f = t.float64; import torch; "
            "torch.mce_probe_name = 1; "
            "print(a, T.is_tensor(1.0), f is torch.float64, t.Tensor is torch.Tensor, "
            "t.linalg is torch.linalg, t.mce_probe_name, T.is_tensor(t.zeros(1)))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert res.stdout.split() == ["False", "False", "True", "True", "True", "1", "True"]
