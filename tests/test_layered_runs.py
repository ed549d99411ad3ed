"""Layered runs are planned, warned about and recorded from their layers' winds, never from
the top-level wind (which gives a layered run only its length)."""
import os

import numpy as np
import pytest
import yaml

from mcengine.config import ConfigError, load_config, parse_config
from mcengine.errors import InputError
from mcengine.plan import build_plan

PRED = [{"name": "hold", "kind": "classical", "spatial": 1, "temporal": 1, "train": 0.01},
        {"name": "scheduled", "kind": "scheduled", "spatial": 3, "temporal": 2,
         "speed_step": 1.0},
        {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 2, "speed_step": 1.0}]


def layered(speeds=(25.0, 40.0, 60.0), predictors=PRED, wind=None, **extra):
    frac = [round(1.0 / len(speeds), 6)] * len(speeds)
    frac[-1] = round(1.0 - sum(frac[:-1]), 6)
    doc = {"name": "lay", "system": {"n": 6},
           "atmosphere": {"layers": [{"fraction": f, "wind": {"speed": v, "direction": 30.0 * i}}
                                     for i, (f, v) in enumerate(zip(frac, speeds))]},
           "wind": {"duration": 0.06, **(wind or {})},
           "ensemble": {"realisations": 2, "seed": 3}, "predictors": predictors,
           "runtime": {"threads": 1, "progress": False}, **extra}
    doc.setdefault("analysis", {"window": [0.02, 0.06]})   # RLS start-ups outlast 0.06 s
    return doc


def test_plan_tables_and_warnings_follow_the_layers():
    plan = build_plan(parse_config(layered()))
    c = plan.cases[0]
    assert c.layer_speeds == (25.0, 40.0, 60.0) and c.max_speed == 60.0
    text = plan.describe()
    assert "v_max 60 m/s (layers 25/40/60)" in text and "v_max 12" not in text
    # the tables reach the fastest layer (a 25 m/s table clamped a 40 m/s layer before)
    assert c.tables["scheduled"][1] >= 60.0 and c.tables["ideal"][1] >= 60.0
    sched = next(p for p in c.predictors if p.name == "scheduled")
    assert sched.params["max_speed"] >= 60.0
    assert plan.warnings == ("atmosphere.layers[2].wind: the highest speed is 60 m/s, above "
                             "50 m/s, faster than ground-layer winds",)
    # an ARTFIMA layer: the plan's highest speed is that of the series the engine draws
    from mcengine.wind import layer_wind_keys, wind_series
    doc = layered((10.0, 20.0))
    doc["atmosphere"]["layers"][1]["wind"] = {"model": "artfima", "mean": 20.0, "std": 4.0}
    c = build_plan(parse_config(doc)).cases[0]
    cfg = c.config
    v = wind_series(cfg.atmosphere.layers[1].wind, 1000.0, c.frames,
                    layer_wind_keys(c.keys(range(2)), 1))
    assert c.layer_speeds[1] == pytest.approx(float(v.max()), rel=0, abs=0)
    assert c.layer_speeds[1] != 20.0


def test_a_table_end_below_a_layer_is_refused_in_one_line(tmp_path):
    preds = [dict(PRED[1], max_speed=20.0)]
    with pytest.raises(InputError) as err:
        build_plan(parse_config(layered((10.0, 40.0), preds)))
    msg = str(err.value)
    assert msg.startswith("predictors[0].max_speed: expected a table end of at least the "
                          "highest wind speed of any layer, 40 m/s") and "\n" not in msg
    build_plan(parse_config(layered((10.0, 40.0), [dict(PRED[1], max_speed=45.0)])))
    # the CLI: one line, exit 2
    from mcengine.cli import main
    path = tmp_path / "lay.yaml"
    path.write_text(yaml.safe_dump(layered((10.0, 40.0), preds)))
    assert main(["validate", str(path)]) == 2


@pytest.mark.parametrize("change,message", [
    (lambda d: d["atmosphere"]["layers"][1].pop("wind"),
     "atmosphere.layers[1].wind: required key is missing"),
    (lambda d: d["atmosphere"]["layers"][1].update(wind={}),
     "atmosphere.layers[1].wind: required key is missing"),
    (lambda d: d["atmosphere"]["layers"][0]["wind"].update(duration=3.0),
     "atmosphere.layers[0].wind.duration: expected no duration in a layer"),
    (lambda d: d["atmosphere"]["layers"][0]["wind"].update(model="measured"),
     "atmosphere.layers[0].wind.file: expected a path to a CSV or netCDF wind file"),
    (lambda d: d["wind"].update(speed=60.0),
     "wind.speed: expected only wind.duration beside atmosphere.layers"),
    (lambda d: d["wind"].update(model="artfima"),
     "wind.model: expected only wind.duration beside atmosphere.layers"),
    (lambda d: d["wind"].update(speed=[10.0, 20.0]),     # a sweep of an unused key
     "wind.speed: expected only wind.duration beside atmosphere.layers"),
    (lambda d: d["wind"].pop("duration"),
     "wind.duration: expected a positive run length in seconds for a layered run"),
])
def test_layer_winds_are_required_and_an_unused_top_level_wind_is_refused(change, message):
    doc = layered((10.0, 20.0))
    change(doc)
    with pytest.raises(InputError) as err:
        build_plan(parse_config(doc))
    assert str(err.value).startswith(message) and "\n" not in str(err.value), str(err.value)


