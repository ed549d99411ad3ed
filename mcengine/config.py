"""YAML experiments -> validated, frozen configuration objects.

An experiment file has the sections ``name``, ``description``, ``system``, ``atmosphere``,
``wind``, ``ensemble``, ``predictors``, ``analysis``, ``outputs`` and ``runtime``. Each key is
declared once, in :data:`SCHEMA`, with its type, default, range and a phrase saying what is
expected; validation errors are a single line naming the key path, the value and that phrase::

    atmosphere.L0[1]: expected a positive number of metres, got 'eighty'

A list given where a scalar is declared ``sweep=True`` (``atmosphere.L0: [24, 80]``,
``wind.night: [...]``) is a sweep axis; the experiment's cases are the cartesian product of its
axes, in schema order. :meth:`ExperimentConfig.cases` yields one scalar configuration per case.
"""
from __future__ import annotations

import copy
import dataclasses
import datetime as _dt
import difflib
import hashlib
import itertools
import json
import math
import os
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import yaml

from .errors import InputError

__all__ = [
    "ConfigError",
    "Field",
    "SCHEMA",
    "PREDICTOR_COMMON",
    "PREDICTOR_KINDS",
    "ExperimentConfig",
    "PredictorConfig",
    "SystemSection",
    "AtmosphereSection",
    "WindSection",
    "EnsembleSection",
    "AnalysisSection",
    "OutputsSection",
    "RuntimeSection",
    "SECTION_TYPES",
    "Layer",
    "FrozenMap",
    "section_value",
    "Case",
    "Sweep",
    "load_config",
    "parse_config",
    "apply_overrides",
    "resolve_paths",
    "yaml_load",
    "PATH_KEYS",
    "EXECUTION_ONLY",
    "numbers_doc",
    "fingerprint",
]


