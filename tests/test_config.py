"""Config: YAML -> frozen dataclasses, one-line key-path errors, sweeps, overrides, validate CLI."""
import dataclasses
import re

import pytest

from mcengine.cli import main
from mcengine.config import ConfigError, apply_overrides, load_config, parse_config

BASE = {"name": "t", "predictors": [{"name": "p", "kind": "rls", "spatial": 3, "temporal": 2}]}


def parse(**sections):
    doc = dict(BASE)
    doc.update(sections)
    return parse_config(doc)


def test_defaults_and_frozen():
    cfg = parse()
    assert cfg.system.n == 74 and cfg.system.pitch == 0.5 and cfg.system.delay == 2
    assert cfg.atmosphere.r0 == 0.13 and cfg.atmosphere.L0 == 24.0
    assert cfg.predictors[0].params["forgetting"] == 1.0 and cfg.predictors[0].temporal == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.name = "x"
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.system.n = 3
    assert cfg.cases()[0].config is cfg and cfg.dims == ()


@pytest.mark.parametrize("sections,message", [
    ({"atmosphere": {"L0": [24, "eighty"]}},
     "atmosphere.L0[1]: expected a positive number of metres, got 'eighty'"),
    ({"atmosphere": {"LO": 3}}, "atmosphere.LO: unknown key; did you mean 'L0'?"),
    ({"system": {"delay": 0}}, "system.delay: expected an integer number of frames, at least 1, got 0"),
    ({"system": {"n": 7.5}}, "system.n: expected an integer number of phase points"),
    ({"system": {"aperture": "hexagon"}}, "system.aperture: expected one of square, circular, elt"),
    ({"atmosphere": {"wind_direction": "north"}}, "atmosphere.wind_direction: expected an angle"),
    ({"atmosphere": {"layers": [{"fraction": 0.5, "wind": {"speed": 9.0}}]}},
     "atmosphere.layers: expected Cn2 fractions summing to 1"),
    ({"wind": {"direction_model": "spin"}}, "wind.direction_model: expected one of constant"),
    ({"atmosphere": {"backend": "hcipy"}, "wind": {"direction_model": "turn"}},
     "atmosphere.backend: expected torch for layers"),
    ({"ensemble": {"realisations": 0}}, "ensemble.realisations: expected a positive integer, got 0"),
    ({"predictors": []}, "predictors: expected a non-empty list of predictors"),
    ({"predictors": [{"name": "a", "kind": "rsl"}]}, "did you mean 'rls'?"),
    ({"predictors": [{"name": "a", "kind": "rls", "spatial": 2}]}, "predictors[0].spatial: expected an odd"),
    ({"predictors": [{"name": "a", "kind": "rls"}, {"name": "a", "kind": "ideal"}]},
     "predictors[1].name: expected a name not used by another predictor, got 'a'"),
    ({"predictors": [{"name": "a", "kind": "rls", "forgeting": 0.9}]},
     "predictors[0].forgeting: unknown key; did you mean 'forgetting'?"),
    ({"system": {"pitch": [0.5, 1.0]}}, "system.pitch: expected a positive number of metres (this key cannot be swept)"),
    ({"sytem": {}}, "sytem: unknown key; did you mean 'system'?"),
    ({"runtime": {"kernel": "numba"}},
     "runtime.kernel: expected one of auto, compiled, torch, got 'numba'"),
])
def test_errors_are_one_line_with_key_path(sections, message):
    with pytest.raises(ConfigError) as err:
        parse(**sections)
    text = str(err.value)
    assert message in text and "\n" not in text


def test_sweeps_are_cartesian_product_in_schema_order():
    cfg = parse(atmosphere={"L0": [24.0, 80.0]},
                wind={"model": "night", "night": ["2007-06-15", "2008-05-09", "2006-11-22"]})
    assert cfg.dims == ("L0", "night")
    cases = cfg.cases()
    assert len(cases) == 6
    assert [dict(c.coords) for c in cases[:2]] == [{"L0": 24.0, "night": "2007-06-15"},
                                                  {"L0": 24.0, "night": "2008-05-09"}]
    assert cases[4].config.atmosphere.L0 == 80.0 and cases[4].config.wind.night == "2008-05-09"
    assert all(c.config.sweeps == () for c in cases)


