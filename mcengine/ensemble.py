"""Ensembles: cases × realisation chunks, run in-process or on dask.distributed, resumable.

A case is one point of the sweep product (``ExperimentConfig.cases()``); each case runs
``ensemble.realisations`` realisations, split into chunks of ``ensemble.chunk`` (default: the
whole case in one chunk). Realisation ``r`` of case ``c`` is seeded by
``(ensemble.seed, c, r)``, so neither chunking nor the worker that runs a chunk changes its
numbers.

Resume: each finished chunk is written to ``<out>/chunks/`` atomically; ``<out>/run.json``
holds the fingerprint of everything that decides the numbers. Running the same configuration
again skips finished chunks; a different configuration refuses to reuse the folder, and so do
chunks written by other code (``run.json`` also holds a fingerprint of the package's source and
the torch version). Keys that only change how the run is executed (``outputs.dir``,
``outputs.figures``, ``runtime.progress``, ``runtime.distributed``) are left out of the
fingerprint, so a serial run may be resumed on a cluster and vice versa.
"""
from __future__ import annotations

import copy
import glob
import hashlib
import json
import logging
import os
import shutil
import sys
import tempfile
import time

import numpy as np
import torch
import yaml

from .config import ExperimentConfig, parse_config
from .errors import InputError

__all__ = ["plan_chunks", "fingerprint", "code_fingerprint", "plugin_identities", "smoke_doc", "run_experiment",
           "output_dir", "load_chunks", "prepare_folder", "SMOKE"]

#: What ``--smoke`` shrinks a run to (same code path, seconds instead of minutes).
SMOKE = {"n": 12, "duration": 0.3, "realisations": 2}

# runtime.threads, dtype and device stay in the fingerprint: torch's reductions and BLAS may
# round differently with another thread count or device, and a resumed dataset must equal an
# uninterrupted one bit for bit.
_EXECUTION_ONLY = (("outputs", "dir"), ("outputs", "figures"), ("runtime", "progress"),
                   ("runtime", "distributed"))


def _plain(obj):
    if isinstance(obj, dict) or hasattr(obj, "items"):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def plan_chunks(cfg: ExperimentConfig) -> list:
    """The work items: ``(case index, realisation indices)`` for every case and chunk.

    Returns
    -------
    list of (int, tuple of int)
    """
    R = int(cfg.ensemble.realisations)
    size = int(cfg.ensemble.chunk or R)
    return [(case.index, tuple(range(a, min(a + size, R))))
            for case in cfg.cases() for a in range(0, R, size)]


def _numbers_doc(cfg) -> dict:
    doc = copy.deepcopy(_plain(cfg.raw))
    for sec, key in _EXECUTION_ONLY:
        doc.get(sec, {}).pop(key, None)
    plugins = plugin_identities(cfg)
    if plugins:     # only then: runs without plugins keep their fingerprints
        doc["plugins"] = plugins
    return doc


def plugin_identities(cfg: ExperimentConfig) -> dict:
    """Predictor name -> ``{class, version, source}`` of every plugin (non-mcengine) kind.

    Part of the fingerprint: the package's own source is in :func:`code_fingerprint`, a
    plugin's is not, so editing or upgrading a plugin refuses a resume like a changed key.
    """
    from .predictors.base import is_plugin, plugin_identity, resolve_kind

    out = {}
    for p in cfg.predictors:
        cls = resolve_kind(p.kind)
        if is_plugin(cls):
            out[p.name] = plugin_identity(cls)
    return out