class ConfigError(InputError):
    """A configuration problem, worded as one line: ``key.path: expected ..., got ...``."""


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 numbers: ``1e9``, ``4e-4``, ``.5`` are floats.

    PyYAML follows YAML 1.1, whose float pattern needs a dot and a signed exponent, so
    ``1e9`` would be the string ``'1e9'``.
    """


_Loader.yaml_implicit_resolvers = {k: list(v) for k, v in
                                   yaml.SafeLoader.yaml_implicit_resolvers.items()}
for _first in list(_Loader.yaml_implicit_resolvers):
    _Loader.yaml_implicit_resolvers[_first] = [
        (tag, rx) for tag, rx in _Loader.yaml_implicit_resolvers[_first]
        if tag != "tag:yaml.org,2002:float"]
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:\.[0-9]+|[0-9][0-9_]*(?:\.[0-9_]*)?)(?:[eE][-+]?[0-9]+)?
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def yaml_load(text):
    """Parse YAML text with YAML 1.2 numbers (see :class:`_Loader`)."""
    return yaml.load(text, Loader=_Loader)


_MISSING = object()


class FrozenMap(Mapping):
    """An immutable, hashable, picklable mapping (``MappingProxyType`` does not pickle, and a
    run plan travels to dask workers)."""

    __slots__ = ("_data",)

    def __init__(self, data=()):
        object.__setattr__(self, "_data", dict(data))

    def __getitem__(self, key):
        return self._data[key]

    def __iter__(self):
        return iter(self._data)

    def __len__(self):
        return len(self._data)

    def __setattr__(self, key, value):
        raise dataclasses.FrozenInstanceError("FrozenMap is immutable")

    def __reduce__(self):
        return (FrozenMap, (self._data,))

    def __hash__(self):
        return hash(tuple(sorted((str(k), repr(v)) for k, v in self._data.items())))

    def __repr__(self):
        return f"FrozenMap({self._data!r})"


@dataclass(frozen=True)
class Field:
    """Declaration of one configuration key.

    Parameters
    ----------
    kind : str
        ``int``, ``float``, ``str``, ``bool``, ``choice``, ``floats`` (list of numbers),
        ``pairs`` (list of [int, int]), ``any`` (validated by ``check``) or ``date`` (a date or
        string label, e.g. a night).
    default : object
        Value when the key is absent; ``_MISSING`` makes it required.
    expected : str
        Phrase used in error messages ("a positive number of metres").
    low, high : float, optional
        Inclusive bounds (``low_open``/``high_open`` make them strict).
    choices : tuple of str, optional
        Allowed values for ``choice``.
    sweep : bool
        Whether a list here is a sweep axis.
    nullable : bool
        Whether ``null`` is accepted.
    check : callable, optional
        Extra check ``check(value, path)`` raising :class:`ConfigError`; returns the value.
    """

    kind: str
    default: Any = _MISSING
    expected: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple = ()
    sweep: bool = False
    nullable: bool = False
    check: Callable | None = None


def _pos(expected, default=_MISSING, **kw):
    return Field("float", default, expected, low=0.0, low_open=True, **kw)


def _nonneg(expected, default=_MISSING, **kw):
    return Field("float", default, expected, low=0.0, **kw)


def _fmt(value):
    if isinstance(value, str):
        return repr(value)
    return repr(value) if not isinstance(value, float) else f"{value:g}"


def _fail(path, expected, value):
    raise ConfigError(f"{path}: expected {expected}, got {_fmt(value)}")


def _check_distributed(value, path):
    if value is None:
        return None
    if not isinstance(value, Mapping):
        _fail(path, "null, {local_workers: N} or {address: 'tcp://host:port'}", value)
    allowed = {"local_workers", "address", "threads_per_worker"}
    for k in value:
        if k not in allowed:
            _unknown(f"{path}", k, allowed)
    if ("local_workers" in value) == ("address" in value):
        _fail(path, "exactly one of local_workers or address", dict(value))
    out = dict(value)
    if "local_workers" in out:
        n = out["local_workers"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            _fail(f"{path}.local_workers", "a positive integer", n)
    if "address" in out and not (isinstance(out["address"], str) and "://" in out["address"]):
        _fail(f"{path}.address", "a scheduler address like 'tcp://127.0.0.1:8786'", out["address"])
    if "threads_per_worker" in out:
        n = out["threads_per_worker"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            _fail(f"{path}.threads_per_worker", "a positive integer", n)
    return FrozenMap(out)


def _check_window(value, path):
    if value is None:
        return None
    if (not isinstance(value, (list, tuple)) or len(value) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            or value[0] < 0 or value[1] <= value[0]):
        _fail(path, "null or [start, end] in seconds with 0 <= start < end", value)
    return (float(value[0]), float(value[1]))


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
        for k in layer:
            if k not in ("fraction", "L0", "wind"):
                _unknown(where, k, ("fraction", "L0", "wind"))
        if "fraction" not in layer:
            _fail(f"{where}.fraction", "a Cn2 fraction in (0, 1]", None)
        frac = _scalar(Field("float", _MISSING, "a Cn2 fraction in (0, 1]", low=0.0, high=1.0,
                             low_open=True), layer["fraction"], f"{where}.fraction")
        L0 = layer.get("L0")
        if L0 is not None:
            L0 = _scalar(_pos("a positive number of metres"), L0, f"{where}.L0")
        wind = layer.get("wind") or {}
        if not isinstance(wind, Mapping):
            _fail(f"{where}.wind", "a mapping of wind keys", wind)
        fields = SCHEMA["wind"]
        data = {}
        for k, v in wind.items():
            if k not in fields:
                _unknown(f"{where}.wind", k, fields)
            data[k] = _scalar(fields[k], v, f"{where}.wind.{k}")
        for k, f in fields.items():
            if k not in data:
                data[k] = f.default
        out.append(Layer(fraction=frac, L0=L0, wind=WindSection(**data)))
    total = sum(l.fraction for l in out)
    if abs(total - 1.0) > 1e-6:
        _fail(path, "Cn2 fractions summing to 1", [l.fraction for l in out])
    return tuple(out)


#: The schema: section -> key -> Field. Later work adds keys here, never elsewhere.
SCHEMA: dict[str, dict[str, Field]] = {
    "system": {
        "n": Field("int", 74, "an integer number of phase points across, at least 4", low=4),
        "pitch": _pos("a positive number of metres", 0.5),
        "aperture": Field("choice", "square", "one of square, circular, elt",
                          choices=("square", "circular", "elt")),
        "diameter": _pos("a positive number of metres", None, nullable=True),
        "obstruction": Field("float", 0.0, "a fraction of the diameter in [0, 1)", low=0.0,
                             high=1.0, high_open=True),
        "sampling": Field("choice", "point", "one of point, subaperture",
                          choices=("point", "subaperture")),
        "wavelength": _pos("a positive wavelength in metres", 2.2e-6),
        "loop_rate": _pos("a positive frame rate in Hz", 1000.0),
        "delay": Field("int", 2, "an integer number of frames, at least 1", low=1),
        "noise_ratio": _nonneg("a non-negative fraction of the reference variance", 0.02,
                               sweep=True),
        "noise_reference": Field("choice", "point", "one of point, pupil",
                                 choices=("point", "pupil"), sweep=True),
        "noise_rms": _nonneg("a non-negative noise RMS in rad", None, nullable=True),
    },
    "atmosphere": {
        "r0": _pos("a positive number of metres", 0.13, sweep=True),
        "r0_wavelength": _pos("a positive wavelength in metres", 5e-7),
        "L0": _pos("a positive number of metres", 24.0, sweep=True),
        # Any angle: multiples of 90 with a constant direction run on the exact strip, others
        # on the spectral sum (mcengine.turbulence.spectral).
        "wind_direction": Field("float", 0.0, "an angle in degrees"),
        # Layers: [{fraction, L0?, wind: {...}}]; empty = one layer with the case's wind.
        "layers": Field("any", (), "a list of {fraction, L0, wind} layers", check=_check_layers),
        # Spectral-sum accuracy (oblique, turning or layered runs).
        "modes_per_octave": Field("int", 4, "a positive number of modes per octave", low=1),
        "backend": Field("choice", "torch", "one of torch, hcipy", choices=("torch", "hcipy")),
        "resolution": _pos("a positive along-wind screen step in metres", 1e-3),
        # hcipy pixels per phase-point pitch (backend hcipy only).
        "oversampling": Field("int", 1, "a positive integer number of hcipy pixels per pitch",
                              low=1, high=16, sweep=True),
        # Second-order statistics of the ideal/scheduled tables and the analytic kind: the
        # von Kármán theory, or measured on the generator itself (auto: theory for the exact
        # strip, generator for hcipy). See mcengine.predictors.statistics.
        "statistics": Field("choice", "auto", "one of auto, theory, generator",
                            choices=("auto", "theory", "generator")),
        "statistics_step": _pos("a positive speed step in m/s", 1.0),
        "statistics_frames": Field("int", 250, "an integer number of frames, at least 20",
                                   low=20),
        "statistics_realisations": Field("int", 8, "an integer number of realisations, "
                                         "at least 2", low=2),
    },
    "wind": {
        "model": Field("choice", "constant", "one of constant, jump, artfima, night, measured",
                       choices=("constant", "jump", "artfima", "night", "measured")),
        "duration": _pos("a positive run length in seconds", None, nullable=True),
        "speed": _nonneg("a non-negative speed in m/s", 12.0, sweep=True),
        "v0": _nonneg("a non-negative speed in m/s", 5.0),
        "v1": _nonneg("a non-negative speed in m/s", 12.0, sweep=True),
        "t_jump": _nonneg("a non-negative time in seconds", 2.5),
        "mean": _nonneg("a non-negative mean speed in m/s", 10.0, sweep=True),
        "std": _nonneg("a non-negative standard deviation in m/s", 2.0, sweep=True),
        "d": Field("float", 0.91, "a fractional order d in (-1, 2)", low=-1.0, high=2.0,
                   low_open=True, high_open=True),
        "lam": _nonneg("a non-negative tempering parameter", 0.016),
        "phi": Field("floats", (0.999,), "a list of AR coefficients"),
        "theta": Field("floats", (1.0047,), "a list of MA coefficients"),
        "fs": _pos("a positive model sampling rate in Hz", 20.0),
        "night": Field("date", "2007-06-15", "a night preset 2007-06-15, 2008-05-09 or 2006-11-22",
                       sweep=True),
        "section": _pos("a positive section length in seconds", 5.0),
        "separation": _nonneg("a non-negative gap between sections in seconds", 600.0),
        "file": Field("str", None, "a path to a CSV or netCDF wind file", nullable=True),
        "filter": Field("bool", True, "true or false"),
        # Night length for model 'night' (sections are cut from it; see mcengine.wind.series).
        "hours": _pos("a positive night length in hours", 8.0),
        # Butterworth low-pass for measured files (removes the anemometer's 20 Hz artefact).
        "filter_cutoff": _pos("a positive cut-off frequency in Hz", 10.0),
        "filter_order": Field("int", 4, "a filter order between 1 and 12", low=1, high=12),
        # Direction (mcengine.wind.direction); null direction = atmosphere.wind_direction.
        "direction_model": Field("choice", "constant",
                                 "one of constant, turn, wander, night, measured",
                                 choices=("constant", "turn", "wander", "night", "measured"),
                                 sweep=True),
        "direction": Field("float", None, "an angle in degrees", nullable=True),
        "direction_end": Field("float", 90.0, "an angle in degrees"),
        "t_turn": _nonneg("a non-negative time in seconds", 1.0),
        "turn_time": _nonneg("a non-negative turn duration in seconds", 0.2),
        "direction_std": _nonneg("a non-negative standard deviation in degrees", 50.0),
        "direction_tau": _pos("a positive correlation time in seconds", 10.0),
    },
    "ensemble": {
        "realisations": Field("int", 6, "a positive integer", low=1),
        "seed": Field("int", 0, "a non-negative integer", low=0),
        # null: as many realisations per chunk as fit runtime.memory (mcengine.plan)
        "chunk": Field("int", None, "a positive number of realisations per task", low=1,
                       nullable=True),
    },
    "analysis": {
        # Default window: from the end of the longest predictor warm-up (a training, a
        # forgetting memory's start-up; mcengine.plan.analysis_window) to the end.
        "window": Field("any", None, "null or [start, end] in seconds", check=_check_window,
                        nullable=True),
        # Predictor the ratios divide by; default the first of kind 'ideal'.
        "reference": Field("str", None, "the name of a configured predictor", nullable=True),
    },
    "outputs": {
        "dir": Field("str", None, "a folder path", nullable=True),
        "figures": Field("bool", True, "true or false"),
        "probes": Field("pairs", (), "a list of [row, column] phase-point indices"),
        "snapshots": Field("floats", (), "a list of times in seconds"),
        "wind_psd": Field("bool", False, "true or false"),
        "turbulence": Field("bool", False, "true or false"),
    },
    "runtime": {
        "device": Field("choice", "cpu", "one of cpu, cuda", choices=("cpu", "cuda")),
        "dtype": Field("choice", "float64", "one of float64, float32",
                       choices=("float64", "float32")),
        "threads": Field("int", 2, "a positive number of CPU threads", low=1),
        "distributed": Field("any", None, "null, {local_workers: N} or {address: ...}",
                             check=_check_distributed, nullable=True),
        "block": Field("int", 16, "a positive number of frames per block update", low=1),
        "kernel": Field("choice", "auto", "one of auto, compiled, torch",
                        choices=("auto", "compiled", "torch")),
        "progress": Field("bool", True, "true or false"),
        "smoke": Field("bool", False, "true or false"),
        # Memory one chunk may use, GiB; null: half of this machine's RAM (mcengine.plan)
        "memory": _pos("a positive memory budget in GiB", None, nullable=True),
    },
}

#: Keys every predictor entry has.
PREDICTOR_COMMON: dict[str, Field] = {
    "name": Field("str", _MISSING, "a predictor name"),
    "kind": Field("str", _MISSING, "a predictor kind: a built-in name, 'module:Class' or an "
                  "installed plugin's name"),
    "spatial": Field("int", 3, "an odd spatial order s >= 1",
                     check=lambda v, p: v if v >= 1 and v % 2 == 1
                     else _fail(p, "an odd spatial order s >= 1", v)),
    "temporal": Field("int", 1, "a temporal order Q >= 1", low=1),
}

#: Built-in predictor kind -> its own parameters (beside PREDICTOR_COMMON). Plugins declare
#: theirs in the same form, as their class's ``parameters`` (``docs/predictors.md``); a kind
#: is resolved by :func:`mcengine.predictors.resolve_kind`.
PREDICTOR_KINDS: dict[str, dict[str, Field]] = {
    "batch": {
        "train": _pos("a positive training length in seconds", 2.5),
        "rcond": _pos("a positive relative cut-off for the pseudo-inverse", 1e-10),
    },
    "classical": {
        "train": _pos("a positive training length in seconds", 0.05),
        "rcond": _pos("a positive relative cut-off for the pseudo-inverse", 1e-10),
        "pool": Field("bool", False, "true (one gain shared by all points of a realisation) "
                      "or false (a gain per point)"),
    },
    "rls": {
        "forgetting": Field("float", 1.0, "a forgetting factor in (0, 1]", low=0.0, high=1.0,
                            low_open=True, sweep=True),
        "delta": _pos("a positive initial P scale", 1e3),
    },
    "reset_batch": {
        "train": _pos("a positive training length in seconds", 2.5),
        "reset_every": _pos("a positive retraining interval in seconds", 1.0),
        "window": _pos("a positive training window in seconds", None, nullable=True),
        "rcond": _pos("a positive relative cut-off for the pseudo-inverse", 1e-10),
    },
    "ideal": {
        "speed_step": _pos("a positive table step in m/s", 0.05),
        # null: the experiment's highest wind speed (mcengine.plan); a set value below it is
        # refused, since the table would clamp faster winds to its end
        "max_speed": _pos("a positive table end in m/s, or null for the highest wind speed",
                          None, nullable=True),
    },
    "analytic": {
        "speed": _nonneg("a non-negative design speed in m/s", None, nullable=True),
    },
    "pooled": {
        "forgetting": Field("float", 0.95, "a forgetting factor in (0, 1]", low=0.0, high=1.0,
                            low_open=True, sweep=True),
        "solve_every": Field("int", 1, "a positive number of frames between solves", low=1),
        "rcond": _pos("a positive relative ridge for the pooled solve", 1e-10),
    },
    "scheduled": {
        "forgetting": Field("float", 0.95, "a forgetting factor in (0, 1]", low=0.0, high=1.0,
                            low_open=True, sweep=True),
        "estimate_every": Field("int", 1, "a positive number of frames between estimates",
                                low=1),
        "speed_step": _pos("a positive table step in m/s", 0.05),
        "max_speed": _pos("a positive table end in m/s, or null for the highest wind speed",
                          None, nullable=True),
    },
}


def _unknown(path, key, allowed):
    near = difflib.get_close_matches(str(key), [str(a) for a in allowed], n=1, cutoff=0.5)
    if not near:
        near = difflib.get_close_matches(str(key).lower(), [str(a).lower() for a in allowed],
                                         n=1, cutoff=0.5)
        near = [a for a in allowed if str(a).lower() in near][:1]
    hint = f"; did you mean '{near[0]}'?" if near else f"; valid keys: {', '.join(sorted(allowed))}"
    where = f"{path}.{key}" if path else str(key)
    raise ConfigError(f"{where}: unknown key{hint}")


def _scalar(f: Field, value, path):
    """Validate one scalar value against its Field; return the normalised value."""
    if value is None:
        if f.nullable:
            return None
        _fail(path, f.expected, value)
    kind = f.kind
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                _fail(path, f.expected, value)
    elif kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(path, f.expected, value)
        value = float(value)
        if not math.isfinite(value):
            _fail(path, f.expected, value)
    elif kind == "str":
        if not isinstance(value, str) or not value:
            _fail(path, f.expected, value)
    elif kind == "bool":
        if not isinstance(value, bool):
            _fail(path, f.expected, value)
    elif kind == "choice":
        if not isinstance(value, str) or value not in f.choices:
            _fail(path, f.expected, value)
    elif kind == "date":
        if isinstance(value, (_dt.date, _dt.datetime)):
            value = value.isoformat()[:10]
        if not isinstance(value, str) or not value:
            _fail(path, f.expected, value)
        if f.check is None and value not in ("2007-06-15", "2008-05-09", "2006-11-22"):
            from mcengine import wind as _wind  # noqa: F401  (presets may register more)
            presets = getattr(_wind, "NIGHT_PRESETS", None)
            if presets is None or value not in presets:
                _fail(path, f.expected, value)
    elif kind == "floats":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in value):
            _fail(path, f.expected, value)
        value = tuple(float(v) for v in value)
    elif kind == "pairs":
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(p, (list, tuple)) and len(p) == 2
                and all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in p)
                for p in value):
            _fail(path, f.expected, value)
        value = tuple((int(p[0]), int(p[1])) for p in value)
    elif kind == "any":
        pass
    else:  # pragma: no cover - schema bug
        raise AssertionError(kind)
    if kind in ("int", "float"):
        if f.low is not None and (value < f.low or (f.low_open and value == f.low)):
            _fail(path, f.expected, value)
        if f.high is not None and (value > f.high or (f.high_open and value == f.high)):
            _fail(path, f.expected, value)
    if f.check is not None:
        value = f.check(value, path)
    return value


def _value(f: Field, value, path, sweeps, sweep_path):
    """Validate a value that may be a sweep list; record sweeps as (path, values)."""
    is_list = isinstance(value, (list, tuple)) and f.kind not in ("floats", "pairs", "any")
    if is_list:
        if not f.sweep:
            _fail(path, f.expected + " (this key cannot be swept)", value)
        if len(value) == 0:
            _fail(path, f.expected + " or a non-empty list to sweep", value)
        vals = tuple(_scalar(f, v, f"{path}[{i}]") for i, v in enumerate(value))
        if len(set(vals)) != len(vals):
            _fail(path, "a list of distinct values to sweep", list(value))
        sweeps.append((sweep_path, vals))
        return vals
    return _scalar(f, value, path)


_ANNOTATIONS = {"int": "int", "float": "float", "str": "str", "bool": "bool", "choice": "str",
                "floats": "tuple", "pairs": "tuple", "date": "str", "any": "Any"}


def _section_type(section: str, class_name: str, summary: str):
    """A frozen dataclass with one field per key of ``SCHEMA[section]``, no defaults of its
    own (the validator fills them from the schema, the one place they live)."""
    spec = SCHEMA[section]
    lines = [summary, "", "Attributes", "----------"]
    for key, f in spec.items():
        default = "" if f.default is _MISSING else f" (default {f.default!r})"
        lines += [f"{key} : {_ANNOTATIONS[f.kind]}{' or None' if f.nullable else ''}",
                  f"    {f.expected}{default}."]
    cls = dataclasses.make_dataclass(
        class_name, [(key, _ANNOTATIONS[f.kind]) for key, f in spec.items()], frozen=True,
        namespace={"__doc__": "\n".join(lines), "__section__": section,
                   # hashed by the values' repr: a few values are lists of pairs or mappings
                   "__hash__": lambda self: hash((section, repr(self)))})
    cls.__module__ = __name__
    return cls


SystemSection = _section_type("system", "SystemSection",
                              "The validated ``system`` section: grid, timing and noise.")
AtmosphereSection = _section_type("atmosphere", "AtmosphereSection",
                                  "The validated ``atmosphere`` section: turbulence and its "
                                  "generator.")
WindSection = _section_type("wind", "WindSection",
                            "The validated ``wind`` section: the speed and direction model.")
EnsembleSection = _section_type("ensemble", "EnsembleSection",
                                "The validated ``ensemble`` section: realisations, seed, chunk.")
AnalysisSection = _section_type("analysis", "AnalysisSection",
                                "The validated ``analysis`` section: window and reference.")
OutputsSection = _section_type("outputs", "OutputsSection",
                               "The validated ``outputs`` section: folder, probes, snapshots.")
RuntimeSection = _section_type("runtime", "RuntimeSection",
                               "The validated ``runtime`` section: device, dtype, threads, "
                               "kernel, memory.")
#: section name -> its typed class
SECTION_TYPES = {"system": SystemSection, "atmosphere": AtmosphereSection,
                 "wind": WindSection, "ensemble": EnsembleSection,
                 "analysis": AnalysisSection, "outputs": OutputsSection,
                 "runtime": RuntimeSection}


def section_value(section, name: str, key: str):
    """``key`` of a ``name`` section: a typed section's attribute, or a plain mapping's value
    with the schema's default for what it leaves out (a partial section written by hand)."""
    if isinstance(section, Mapping):
        return section[key] if key in section else SCHEMA[name][key].default
    return getattr(section, key)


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
    """

    fraction: float
    L0: float | None
    wind: "WindSection"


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


@dataclass(frozen=True)
class Sweep:
    """A sweep axis: ``path`` like ('atmosphere', 'L0'), dataset dimension ``name``, values."""

    path: tuple
    name: str
    values: tuple


@dataclass(frozen=True)
class Case:
    """One point of the sweep product: ``index``, ``coords`` {axis name: value}, scalar config."""

    index: int
    coords: Mapping
    config: "ExperimentConfig"


@dataclass(frozen=True)
class ExperimentConfig:
    """A validated experiment.

    Attributes
    ----------
    name, description : str
    system : SystemSection
    atmosphere : AtmosphereSection
    wind : WindSection
    ensemble : EnsembleSection
    analysis : AnalysisSection
    outputs : OutputsSection
    runtime : RuntimeSection
    predictors : tuple of PredictorConfig
    sweeps : tuple of Sweep
        Empty for a single-case (scalar) configuration.
    raw : Mapping
        The validated document with defaults filled in (sweep lists kept), for the dataset's
        attributes and for resuming.
    source : str
        The file it came from, or ``'<dict>'``.
    """

    name: str
    description: str
    system: SystemSection
    atmosphere: AtmosphereSection
    wind: WindSection
    ensemble: EnsembleSection
    analysis: AnalysisSection
    outputs: OutputsSection
    runtime: RuntimeSection
    predictors: tuple
    sweeps: tuple
    raw: Mapping
    source: str = "<dict>"

    def to_yaml(self) -> str:
        """The full validated configuration as YAML (defaults included)."""
        return yaml.safe_dump(_plain(self.raw), sort_keys=False, default_flow_style=None)

    @property
    def dims(self) -> tuple:
        """Names of the sweep axes, in case order."""
        return tuple(s.name for s in self.sweeps)

    def cases(self) -> list:
        """The cartesian product of the sweep axes, each as a scalar :class:`Case`."""
        if not self.sweeps:
            return [Case(0, FrozenMap(), self)]
        out = []
        for index, combo in enumerate(itertools.product(*(s.values for s in self.sweeps))):
            doc = copy.deepcopy(_plain(self.raw))
            coords = {}
            for sweep, value in zip(self.sweeps, combo):
                _set_path(doc, sweep.path, value)
                coords[sweep.name] = value
            out.append(Case(index, FrozenMap(coords), parse_config(doc, self.source)))
        return out


#: Keys that only change how a run is executed, not its numbers: left out of the fingerprint,
#: so a serial run may be resumed on a cluster and vice versa. runtime.threads, dtype and
#: device stay in: torch's reductions and BLAS may round differently with another thread
#: count or device, and a resumed dataset must equal an uninterrupted one bit for bit.
EXECUTION_ONLY = (("outputs", "dir"), ("outputs", "figures"), ("runtime", "progress"),
                  ("runtime", "distributed"), ("runtime", "memory"))


def numbers_doc(cfg: "ExperimentConfig") -> dict:
    """The validated document without the :data:`EXECUTION_ONLY` keys."""
    doc = copy.deepcopy(_plain(cfg.raw))
    for sec, key in EXECUTION_ONLY:
        doc.get(sec, {}).pop(key, None)
    from .predictors.base import plugin_identities

    plugins = plugin_identities(cfg)
    if plugins:     # only then: runs without plugins keep their fingerprints
        doc["plugins"] = plugins
    return doc


def fingerprint(cfg: "ExperimentConfig") -> str:
    """SHA-256 of the configuration keys that decide the numbers (execution keys left out)."""
    text = json.dumps(numbers_doc(cfg), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _plain(obj):
    """Turn sections, layers, frozen mappings and tuples into plain dicts/lists for YAML."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def _set_path(doc, path, value):
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _section(name, doc, sweeps):
    spec = SCHEMA[name]
    if doc is None:
        doc = {}
    if not isinstance(doc, Mapping):
        _fail(name, "a mapping of keys", doc)
    return _entry_values(doc, spec, name, sweeps, (name,))


