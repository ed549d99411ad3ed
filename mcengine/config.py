"""YAML experiments -> validated, frozen configuration objects.

An experiment file has the sections ``name``, ``description``, ``system``, ``atmosphere``,
``wind``, ``ensemble``, ``predictors``, ``analysis``, ``outputs`` and ``runtime``. Each key is
declared once, in :data:`SCHEMA`, with its type, default, range, unit, whether it is a time
within the run (``--smoke`` scales those), a sentence saying what it does
(``docs/configuration.md`` is made from them: ``python -m mcengine.docs_config``) and a phrase
saying what is expected; validation errors are a single line naming the key path, the value
and that phrase::

    atmosphere.L0[1]: expected a positive number of metres, got 'eighty'

A list given where a scalar is declared ``sweep=True`` (``atmosphere.L0: [24, 80]``,
``wind.night: [...]``) is a sweep axis; the experiment's cases are the cartesian product of its
axes, in schema order. :meth:`ExperimentConfig.cases` yields one scalar configuration per case.

The typed sections (:data:`SECTION_TYPES`) are source generated from the schema, so editors see
their fields: ``python -m mcengine.gen_sections`` rewrites ``mcengine/_sections.py``.
"""
from __future__ import annotations

import contextvars
import copy
import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
from dataclasses import dataclass, field
from typing import Mapping

import yaml

from . import registry
from ._sections import (AnalysisSection, AtmosphereSection, EnsembleSection, OutputsSection,
                        RuntimeSection, SystemSection, WindSection)
from ._threads import check_threads
from .registry import (PluginError, builtin_names, declared_parameters, is_named_plugin,
                       is_plugin, plugin_identities, plugin_search_dir, resolve, resolve_kind)
from .schema import (MISSING, ConfigError, Field, FrozenMap, _entry_values, _fail, _fmt,
                     _nonneg, _pos, _scalar, _unknown, sweep_values)

_MISSING = MISSING

__all__ = [
    "ConfigError",
    "Field",
    "SCHEMA",
    "PREDICTOR_COMMON",
    "PREDICTOR_KINDS",
    "LAYER_KEYS",
    "BOILING_KEYS",
    "boiling_of",
    "TOP_KEYS",
    "document_fields",
    "ExperimentConfig",
    "PredictorConfig",
    "SystemSection",
    "AtmosphereSection",
    "WindSection",
    "wind_section",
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


def _check_contrast(value, path):
    """``outputs.contrast``: null, or {every: k ≥ 1, pad: p ≥ 2, separation: [lo, hi]} (λ/D;
    hi null = the control radius, checked against the grid by the plan)."""
    if value is None:
        return None
    if not isinstance(value, Mapping):
        _fail(path, "null or {every: k, pad: p, separation: [lo, hi]}", value)
    allowed = {"every", "pad", "separation"}
    for k in value:
        if k not in allowed:
            _unknown(path, k, allowed)
    # every 10th frame: ~4 % of a paper-scale run's time, where every frame costs ~30 %
    # (benchmarks/bench_contrast.py)
    out = {"every": value.get("every", 10), "pad": value.get("pad", 2),
           "separation": value.get("separation", [1.0, None])}
    for k, low, what in (("every", 1, "a whole number of frames >= 1 (every k-th frame of "
                                      "the analysis window)"),
                         ("pad", 2, "a whole zero-padding factor >= 2")):
        v = out[k]
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            _fail(f"{path}.{k}", what, v)
    sep = out["separation"]
    num = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)  # noqa: E731
    if (not isinstance(sep, (list, tuple)) or len(sep) != 2 or not num(sep[0])
            or not (sep[1] is None or num(sep[1])) or sep[0] < 0
            or (sep[1] is not None and sep[1] <= sep[0])):
        _fail(f"{path}.separation", "[lo, hi] in lambda/D with 0 <= lo < hi (hi null: the "
              "control radius n/2)", sep)
    out["separation"] = (float(sep[0]), None if sep[1] is None else float(sep[1]))
    return FrozenMap(out)


def _check_boiling(value, path):
    """``atmosphere.boiling`` (or a layer's): null (frozen flow) or {timescale, exponent,
    reference} with the keys of :data:`BOILING_KEYS`."""
    if value is None:
        return None
    if not isinstance(value, Mapping):
        _fail(path, "null or {timescale: T in s, exponent: p, reference: k0 in cycles/m}", value)
    for k in value:
        if k not in BOILING_KEYS:
            _unknown(path, k, BOILING_KEYS)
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
            if k not in LAYER_KEYS:
                _unknown(where, k, LAYER_KEYS)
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


