"""The ``predictors`` list: the keys every entry has (:data:`PREDICTOR_COMMON`), each kind's
own (declared on its class, read through :data:`mcengine.registry.predictor_kinds`), validated
into :class:`PredictorConfig` entries."""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Mapping

from .. import registry
from ..registry import PluginError, declared_parameters, is_plugin, resolve_kind
from ..schema import MISSING, ConfigError, Field, FrozenMap, _entry_values, _fail

_MISSING = MISSING

__all__ = ["PREDICTOR_COMMON", "PREDICTOR_KINDS", "PredictorConfig"]


#: Keys every predictor entry has.
PREDICTOR_COMMON: dict[str, Field] = {
    "name": Field("str", _MISSING, "a predictor name",
                  doc="The predictor's name in the dataset and the figures."),
    "kind": Field("str", _MISSING, "a predictor kind: a built-in name, 'module:Class' or an "
                  "installed plugin's name",
                  doc="A built-in kind (below), a 'module:Class' path or an installed "
                  "plugin's name."),
    "spatial": Field("int", 3, "an odd spatial order s >= 1",
                     check=lambda v, p: v if v >= 1 and v % 2 == 1
                     else _fail(p, "an odd spatial order s >= 1", v),
                     doc="Spatial order s: the s × s neighbourhood of measurements used."),
    "temporal": Field("int", 1, "a temporal order Q >= 1", low=1, unit="frames",
                      doc="Temporal order Q: the newest Q measurements of each point used."),
}


#: Built-in predictor kind -> its own parameters (beside PREDICTOR_COMMON), as each class
#: declares them in ``parameters`` (plugins alike, ``docs/predictors.md``); read through the
#: predictor-kind registry (:data:`mcengine.registry.predictor_kinds`) on first use, so
#: importing the configuration imports no predictor. A kind is resolved by
#: :func:`mcengine.registry.resolve_kind`.
PREDICTOR_KINDS: Mapping[str, dict[str, Field]] = registry.BuiltinParameters(
    registry.predictor_kinds)


@dataclass(frozen=True)
class PredictorConfig:
    """One entry of the ``predictors`` list.

    Attributes
    ----------
    name, kind : str
    spatial, temporal : int
        The sNtM orders.
    params : Mapping
        The kind's own parameters, defaults filled in.
    """

    name: str
    kind: str
    spatial: int
    temporal: int
    params: Mapping = field(default_factory=FrozenMap)


def _kind_class(kind, path, entry, search_dir):
    """The class of a predictor entry's kind and its canonical kind name.

    Built-in classes named by their ``module:Class`` path get their registered name (so
    ``mcengine.predictors.rls:RLSPredictor`` *is* ``rls``: same checks, results and
    fingerprint); plugins keep the string they were named by.
    """
    if not isinstance(kind, str) or not kind:
        _fail(f"{path}.kind", f"one of {', '.join(PREDICTOR_KINDS)} or a 'module:Class' path",
              kind)
    try:
        cls = resolve_kind(kind, search_dir)
    except PluginError as exc:
        name = entry.get("name")
        who = f" (predictor {name!r})" if isinstance(name, str) else ""
        raise ConfigError(f"{path}.kind: {exc}{who}") from None
    if not is_plugin(cls) and cls.kind in PREDICTOR_KINDS:
        return cls, cls.kind
    return cls, kind


def _predictors(doc, sweeps, search_dir=None):
    if doc is None or (isinstance(doc, (list, tuple)) and len(doc) == 0):
        raise ConfigError("predictors: expected a non-empty list of predictors, got []"
                          if doc is not None else
                          "predictors: expected a non-empty list of predictors, got nothing")
    if not isinstance(doc, (list, tuple)):
        _fail("predictors", "a non-empty list of predictors", doc)
    out, raw, names = [], [], set()
    for i, entry in enumerate(doc):
        path = f"predictors[{i}]"
        if not isinstance(entry, Mapping):
            _fail(path, "a mapping with name, kind, spatial, temporal", entry)
        kind = entry.get("kind", _MISSING)
        if kind is _MISSING:
            raise ConfigError(f"{path}.kind: required key is missing "
                              f"(one of {', '.join(PREDICTOR_KINDS)} or a 'module:Class' path)")
        cls, kind = _kind_class(kind, path, entry, search_dir)
        spec = {**PREDICTOR_COMMON, **declared_parameters(cls)}
        try:
            values = _entry_values(entry, spec, path, sweeps, ("predictors", i))
        except ConfigError as exc:
            if not is_plugin(cls):
                raise
            name = entry.get("name")
            who = f"predictor {name!r}, " if isinstance(name, str) else ""
            raise ConfigError(f"{exc} ({who}kind {kind})") from None
        values["kind"] = kind
        name = values["name"]
        if not re.fullmatch(r"[A-Za-z0-9_.+-]+", name):
            _fail(f"{path}.name", "a name of letters, digits, '_', '-', '.', '+'", name)
        if name in names:
            _fail(f"{path}.name", "a name not used by another predictor", name)
        names.add(name)
        raw.append(values)
        out.append(_predictor_config(values))
    return tuple(out), raw


def _predictor_config(values) -> PredictorConfig:
    """A predictor entry's validated values (common keys, kind and parameters) as its
    :class:`PredictorConfig`."""
    params = {k: v for k, v in values.items() if k not in PREDICTOR_COMMON}
    return PredictorConfig(values["name"], values["kind"], values["spatial"],
                           values["temporal"], FrozenMap(params))