def _kind_class(kind, path, entry, search_dir):
    """The class of a predictor entry's kind and its canonical kind name.

    Built-in classes named by their ``module:Class`` path get their registered name (so
    ``mcengine.predictors.rls:RLSPredictor`` *is* ``rls``: same checks, results and
    fingerprint); plugins keep the string they were named by.
    """
    from .predictors.base import PluginError, is_plugin, resolve_kind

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
    from .predictors.base import declared_parameters, is_plugin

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
        params = {k: v for k, v in values.items() if k not in PREDICTOR_COMMON}
        out.append(PredictorConfig(name, kind, values["spatial"], values["temporal"],
                                   FrozenMap(params)))
    return tuple(out), raw


def _entry_values(entry, spec, path, sweeps, where):
    """Validate a section or predictor entry against its keys' Fields; defaults filled in.

    ``path`` prefixes error messages (``system``, ``predictors[2]``); ``where`` prefixes the
    sweep paths (``("system",)``, ``("predictors", 2)``).
    """
    for key in entry:
        if key not in spec:
            _unknown(path, key, spec)
    values = {}
    for key, f in spec.items():
        if key in entry:
            values[key] = _value(f, entry[key], f"{path}.{key}", sweeps, (*where, key))
        elif f.default is _MISSING:
            raise ConfigError(f"{path}.{key}: required key is missing ({f.expected})")
        else:
            values[key] = f.default
    return values


