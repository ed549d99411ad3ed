"""The schema: every key of every section (:data:`SCHEMA`), the document's own keys
(:data:`TOP_KEYS`), the typed sections (:data:`SECTION_TYPES`) and the keys a document holds
(:func:`document_fields`), a plugin's keys included."""
from __future__ import annotations

import dataclasses
from typing import Mapping

from .._sections import (AnalysisSection, AtmosphereSection, EnsembleSection, OutputsSection,
                         RuntimeSection, SystemSection, WindSection)
from .._threads import check_threads
from .. import registry
from ..registry import declared_parameters, is_named_plugin, resolve_kind
from ..schema import MISSING, ConfigError, Field, FrozenMap, _entry_values, _fail, _nonneg, _pos
from .atmosphere import BOILING_KEYS, R0_MODEL_KEYS, _backend_key, _check_boiling, _check_r0_model
from .checks import _check_contrast, _check_distributed, _check_window, _resolve_named
from .layers import LAYER_KEYS, _check_layers
from .predictors import PREDICTOR_COMMON
from .wind import WIND_KEYS, _wind_spec

_MISSING = MISSING

__all__ = ["SCHEMA", "TOP_KEYS", "SECTION_TYPES", "section_value", "document_fields"]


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
        "backend": _backend_key(),
        "resolution": _pos("a positive along-wind screen step in metres", 1e-3, unit="m",
                           doc="Along-wind step of the exact strip screen; a frame shows "
                           "the strip at the whole step nearest to the distance travelled "
                           "(--smoke: at least 0.01)."),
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
    "wind": WIND_KEYS,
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
                         "planned, fewer while other processes take cores during the run; a "
                         "number: always that many."),
        "distributed": Field("any", None, "null, {local_workers: N} or {address: ...}",
                             check=_check_distributed, nullable=True,
                             doc="Run the chunks on dask.distributed: {local_workers: N, "
                             "threads_per_worker: M} or {address: 'tcp://host:port'}; null: "
                             "in this process."),
        "block": Field("int", 32, "a positive number of frames per block update", low=1,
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


def _atmosphere_spec(doc, path, search_dir) -> dict:
    """The keys of the atmosphere section: :data:`SCHEMA` ``["atmosphere"]``, and the keys of
    a plugin screen generator it names as its backend (``module:Class`` or an entry point's
    name), which joins the choices."""
    spec = SCHEMA["atmosphere"]
    name = doc.get("backend") if isinstance(doc, Mapping) else None
    if not is_named_plugin(registry.screen_backends, name):
        return spec
    cls = _resolve_named(registry.screen_backends, name, f"{path}.backend", search_dir)
    spec = dict(spec)
    spec["backend"] = dataclasses.replace(spec["backend"],
                                          choices=(*spec["backend"].choices, name))
    for k, f in declared_parameters(cls).items():
        if k in spec:
            raise ConfigError(f"{path}.backend: expected the plugin {name!r} to declare keys "
                              f"of its own, got {k!r}, a key of the atmosphere section")
        spec[k] = f
    return spec


#: section -> the keys of a mapping of it that may name a plugin with keys of its own
_PLUGIN_SPECS = {"atmosphere": _atmosphere_spec, "wind": _wind_spec}


def _typed_section(name: str, values: Mapping):
    """The typed section ``name`` of validated values; in the sections that take a plugin's
    keys (:data:`_PLUGIN_SPECS`) those go to its ``extra``."""
    if name not in _PLUGIN_SPECS:
        return SECTION_TYPES[name](**values)
    extra = {k: v for k, v in values.items() if k not in SCHEMA[name]}
    return SECTION_TYPES[name](**{k: values[k] for k in SCHEMA[name]}, extra=FrozenMap(extra))


def _section(name, doc, sweeps, search_dir=None):
    if doc is None:
        doc = {}
    if not isinstance(doc, Mapping):
        _fail(name, "a mapping of keys", doc)
    spec = _PLUGIN_SPECS[name](doc, name, search_dir) if name in _PLUGIN_SPECS else SCHEMA[name]
    return _entry_values(doc, spec, name, sweeps, (name,))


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
        if sec in _PLUGIN_SPECS:
            spec = _PLUGIN_SPECS[sec](doc.get(sec), sec, search_dir)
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

