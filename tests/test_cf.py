"""Every netCDF file mcengine writes passes the IOOS compliance checker's CF-1.8 suite with
zero errors (the checker's high-priority failures) and no checker exception, and gets the
mode a new file gets under the user's umask."""
import os
import stat

import numpy as np
import pytest

from mcengine.cli import main
from mcengine.results import open_dataset

ROOT = os.path.join(os.path.dirname(__file__), os.pardir, "experiments")


@pytest.fixture(scope="module")
def checker():
    runner = pytest.importorskip("compliance_checker.runner")
    suite = runner.CheckSuite()
    suite.load_all_available_checkers()

    def errors(path):
        """CF-1.8 errors (messages of failed high-priority checks) and checker exceptions."""
        ds = suite.load_dataset(str(path))
        try:
            groups, exceptions = suite.run_all(ds, ["cf:1.8"], skip_checks=[])["cf:1.8"]
            res = suite.build_structure("cf:1.8", groups, str(path))
        finally:
            ds.close()

        def failed(r):
            v = r.value
            return (v[0] < v[1]) if isinstance(v, (tuple, list)) else not v
        bad = [f"{r.name}: {m}" for r in res["high_priorities"] if failed(r)
               for m in (r.msgs or ["(no message)"])]
        return bad + [f"checker exception in {k}: {v}" for k, v in exceptions.items()]
    return errors


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield 0o644
    os.umask(old)


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_the_check_can_fail(checker, tmp_path):
    """A plain xarray write of int64 data with a string coordinate is not CF clean."""
    import xarray as xr
    ds = xr.Dataset({"n": ("k", np.arange(3, dtype=np.int64), {"long_name": "count",
                                                                  "units": "1"})},
                    coords={"k": ("k", np.array(["a", "b", "c"], dtype=object))})
    ds.to_netcdf(tmp_path / "bad.nc", engine="netcdf4")
    assert checker(tmp_path / "bad.nc")


@pytest.mark.slow
@pytest.mark.parametrize("experiment,extra", [
    # with the contrast variables (halo_x, halo_y, separation coordinates) switched on
    ("quickstart.yaml", ["--set", "outputs.contrast={every: 4, pad: 2}"]),
    # two nights (a string sweep coordinate) at one outer scale: the layout of the full
    # smoke run at a third of its cost
    ("paper/table2.yaml", ["--set", "wind.night=[2007-06-15, 2006-11-22]",
                           "--set", "atmosphere.L0=24.0"]),
    # every layer's wind on a layer dimension
    ("beyond/layers.yaml", []),
])
def test_experiment_outputs_are_cf_clean(checker, tmp_path, umask_022, experiment, extra):
    out = tmp_path / "out"
    assert main(["run", os.path.join(ROOT, experiment), "--smoke", "--out", str(out),
                 *extra]) == 0
    nc = [p for p in os.listdir(out) if p.endswith(".nc")]
    assert len(nc) == 1
    assert checker(out / nc[0]) == []
    assert _mode(out / nc[0]) == umask_022
    chunks = os.listdir(out / "chunks")
    assert chunks and all(_mode(out / "chunks" / c) == umask_022 for c in chunks)
    ds = open_dataset(str(out / nc[0]))
    assert ds["time"].attrs["units"] == "s"            # plain seconds again in memory
    for name, var in ds.variables.items():
        assert var.dtype != np.int64, name
        assert var.dtype != object or "units" not in var.attrs, name
    for dim in ds.dims:
        assert dim in ds.coords, f"dimension {dim} has no coordinate variable"


def test_wind_simulate_output_is_cf_clean(checker, tmp_path, umask_022):
    out = tmp_path / "night.nc"
    assert main(["wind", "simulate", "--hours", "0.02", "--out", str(out)]) == 0
    assert checker(out) == []
    assert _mode(out) == umask_022


@pytest.mark.slow
def test_wind_fit_output_is_cf_clean(checker, tmp_path, umask_022):
    night = tmp_path / "night.nc"
    assert main(["wind", "simulate", "--hours", "0.2", "--out", str(night)]) == 0
    assert main(["wind", "fit", str(night), "--out", str(tmp_path / "fit")]) == 0
    out = tmp_path / "fit" / "night_psd_fit.nc"
    assert checker(out) == []
    assert _mode(out) == umask_022
    import xarray as xr
    with xr.open_dataset(out) as ds:
        assert ds["psd_model"].attrs["units"] == ds["psd_estimate"].attrs["units"]
        assert ds.attrs["fit_d_stderr"] > 0 and ds.sizes["frequency"] > 100
