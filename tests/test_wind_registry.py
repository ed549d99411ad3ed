"""Wind-speed and direction models are registries, built-ins and plugins alike: the schema's
wind keys and choices come from the classes, the direction models are listed once, and a
plugin joins by 'module:Class' or an entry point, its source in the fingerprint."""
import sys

import pytest

from mcengine import registry
from mcengine.config import SCHEMA, ConfigError, fingerprint, parse_config
from mcengine.registry import builtin_names, declared_parameters
from mcengine.wind import DIRECTION_MODELS, speed_model, wind_series

CALM = '''
import torch
from mcengine.schema import positive
from mcengine.wind import WindModel

class Calm(WindModel):
    """A speed that halves every half_life seconds from v_start."""
    parameters = {"v_start": positive("a positive speed in m/s", 8.0, unit="m/s"),
                  "half_life": positive("a positive time in seconds", 0.01, unit="s",
                                        time_like=True)}

    @classmethod
    def series(cls, wind, times, keys, dtype, device):
        t = torch.as_tensor(times, dtype=dtype, device=device)
        return (wind.v_start * 0.5 ** (t / wind.half_life)).expand(len(keys), -1).clone()
'''


def _doc(**wind):
    return {"name": "w", "wind": {"duration": 0.02, **wind},
            "predictors": [{"name": "h", "kind": "hold"}]}


def test_the_schema_takes_the_models_keys_and_names_from_the_registries():
    speed = builtin_names(registry.wind_models)
    turn = builtin_names(registry.direction_models)
    assert speed == ("constant", "jump", "artfima", "night", "measured")
    assert turn == DIRECTION_MODELS == ("constant", "turn", "wander", "night", "measured")
    assert SCHEMA["wind"]["model"].choices == speed
    assert SCHEMA["wind"]["direction_model"].choices == turn
    own = {"model", "duration", "direction_model", "direction"}
    declared = {k for fam in (registry.wind_models, registry.direction_models)
                for n in builtin_names(fam) for k in declared_parameters(fam[n])}
    assert set(SCHEMA["wind"]) == own | declared
    # what the run asks of a model, not its name
    cfg = parse_config(_doc(model="night"))
    assert speed_model(cfg.wind).duration(cfg.wind) == cfg.wind.section


def test_an_entry_point_wind_model_runs_and_enters_the_fingerprint(tmp_path, monkeypatch):
    site = tmp_path / "site"
    (site / "calmplug").mkdir(parents=True)
    (site / "calmplug" / "__init__.py").write_text(CALM)
    info = site / "calmplug-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: calmplug\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[mcengine.wind_models]\ncalm = calmplug:Calm\n")
    monkeypatch.syspath_prepend(str(site))
    cfg = parse_config(_doc(model="calm", v_start=4.0, half_life=0.005))
    assert cfg.wind.v_start == 4.0 and cfg.wind.extra["half_life"] == 0.005
    v = wind_series(cfg.wind, 1000.0, 11, [(0, 0, 0)])[0]
    # two half-lives after the start the speed is a quarter
    assert float(v[10]) == pytest.approx(1.0, rel=1e-12)
    plain = parse_config(_doc(model="constant"))
    assert "wind.model=calm" in registry.plugin_identities(cfg)
    assert registry.plugin_identities(plain) == {}
    assert fingerprint(cfg) != fingerprint(parse_config(_doc(model="calm", v_start=5.0)))
    with pytest.raises(ConfigError, match=r"^wind\.v_start: expected a positive speed"):
        parse_config(_doc(model="calm", v_start=-1.0))
    sys.modules.pop("calmplug", None)


def test_unknown_models_keep_their_one_line_errors():
    with pytest.raises(ConfigError, match=r"^wind\.model: expected one of constant, jump, "
                       r"artfima, night, measured, got 'gale'$"):
        parse_config(_doc(model="gale"))
    with pytest.raises(ConfigError, match=r"^wind\.direction_model: cannot import module "
                       r"'nosuch' of 'nosuch:Spin'"):
        parse_config(_doc(direction_model="nosuch:Spin"))