def parse_config(doc, source: str = "<dict>") -> ExperimentConfig:
    """Validate a parsed YAML document.

    Parameters
    ----------
    doc : Mapping
        The document, as ``yaml.safe_load`` returns it.
    source : str
        Its file name, for messages.

    Returns
    -------
    ExperimentConfig

    Raises
    ------
    ConfigError
        One line naming the key path, the offending value and what was expected.
    """
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{source}: expected a YAML mapping of sections, got {_fmt(doc)}")
    top = {"name", "description", "predictors", *SCHEMA}
    for key in doc:
        if key not in top:
            _unknown("", key, top)
    name = doc.get("name", _MISSING)
    if name is _MISSING:
        raise ConfigError("name: required key is missing (an experiment name)")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        _fail("name", "a name of letters, digits, '_', '-', '.'", name)
    description = doc.get("description", "") or ""
    if not isinstance(description, str):
        _fail("description", "a string", description)
    sweeps_raw: list = []
    sections = {s: _section(s, doc.get(s), sweeps_raw) for s in SCHEMA}
    # a plugin named 'module:Class' may be a module.py beside the experiment file
    from .predictors.base import plugin_search_dir

    predictors, preds_raw = _predictors(doc.get("predictors"), sweeps_raw,
                                        plugin_search_dir(source))
    sys_doc = doc.get("system") or {}
    if sections["system"]["noise_rms"] is not None and "noise_ratio" in sys_doc:
        raise ConfigError("system.noise_rms: expected either noise_rms or noise_ratio, "
                          f"got both ({sections['system']['noise_rms']!r} and "
                          f"{sys_doc['noise_ratio']!r})")
    wind = sections["wind"]
    if wind["model"] == "measured" and wind["file"] is None:
        raise ConfigError("wind.file: expected a path to a CSV or netCDF wind file for "
                          "model 'measured', got null")
    atm = sections["atmosphere"]
    moving = [wind["direction_model"]] if not isinstance(wind["direction_model"], tuple) \
        else list(wind["direction_model"])
    moving += [l.wind.direction_model for l in (atm["layers"] or ())]
    if atm["backend"] != "torch" and (atm["layers"] or any(m != "constant" for m in moving)):
        raise ConfigError(f"atmosphere.backend: expected torch for layers or a changing wind "
                          f"direction, got {atm['backend']!r}")
    raw = {"name": name, "description": description, **sections, "predictors": preds_raw}
    # Sweep axes are named by their last key; clashes fall back to the dotted path.
    names = [str(p[-1]) for p, _ in sweeps_raw]
    sweeps = []
    for (path, values), short in zip(sweeps_raw, names):
        if names.count(short) > 1 or path[0] == "predictors":
            label = ".".join(str(p) for p in path)
            if path[0] == "predictors":
                label = f"{preds_raw[path[1]]['name']}.{path[2]}"
        else:
            label = short
        sweeps.append(Sweep(tuple(path), label, tuple(values)))
    return ExperimentConfig(
        name=name, description=description,
        **{s: SECTION_TYPES[s](**v) for s, v in sections.items()},
        predictors=predictors, sweeps=tuple(sweeps),
        raw=FrozenMap(raw), source=source)


