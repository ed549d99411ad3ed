"""The worked examples of docs/extending.md (examples/extending/): each is imported as a plugin
is, run in a tiny experiment, and checked against what it should give."""
import math
import os

import numpy as np
import pytest

import yaml

from mcengine.config import ConfigError, document_fields, load_config, numbers_doc, parse_config
from mcengine.engine import run_chunk
from mcengine.smoke import smoke_doc
from mcengine.plan import build_plan
from mcengine.results import assemble
from mcengine.wind import constant_direction, direction_series

HERE = os.path.dirname(os.path.abspath(__file__))
EXAMPLES = os.path.join(os.path.dirname(HERE), "examples", "extending")


@pytest.fixture(autouse=True)
def _examples_importable(monkeypatch):
    monkeypatch.syspath_prepend(EXAMPLES)


def _doc(wind=None, predictors=None, **over):
    doc = {"name": "ext", "system": {"n": 8, "noise_rms": 0.0},
           "wind": {"model": "constant", "speed": 2.0, "duration": 0.04, **(wind or {})},
           "ensemble": {"realisations": 2, "seed": 3},
           "predictors": predictors or [{"name": "hold", "kind": "hold"}],
           "runtime": {"threads": 1}}
    doc.update(over)
    return doc


def _run(doc):
    cfg = doc if not isinstance(doc, dict) else parse_config(doc)
    plan = build_plan(cfg)
    case = plan.cases[0]
    return plan, assemble(plan, {(0, (0, 1)): run_chunk(case, [0, 1])})


def test_wind_model_gusts_follows_its_formula_and_sizes_the_table():
    wind = {"model": "gusts:Gusts", "mean": 10.0, "amplitude": 3.0, "period": 0.02}
    plan, ds = _run(_doc(wind, [{"name": "ideal", "kind": "ideal", "speed_step": 0.5}]))
    t = ds["time"].values
    v = ds["wind_speed"].values                              # (realisation, time)
    np.testing.assert_allclose(v, np.broadcast_to(10 + 3 * np.sin(2 * np.pi * t / 0.02),
                                                  v.shape), rtol=0, atol=1e-12)
    # whole periods (40 frames = 2 periods): the sine averages out to the mean
    assert abs(v[0].mean() - 10.0) < 1e-12
    assert plan.cases[0].max_speed == 13.0                   # its closed form, no draw
    assert ds.attrs["wind_note"] == "wind model 'gusts:Gusts'"
    # its keys are wind keys only with it; period is a time of the run (--smoke scales it)
    with pytest.raises(ConfigError, match=r"^wind\.amplitude: unknown key"):
        parse_config(_doc({"amplitude": 3.0}))
    doc = _doc(wind, system={"n": 8})
    fields = dict(document_fields(doc))
    assert fields[("wind", "period")].time_like
    small = smoke_doc(doc)
    assert math.isclose(small["wind"]["period"] / small["wind"]["duration"], 0.02 / 0.04)


def test_direction_model_veer_turns_at_its_rate():
    wind = {"direction_model": "veer:Veer", "veer_rate": 90.0, "direction": 30.0}
    cfg = parse_config(_doc(wind))
    th = direction_series(cfg.wind, 0.0, 1000.0, 50, [(0, 0, 0), (0, 0, 1)]).numpy()
    np.testing.assert_allclose(np.diff(th, axis=1), 90.0 / 1000.0, rtol=1e-12)
    assert th[0, 0] == 30.0 and not constant_direction(cfg.wind)
    # in a layered run the dataset records the layer's direction: the same line
    layer = {"fraction": 1.0, "wind": {"speed": 2.0, **wind}}
    doc = _doc(atmosphere={"layers": [layer]})
    doc["wind"] = {"duration": 0.04}
    _, ds = _run(doc)
    assert "veering from 30 deg at 90 deg/s" in ds.attrs["wind_note"]
    got = ds["layer_wind_direction"].isel(layer=0).values
    np.testing.assert_allclose(got, np.broadcast_to(30.0 + 90.0 * ds["time"].values,
                                                    got.shape), atol=1e-9)
    still = parse_config(_doc({**wind, "veer_rate": 0.0}))
    assert constant_direction(still.wind)                    # the exact strip serves it
    with pytest.raises(ConfigError, match=r"^wind\.veer_rate: expected a rate"):
        parse_config(_doc({**wind, "veer_rate": "fast"}))