#: The document's own keys beside the sections (parse_config checks them;
#: docs/configuration.md lists them).
TOP_KEYS: dict[str, Field] = {
    "name": Field("str", _MISSING, "a name of letters, digits, '_', '-', '.'",
                  doc="The experiment's name: the dataset's file name and the default output "
                  "folder outputs/<name>."),
    "description": Field("str", "", "a string",
                         doc="A line describing the experiment, kept in the dataset and the "
                         "summary."),
    "predictors": Field("any", _MISSING, "a non-empty list of predictors",
                        doc="The predictors run side by side on the same measurements, each a "
                        "mapping of the keys under predictors below."),
}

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


#: The schema: section -> key -> Field. Later work adds keys here, never elsewhere.
SCHEMA: dict[str, dict[str, Field]] = {
    "system": {
        "n": Field("int", 74, "an integer number of phase points across, at least 4", low=4,
                   unit="points", doc="Phase points across the grid (n × n)."),
        "pitch": _pos("a positive number of metres", 0.5, unit="m",
                      doc="Spacing of the phase points (the subaperture size)."),
        "aperture": Field("choice", "square", "one of square, circular, elt",
                          choices=("square", "circular", "elt"),
                          doc="Pupil shape: the full square grid, a circle, or an ELT-like "
                          "circle with a central obstruction."),
        "diameter": _pos("a positive number of metres", None, nullable=True, unit="m",
                         doc="Pupil diameter for circular and elt apertures; null: n · pitch."),
        "obstruction": Field("float", 0.0, "a fraction of the diameter in [0, 1)", low=0.0,
                             high=1.0, high_open=True,
                             doc="Central obstruction as a fraction of the diameter."),
        "sampling": Field("choice", "point", "one of point, subaperture",
                          choices=("point", "subaperture"),
                          doc="Whether a phase point is the phase at a point or averaged over "
                          "its subaperture."),
        "wavelength": _pos("a positive wavelength in metres", 2.2e-6, unit="m",
                           doc="Sensing wavelength at which phases and residuals are given."),
        "loop_rate": _pos("a positive frame rate in Hz", 1000.0, unit="Hz",
                          doc="Frames per second of the adaptive-optics loop."),
        "delay": Field("int", 2, "an integer number of frames, at least 1", low=1,
                       unit="frames", doc="Frames between a measurement and the phase it "
                       "predicts."),
        "noise_ratio": _nonneg("a non-negative fraction of the reference variance", 0.02,
                               sweep=True, doc="Measurement-noise variance as a fraction of "
                               "the reference phase variance (noise_reference)."),
        "noise_reference": Field("choice", "point", "one of point, pupil",
                                 choices=("point", "pupil"), sweep=True,
                                 doc="The variance noise_ratio refers to: one point's phase "
                                 "variance or the pupil's piston-removed variance."),
        "noise_rms": _nonneg("a non-negative noise RMS in rad", None, nullable=True,
                             unit="rad", doc="Measurement-noise RMS given directly, instead "
                             "of noise_ratio."),
    },
    "atmosphere": {
        "r0": _pos("a positive number of metres", 0.13, sweep=True, unit="m",
                   doc="Fried parameter of the whole atmosphere at r0_wavelength."),
        "r0_wavelength": _pos("a positive wavelength in metres", 5e-7, unit="m",
                              doc="Wavelength at which r0 is given."),
        "L0": _pos("a positive number of metres", 24.0, sweep=True, unit="m",
                   doc="Von Kármán outer scale."),
        # Seeing that changes: a log-normal r0(t) (mcengine.turbulence.seeing).
        "r0_model": Field("any", None, "null or {timescale: T [s], spread: sigma of ln r0}",
                          nullable=True, check=_check_r0_model,
                          doc="r0(t) = r0 exp(σ X(t)), X a unit OU process of correlation "
                          "time T: {timescale, spread} (keys below); null: a constant r0."),
        # Any angle: multiples of 90 with a constant direction run on the exact strip, others
        # on the spectral sum (mcengine.turbulence.spectral).
        "wind_direction": Field("float", 0.0, "an angle in degrees", unit="deg",
                                doc="Direction the screens move toward (0 = +x, columns; 90 "
                                "= +y, rows) when wind.direction is null."),
        # Layers: [{fraction, L0?, wind: {...}}]; empty = one layer with the case's wind.
        "layers": Field("any", (), "a list of {fraction, L0, wind} layers", check=_check_layers,
                        doc="Frozen-flow layers, each {fraction, L0, wind} (keys below); "
                        "empty: one layer with the wind section's wind."),
        # Evolution of the screens beyond frozen flow (the spectral sum; hcipy refuses it).
        "boiling": Field("any", None, "null or {timescale, exponent, reference}",
                         nullable=True, check=_check_boiling,
                         doc="Boiling: each Fourier mode an AR(1) process per frame with "
                         "correlation time timescale · (|κ| / reference)^(−exponent) "
                         "(keys below); null: frozen flow."),
        # Spectral-sum accuracy (oblique, turning or layered runs).
        "modes_per_octave": Field("int", 4, "a positive number of modes per octave", low=1,
                                  doc="Fourier modes per octave of the spectral sum that "
                                  "oblique, turning and layered runs use."),
        "backend": Field("choice", "torch", "one of torch, hcipy", choices=("torch", "hcipy"),
                         doc="Screen generator: mcengine's own (torch) or hcipy's infinite "
                         "phase screen."),
        "resolution": _pos("a positive along-wind screen step in metres", 1e-3, unit="m",
                           doc="Along-wind step of the exact strip screen; a frame shows "
                           "the strip at the whole step nearest to the distance travelled."),
        # hcipy pixels per phase-point pitch (backend hcipy only).
        "oversampling": Field("int", 1, "a positive integer number of hcipy pixels per pitch",
                              low=1, high=16, sweep=True, unit="pixels",
                              doc="hcipy pixels per phase-point pitch (backend hcipy only)."),
        # Second-order statistics of the ideal/scheduled tables and the analytic kind: the
        # von Kármán theory, or measured on the generator itself (auto: theory for the exact
        # strip, generator for hcipy). See mcengine.predictors.statistics.
        "statistics": Field("choice", "auto", "one of auto, theory, generator",
                            choices=("auto", "theory", "generator"),
                            doc="Covariances behind the ideal, scheduled and analytic kinds: "
                            "von Kármán theory, measured on the generator, or auto (theory "
                            "for the exact strip, generator for hcipy)."),
        "statistics_step": _pos("a positive speed step in m/s", 1.0, unit="m/s",
                                doc="Speed step of the generator-statistics measurement."),
        "statistics_frames": Field("int", 250, "an integer number of frames, at least 20",
                                   low=20, unit="frames",
                                   doc="Frames per realisation of the generator-statistics "
                                   "measurement."),
        "statistics_realisations": Field("int", 8, "an integer number of realisations, "
                                         "at least 2", low=2,
                                         doc="Realisations of the generator-statistics "
                                         "measurement."),
    },
    # the keys of the speed and direction models are declared on their classes
    "wind": _wind_keys(),
    "ensemble": {
        "realisations": Field("int", 6, "a positive integer", low=1,
                              doc="Independent realisations per case."),
        "seed": Field("int", 0, "a non-negative integer", low=0,
                      doc="Experiment seed; realisation r of case c is seeded by (seed, c, r)."),
        # null: as many realisations per chunk as fit runtime.memory (mcengine.plan)
        "chunk": Field("int", None, "a positive number of realisations per task", low=1,
                       nullable=True, doc="Realisations per chunk (one task, one "
                       "checkpoint); null: as many as fit runtime.memory."),
    },
    "analysis": {
        # Default window: from the end of the longest predictor warm-up (a training, a
        # forgetting memory's start-up; mcengine.plan.analysis_window) to the end.
        "window": Field("any", None, "null or [start, end] in seconds", check=_check_window,
                        nullable=True, unit="s", time_like=True,
                        doc="[start, end] of the frames the summary statistics use; null: "
                        "from the end of the longest predictor warm-up (a training, a forgetting "
                        "memory's start-up, a plugin's warmup_seconds) to the end of the run."),
        # Predictor the ratios divide by: a name, else the first of that kind (mcengine.plan);
        # default the first of kind 'ideal'.
        "reference": Field("str", None, "the name or kind of a configured predictor",
                           nullable=True,
                           doc="Predictor every residual ratio and gain divides by: a "
                           "predictor's name, or a kind (ideal, hold, integrator, ...) for the "
                           "first predictor of that kind; null: the first of kind ideal."),
    },
    "outputs": {
        "dir": Field("str", None, "a folder path", nullable=True,
                     doc="Output folder (relative to the current folder); null: "
                     "outputs/<name>; --out overrides it."),
        "figures": Field("bool", True, "true or false",
                         doc="Write the figures beside the dataset."),
        "probes": Field("pairs", (), "a list of [row, column] phase-point indices",
                        doc="Phase points whose neighbourhood's phase and measurement are "
                        "stored every frame (and whose coefficients the snapshots keep)."),
        "snapshots": Field("floats", (), "a list of times in seconds", unit="s",
                           time_like=True,
                           doc="Times at which every predictor's coefficients are stored "
                           "(coefficients.png)."),
        "wind_psd": Field("bool", False, "true or false",
                          doc="Store the wind-speed series' power spectral density."),
        "turbulence": Field("bool", False, "true or false",
                            doc="Check the screens' structure function against theory and "
                            "store it."),
        "contrast": Field("any", None, "null or {every: k, pad: p, separation: [lo, hi]}",
                          check=_check_contrast, nullable=True,
                          doc="Store every predictor's perfect-coronagraph halo, averaged over "
                          "every k-th frame of the analysis window (default 10; zero-padded p "
                          "times, default 2), its contrast curves in [lo, hi] lambda/D "
                          "(default [1, n/2]) and gains over the reference; null: off."),
    },
    "runtime": {
        "device": Field("choice", "cpu", "one of cpu, cuda", choices=("cpu", "cuda"),
                        doc="Where torch computes."),
        "dtype": Field("choice", "float64", "one of float64, float32",
                       choices=("float64", "float32"), doc="Floating-point precision."),
        "threads": Field("any", "auto", "a positive number of CPU threads or 'auto'",
                         check=check_threads,
                         doc="CPU threads torch uses (the numbers do not depend on it); auto: "
                         "at most the cores the host's load leaves free when the run is "
                         "planned, one fewer while other processes take a core during the "
                         "run; a number: always that many."),
        "distributed": Field("any", None, "null, {local_workers: N} or {address: ...}",
                             check=_check_distributed, nullable=True,
                             doc="Run the chunks on dask.distributed: {local_workers: N, "
                             "threads_per_worker: M} or {address: 'tcp://host:port'}; null: "
                             "in this process."),
        "block": Field("int", 16, "a positive number of frames per block update", low=1,
                       unit="frames", doc="Most frames a predictor processes in one block "
                       "update."),
        "kernel": Field("choice", "auto", "one of auto, compiled, torch",
                        choices=("auto", "compiled", "torch"),
                        doc="RLS kernel: the compiled C kernel, torch, or auto (compiled "
                        "where a C compiler builds it)."),
        "progress": Field("bool", True, "true or false",
                          doc="Show progress (a bar on a terminal, else a line every few "
                          "seconds)."),
        "smoke": Field("bool", False, "true or false",
                       doc="Set by --smoke: the run was shortened (recorded in the dataset)."),
        # Memory one chunk may use, GiB; null: half of this machine's RAM (mcengine.plan)
        "memory": _pos("a positive memory budget in GiB", None, nullable=True, unit="GiB",
                       doc="Memory one chunk may use; null: half of this machine's RAM."),
    },
}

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