def _parse_override(item):
    """``key.path=value`` -> (path parts, value); list indices as ``[2]`` or ``.2``."""
    if "=" not in item:
        raise ConfigError(f"--set: expected key.path=value (e.g. predictors.2.forgetting=0.99 "
                          f"or predictors[2].forgetting=0.99), got {item!r}")
    key, text = item.split("=", 1)
    parts = []
    for token in key.strip().split("."):
        if token.isdigit() and parts:
            parts.append(int(token))
            continue
        m = re.fullmatch(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)", token)
        if not m:
            raise ConfigError(f"--set {item}: expected a key path of names and list indices "
                              f"(predictors.2.forgetting or predictors[2].forgetting), "
                              f"got {key.strip()!r}")
        parts.append(m.group(1))
        parts.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    try:
        value = yaml_load(text)
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"--set {item}: expected a YAML value after '=', got invalid YAML "
                          f"{text!r} ({problem})") from None
    return parts, value


def apply_overrides(doc, overrides):
    """Apply ``key.path=value`` overrides (values parsed as YAML) to a raw document copy.

    ``predictors[1].forgetting=0.99`` and ``predictors.1.forgetting=0.99`` index lists;
    ``atmosphere.L0=[24, 80]`` makes a sweep. Values follow YAML 1.2 (``1e9`` is a float).
    """
    doc = copy.deepcopy(dict(doc)) if doc is not None else {}
    for item in overrides:
        parts, value = _parse_override(item)
        node = doc
        for i, key in enumerate(parts[:-1]):
            nxt = parts[i + 1]
            if isinstance(key, int):
                if not isinstance(node, list) or key >= len(node):
                    raise ConfigError(f"--set {item}: index [{key}] is out of range")
                node = node[key]
                continue
            if not isinstance(node, dict):
                raise ConfigError(f"--set {item}: {key!r} is not inside a mapping")
            if key not in node or node[key] is None:
                node[key] = [] if isinstance(nxt, int) else {}
            node = node[key]
        last = parts[-1]
        if isinstance(last, int):
            if not isinstance(node, list) or last >= len(node):
                raise ConfigError(f"--set {item}: index [{last}] is out of range")
        elif not isinstance(node, dict):
            raise ConfigError(f"--set {item}: {parts[-2]!r} is not a mapping")
        node[last] = value
    return doc