def fingerprint(cfg: ExperimentConfig) -> str:
    """SHA-256 of the configuration keys that decide the numbers (execution keys left out)."""
    text = json.dumps(_numbers_doc(cfg), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def code_fingerprint() -> str:
    """SHA-256 of the package's source files, the torch version and the C compiler of the RLS
    kernel: the code that made a run.

    A chunk computed by other code (an upgrade, a local change, the kernel built by another
    compiler or not at all) may differ in the last bits or more, so a resumed dataset would
    silently mix two versions.
    """
    from .predictors.ckernel import compiler_tag

    h = hashlib.sha256(torch.__version__.encode())
    h.update(compiler_tag().encode())
    root = os.path.dirname(os.path.abspath(__file__))
    sources = glob.glob(os.path.join(root, "**", "*.py"), recursive=True)
    for path in sorted(sources + glob.glob(os.path.join(root, "**", "*.c"), recursive=True)):
        h.update(os.path.relpath(path, root).encode())
        with open(path, "rb") as fh:
            h.update(fh.read())
    return h.hexdigest()[:16]


def _first_difference(a, b, path=""):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(a) + [k for k in b if k not in a]:
            if k not in a or k not in b:
                return f"{path}.{k}".lstrip(".")
            d = _first_difference(a[k], b[k], f"{path}.{k}")
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            d = _first_difference(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    return None if a == b else path.lstrip(".")


def _scale(value, f, floor=None):
    if value is None:
        return None
    out = value * f
    return max(out, floor) if floor is not None else out


def smoke_doc(doc) -> dict:
    """Shrink a configuration document for ``--smoke``: same code path, a few seconds.

    n → 12 points (probe points scaled with it), the run → 0.3 s or 64 frames (night/measured
    sections too), realisations → 2, one torch thread, the ideal's speed table at 0.5 m/s
    steps, and every time-like setting (training windows, reset intervals,
    the wind jump, snapshots, the analysis window) scaled by the same factor, so the run keeps
    its shape. Frame-count floors keep the batch trainings longer than their regressor
    history.

    Parameters
    ----------
    doc : Mapping
        A configuration document (``cfg.raw`` or parsed YAML).

    Returns
    -------
    dict
        A new document; validate it with :func:`mcengine.config.parse_config`.
    """
    from .engine import run_duration

    doc = copy.deepcopy(_plain(doc))
    cfg0 = parse_config(doc)
    case0 = cfg0.cases()[0].config
    try:
        dur = run_duration(case0.wind)
    except InputError:
        dur = SMOKE["duration"]
    sysd = doc.setdefault("system", {})
    rate = float(sysd.get("loop_rate", 1000.0))
    # At least 64 frames, so slow-rate experiments (the 20 Hz wind PSD) still get a spectrum.
    f = min(1.0, max(SMOKE["duration"], 64.0 / rate) / dur)
    n_old = int(sysd.get("n", 74))
    n_new = min(n_old, SMOKE["n"])
    sysd["n"] = n_new
    min_t = 20.0 / rate  # a batch needs more frames than its history to train at all
    wind = doc.setdefault("wind", {})
    if wind.get("model") in ("night", "measured"):
        wind["section"] = _scale(wind.get("section", 5.0), f)
    if wind.get("duration") is not None or wind.get("model") not in ("night", "measured"):
        wind["duration"] = _scale(dur, f)
    for key in ("t_jump",):
        if key in wind:
            wind[key] = _scale(wind[key], f)
    if wind.get("model") == "jump" and "t_jump" not in wind:
        wind["t_jump"] = 2.5 * f
    from .predictors.base import resolve_kind

    for p in doc.get("predictors", []):
        # plugins name their time-like keys in ``time_parameters`` (docs/predictors.md)
        timed = tuple(getattr(resolve_kind(p["kind"]), "time_parameters", ()))
        for key in ("train", "reset_every", "window") + timed:
            if p.get(key) is not None:
                p[key] = _scale(p[key], f, min_t)
        if p.get("kind") in ("ideal", "scheduled"):
            # The oracle's speed table dominates a smoke run's set-up; a coarse one will do.
            p["speed_step"] = max(float(p.get("speed_step", 0.05)), 0.5)
        if p.get("kind") in ("batch", "classical", "reset_batch") and p.get("train") is None:
            default = 2.5 if p.get("kind") != "classical" else 0.05
            p["train"] = max(default * f, min_t)
    ens = doc.setdefault("ensemble", {})
    ens["realisations"] = min(int(ens.get("realisations", 6)), SMOKE["realisations"])
    if ens.get("chunk") is not None:
        ens["chunk"] = min(int(ens["chunk"]), ens["realisations"])
    outs = doc.setdefault("outputs", {})
    if outs.get("probes"):
        outs["probes"] = [[min(n_new - 1, int(round(r * (n_new - 1) / max(n_old - 1, 1)))),
                           min(n_new - 1, int(round(c * (n_new - 1) / max(n_old - 1, 1))))]
                          for r, c in outs["probes"]]
    if outs.get("snapshots"):
        outs["snapshots"] = [s * f for s in outs["snapshots"]]
    ana = doc.setdefault("analysis", {})
    if ana.get("window"):
        ana["window"] = [w * f for w in ana["window"]]
    rt = doc.setdefault("runtime", {})
    rt["smoke"] = True
    # Tiny batched kernels gain nothing from threads, and on a shared CI machine torch's
    # OpenMP workers spin against each other (a batched 45 x 45 eigh ran 100x slower on 2
    # threads than on 1 under load), so smoke runs use one thread.
    rt["threads"] = 1
    return doc


def output_dir(cfg: ExperimentConfig, out: str | None = None) -> str:
    """The run's folder: ``out``, else ``outputs.dir``, else ``outputs/<name>``
    (``outputs/<name>-smoke`` for smoke runs, so they never collide with a full run)."""
    if out:
        return os.fspath(out)
    if cfg.outputs.dir and not cfg.runtime.smoke:
        return cfg.outputs.dir
    suffix = "-smoke" if cfg.runtime.smoke else ""
    return os.path.join("outputs", f"{cfg.name}{suffix}")


def _chunk_path(folder, case, reals):
    return os.path.join(folder, "chunks", f"case{case:04d}_r{reals[0]:05d}-{reals[-1]:05d}.npz")


def _atomic_savez(path, arrays):
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=os.path.dirname(path))
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def prepare_folder(cfg: ExperimentConfig, folder: str) -> bool:
    """Create (or check for resuming) the run folder; return whether it was created now.

    Raises
    ------
    InputError
        When the folder cannot be created or written, or holds a run of another
        configuration.
    """
    created = not os.path.exists(folder)
    meta = os.path.join(folder, "run.json")
    code = code_fingerprint()
    if not created:
        if not os.path.isdir(folder):
            raise InputError(f"outputs.dir: expected a folder, got the file '{folder}'")
        if os.path.exists(meta):
            with open(meta, encoding="utf-8") as fh:
                old = json.load(fh)
            if old.get("fingerprint") != fingerprint(cfg):
                where = _first_difference(old.get("config", {}), _numbers_doc(cfg))
                raise InputError(
                    f"{folder}: holds a run of a different configuration"
                    f"{f' (it differs at {where})' if where else ''}; refusing to resume "
                    f"into it — pass --out NEW_FOLDER or delete the folder")
            if old.get("code") != code and glob.glob(os.path.join(folder, "chunks", "*.npz")):
                raise InputError(
                    f"{folder}: its chunks were computed by other mcengine code (code "
                    f"fingerprint {old.get('code')}, this one {code}); refusing to mix them "
                    f"— pass --out NEW_FOLDER or delete the folder")
    try:
        os.makedirs(os.path.join(folder, "chunks"), exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        if created and os.path.isdir(folder):
            shutil.rmtree(folder, ignore_errors=True)
        raise InputError(f"outputs.dir: cannot write the output folder '{folder}' "
                         f"({exc.strerror or exc})") from None
    # A killed run may leave a half-written temporary chunk behind; it is never read.
    for stale in glob.glob(os.path.join(folder, "chunks", ".tmp-*")):
        os.unlink(stale)
    # Rewritten on every start: the checks above passed, so the chunks to come (and any there
    # already) are this configuration's and this code's.
    tmp = meta + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump({"fingerprint": fingerprint(cfg), "code": code,
                   "config": _numbers_doc(cfg)}, fh, indent=1, default=str)
    os.replace(tmp, meta)
    with open(os.path.join(folder, "config.yaml"), "w", encoding="utf-8") as fh:
        fh.write(cfg.to_yaml())
    return created


def load_chunks(folder: str, cfg: ExperimentConfig) -> dict:
    """Finished chunks of ``cfg`` in ``folder``: ``{(case, reals): arrays}``."""
    out = {}
    for case, reals in plan_chunks(cfg):
        path = _chunk_path(folder, case, reals)
        if os.path.exists(path):
            with np.load(path) as z:
                out[(case, reals)] = {k: z[k] for k in z.files}
    return out


def _chunk_task(doc_yaml: str, case: int, reals: tuple, components=None, progress=None,
                source: str = "<dict>"):
    """Run one chunk from a plain YAML document (picklable for dask workers); ``source``, the
    experiment file, lets a worker find plugin modules beside it."""
    from .engine import run_chunk

    cfg = parse_config(yaml.safe_load(doc_yaml), source)
    case_cfg = cfg.cases()[case].config
    return run_chunk(case_cfg, case, reals, components=components, progress=progress)


def _validate_cases(cfg):
    """Cheap checks of every case before any folder is made (exit 2, nothing left behind)."""
    from .engine import check_probes, n_frames

    for case in cfg.cases():
        c = case.config
        check_probes(c)
        n_frames(c)
        if c.wind.model == "measured" and not os.path.exists(c.wind.file):
            raise InputError(f"wind.file: expected an existing CSV or netCDF wind file, "
                             f"got '{c.wind.file}' (no such file)")
    ref = cfg.analysis.reference
    if ref is not None and ref not in [p.name for p in cfg.predictors]:
        raise InputError(f"analysis.reference: expected the name of a configured predictor "
                         f"({', '.join(p.name for p in cfg.predictors)}), got {ref!r}")
    validate = None
    try:
        from . import predictors as _pred
        validate = getattr(_pred, "validate_config", None)
    except ImportError:  # pragma: no cover
        pass
    if validate is not None:
        validate(cfg)


class _Progress:
    """A tqdm bar over frames of all chunks, quiet when stderr is not a terminal."""

    def __init__(self, total, enabled, n_cases):
        self.bar = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="frame", unit_scale=True,
                            desc=f"{n_cases} case(s)")

    def __call__(self, k):
        if self.bar is not None:
            self.bar.update(k)

    def describe(self, text):
        if self.bar is not None:
            self.bar.set_description(text)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _client(dist):
    from distributed import Client, LocalCluster

    if "address" in dist:
        return Client(dist["address"]), None
    cluster = LocalCluster(n_workers=int(dist["local_workers"]),
                           threads_per_worker=int(dist.get("threads_per_worker", 1)),
                           processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_experiment(cfg: ExperimentConfig, out: str | None = None, components=None,
                   progress: bool | None = None, stop_after: int | None = None):
    """Run (or resume) every chunk of an experiment, then assemble and write its dataset.

    Parameters
    ----------
    cfg : ExperimentConfig
        The validated experiment (sweeps kept).
    out : str, optional
        Output folder; see :func:`output_dir`.
    components : mcengine.engine.Components, optional
        Physics factory (tests pass fakes; must be picklable for distributed runs).
    progress : bool, optional
        Show a progress bar (on a terminal only); default ``runtime.progress``.
    stop_after : int, optional
        Stop after this many newly finished chunks, leaving the run resumable (tests).

    Returns
    -------
    (xarray.Dataset, str)
        The dataset and the path of ``<out>/<name>.nc``; the dataset is None when
        ``stop_after`` interrupted the run.
    """
    from . import results

    _validate_cases(cfg)
    folder = output_dir(cfg, out)
    created = prepare_folder(cfg, folder)
    try:
        return _run(cfg, folder, components, progress, stop_after, results)
    except InputError as exc:
        # Bad input found late (e.g. by a subsystem at build time): leave nothing behind —
        # unless chunks finished before it (a plugin failing later on): those stay resumable.
        kept = glob.glob(os.path.join(folder, "chunks", "*.npz"))
        if created and not kept:
            shutil.rmtree(folder, ignore_errors=True)
        if kept:
            raise type(exc)(f"{exc}; {len(kept)} finished chunk(s) kept in '{folder}' "
                            "(run again to resume)") from None
        raise


def _run(cfg, folder, components, progress, stop_after, results):
    from .engine import n_frames

    todo = [(c, r) for c, r in plan_chunks(cfg)
            if not os.path.exists(_chunk_path(folder, c, r))]
    cases = cfg.cases()
    frames = {c.index: n_frames(c.config) for c in cases}
    total = sum(frames[c] * len(r) for c, r in todo)
    bar = _Progress(total, cfg.runtime.progress if progress is None else progress, len(cases))
    doc_yaml = yaml.safe_dump(_plain(cfg.raw), sort_keys=False)
    done = 0
    t_start = time.perf_counter()
    try:
        dist = cfg.runtime.distributed
        if dist is None or not todo:
            for case, reals in todo:
                bar.describe(f"case {case + 1}/{len(cases)}")
                arrays = _chunk_task(doc_yaml, case, reals, components,
                                     progress=lambda k, n=len(reals): bar(k * n),
                                     source=cfg.source)
                _atomic_savez(_chunk_path(folder, case, reals), arrays)
                done += 1
                if stop_after is not None and done >= stop_after:
                    return None, None
        else:
            from distributed import as_completed

            client, cluster = _client(dict(dist))
            try:
                futures = {client.submit(_chunk_task, doc_yaml, c, r, components,
                                         source=cfg.source, pure=False): (c, r)
                           for c, r in todo}
                for fut in as_completed(futures):
                    case, reals = futures[fut]
                    _atomic_savez(_chunk_path(folder, case, reals), fut.result())
                    bar(frames[case] * len(reals))
                    done += 1
                    if stop_after is not None and done >= stop_after:
                        for other in futures:
                            other.cancel()
                        return None, None
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
    finally:
        bar.close()
    elapsed = time.perf_counter() - t_start
    parts = load_chunks(folder, cfg)
    ds = results.assemble(cfg, parts)
    # Wall time varies run to run, so it goes to run.log, not into the (reproducible) dataset.
    path = os.path.join(folder, f"{cfg.name}.nc")
    results.write_dataset(ds, path)
    with open(os.path.join(folder, "run.log"), "a", encoding="utf-8") as fh:
        fh.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} ran {len(todo)} chunk(s) in "
                 f"{elapsed:.1f} s\n")
    return ds, path