def document_fields(doc, search_dir=None):
    """Every key a plain configuration document holds, with its Field.

    Parameters
    ----------
    doc : Mapping
        A document of plain dicts and lists (``_plain(cfg.raw)``, parsed YAML).
    search_dir : str, optional
        Where plugin ``module:Class`` files lie (:func:`~mcengine.registry.resolve_kind`).

    Yields
    ------
    (tuple, Field)
        The key's path (``("atmosphere", "layers", 0, "wind", "t_turn")``,
        ``("predictors", 2, "train")``) and its declaration: the sections' keys, each layer's
        keys and its wind's (the wind section's Fields), each predictor's common keys and its
        kind's.
    """
    def held(node, spec, where):
        if isinstance(node, Mapping):
            for key in node:
                if key in spec:
                    yield (*where, key), spec[key]

    for sec, spec in SCHEMA.items():
        if sec == "wind":
            spec = _wind_spec(doc.get(sec), sec, search_dir)
        yield from held(doc.get(sec), spec, (sec,))
    layers = (doc.get("atmosphere") or {}).get("layers") or ()
    yield from held((doc.get("atmosphere") or {}).get("r0_model"), R0_MODEL_KEYS,
                    ("atmosphere", "r0_model"))
    for i, layer in enumerate(layers if isinstance(layers, (list, tuple)) else ()):
        where = ("atmosphere", "layers", i)
        yield from held(layer, LAYER_KEYS, where)
        if isinstance(layer, Mapping):
            yield from held(layer.get("wind"), _wind_spec(layer.get("wind"), "", search_dir),
                            (*where, "wind"))
            yield from held(layer.get("boiling"), BOILING_KEYS, (*where, "boiling"))
    yield from held((doc.get("atmosphere") or {}).get("boiling"), BOILING_KEYS,
                    ("atmosphere", "boiling"))
    for i, entry in enumerate(doc.get("predictors") or ()):
        if not isinstance(entry, Mapping):
            continue
        spec = dict(PREDICTOR_COMMON)
        if isinstance(entry.get("kind"), str):
            spec.update(declared_parameters(resolve_kind(entry["kind"], search_dir)))
        yield from held(entry, spec, ("predictors", i))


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
    boiling : Mapping or None
        The layer's own boiling {timescale, exponent, reference}; None: ``atmosphere.boiling``
        (:func:`boiling_of`).
    """

    fraction: float
    L0: float | None
    wind: "WindSection"
    boiling: Mapping | None = None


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
        """The cartesian product of the sweep axes, each as a scalar :class:`Case`.

        A case is made from this configuration's validated values (each value of a sweep was
        checked with its key), not by parsing a document again; the checks that join keys
        (:func:`_joined_checks`) run on each case's values.
        """
        if not self.sweeps:
            return [Case(0, FrozenMap(), self)]
        return [self._case(index, combo) for index, combo in
                enumerate(itertools.product(*(s.values for s in self.sweeps)))]

    def _case(self, index, combo) -> "Case":
        sections = {s: {f.name: getattr(getattr(self, s), f.name)
                        for f in dataclasses.fields(getattr(self, s))} for s in SCHEMA}
        # a plugin wind model's keys are values of the section like any other
        sections["wind"].update(sections["wind"].pop("extra", None) or {})
        preds_raw = [dict(entry) for entry in self.raw["predictors"]]
        coords = {}
        for sweep, value in zip(self.sweeps, combo):
            if sweep.path[0] == "predictors":
                preds_raw[sweep.path[1]][sweep.path[-1]] = value
            elif len(sweep.path) == 3:      # a key inside a mapping (boiling's timescale)
                sec, key, sub = sweep.path
                sections[sec][key] = FrozenMap({**sections[sec][key], sub: value})
            else:
                sections[sweep.path[0]][sweep.path[-1]] = value
            coords[sweep.name] = value
        predictors = tuple(_predictor_config(values) for values in preds_raw)
        cfg = _joined_checks(self.name, self.description, sections, {}, predictors, preds_raw,
                             [], self.source)
        return Case(index, FrozenMap(coords), cfg)


#: Keys that only change how a run is executed, not its numbers: left out of the fingerprint,
#: so a serial run may be resumed on a cluster and vice versa. runtime.threads is one: with
#: MKL's conditional reproducibility every kind gives the same bits on 1 to 4 threads
#: (tests/test_reproducible.py, tests/test_threads.py), which is what lets an auto run change
#: its count between blocks. dtype and device stay in: they change the rounding.
EXECUTION_ONLY = (("outputs", "dir"), ("outputs", "figures"), ("runtime", "progress"),
                  ("runtime", "distributed"), ("runtime", "memory"), ("runtime", "threads"))


def numbers_doc(cfg: "ExperimentConfig") -> dict:
    """The validated document without the :data:`EXECUTION_ONLY` keys."""
    doc = copy.deepcopy(_plain(cfg.raw))
    for sec, key in EXECUTION_ONLY:
        doc.get(sec, {}).pop(key, None)
    atm = doc.get("atmosphere", {})
    if atm.get("boiling", 0) is None:
        # frozen flow: runs keep the fingerprints they had before boiling existed
        atm.pop("boiling")
    for layer in atm.get("layers") or ():
        if isinstance(layer, dict) and layer.get("boiling", 0) is None:
            layer.pop("boiling")
    if doc.get("outputs", {}).get("contrast", 0) is None:
        # off: runs without the halo keep the fingerprints they had before the key existed
        doc["outputs"].pop("contrast")
    if doc.get("atmosphere", {}).get("r0_model", 0) is None:
        doc["atmosphere"].pop("r0_model")       # a constant r0: the same, its fingerprint too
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
        out = {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        out.update(out.pop("extra", None) or {})      # a plugin's keys sit beside the others
        return out
    if isinstance(obj, Mapping):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def _section(name, doc, sweeps, search_dir=None):
    if doc is None:
        doc = {}
    if not isinstance(doc, Mapping):
        _fail(name, "a mapping of keys", doc)
    spec = _wind_spec(doc, name, search_dir) if name == "wind" else SCHEMA[name]
    return _entry_values(doc, spec, name, sweeps, (name,))


#: the experiment file's folder while a document is parsed (``atmosphere.layers`` is checked
#: by a Field, which is given the value and its path only)
_SEARCH_DIR: contextvars.ContextVar = contextvars.ContextVar("search_dir", default=None)


def _resolve_wind(family, name, path, search_dir):
    """The class of a wind or direction model name (``path`` names the key in an error)."""
    try:
        return resolve(family, name, search_dir)
    except PluginError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _wind_models(data, search_dir) -> list:
    """``(name, class)`` of the speed model and direction model(s) a validated wind mapping
    names."""
    dms = data["direction_model"]
    return [(data["model"], resolve(registry.wind_models, data["model"], search_dir)),
            *((m, resolve(registry.direction_models, m, search_dir))
              for m in (dms if isinstance(dms, tuple) else (dms,)))]


def _wind_spec(doc, path, search_dir) -> dict:
    """The keys of a wind mapping: :data:`SCHEMA` ``["wind"]``, and the keys of a plugin it
    names as its model or direction model (``module:Class`` or an entry point's name), which
    joins the choices."""
    spec = SCHEMA["wind"]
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
            cls = _resolve_wind(family, name, f"{path}.{key}", search_dir)
            spec[key] = dataclasses.replace(spec[key], choices=(*spec[key].choices, name))
            for k, f in declared_parameters(cls).items():
                if k in spec and spec[k] != f:
                    raise ConfigError(f"{path}.{key}: the plugin {name!r} declares {k!r} "
                                      f"unlike the built-in key of that name")
                spec[k] = f
    return spec


def _check_wind_models(wind, atm, search_dir) -> None:
    """What the chosen models need: the wind file of a model that reads one, and the torch
    backend for layers or a direction that may change."""
    models = _wind_models(wind, search_dir)
    keys = ["model"] + ["direction_model"] * (len(models) - 1)
    for key, (name, cls) in zip(keys, models):
        if cls.needs_file and wind["file"] is None:
            raise ConfigError(f"wind.file: expected {cls.needs_file} for {key} {name!r}, "
                              f"got null")
    turns = [cls for _, cls in models[1:]]
    turns += [resolve(registry.direction_models, l.wind.direction_model, search_dir)
              for l in (atm["layers"] or ())]
    if atm["backend"] != "torch" and (atm["layers"] or any(t.moves for t in turns)):
        raise ConfigError(f"atmosphere.backend: expected torch for layers or a changing wind "
                          f"direction, got {atm['backend']!r}")


def wind_section(values: Mapping) -> "WindSection":
    """A :class:`WindSection` of validated values; a plugin model's keys go to its
    ``extra`` (read as attributes all the same: ``wind.gust_period``)."""
    extra = {k: v for k, v in values.items() if k not in SCHEMA["wind"]}
    return WindSection(**{k: values[k] for k in SCHEMA["wind"]}, extra=FrozenMap(extra))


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
    top = {*TOP_KEYS, *SCHEMA}
    for key in doc:
        if key not in top:
            _unknown("", key, top)
    name = doc.get("name", _MISSING)
    if name is _MISSING:
        raise ConfigError("name: required key is missing (an experiment name)")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        _fail("name", TOP_KEYS["name"].expected, name)
    description = doc.get("description", "") or ""
    if not isinstance(description, str):
        _fail("description", TOP_KEYS["description"].expected, description)
    sweeps_raw: list = []
    token = _SEARCH_DIR.set(plugin_search_dir(source))
    try:
        sections = {s: _section(s, doc.get(s), sweeps_raw, plugin_search_dir(source))
                    for s in SCHEMA}
    finally:
        _SEARCH_DIR.reset(token)
    # a plugin named 'module:Class' may be a module.py beside the experiment file
    predictors, preds_raw = _predictors(doc.get("predictors"), sweeps_raw,
                                        plugin_search_dir(source))
    sys_doc = doc.get("system") or {}
    return _joined_checks(name, description, sections, sys_doc, predictors, preds_raw,
                          sweeps_raw, source)


def _joined_checks(name, description, sections, sys_doc, predictors, preds_raw, sweeps_raw,
                   source) -> ExperimentConfig:
    """The checks that join validated keys (``sections``: name -> validated values), then the
    configuration; ``sys_doc`` is the ``system`` mapping as written, ``sweeps_raw`` the
    ``(path, values)`` of the sweeps found. Also what makes a case
    (:meth:`ExperimentConfig.cases`)."""
    if sections["system"]["noise_rms"] is not None and "noise_ratio" in sys_doc:
        raise ConfigError("system.noise_rms: expected either noise_rms or noise_ratio, "
                          f"got both ({sections['system']['noise_rms']!r} and "
                          f"{sys_doc['noise_ratio']!r})")
    atm = sections["atmosphere"]
    if atm["layers"]:
        sections["wind"] = _layered_wind(sections["wind"])
    wind = sections["wind"]
    _check_wind_models(wind, atm, plugin_search_dir(source))
    raw = {"name": name, "description": description, **sections, "predictors": preds_raw}
    if atm["layers"]:        # what a layered run takes from the top-level wind: its length
        raw["wind"] = {"duration": wind["duration"]}
    T = atm["boiling"]["timescale"] if atm["boiling"] is not None else None
    if isinstance(T, tuple):        # the one sweep inside a mapping (_boiling_timescale)
        sweeps_raw.append((("atmosphere", "boiling", "timescale"), T))
    # Sweep axes are named by their last key (boiling_timescale by its last two); clashes
    # fall back to the dotted path.
    names = ["_".join(map(str, p[-2:])) if p[-2:] == ("boiling", "timescale") else str(p[-1])
             for p, _ in sweeps_raw]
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
        **{s: (wind_section(v) if s == "wind" else SECTION_TYPES[s](**v))
           for s, v in sections.items()},
        predictors=predictors, sweeps=tuple(sweeps),
        raw=FrozenMap(raw), source=source)


def _layered_wind(wind: dict) -> dict:
    """The top-level wind of a layered run: only ``duration`` (the run length) is used, every
    layer has its own wind; any other key set away from its default is refused, since the
    run would silently ignore it."""
    for key, f in SCHEMA["wind"].items():
        value = wind[key]
        if key != "duration" and value != f.default:
            shown = list(value) if isinstance(value, tuple) and f.kind not in (
                "floats", "pairs") else value
            raise ConfigError(
                f"wind.{key}: expected only wind.duration beside atmosphere.layers (each "
                f"layer's wind is set in atmosphere.layers[i].wind), got {_fmt(shown)}")
    return {key: (wind[key] if key == "duration" else f.default)
            for key, f in SCHEMA["wind"].items()}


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


#: Keys holding input file paths; relative ones in a YAML file resolve against its folder
#: (and each ``atmosphere.layers[i].wind.file``).
PATH_KEYS = (("wind", "file"),)


def _joined(value, folder):
    value = os.path.expanduser(value)
    return value if not value or os.path.isabs(value) else \
        os.path.normpath(os.path.join(folder, value))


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
            node = dict(node)
            node[key] = _joined(node[key], folder)
            doc[sec] = node
    atm = doc.get("atmosphere")
    if isinstance(atm, Mapping) and isinstance(atm.get("layers"), list):
        for layer in atm["layers"]:
            wind = layer.get("wind") if isinstance(layer, dict) else None
            if isinstance(wind, dict) and isinstance(wind.get("file"), str):
                wind["file"] = _joined(wind["file"], folder)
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
