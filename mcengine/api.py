"""``mcengine.run``: an experiment (file, dict or configuration) plus predictors from Python →
the results Dataset, in memory unless an output folder is asked for.

A notebook iterates on a predictor like this::

    class Hold(mcengine.Predictor): ...            # the protocol: docs/predictors.md

    ds = mcengine.run("experiments/quickstart.yaml", predictors=[Hold],
                      set=["system.n=12", "wind.duration=0.5"])
    ds.ratio_to_ideal.sel(predictor="Hold")

The predictors given are appended to the experiment's own and validated by the same rules as
YAML entries (unknown keys, ranges, one-line errors); the run is the same code path as
``mcengine run`` (same seeds, so the same numbers as the command line for the same
configuration).
"""
from __future__ import annotations

import copy
import os
from collections.abc import Mapping

from . import results
from .config import (ConfigError, ExperimentConfig, PredictorConfig, _plain, apply_overrides,
                     load_config, parse_config)
from .engine import run_chunk
from .plan import build_plan
from .plots import make_report
from .predictors.base import register_class
from .registry import _CLASSES
from .runs import run_experiment
from .smoke import smoke_doc

__all__ = ["run", "experiment_document"]


def experiment_document(experiment, overrides=()) -> tuple:
    """The raw document and source name of an experiment given in any accepted form.

    Parameters
    ----------
    experiment : str, os.PathLike, Mapping, ExperimentConfig or a run plan
        A YAML file, a document as ``yaml.safe_load`` gives it, a validated configuration, or
        anything with a ``config`` attribute holding one (the run plan).
    overrides : sequence of str
        ``key.path=value`` items, as ``--set`` takes them.

    Returns
    -------
    (dict, str)
    """

    if hasattr(experiment, "config") and isinstance(experiment.config, ExperimentConfig):
        experiment = experiment.config
    if isinstance(experiment, (str, os.PathLike)):
        cfg = load_config(experiment, overrides)
        return _plain(cfg.raw), cfg.source
    if isinstance(experiment, ExperimentConfig):
        return apply_overrides(_plain(experiment.raw), overrides), experiment.source
    if isinstance(experiment, Mapping):
        return apply_overrides(copy.deepcopy(_plain(experiment)), overrides), "<dict>"
    raise ConfigError(f"experiment: expected a YAML path, a mapping or an ExperimentConfig, "
                      f"got {type(experiment).__name__}")


def _validated(experiment, overrides):
    """The experiment's configuration where that takes no second validation (a YAML file read
    with its overrides; a configuration, or a plan's, without overrides), else None."""
    if hasattr(experiment, "config") and isinstance(experiment.config, ExperimentConfig):
        experiment = experiment.config
    if isinstance(experiment, (str, os.PathLike)):
        return load_config(experiment, overrides)
    if isinstance(experiment, ExperimentConfig) and not overrides:
        return experiment
    return None


def _entry(item, i):
    """A predictor given from Python as a YAML-style entry (classes registered as kinds)."""

    if isinstance(item, type):
        return {"name": getattr(item, "default_name", None) or item.__name__,
                "kind": register_class(item)}
    if isinstance(item, PredictorConfig):
        return {"name": item.name, "kind": item.kind, "spatial": item.spatial,
                "temporal": item.temporal, **dict(item.params)}
    if isinstance(item, Mapping):
        entry = dict(item)
        kind = entry.get("kind")
        if isinstance(kind, type):
            entry["kind"] = register_class(kind)
            entry.setdefault("name", getattr(kind, "default_name", None) or kind.__name__)
        return entry
    raise ConfigError(f"predictors[{i}] (from Python): expected a predictor class, a mapping "
                      f"with name and kind (a class or a kind name) or a PredictorConfig, got "
                      f"{type(item).__name__} {item!r}")


def run(experiment, predictors=(), out=None, *, set=(), smoke=False, components=None,
        progress=False, report=True):
    """Run an experiment with extra predictors and return its results.

    Parameters
    ----------
    experiment : str, os.PathLike, Mapping, ExperimentConfig or run plan
        See :func:`experiment_document`.
    predictors : sequence
        Added after the experiment's own: predictor classes (named by their
        ``default_name`` or class name, default orders and parameters) or configured
        entries — mappings like YAML's, ``{"name": "eof", "kind": EOFPredictor,
        "spatial": 5, "temporal": 4, "ridge": 1e-2}``, where ``kind`` may be a class.
    out : str or os.PathLike, optional
        Folder to write the dataset (and, with ``report``, the figures and summary) into,
        resumable as ``mcengine run``'s. None (default): nothing is written; the run is
        in-process, serial, whatever ``runtime.distributed`` says.
    set : sequence of str
        ``key.path=value`` overrides, applied before the predictors are added.
    smoke : bool
        Shrink the run as ``--smoke`` does.
    components : mcengine.engine.Components, optional
        Physics factory (tests).
    progress : bool
        Progress bar (written runs, on a terminal).
    report : bool
        With ``out``: also write the figures and ``summary.md``.

    Returns
    -------
    xarray.Dataset
        As :func:`mcengine.results.assemble` builds it (``residual_rms``, ``ratio_to_ideal``,
        ...), loaded in memory.

    Raises
    ------
    mcengine.InputError
        One line, for invalid configuration or a failing plugin (finished chunks of a written
        run stay resumable).
    """

    extra = [_entry(p, i) for i, p in enumerate(predictors)]
    cfg = None if extra else _validated(experiment, set)
    if cfg is None:
        doc, source = experiment_document(experiment, set)
        if extra:
            doc["predictors"] = list(doc.get("predictors") or []) + extra
        cfg = parse_config(doc, source)
    if smoke:
        cfg = parse_config(smoke_doc(cfg), cfg.source)
    plan = build_plan(cfg)
    if out is None:
        parts = {(c, r): run_chunk(plan.cases[c], r, components=components)
                 for c, r in plan.chunks}
        return results.assemble(plan, parts)
    local = [p.name for p in cfg.predictors if p.kind in _CLASSES]
    if local and cfg.runtime.distributed is not None:
        raise ConfigError(f"runtime.distributed: expected null for predictors passed as Python "
                          f"classes ({', '.join(local)}: workers cannot import them), got "
                          f"{dict(cfg.runtime.distributed)}; name them by 'module:Class' in "
                          f"the YAML instead")
    ds, path = run_experiment(plan, os.fspath(out), components=components, progress=progress)
    if report:
        make_report(ds, os.path.dirname(path))
    return ds.load()