def test_yaml_dates_become_night_labels(tmp_path):
    p = tmp_path / "e.yaml"
    p.write_text("name: e\nwind: {model: night, night: [2007-06-15, 2006-11-22]}\n"
                 "predictors:\n  - {name: a, kind: ideal}\n")
    cfg = load_config(p)
    assert cfg.sweeps[0].values == ("2007-06-15", "2006-11-22")
    assert "2007-06-15" in cfg.to_yaml()


def test_overrides_and_predictor_index():
    doc = apply_overrides(BASE, ["atmosphere.L0=[24, 80]", "predictors[0].forgetting=0.99",
                                 "system.noise_ratio=0.5"])
    cfg = parse_config(doc)
    assert cfg.dims == ("L0",) and cfg.predictors[0].params["forgetting"] == 0.99
    assert cfg.system.noise_ratio == 0.5
    with pytest.raises(ConfigError, match="--set"):
        apply_overrides(BASE, ["nonsense"])


def test_noise_rms_and_ratio_are_exclusive():
    with pytest.raises(ConfigError, match="either noise_rms or noise_ratio"):
        parse(system={"noise_rms": 0.5, "noise_ratio": 0.02})
    assert parse(system={"noise_rms": 0.5}).system.noise_rms == 0.5


def test_validate_cli_exit_codes(tmp_path, capsys):
    good = tmp_path / "good.yaml"
    good.write_text("name: g\natmosphere: {L0: [24, 80]}\nwind: {duration: 1.0}\npredictors:\n  - {name: a, kind: rls}\n")
    assert main(["validate", str(good)]) == 0
    assert "2 case(s)" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: b\natmosphere: {L0: [24, eighty]}\npredictors:\n  - {name: a, kind: rls}\n")
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("mcengine: error: bad.yaml: atmosphere.L0[1]: expected a positive number "
                   "of metres, got 'eighty'")
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: [unclosed\n")
    assert main(["validate", str(broken)]) == 2
    assert "invalid YAML at line" in capsys.readouterr().err
    assert main(["validate", str(tmp_path / "missing.yaml")]) == 2
    assert "cannot read experiment file" in capsys.readouterr().err


def test_every_shipped_experiment_validates(repo_root):
    import glob
    import os

    files = glob.glob(os.path.join(repo_root, "experiments", "**", "*.yaml"), recursive=True)
    assert files
    for f in files:
        load_config(f)


def test_yaml_1_2_numbers(tmp_path):
    """1e9 and 4e-4 are floats (YAML 1.2), not the strings YAML 1.1 makes of them."""
    f = tmp_path / "e.yaml"
    f.write_text("name: e\nsystem: {noise_ratio: 4e-4, noise_reference: point}\n"
                 "wind: {duration: 1e-1}\npredictors:\n"
                 "  - {name: a, kind: batch, rcond: 1e-9, train: 5E-2}\n")
    cfg = load_config(f)
    assert cfg.system.noise_ratio == 4e-4 and cfg.wind.duration == 0.1
    assert cfg.predictors[0].params["rcond"] == 1e-9 and cfg.predictors[0].params["train"] == 0.05
    assert load_config(f, ["system.noise_ratio=1e9"]).system.noise_ratio == 1e9
    # integers, dates and words keep their YAML meaning
    assert load_config(f, ["system.n=12"]).system.n == 12
    assert load_config(f, ["wind.model=night", "wind.night=2008-05-09"]).wind.night == "2008-05-09"


def test_set_indexes_lists_both_ways():
    doc = {"name": "t", "predictors": [{"name": "a", "kind": "rls"}, {"name": "b", "kind": "rls"},
                                       {"name": "c", "kind": "rls"}]}
    dotted = apply_overrides(doc, ["predictors.2.forgetting=0.99"])
    bracket = apply_overrides(doc, ["predictors[2].forgetting=0.99"])
    assert dotted == bracket and dotted["predictors"][2]["forgetting"] == 0.99
    assert parse_config(dotted).predictors[2].params["forgetting"] == 0.99
    with pytest.raises(ConfigError, match=r"index \[3\] is out of range"):
        apply_overrides(doc, ["predictors.3.forgetting=0.99"])


@pytest.mark.parametrize("item,message", [
    ("atmosphere.L0=[24, 80", "--set atmosphere.L0=[24, 80: expected a YAML value after '=', "
                              "got invalid YAML '[24, 80'"),
    ("wind.speed={a: 1", "got invalid YAML '{a: 1'"),
    ("no_equals_sign", "--set: expected key.path=value (e.g. predictors.2.forgetting=0.99"),
    ("predictors.x-y.a=1", "expected a key path of names and list indices"),
])
def test_set_errors_say_what_is_wrong(item, message):
    with pytest.raises(ConfigError) as err:
        apply_overrides({"name": "t"}, [item])
    assert str(err.value).startswith(message) or message in str(err.value), str(err.value)


def test_relative_paths_resolve_against_the_yaml_folder(tmp_path, monkeypatch):
    folder = tmp_path / "exp"
    folder.mkdir()
    f = folder / "e.yaml"
    f.write_text("name: e\nwind: {model: measured, file: data/wind.csv}\n"
                 "outputs: {dir: out/e}\npredictors:\n  - {name: a, kind: rls}\n")
    monkeypatch.chdir(tmp_path)
    cfg = load_config(f)
    assert cfg.wind.file == str(folder / "data" / "wind.csv")
    assert cfg.outputs.dir == "out/e"              # outputs stay relative to the current folder
    # a path typed on the command line is relative to the current folder
    assert load_config(f, ["wind.file=here.csv"]).wind.file == "here.csv"
    absolute = str(tmp_path / "abs.csv")
    assert load_config(f, [f"wind.file={absolute}"]).wind.file == absolute


def _declared_fields():
    """(label, key, Field) of every declared key: sections, layers, predictors' common keys
    and every built-in kind's."""
    from mcengine.config import BOILING_KEYS, LAYER_KEYS, PREDICTOR_COMMON, R0_MODEL_KEYS, SCHEMA
    from mcengine.predictors import PREDICTORS, declared_parameters

    for sec, spec in SCHEMA.items():
        for key, f in spec.items():
            yield f"{sec}.{key}", key, f
    for key, f in LAYER_KEYS.items():
        yield f"atmosphere.layers[].{key}", key, f
    for key, f in R0_MODEL_KEYS.items():
        yield f"atmosphere.r0_model.{key}", key, f
    for key, f in BOILING_KEYS.items():
        yield f"atmosphere.boiling.{key}", key, f
    for key, f in PREDICTOR_COMMON.items():
        yield f"predictors[].{key}", key, f
    for kind, cls in PREDICTORS.items():
        for key, f in declared_parameters(cls).items():
            yield f"predictors[kind {kind}].{key}", key, f


_TIME_UNITS = ("s", "ms", "min", "h")
_TIME_WORDS = re.compile(r"\b(seconds?|hours?|minutes?|times?|duration|interval|window)\b")
_TIME_NAMES = re.compile(r"(^t_|_time$|tau|duration|train|every|window|snapshot|section"
                         r"|separation|hours|period|delay)")


def test_every_time_like_key_is_marked():
    """A key in a unit of time, or one without a unit whose name or phrase speaks of time,
    says whether --smoke scales it (time_like True or False): the schema cannot grow an
    unscaled time unnoticed."""
    unmarked, wrong_unit = [], []
    for label, key, f in _declared_fields():
        looks = f.unit in _TIME_UNITS or (not f.unit and bool(
            _TIME_WORDS.search(f.expected) or _TIME_NAMES.search(key)))
        if looks and f.time_like is None:
            unmarked.append(label)
        if (f.time_like and f.unit != "s") or (re.search(r"\bseconds?\b", f.expected)
                                               and f.unit != "s"):
            wrong_unit.append(label)
    assert not unmarked, f"time-like keys without time_like=True/False: {unmarked}"
    assert not wrong_unit, f"times not declared in seconds (unit='s'): {wrong_unit}"
    marked = {label for label, _, f in _declared_fields() if f.time_like}
    assert {"wind.t_turn", "wind.turn_time", "wind.direction_tau", "wind.t_jump",
            "analysis.window", "outputs.snapshots", "predictors[kind reset_batch].reset_every",
            "predictors[kind reset_batch].window", "atmosphere.r0_model.timescale",
            "atmosphere.boiling.timescale"} <= marked


@pytest.mark.parametrize("boiling,message", [
    ({"timescale": 0}, "atmosphere.boiling.timescale: expected a positive time in seconds or "
     ".inf, got 0"),
    ({"timescale": -0.5}, "atmosphere.boiling.timescale: expected a positive time in seconds "
     "or .inf, got -0.5"),
    ({"timescale": float("nan")}, "atmosphere.boiling.timescale: expected a positive time in "
     "seconds or .inf, got nan"),
    ({"timescale": "1 s"}, "atmosphere.boiling.timescale: expected a positive time in "
     "seconds or .inf, got '1 s'"),
    ({"timescale": 0.1, "exponent": float("nan")},
     "atmosphere.boiling.exponent: expected a finite exponent, got nan"),
    ({"timescale": 0.1, "exponent": float("inf")},
     "atmosphere.boiling.exponent: expected a finite exponent, got inf"),
    ({"timescale": 0.1, "reference": float("nan")},
     "atmosphere.boiling.reference: expected a positive wavenumber in cycles/m, got nan"),
    ({"timescale": 0.1, "reference": 0.0},
     "atmosphere.boiling.reference: expected a positive wavenumber in cycles/m, got 0"),
    ({"exponent": 1.0}, "atmosphere.boiling.timescale: expected a positive time in seconds"),
    ({"timescale": 0.1, "exponnent": 1.0},
     "atmosphere.boiling.exponnent: unknown key; did you mean 'exponent'?"),
    (0.1, "atmosphere.boiling: expected null or {timescale"),
])
def test_bad_boiling_is_one_line(boiling, message):
    with pytest.raises(ConfigError) as err:
        parse(atmosphere={"boiling": boiling})
    assert message in str(err.value) and "\n" not in str(err.value)
    layered = {"layers": [{"fraction": 1.0, "wind": {"speed": 9.0}, "boiling": boiling}]}
    with pytest.raises(ConfigError) as err:
        parse(atmosphere=layered)
    assert message.replace("atmosphere.boiling", "atmosphere.layers[0].boiling") in str(err.value)


def test_boiling_on_hcipy_is_refused_before_the_run(tmp_path, capsys):
    """hcipy's layer cannot boil: validate and run refuse it with one line, exit 2, nothing
    written."""
    f = tmp_path / "h.yaml"
    f.write_text("name: h\natmosphere: {backend: hcipy, boiling: {timescale: 0.1}}\n"
                 "wind: {duration: 1.0}\npredictors:\n  - {name: a, kind: rls}\n")
    out = tmp_path / "out"
    for cmd in (["validate", str(f)], ["run", str(f), "--out", str(out)]):
        assert main(cmd) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and err.startswith(
            "mcengine: error: atmosphere.boiling: the screens of backend 'hcipy' cannot boil; "
            "expected backend torch"), err
    assert not out.exists() or not any(out.iterdir())


def test_boiling_keeps_frozen_fingerprints_and_smoke_scales_its_timescale():
    from mcengine.config import fingerprint
    from mcengine.smoke import smoke_doc
    frozen = parse(wind={"duration": 3.0})
    assert fingerprint(frozen) == fingerprint(parse(wind={"duration": 3.0},
                                                    atmosphere={"boiling": None}))
    boiling = parse(wind={"duration": 3.0}, atmosphere={"boiling": {"timescale": 0.5}})
    assert fingerprint(boiling) != fingerprint(frozen)
    doc = smoke_doc(boiling.raw)
    assert doc["atmosphere"]["boiling"]["timescale"] == pytest.approx(0.5 * 0.3 / 3.0)
