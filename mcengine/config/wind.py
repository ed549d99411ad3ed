"""The ``wind`` section: its keys (:data:`WIND_KEYS`, the section's own and every built-in
speed and direction model's, read from :data:`mcengine.registry.wind_models` and
:data:`~mcengine.registry.direction_models`), the keys of a plugin model it names, and what
the chosen models need."""
from __future__ import annotations

import dataclasses
from typing import Mapping

from .._sections import WindSection
from .. import registry
from ..registry import builtin_names, declared_parameters, is_named_plugin, resolve
from ..schema import ConfigError, Field, FrozenMap, _fmt, _pos
from .atmosphere import _screen_generators, _serves
from .checks import _resolve_named

__all__ = ["WIND_KEYS", "wind_section"]


def _family_keys(out: dict, family) -> None:
    """Add the keys every built-in class of ``family`` declares; a key two models read (the
    night preset, the wind file) is declared alike by both."""
    for name in builtin_names(family):
        for key, f in declared_parameters(family[name]).items():
            if out.setdefault(key, f) != f:
                raise RuntimeError(f"{family.family} {name!r} declares wind.{key} unlike "
                                   f"another model does")


def _wind_keys() -> dict:
    """The ``wind`` section: the section's own keys and every built-in model's
    (:data:`mcengine.registry.wind_models`, :data:`~mcengine.registry.direction_models`)."""
    speed = builtin_names(registry.wind_models)
    turn = builtin_names(registry.direction_models)
    out = {
        "model": Field("choice", speed[0], f"one of {', '.join(speed)}", choices=speed,
                       doc="Wind-speed model: constant, a jump v0 → v1, an ARTFIMA process, "
                       "a synthetic night preset, a measured file, or a plugin's "
                       "'module:Class' (docs/extending.md)."),
        "duration": _pos("a positive run length in seconds", None, nullable=True, unit="s",
                         time_like=True, doc="Run length; null: the section length for night "
                         "and measured, twice t_jump for jump."),
    }
    _family_keys(out, registry.wind_models)
    # Direction (mcengine.wind.direction); null direction = atmosphere.wind_direction.
    out["direction_model"] = Field(
        "choice", turn[0], f"one of {', '.join(turn)}", choices=turn, sweep=True,
        doc="Wind-direction model: constant, a linear turn, an Ornstein–Uhlenbeck wander, the "
        "night preset's, the measured file's direction column, or a plugin's 'module:Class'.")
    out["direction"] = Field("float", None, "an angle in degrees", nullable=True, unit="deg",
                             doc="Initial direction; null: atmosphere.wind_direction.")
    _family_keys(out, registry.direction_models)
    return out


#: The ``wind`` section's keys: its own and every built-in model's.
WIND_KEYS: dict = _wind_keys()


def _wind_models(data, search_dir) -> list:
    """``(name, class)`` of the speed model and direction model(s) a validated wind mapping
    names."""
    dms = data["direction_model"]
    return [(data["model"], resolve(registry.wind_models, data["model"], search_dir)),
            *((m, resolve(registry.direction_models, m, search_dir))
              for m in (dms if isinstance(dms, tuple) else (dms,)))]


def _wind_spec(doc, path, search_dir) -> dict:
    """The keys of a wind mapping: :data:`WIND_KEYS`, and the keys of a plugin it
    names as its model or direction model (``module:Class`` or an entry point's name), which
    joins the choices."""
    spec = WIND_KEYS
    if not isinstance(doc, Mapping):
        return spec
    for key, family in (("model", registry.wind_models),
                        ("direction_model", registry.direction_models)):
        value = doc.get(key)
        names = value if isinstance(value, (list, tuple)) else (value,)
        plugins = [n for n in names if is_named_plugin(family, n)]
        if not plugins:
            continue
        spec = dict(spec)
        for name in plugins:
            cls = _resolve_named(family, name, f"{path}.{key}", search_dir)
            spec[key] = dataclasses.replace(spec[key], choices=(*spec[key].choices, name))
            for k, f in declared_parameters(cls).items():
                if k in spec and spec[k] != f:
                    raise ConfigError(f"{path}.{key}: the plugin {name!r} declares {k!r} "
                                      f"unlike the built-in key of that name")
                spec[k] = f
    return spec


def _check_wind_models(wind, atm, search_dir) -> None:
    """What the chosen models need: the wind file of a model that reads one, and a backend
    whose screens can be layers and turn for layers or a direction that may change."""
    models = _wind_models(wind, search_dir)
    keys = ["model"] + ["direction_model"] * (len(models) - 1)
    for key, (name, cls) in zip(keys, models):
        if cls.needs_file and wind["file"] is None:
            raise ConfigError(f"wind.file: expected {cls.needs_file} for {key} {name!r}, "
                              f"got null")
    turns = [cls for _, cls in models[1:]]
    turns += [resolve(registry.direction_models, l.wind.direction_model, search_dir)
              for l in (atm["layers"] or ())]
    need = (bool(atm["layers"]), any(t.moves for t in turns))
    if any(need) and not _serves(_screen_generators(atm, search_dir), *need):
        able = [b for b in builtin_names(registry.screen_backends)
                if _serves(registry.screen_backends[b], *need)]
        raise ConfigError(f"atmosphere.backend: expected {', '.join(able)} for layers or a "
                          f"changing wind direction, got {atm['backend']!r}")


def wind_section(values: Mapping) -> "WindSection":
    """A :class:`WindSection` of validated values; a plugin model's keys go to its
    ``extra`` (read as attributes all the same: ``wind.gust_period``)."""
    extra = {k: v for k, v in values.items() if k not in WIND_KEYS}
    return WindSection(**{k: values[k] for k in WIND_KEYS}, extra=FrozenMap(extra))


def _layered_wind(wind: dict) -> dict:
    """The top-level wind of a layered run: only ``duration`` (the run length) is used, every
    layer has its own wind; any other key set away from its default is refused, since the
    run would silently ignore it."""
    for key, f in WIND_KEYS.items():
        value = wind[key]
        if key != "duration" and value != f.default:
            shown = list(value) if isinstance(value, tuple) and f.kind not in (
                "floats", "pairs") else value
            raise ConfigError(
                f"wind.{key}: expected only wind.duration beside atmosphere.layers (each "
                f"layer's wind is set in atmosphere.layers[i].wind), got {_fmt(shown)}")
    return {key: (wind[key] if key == "duration" else f.default)
            for key, f in WIND_KEYS.items()}

