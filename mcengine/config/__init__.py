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

The package is split by section: :mod:`~mcengine.config.keys` (the schema table and the typed
sections), :mod:`~mcengine.config.wind`, :mod:`~mcengine.config.atmosphere` (boiling, a changing
r0, the screen backend), :mod:`~mcengine.config.layers`, :mod:`~mcengine.config.predictors`,
:mod:`~mcengine.config.checks` (the other mapping-valued keys) and
:mod:`~mcengine.config.yamlio` (YAML, ``--set``, input paths); this module parses a document into
an :class:`ExperimentConfig` and re-exports their names.
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import os
import re
from dataclasses import dataclass
from typing import Mapping

import yaml

from .._sections import (AnalysisSection, AtmosphereSection, EnsembleSection, OutputsSection,
                         RuntimeSection, SystemSection, WindSection)
from ..registry import plugin_identities, plugin_search_dir
from ..schema import MISSING, ConfigError, Field, FrozenMap, _fail, _fmt, _known
from .atmosphere import BOILING_KEYS, R0_MODEL_KEYS, boiling_of
from .keys import (SCHEMA, SECTION_TYPES, TOP_KEYS, _PLUGIN_SPECS, _section, _typed_section,
                   document_fields, section_value)
from .layers import LAYER_KEYS, _SEARCH_DIR, Layer
from .predictors import (PREDICTOR_COMMON, PREDICTOR_KINDS, PredictorConfig, _predictor_config,
                         _predictors)
from .wind import WIND_KEYS, _check_wind_models, _layered_wind, wind_section
from .yamlio import PATH_KEYS, _parse_override, apply_overrides, resolve_paths, yaml_load

_MISSING = MISSING

__all__ = [
    "ConfigError",
    "Field",
    "SCHEMA",
    "PREDICTOR_COMMON",
    "PREDICTOR_KINDS",
    "LAYER_KEYS",
    "BOILING_KEYS",
    "R0_MODEL_KEYS",
    "WIND_KEYS",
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
        # a plugin's keys (a wind model's, a screen generator's) are values of the section
        # like any other
        for sec in _PLUGIN_SPECS:
            sections[sec].update(sections[sec].pop("extra", None) or {})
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
    _known(doc, "", top)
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
        **{s: _typed_section(s, v) for s, v in sections.items()},
        predictors=predictors, sweeps=tuple(sweeps),
        raw=FrozenMap(raw), source=source)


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

