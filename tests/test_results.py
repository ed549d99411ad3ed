"""Results dataset: layout, CF metadata, summaries, atomic netCDF write and exact round trip."""
import os

import numpy as np
import pytest

from mcengine.config import parse_config
from mcengine.ensemble import plan_chunks, run_experiment
from mcengine.engine import run_chunk
from mcengine.results import analysis_window, assemble, open_dataset, write_dataset

from _engine_fakes import FakeComponents


def _cfg(**extra):
    doc = {"name": "res", "system": {"n": 6, "delay": 2},
           "atmosphere": {"L0": [24.0, 80.0]},
           "wind": {"model": "night", "night": ["2007-06-15", "2006-11-22"], "section": 0.03},
           "ensemble": {"realisations": 3, "seed": 3, "chunk": 2},
           "predictors": [{"name": "classical", "kind": "batch", "spatial": 1, "temporal": 1,
                           "train": 0.005},
                          {"name": "batch", "kind": "reset_batch", "spatial": 3, "temporal": 5,
                           "train": 0.01, "reset_every": 0.01},
                          {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 5}],
           "outputs": {"probes": [[2, 2]], "snapshots": [0.02]}}
    doc.update(extra)
    return parse_config(doc)


def _parts(cfg):
    comp = FakeComponents()
    cases = cfg.cases()
    return {(c, r): run_chunk(cases[c].config, c, r, components=comp)
            for c, r in plan_chunks(cfg)}


@pytest.fixture(scope="module")
def ds():
    cfg = _cfg()
    return assemble(cfg, _parts(cfg))


def test_layout_and_cf_metadata(ds):
    assert ds["residual_rms"].dims == ("L0", "night", "predictor", "realisation", "time")
    assert ds["wind_speed"].dims == ("L0", "night", "realisation", "time")
    assert ds.sizes["time"] == 30 and ds.sizes["realisation"] == 3
    assert list(ds["predictor"].values) == ["classical", "batch", "ideal"]
    np.testing.assert_allclose(ds["time"].values[:3], [0, 1e-3, 2e-3])
    assert ds["residual_rms"].attrs["units"] == "rad"
    assert ds["wind_speed"].attrs["units"] == "m s-1"
    for name, var in ds.variables.items():
        assert "long_name" in var.attrs, name
        # strings carry no units (CF); every number does
        assert ("units" in var.attrs) == (var.dtype != object), name
        assert var.dtype != np.int64, name
    for key in ("config", "seed", "versions", "git_commit", "noise_reference"):
        assert key in ds.attrs
    assert "synthetic" in ds.attrs["wind_note"]


def test_summaries(ds):
    r = ds["residual_rms"]
    np.testing.assert_allclose(ds["rms_mean"], r.mean("realisation"))
    np.testing.assert_allclose(ds["rms_std"], r.std("realisation", ddof=1))
    np.testing.assert_allclose(ds["rms_sem"], r.std("realisation", ddof=1) / np.sqrt(3))
    assert ds["ratio_to_ideal"].dims == ("L0", "night", "predictor")
    np.testing.assert_allclose(ds["ratio_to_ideal"].sel(predictor="ideal"), 1.0)
    w = ds["time"] >= 0.01 - 1e-12
    want = ds["rms_mean"].where(w).mean("time") / ds["rms_mean"].sel(predictor="ideal").where(w).mean("time")
    np.testing.assert_allclose(ds["ratio_to_ideal"], want)
    # default window: after the longest initial batch training (0.01 s)
    assert ds.attrs["analysis_window_start_s"] == pytest.approx(0.01)


def test_window_rules():
    cfg = _cfg(analysis={"window": [0.005, 0.02]})
    assert analysis_window(cfg, 0.03)[:2] == (0.005, 0.02)
    cfg = _cfg(predictors=[{"name": "r", "kind": "rls"}])
    assert analysis_window(cfg, 0.03)[:2] == (0.002, 0.03)


def test_write_reopen_identical(ds, tmp_path):
    path = str(tmp_path / "res.nc")
    write_dataset(ds, path)
    assert os.listdir(tmp_path) == ["res.nc"]            # no temporary left behind
    back = open_dataset(path)
    assert back.identical(ds)
    write_dataset(back, path)                              # overwrite in place, atomically
    assert open_dataset(path).identical(ds)


def test_run_experiment_writes_and_skips_finished(tmp_path):
    cfg = _cfg()
    ds, path = run_experiment(cfg, str(tmp_path / "out"), components=FakeComponents(),
                              progress=False)
    assert path == str(tmp_path / "out" / "res.nc")
    assert open_dataset(path).identical(ds)
    assert len(os.listdir(tmp_path / "out" / "chunks")) == len(plan_chunks(cfg))