def test_predictor_scaled_hold_is_the_hold_at_gain_one():
    preds = [{"name": "hold", "kind": "hold"},
             {"name": "one", "kind": "scaled_hold:ScaledHold", "spatial": 1, "temporal": 1},
             {"name": "zero", "kind": "scaled_hold:ScaledHold", "spatial": 1, "temporal": 1,
              "gain": 0.0}]
    _, ds = _run(_doc(predictors=preds))
    rms = ds["residual_rms"]
    # gain 1 is the built-in hold, bit for bit
    np.testing.assert_array_equal(rms.sel(predictor="one").values,
                                  rms.sel(predictor="hold").values)
    # at 2 m/s the phase moves 4 mm of a 0.5 m pitch over the 2-frame delay: the hold's
    # residual is a small fraction of the phase itself (what gain 0 leaves)
    ratio = float(rms.sel(predictor="one").mean() / rms.sel(predictor="zero").mean())
    assert ratio < 0.1


def test_per_frame_metric_prediction_rms_is_the_gain_times_the_phase_rms():
    preds = [{"name": "zero", "kind": "scaled_hold:ScaledHold", "spatial": 1, "temporal": 1,
              "gain": 0.0},
             {"name": "half", "kind": "prediction_rms:HoldWithPredictionRMS", "spatial": 1,
              "temporal": 1, "gain": 0.5}]
    plan, ds = _run(_doc(predictors=preds, system={"n": 8, "noise_rms": 0.0,
                                                   "aperture": "circular"}))
    metric = ds["extra_prediction_rms"]
    assert metric.attrs["units"] == "1" and np.isnan(metric.sel(predictor="zero")).all()
    d = plan.config.system.delay
    # without noise the prediction made at frame t is 0.5 m(t) = 0.5 phi(t); gain 0 leaves
    # phi(t) as the residual of frame t: the same piston-removed RMS over the pupil, halved
    np.testing.assert_allclose(metric.sel(predictor="half").values[:, d:],
                               0.5 * ds["residual_rms"].sel(predictor="zero").values[:, d:],
                               rtol=1e-9)


def test_screen_generator_scaled_screens_is_the_spectral_sum_times_its_scale(tmp_path):
    # a turning wind: the built-in spectral sum on the grid's axes (a constant oblique one
    # would run on the sum in the wind's frame, other realisations)
    turn = {"direction_model": "turn", "direction": 30.0, "t_turn": 0.01, "turn_time": 0.02,
            "direction_end": 60.0}

    def run(atmosphere):       # from a YAML file, as `mcengine run` reads it
        path = tmp_path / "scaled.yaml"
        path.write_text(yaml.safe_dump(_doc(wind=turn, atmosphere=atmosphere)))
        return _run(load_config(str(path)))

    _, ref = run({"backend": "torch"})
    plan, one = run({"backend": "scaled_screens:ScaledScreens"})
    _, three = run({"backend": "scaled_screens:ScaledScreens", "scale": 3.0})
    hold = [ds["residual_rms"].sel(predictor="hold").values for ds in (ref, one, three)]
    np.testing.assert_array_equal(hold[1], hold[0])           # scale 1: bit for bit
    # the hold's residual φ(t) − φ(t − d) is linear in the phase: its mean square over the
    # pupil, the structure function at lag d, is scale² times the built-in's
    np.testing.assert_allclose(hold[2] ** 2, 9.0 * hold[0] ** 2, rtol=1e-12)
    assert np.isfinite(hold[0][:, 2:]).all()
    assert "atmosphere.backend=scaled_screens:ScaledScreens" in numbers_doc(plan.config)["plugins"]
    with pytest.raises(ConfigError, match=r"^atmosphere\.scale: expected a positive factor"):
        parse_config(_doc(atmosphere={"backend": "scaled_screens:ScaledScreens", "scale": 0}))
    with pytest.raises(ConfigError, match=r"^atmosphere\.scale: unknown key"):
        parse_config(_doc(atmosphere={"scale": 3.0}))         # its key only with it
