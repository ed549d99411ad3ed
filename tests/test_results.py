"""Results dataset: layout, CF metadata, summaries, atomic netCDF write and exact round trip."""
import os

import numpy as np
import pytest

from mcengine.config import parse_config
from mcengine.runs import run_experiment
from mcengine.engine import run_chunk
from mcengine.plan import analysis_window, build_plan
from mcengine.results import assemble, open_dataset, write_dataset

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


def _parts(plan):
    comp = FakeComponents()
    return {(c, r): run_chunk(plan.cases[c], r, components=comp) for c, r in plan.chunks}


@pytest.fixture(scope="module")
def ds():
    plan = build_plan(_cfg())
    return assemble(plan, _parts(plan))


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
    from mcengine.predictors.rls import startup_frames

    cfg = _cfg(predictors=[{"name": "r", "kind": "rls", "spatial": 3, "temporal": 5,
                            "forgetting": 0.99}])
    a, b, rule = analysis_window(cfg, 5.0)       # after the RLS start-up, not at 2 ms
    assert (a, b) == (pytest.approx((2 + 5 - 1 + startup_frames(45, 0.99)) * 1e-3), 5.0)
    assert rule.startswith("after the warm-up of 'r' (rls, forgetting 0.99")
    cfg = _cfg(predictors=[{"name": "a", "kind": "analytic", "spatial": 1, "temporal": 1}])
    assert analysis_window(cfg, 0.03) == (0.002, 0.03, "from the first predicted frame")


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
    assert len(os.listdir(tmp_path / "out" / "chunks")) == len(build_plan(cfg).chunks)


def test_intervals_are_data(ds):
    """Means, standard errors and 95 % intervals live in the dataset, labelled, and agree
    with mcengine.stats on the per-realisation window means."""
    from mcengine.stats import mean_interval, ratio_interval
    per = ds["rms_window_realisation"]
    assert per.dims == ("L0", "night", "predictor", "realisation")
    assert list(ds["ci_bound"].values) == [0.025, 0.975]
    m, se, lo, hi = mean_interval(per.values)
    np.testing.assert_allclose(ds["rms_window_mean"], m)
    np.testing.assert_allclose(ds["rms_window_mean_sem"], se)
    np.testing.assert_allclose(ds["rms_window_mean_ci"].isel(ci_bound=0), lo)
    r, se, lo, hi = ratio_interval(per.values, per.sel(predictor="ideal").values[..., None, :])
    np.testing.assert_allclose(ds["ratio_to_ideal_ci"].isel(ci_bound=1), hi)
    assert ds["ratio_to_ideal_ci"].dims == ("L0", "night", "predictor", "ci_bound")
    assert "Fieller" in ds["ratio_to_ideal_ci"].attrs["method"]
    assert "Student t" in ds["rms_window_mean_ci"].attrs["method"]
    assert ds["regret"].attrs["units"] == ds["regret_mean_ci"].attrs["units"] == "rad2 s"
    c = ds["ratio_to_ideal_ci"]
    assert bool(((c.isel(ci_bound=0) <= ds["ratio_to_ideal"])
                 & (ds["ratio_to_ideal"] <= c.isel(ci_bound=1))).all())


def _conclusion_ds(forgetting_gap, seed=0):
    """A dataset whose per-realisation RMS is set by hand: a realisation effect shared by
    every predictor (common random numbers), forgetting `forgetting_gap` rad below batch."""
    from mcengine.results import summarise
    cfg = _cfg(atmosphere={"L0": 24.0}, wind={"model": "night", "night": "2007-06-15",
                                              "section": 0.03},
               ensemble={"realisations": 6, "seed": 3, "chunk": 3},
               predictors=[{"name": "batch", "kind": "reset_batch", "spatial": 3,
                            "temporal": 5, "train": 0.01, "reset_every": 0.01},
                           {"name": "forgetting", "kind": "rls", "spatial": 3, "temporal": 5,
                            "forgetting": 0.99},
                           {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 5}],
               # the RLS start-up is longer than this run: the window is chosen
               analysis={"window": [0.01, 0.03]}, outputs={})
    plan = build_plan(cfg)
    ds = assemble(plan, _parts(plan))
    rng = np.random.default_rng(seed)
    shared = 0.3 + 0.02 * rng.standard_normal((1, 6, 1))
    own = 0.002 * rng.standard_normal((3, 6, 30))
    level = np.array([0.40, 0.40 - forgetting_gap, 0.33])[:, None, None]
    rr = ds["residual_rms"].copy(data=level + shared + own)
    return summarise(ds.assign(residual_rms=rr.where(ds["residual_rms"].notnull())))


@pytest.mark.parametrize("gap,want", [(0.03, "yes"), (0.0, "not resolved"), (-0.03, "no")])
def test_summary_states_conclusions_with_intervals(tmp_path, gap, want):
    import re

    from mcengine.plots import write_summary
    ds = _conclusion_ds(gap)
    text = open(write_summary(ds, str(tmp_path / "summary.md")), encoding="utf-8").read()
    line = next(x for x in text.splitlines() if x.startswith("2. "))
    m = re.search(r"\*\*(yes|no|not resolved)\*\* \((?:by|difference) (-?[\d.]+) "
                  r"\[(-?[\d.]+), (-?[\d.]+)\]\)", line)
    assert m, line
    assert m.group(1) == want
    d, lo, hi = map(float, m.group(2, 3, 4))
    assert lo <= d <= hi
    assert d == pytest.approx(gap / 0.63, abs=0.01)      # (x_batch − x_forget) / x_ideal
    assert text.count("synthetic") == 1                  # one note on synthetic nights
    assert "Scale differs from the paper's" in text      # 6 x 6 grid beside Table 2
    assert "rad² s" in text and "rad² ms" not in text    # regret: the dataset's unit