#: Keys holding input file paths; relative ones in a YAML file resolve against its folder.
PATH_KEYS = (("wind", "file"),)


def resolve_paths(doc, folder):
    """A copy of ``doc`` with the relative input paths (:data:`PATH_KEYS`) joined to ``folder``.

    Output locations (``outputs.dir``) stay relative to the current folder, like ``--out``.
    """
    if not isinstance(doc, Mapping):
        return doc
    doc = copy.deepcopy(dict(doc))
    for sec, key in PATH_KEYS:
        node = doc.get(sec)
        if isinstance(node, Mapping) and isinstance(node.get(key), str):
            value = os.path.expanduser(node[key])
            if value and not os.path.isabs(value):
                node = dict(node)
                node[key] = os.path.normpath(os.path.join(folder, value))
                doc[sec] = node
    return doc


def load_config(path, overrides=()) -> ExperimentConfig:
    """Read, override and validate an experiment YAML file.

    Relative input paths in the file (``wind.file``) are relative to the file's folder;
    relative paths given in ``overrides`` to the current folder.

    Parameters
    ----------
    path : str or os.PathLike
        The YAML file.
    overrides : sequence of str
        ``key.path=value`` items, applied before validation.

    Raises
    ------
    ConfigError
        For an unreadable file, a YAML syntax error or any invalid value; the message names
        the file and the key.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read experiment file ({exc.strerror or exc})") from None
    try:
        doc = yaml_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: invalid YAML{where}: {problem}") from None
    if doc is None:
        raise ConfigError(f"{path}: expected a YAML mapping of sections, got an empty file")
    if not isinstance(doc, dict):        # apply_overrides below would fail with a traceback
        raise ConfigError(f"{path}: expected a YAML mapping of sections, got {_fmt(doc)}")
    doc = resolve_paths(doc, os.path.dirname(os.path.abspath(path)))
    # after resolving: a path given with --set is relative to the current folder, as on any
    # command line
    doc = apply_overrides(doc, overrides)
    try:
        return parse_config(doc, source=path)
    except ConfigError as exc:
        raise ConfigError(f"{_culprit(exc, overrides) or os.path.basename(path)}: {exc}") \
            from None


def _culprit(exc, overrides) -> str | None:
    """``--set ITEM`` when the error's key path and that override's lie on one branch (the
    override set the key, a value inside it, or a parent it created), else None: the file."""
    key = str(exc).split(": ", 1)[0]
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*|\[\d+\])*", key):
        return None
    path = [int(t[1:-1]) if t.startswith("[") else t
            for t in re.findall(r"[A-Za-z_][A-Za-z0-9_]*|\[\d+\]", key)]
    for item in reversed(list(overrides)):    # the last override of a key is the one in force
        parts = _parse_override(item)[0]
        n = min(len(parts), len(path))
        if parts[:n] == path[:n]:
            return f"--set {item}"
    return None
