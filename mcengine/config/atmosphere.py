"""The ``atmosphere`` section's own checks: boiling (:data:`BOILING_KEYS`), a changing r0
(:data:`R0_MODEL_KEYS`) and the screen backend (:data:`mcengine.registry.screen_backends`,
asked through the registry: the configuration imports no physics)."""
from __future__ import annotations

import math
from typing import Mapping

from .. import registry
from ..registry import builtin_names
from ..schema import (MISSING, Field, FrozenMap, _entry_values, _fail, _known, _nonneg, _pos,
                      _scalar, sweep_values)
from .checks import _resolve_named

_MISSING = MISSING

__all__ = ["BOILING_KEYS", "R0_MODEL_KEYS", "boiling_of"]


def _check_boiling(value, path):
    """``atmosphere.boiling`` (or a layer's): null (frozen flow) or {timescale, exponent,
    reference} with the keys of :data:`BOILING_KEYS`."""
    if value is None:
        return None
    if not isinstance(value, Mapping):
        _fail(path, "null or {timescale: T in s, exponent: p, reference: k0 in cycles/m}", value)
    _known(value, path, BOILING_KEYS)
    if "timescale" not in value:
        _fail(f"{path}.timescale", BOILING_KEYS["timescale"].expected, None)
    out = {k: _scalar(f, value.get(k, f.default), f"{path}.{k}")
           for k, f in BOILING_KEYS.items() if k != "timescale"}
    out["timescale"] = _boiling_timescale(value["timescale"], f"{path}.timescale",
                                          sweepable=path == "atmosphere.boiling")
    return FrozenMap(out)


_TIMESCALE = "a positive time in seconds or .inf"


def _boiling_timescale(value, path, sweepable):
    """A boiling timescale: a positive number of seconds or ``.inf`` (the modes never
    decorrelate: frozen flow on the same spectral modes, the paired reference of a sweep over
    T); at ``atmosphere.boiling`` a list of distinct ones is a sweep axis
    (``boiling_timescale``)."""
    if isinstance(value, (list, tuple)):
        if not sweepable:
            _fail(path, _TIMESCALE + " (only atmosphere.boiling.timescale can be swept)", value)
        return sweep_values(value, path, _TIMESCALE, _one_timescale)
    return _one_timescale(value, path)


def _one_timescale(value, path):
    if isinstance(value, (list, tuple, bool)) or not isinstance(value, (int, float)) \
            or math.isnan(value) or value <= 0:
        _fail(path, _TIMESCALE, value)
    return float(value)


def boiling_of(atmosphere, layer=None):
    """The boiling a screen layer uses: the layer's own, else ``atmosphere.boiling``
    (None: frozen flow)."""
    own = getattr(layer, "boiling", None) if layer is not None else None
    return own if own is not None else atmosphere.boiling


#: The keys of ``atmosphere.boiling`` (and of a layer's ``boiling``): each Fourier mode of the
#: spectral screens is an AR(1) process per frame with correlation time
#: τ(κ) = timescale · (|κ| / reference)^(−exponent) (docs/physics.md, "Boiling").
BOILING_KEYS: dict[str, Field] = {
    "timescale": _pos("a positive time in seconds or .inf, or a list to sweep", MISSING,
                      unit="s", time_like=True,
                      doc="Correlation time T of the modes at |κ| = reference; .inf: frozen "
                      "modes (the paired reference of a sweep); a list at atmosphere.boiling "
                      "is a sweep axis (boiling_timescale)."),
    "exponent": Field("float", 0.0, "a finite exponent", doc="p in τ(κ) = T (|κ| / κ0)^(−p); "
                      "0: every mode decorrelates in T, 2/3: Kolmogorov eddy turnover."),
    "reference": _pos("a positive wavenumber in cycles/m", 1.0, unit="cycles/m",
                      doc="κ0, the wavenumber (cycles per metre, no 2π) at which τ = T."),
}


#: The keys of ``atmosphere.r0_model`` (mcengine.turbulence.seeing); both required: no site's
#: seeing is taken as a default (docs/physics.md, "Seeing that changes").
R0_MODEL_KEYS: dict[str, Field] = {
    "timescale": _pos("a positive correlation time in seconds", _MISSING, unit="s",
                      time_like=True, doc="Correlation time T of ln r0 (an Ornstein-Uhlenbeck "
                      "process sampled exactly per frame)."),
    "spread": _nonneg("a non-negative standard deviation of ln r0", _MISSING,
                      doc="Standard deviation σ of ln r0; atmosphere.r0 is the median."),
}


def _check_r0_model(value, path):
    """``atmosphere.r0_model``: null (a constant r0) or {timescale: T > 0 s, spread: σ ≥ 0}."""
    if value is None:
        return None
    if not isinstance(value, Mapping):
        _fail(path, "null or {timescale: T [s], spread: sigma of ln r0}", value)
    return FrozenMap(_entry_values(value, R0_MODEL_KEYS, path, [], (path,)))


def _backend_key() -> Field:
    """``atmosphere.backend``: the built-in screen backends
    (:data:`mcengine.registry.screen_backends`); a plugin's name joins the choices."""
    names = builtin_names(registry.screen_backends)
    return Field("choice", names[0], f"one of {', '.join(names)}", choices=names,
                 doc="Screen generator: mcengine's own (torch: the exact strip or the spectral "
                 "sum), hcipy's infinite phase screen, or a plugin's 'module:Class' "
                 "(docs/extending.md).")


def _screen_generators(atm, search_dir) -> tuple:
    """The generators (or the plugin class) of the validated atmosphere's backend, each with
    ``can_turn`` and optionally ``layered`` (read from the registry: the configuration
    imports no physics)."""
    entry = _resolve_named(registry.screen_backends, atm["backend"], "atmosphere.backend",
                          search_dir)
    return tuple(entry) if isinstance(entry, tuple) else (entry,)


def _serves(gens, layers: bool, turns: bool) -> bool:
    """Whether some generator of a backend can be a layer (if ``layers``) and follow a
    changing direction (if ``turns``)."""
    return any((g.can_turn or not turns) and (getattr(g, "layered", True) or not layers)
               for g in gens)

