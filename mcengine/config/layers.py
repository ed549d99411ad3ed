"""``atmosphere.layers``: each layer's keys (:data:`LAYER_KEYS`), its wind (the ``wind``
section's keys) and its boiling, validated into :class:`Layer` entries."""
from __future__ import annotations

import contextvars
from dataclasses import dataclass
from typing import Mapping

from .._sections import WindSection
from ..schema import MISSING, ConfigError, Field, _fail, _known, _pos, _scalar, _unknown
from .atmosphere import _check_boiling
from .wind import _wind_models, _wind_spec, wind_section

_MISSING = MISSING

__all__ = ["LAYER_KEYS", "Layer"]


#: The keys of one ``atmosphere.layers`` entry; its ``wind`` takes the keys of ``wind``.
LAYER_KEYS: dict[str, Field] = {
    "fraction": Field("float", _MISSING, "a Cn2 fraction in (0, 1]", low=0.0, high=1.0,
                      low_open=True, doc="The layer's share of the total Cn²; the layers' "
                      "fractions sum to 1."),
    "L0": _pos("a positive number of metres", None, nullable=True, unit="m",
               doc="The layer's outer scale; null takes atmosphere.L0."),
    "wind": Field("any", None, "a mapping of wind keys", nullable=True,
                  doc="The layer's own wind (required): any key of the wind section but "
                  "duration (speed model, direction model and their parameters), the "
                  "section's defaults for the rest."),
    "boiling": Field("any", None, "null or a mapping of boiling keys", nullable=True,
                     doc="The layer's own boiling {timescale, exponent, reference}; null "
                     "takes atmosphere.boiling."),
}


@dataclass(frozen=True)
class Layer:
    """One entry of ``atmosphere.layers``.

    Attributes
    ----------
    fraction : float
        Its share of Cn² (the layers' sum to 1).
    L0 : float or None
        Outer scale, m; None: ``atmosphere.L0``.
    wind : WindSection
        The layer's own wind (speed and direction models).
    boiling : Mapping or None
        The layer's own boiling {timescale, exponent, reference}; None: ``atmosphere.boiling``
        (:func:`boiling_of`).
    """

    fraction: float
    L0: float | None
    wind: "WindSection"
    boiling: Mapping | None = None


#: the experiment file's folder while a document is parsed (``atmosphere.layers`` is checked
#: by a Field, which is given the value and its path only)
_SEARCH_DIR: contextvars.ContextVar = contextvars.ContextVar("search_dir", default=None)


def _check_layers(value, path):
    """``atmosphere.layers``: a list of {fraction, L0?, wind: {...}} with fractions summing to 1."""
    if value is None or (isinstance(value, (list, tuple)) and len(value) == 0):
        return ()
    if not isinstance(value, (list, tuple)):
        _fail(path, "a list of {fraction, L0, wind} layers", value)
    out = []
    for i, layer in enumerate(value):
        where = f"{path}[{i}]"
        if not isinstance(layer, Mapping):
            _fail(where, "a mapping {fraction, L0, wind}", layer)
        _known(layer, where, LAYER_KEYS)
        if "fraction" not in layer:
            _fail(f"{where}.fraction", LAYER_KEYS["fraction"].expected, None)
        frac = _scalar(LAYER_KEYS["fraction"], layer["fraction"], f"{where}.fraction")
        L0 = layer.get("L0")
        if L0 is not None:
            L0 = _scalar(LAYER_KEYS["L0"], L0, f"{where}.L0")
        boiling = _check_boiling(layer.get("boiling"), f"{where}.boiling")
        wind = layer.get("wind")
        # the schema's defaults (12 m/s) would be a wind nobody chose for this layer
        if wind is None or (isinstance(wind, Mapping) and not wind):
            raise ConfigError(f"{where}.wind: required key is missing (the layer's own wind, "
                              f"e.g. {{model: constant, speed: 20, direction: 120}})")
        if not isinstance(wind, Mapping):
            _fail(f"{where}.wind", "a mapping of wind keys", wind)
        fields = _wind_spec(wind, f"{where}.wind", _SEARCH_DIR.get())
        data = {}
        for k, v in wind.items():
            if k not in fields:
                _unknown(f"{where}.wind", k, fields)
            if k == "duration" and v is not None:
                _fail(f"{where}.wind.duration", "no duration in a layer (every layer runs for "
                      "the top-level wind.duration)", v)
            data[k] = _scalar(fields[k], v, f"{where}.wind.{k}")
        for k, f in fields.items():
            if k not in data:
                data[k] = f.default
        for name, model in _wind_models(data, _SEARCH_DIR.get()):
            if model.needs_file and data["file"] is None:
                raise ConfigError(f"{where}.wind.file: expected a path to a CSV or netCDF wind "
                                  f"file for model {name!r}, got null")
        out.append(Layer(fraction=frac, L0=L0, wind=wind_section(data),
                         boiling=boiling))
    total = sum(l.fraction for l in out)
    if abs(total - 1.0) > 1e-6:
        _fail(path, "Cn2 fractions summing to 1", [l.fraction for l in out])
    return tuple(out)

