"""Screen generators are a registry family like the others: ``atmosphere.backend`` takes the
built-in names (read from the registry), a ``module:Class`` path (importable or beside the
YAML) or an entry point of ``mcengine.screens``; the class declares what the plan asks, a
generator that cannot boil is refused before anything starts, and its source enters the
fingerprint."""
import sys

import pytest

from mcengine import registry
from mcengine.cli import main
from mcengine.config import SCHEMA, ConfigError, fingerprint, load_config, parse_config
from mcengine.plan import build_plan
from mcengine.registry import builtin_names, plugin_identities

FROZEN = '''
from mcengine.turbulence import SpectralScreens
from mcengine.turbulence.spectral import spectral_memory


class Frozen(SpectralScreens):
    """The spectral sum, declared unable to boil or turn."""
    can_boil = False
    can_turn = False
    statistics = "theory"

    @staticmethod
    def exact_for(direction, constant):
        return True

    @staticmethod
    def memory(n, pitch, L0, duration, max_speed, block, resolution, modes_per_octave, boiling):
        return 0, spectral_memory(n, L0, 1, block=block)


class Undeclared(SpectralScreens):
    """steps and reset, but nothing the plan asks."""
'''


def _doc(**atmosphere):
    return {"name": "s", "system": {"n": 8}, "atmosphere": atmosphere,
            "wind": {"speed": 3.0, "duration": 0.02},
            "predictors": [{"name": "h", "kind": "hold"}]}


@pytest.fixture
def plugin_dir(tmp_path):
    (tmp_path / "frozenmod.py").write_text(FROZEN)
    yield tmp_path
    sys.modules.pop("frozenmod", None)


def _yaml(folder, **atmosphere):
    atm = ", ".join(f"{k}: {v}" for k, v in atmosphere.items())
    path = folder / "s.yaml"
    path.write_text(f"name: s\nsystem: {{n: 8}}\natmosphere: {{{atm}}}\n"
                    "wind: {speed: 3.0, duration: 0.02}\npredictors:\n  - {name: h, kind: hold}\n")
    return str(path)


def test_the_backend_choices_come_from_the_registry():
    assert builtin_names(registry.screen_backends) == ("torch", "hcipy")
    assert SCHEMA["atmosphere"]["backend"].choices == ("torch", "hcipy")
    with pytest.raises(ConfigError, match=r"^atmosphere\.backend: expected one of torch, hcipy, "
                       r"got 'torhc'"):
        parse_config(_doc(backend="torhc"))
    with pytest.raises(ConfigError, match=r"^atmosphere\.backend: cannot import module "
                       r"'nosuch' of 'nosuch:Screens'"):
        parse_config(_doc(backend="nosuch:Screens"))


def test_a_plugin_beside_the_yaml_runs_and_enters_the_fingerprint(plugin_dir):
    cfg = load_config(_yaml(plugin_dir, backend="'frozenmod:Frozen'"))
    ident = plugin_identities(cfg)["atmosphere.backend=frozenmod:Frozen"]
    assert ident["class"] == "frozenmod:Frozen" and len(ident["source"]) == 16
    plan = build_plan(cfg)                  # the plan asks the class (its memory, its choice)
    assert plan.cases[0].config.atmosphere.backend == "frozenmod:Frozen"
    before = fingerprint(cfg)
    with open(plugin_dir / "frozenmod.py", "a") as fh:
        fh.write("\n# an edit\n")
    assert fingerprint(cfg) != before
    assert plugin_identities(parse_config(_doc(backend="torch"))) == {}


def test_a_plugin_that_cannot_boil_or_turn_is_refused_in_one_line(plugin_dir, capsys):
    f = _yaml(plugin_dir, backend="'frozenmod:Frozen'", boiling="{timescale: 0.1}")
    out = plugin_dir / "out"
    for cmd in (["validate", f], ["run", f, "--out", str(out)]):
        assert main(cmd) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and err.startswith(
            "mcengine: error: atmosphere.boiling: the screens of backend 'frozenmod:Frozen' "
            "cannot boil; expected backend torch"), err
    assert not out.exists() or not any(out.iterdir())
    doc = _doc(backend="frozenmod:Frozen")
    doc["wind"]["direction_model"] = "turn"
    with pytest.raises(ConfigError, match=r"^atmosphere\.backend: expected torch for layers or "
                       r"a changing wind direction, got 'frozenmod:Frozen'$"):
        parse_config(doc, str(plugin_dir / "s.yaml"))


def test_a_class_that_declares_nothing_is_refused(plugin_dir):
    with pytest.raises(ConfigError, match=r"^atmosphere\.backend: expected frozenmod:Undeclared "
                       r"to be a screen generator .* without exact_for, memory, can_boil, "
                       r"can_turn$"):
        parse_config(_doc(backend="frozenmod:Undeclared"), str(plugin_dir / "s.yaml"))
    with pytest.raises(ConfigError, match=r"did you mean 'frozenmod:Frozen'\?"):
        parse_config(_doc(backend="frozenmod:Frozn"), str(plugin_dir / "s.yaml"))


def test_an_entry_point_screen_generator(tmp_path, monkeypatch):
    site = tmp_path / "site"
    (site / "frozenplug").mkdir(parents=True)
    (site / "frozenplug" / "__init__.py").write_text(FROZEN)
    info = site / "frozenplug-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: frozenplug\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[mcengine.screens]\nfrozen = frozenplug:Frozen\n")
    monkeypatch.syspath_prepend(str(site))
    cfg = parse_config(_doc(backend="frozen"))
    assert plugin_identities(cfg)["atmosphere.backend=frozen"]["class"] == "frozenplug:Frozen"
    assert build_plan(cfg).cases[0].config.atmosphere.backend == "frozen"
    sys.modules.pop("frozenplug", None)
