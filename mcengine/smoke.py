"""``--smoke``: a configuration shrunk to seconds on the same code path.

:func:`smoke_doc` scales every time-like key (``Field.time_like``) by one factor, so the run
keeps its shape; it works on the validated document and leaves the plan
(:mod:`mcengine.plan`) to check the result like any other experiment.
"""
from __future__ import annotations

import dataclasses

from .config import ExperimentConfig, _plain, document_fields, parse_config
from .errors import InputError
from .plan import analysis_window, run_duration
from .registry import predictor_kinds
from .wind import speed_model

__all__ = ["smoke_doc", "SMOKE"]

#: What ``--smoke`` shrinks a run to (same code path, seconds instead of minutes).
SMOKE = {"n": 12, "duration": 0.3, "realisations": 2, "resolution": 0.01}


def _scale(value, f, floor=None):
    """A time-like value times ``f`` (at least ``floor``); each element of a list (a sweep,
    the snapshots, a window) alike."""
    if value is None:
        return None
    if isinstance(value, (list, tuple)):
        return [_scale(v, f, floor) for v in value]
    out = value * f
    return max(out, floor) if floor is not None else out


def _at(doc, path):
    """The node holding the last key of ``path`` (a key path of names and list indices)."""
    node = doc
    for key in path[:-1]:
        node = node[key]
    return node


def smoke_doc(doc) -> dict:
    """Shrink a configuration document for ``--smoke``: same code path, a few seconds.

    n → 12 points (probe points scaled with it), the run → 0.3 s or 64 frames (night/measured
    sections too), realisations → 2, one torch thread, the ideal's speed table at 0.5 m/s
    steps, the strip's along-wind lattice at 1 cm at the finest, and every time-like key
    (``Field.time_like``: the wind's jump and turn times, the wander's correlation time, each
    layer's wind, training windows and reset intervals of every predictor, plugins included,
    snapshots, the analysis window) scaled by the same factor, so the run keeps its shape.
    Frame-count floors keep the batch trainings longer than their regressor history.

    Parameters
    ----------
    doc : ExperimentConfig or Mapping
        A validated configuration (used as it is), or a configuration document (parsed YAML:
        validated first).

    Returns
    -------
    dict
        A new document; validate it with :func:`mcengine.config.parse_config`.
    """

    # validated, so every key (defaults too) is in the document and scaled alike
    cfg = doc if isinstance(doc, ExperimentConfig) else parse_config(_plain(doc))
    doc = _plain(cfg.raw)
    # At most two values of each sweep axis: still a multi-case dataset, in seconds.
    for sweep in cfg.sweeps:
        node = _at(doc, sweep.path)
        node[sweep.path[-1]] = list(node[sweep.path[-1]])[:2]
    # the same axes cut alike: its cases are the smoke run's, made without parsing again
    cfg0 = dataclasses.replace(cfg, sweeps=tuple(dataclasses.replace(s, values=s.values[:2])
                                                 for s in cfg.sweeps))
    case0 = cfg0.cases()[0].config
    try:
        dur = run_duration(case0.wind)
    except InputError:
        dur = SMOKE["duration"]
    sysd = doc["system"]
    rate = float(sysd["loop_rate"])
    # At least 64 frames, so slow-rate experiments (the 20 Hz wind PSD) still get a spectrum.
    f = min(1.0, max(SMOKE["duration"], 64.0 / rate) / dur)
    n_old = int(sysd["n"])
    n_new = min(n_old, SMOKE["n"])
    sysd["n"] = n_new
    min_t = 20.0 / rate  # a batch needs more frames than its history to train at all
    for path, fld in list(document_fields(doc)):
        if fld.time_like:
            node = _at(doc, path)
            node[path[-1]] = _scale(node[path[-1]], f,
                                    min_t if path[0] == "predictors" else None)
    wind = doc["wind"]
    if wind["duration"] is None and speed_model(wind).length_key == "duration":
        # the length the model implies (a jump's 2 t_jump), written out at its smoke size
        wind["duration"] = _scale(dur, f)
    for p in doc["predictors"]:
        # built-in kinds only: a plugin's table, if any, is its own business
        if getattr(predictor_kinds.get(p["kind"]), "needs_table", False):
            # The oracle's speed table dominates a smoke run's set-up; a coarse one will do.
            p["speed_step"] = max(float(p.get("speed_step", 0.05)), 0.5)
    ens = doc["ensemble"]
    ens["realisations"] = min(int(ens["realisations"]), SMOKE["realisations"])
    if ens.get("chunk") is not None:
        ens["chunk"] = min(int(ens["chunk"]), ens["realisations"])
    outs = doc["outputs"]
    if outs.get("probes"):
        outs["probes"] = [[min(n_new - 1, int(round(r * (n_new - 1) / max(n_old - 1, 1)))),
                           min(n_new - 1, int(round(c * (n_new - 1) / max(n_old - 1, 1))))]
                          for r, c in outs["probes"]]
    con = outs.get("contrast")
    if isinstance(con, dict) and con.get("separation") and con["separation"][1] is not None:
        # separations in λ/D shrink with the control radius n/2
        con["separation"] = [float(x) * n_new / n_old for x in con["separation"]]
    ana = doc["analysis"]
    if not ana.get("window"):
        # The default window is time-like too: the full run's, scaled. A forgetting filter's
        # start-up does not shrink with the run, and would not fit into a smoke run.

        try:
            ana["window"] = [w * f for w in analysis_window(cfg0, dur)[:2]]
        except InputError:
            pass                         # the full run refuses it: so will the smoke run
    atm = doc["atmosphere"]
    # The strip's along-wind lattice at 1 cm at the finest: its margin of 2 L0 at every step
    # is most of a smoke run's set-up at 1 mm (0.3 s at 10 m/s is still 300 steps of 1 cm).
    atm["resolution"] = max(float(atm["resolution"]), SMOKE["resolution"])
    # A generator-statistics measurement at smoke size: few frames, realisations and speeds.
    atm["statistics_frames"] = min(int(atm.get("statistics_frames", 250)), 30)
    atm["statistics_realisations"] = 2
    atm["statistics_step"] = max(float(atm.get("statistics_step", 1.0)), 30.0)
    rt = doc["runtime"]
    rt["smoke"] = True
    # Tiny batched kernels gain nothing from threads, and on a shared CI machine torch's
    # OpenMP workers spin against each other under load, so smoke runs use one thread.
    rt["threads"] = 1
    return doc