def test_set_of_the_top_level_speed_is_refused_and_the_plan_follows_the_layers(repo_root):
    path = os.path.join(repo_root, "experiments", "beyond", "layers.yaml")
    with pytest.raises(ConfigError, match=r"^--set wind.speed=60: wind.speed: expected only "
                                          r"wind.duration beside atmosphere.layers"):
        load_config(path, ["wind.speed=60"])
    cfg = load_config(path)
    assert cfg.raw["wind"] == {"duration": 5.0}      # not shown: the run does not use it
    slow = build_plan(cfg, memory=64 * 2 ** 30).cases[0]
    fast = build_plan(load_config(path, ["atmosphere.layers[1].wind.speed=60"]),
                      memory=64 * 2 ** 30).cases[0]
    assert fast.max_speed == 60.0 and slow.max_speed == 20.0
    # each layer's strip is as long as its own fastest wind carries it (layer 1 along 90 deg
    # is on the exact strip)
    doc = layered((10.0, 20.0))
    doc["atmosphere"]["layers"][1]["wind"]["direction"] = 90.0
    mid = build_plan(parse_config(doc)).cases[0].resources
    doc["atmosphere"]["layers"][1]["wind"]["speed"] = 60.0
    big = build_plan(parse_config(doc)).cases[0].resources
    assert big.parts["strip"] > mid.parts["strip"] > 0


def test_layered_dataset_and_summary_record_every_layer(tmp_path):
    from mcengine.runs import run_experiment
    from mcengine.plots import write_summary
    from mcengine.results import open_dataset

    doc = layered((8.0, 40.0))
    doc["atmosphere"]["layers"][1].update(L0=40.0)
    doc["atmosphere"]["layers"][1]["wind"].update(direction_model="turn", t_turn=0.01,
                                                 turn_time=0.02, direction_end=170.0)
    doc["outputs"] = {"figures": False}
    ds, path = run_experiment(parse_config(doc), str(tmp_path / "out"), progress=False)
    back = open_dataset(path)
    for d in (ds, back):
        sp, di = d["layer_wind_speed"], d["layer_wind_direction"]
        assert sp.dims == ("layer", "realisation", "time") and sp.attrs["units"] == "m s-1"
        np.testing.assert_array_equal(sp.sel(layer=0).values, 8.0)
        np.testing.assert_array_equal(sp.sel(layer=1).values, 40.0)
        np.testing.assert_array_equal(di.sel(layer=0).values, 0.0)
        th = di.sel(layer=1).values
        assert th[:, 0].tolist() == [30.0, 30.0] and th[:, -1].tolist() == [170.0, 170.0]
        assert d["layer_fraction"].values.tolist() == [0.5, 0.5]
        assert d["layer_outer_scale"].values.tolist() == [24.0, 40.0]
        np.testing.assert_array_equal(d["wind_speed"].values, 8.0)      # layer 0's
        assert "layer 0" in d["wind_speed"].attrs["long_name"]
    note = ds.attrs["wind_note"]
    assert "2 frozen-flow layer(s)" in note and "constant 40 m/s" in note
    assert "turning 30 -> 170 deg" in note and "wind model 'constant'" not in note
    text = open(write_summary(ds, str(tmp_path / "summary.md"))).read()
    assert "layer 1 (0.5 of Cn2, L0 40 m): constant 40 m/s" in text
    assert "wind model 'constant'" not in text


def test_layer_file_paths_resolve_against_the_yaml_folder(tmp_path):
    t = np.arange(0, 2.0, 0.05)
    (tmp_path / "w.csv").write_text("time,speed\n" + "".join(f"{a},{9.0 + a}\n" for a in t))
    doc = layered((10.0, 20.0))
    doc["atmosphere"]["layers"][1]["wind"] = {"model": "measured", "file": "w.csv",
                                              "section": 0.5, "separation": 0.5,
                                              "filter": False}
    (tmp_path / "sub").mkdir()
    path = tmp_path / "sub" / "lay.yaml"
    doc["atmosphere"]["layers"][1]["wind"]["file"] = "../w.csv"
    path.write_text(yaml.safe_dump(doc))
    c = build_plan(load_config(str(path))).cases[0]
    assert c.config.atmosphere.layers[1].wind.file == str(tmp_path / "w.csv")
    assert 10.0 < c.layer_speeds[1] < 10.1        # realisation 1's section, 1-1.5 s
    doc["atmosphere"]["layers"][1]["wind"]["file"] = "missing.csv"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError, match=r"^atmosphere.layers\[1\].wind.file: expected an "
                                         r"existing CSV"):
        build_plan(load_config(str(path)))
