"""mcengine/_sections.py is what the schema generates: current, plain source, re-exported."""
import dataclasses
import os
import pickle
import sys
import types

import pytest

from mcengine import _sections, config
from mcengine.config import SCHEMA, SECTION_TYPES, Field, FrozenMap, parse_config, wind_section
from mcengine.gen_sections import DEFAULT_PATH, SECTIONS, render

ROOT = os.path.join(os.path.dirname(__file__), os.pardir)


def _checked_in():
    with open(os.path.join(ROOT, DEFAULT_PATH), encoding="utf-8") as fh:
        return fh.read()


def test_checked_in_sections_are_current():
    assert _checked_in() == render(), \
        "mcengine/_sections.py is stale: run python -m mcengine.gen_sections"


def test_a_new_schema_key_makes_the_checked_in_file_stale(monkeypatch):
    """The currency check can fail: a key added to the schema is a new field."""
    spec = dict(SCHEMA["ensemble"], retries=Field("int", 3, "a non-negative integer", low=0))
    monkeypatch.setitem(SCHEMA, "ensemble", spec)
    text = render()
    assert text != _checked_in()
    assert "    retries: int\n" in text and "a non-negative integer (default 3)." in text
    module = types.ModuleType("mcengine._regenerated")
    module.__package__ = "mcengine"
    monkeypatch.setitem(sys.modules, module.__name__, module)
    exec(compile(text, "_sections.py", "exec"), module.__dict__)
    assert [f.name for f in dataclasses.fields(module.EnsembleSection)] == list(spec)


def test_config_re_exports_the_generated_classes():
    for name, (cls_name, _) in SECTIONS.items():
        cls = getattr(_sections, cls_name)
        assert getattr(config, cls_name) is cls and SECTION_TYPES[name] is cls
        assert cls.__section__ == name and cls.__module__ == "mcengine._sections"
        assert cls.__dataclass_params__.frozen
        # typed fields an editor sees, in schema order, with no default of their own
        fields = [f for f in dataclasses.fields(cls) if f.name != "extra"]
        assert [f.name for f in fields] == list(SCHEMA[name])
        assert all(f.default is dataclasses.MISSING for f in fields)
        assert all(isinstance(f.type, str) and f.type for f in fields)
        assert all(f"    {key} : " in cls.__doc__ for key in SCHEMA[name])


def test_sections_hash_by_repr_compare_by_value_and_pickle():
    cfg = parse_config({"name": "t", "predictors": [{"name": "r", "kind": "rls"}],
                        "outputs": {"probes": [[1, 2]]}})
    for name in SCHEMA:
        sec = getattr(cfg, name)
        assert hash(sec) == hash((name, repr(sec)))
        back = pickle.loads(pickle.dumps(sec))
        assert back == sec and hash(back) == hash(sec) and repr(back) == repr(sec)
    other = dataclasses.replace(cfg.system, n=cfg.system.n + 1)
    assert other != cfg.system and hash(other) != hash(cfg.system)


def test_wind_section_reads_a_plugin_key_as_an_attribute():
    values = {k: f.default for k, f in SCHEMA["wind"].items()}
    wind = wind_section({**values, "model": "constant", "half_life": 0.005})
    assert wind.extra == FrozenMap({"half_life": 0.005}) and wind.half_life == 0.005
    with pytest.raises(AttributeError, match="'WindSection' object has no attribute 'halflife'"):
        wind.halflife
    back = pickle.loads(pickle.dumps(wind))
    assert back == wind and back.half_life == 0.005
    assert wind != wind_section(values)                  # extra takes part in equality
