"""Ensembles: cases × realisation chunks, run in-process or on dask.distributed, resumable.

A case is one point of the sweep product (``ExperimentConfig.cases()``); each case runs
``ensemble.realisations`` realisations, split into chunks of ``ensemble.chunk`` (default: the
largest chunk whose estimated peak memory fits ``runtime.memory``; see :mod:`mcengine.plan`,
which resolves and checks everything before a folder is made). Realisation ``r`` of case ``c`` is seeded by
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

# the fingerprint lives with the configuration (results uses it too); re-exported here
from .config import ExperimentConfig, fingerprint, parse_config
from .config import numbers_doc as _numbers_doc
from .errors import InputError

__all__ = ["run_plan", "plan_chunks", "fingerprint", "code_fingerprint", "smoke_doc", "run_experiment",
           "output_dir", "load_chunks", "prepare_folder", "SMOKE"]

#: What ``--smoke`` shrinks a run to (same code path, seconds instead of minutes).
SMOKE = {"n": 12, "duration": 0.3, "realisations": 2}



def _plain(obj):
    if isinstance(obj, dict) or hasattr(obj, "items"):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


_PLANS: dict = {}


def run_plan(cfg: ExperimentConfig):
    """The run plan of ``cfg`` (:func:`mcengine.plan.build_plan`), built once per
    configuration in this process: validation, chunking and resume see the same chunks.

    Raises
    ------
    InputError
        Anything the run would refuse (one line).
    """
    from .plan import build_plan

    key = (cfg.source, json.dumps(_plain(cfg.raw), sort_keys=True, default=str))
    if key not in _PLANS:
        if len(_PLANS) >= 8:
            _PLANS.pop(next(iter(_PLANS)))
        _PLANS[key] = build_plan(cfg)
    return _PLANS[key]


def plan_chunks(cfg: ExperimentConfig) -> list:
    """The work items: ``(case index, realisation indices)`` for every case and chunk.

    Returns
    -------
    list of (int, tuple of int)
    """
    return run_plan(cfg).chunks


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
    for p in doc.get("predictors", []):
        for key in ("train", "reset_every", "window"):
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
    """The run's folder: ``out``, else ``outputs.dir``, else ``outputs/<name>``; a smoke run
    without ``out`` appends ``-smoke`` (``<outputs.dir>-smoke``, ``outputs/<name>-smoke``), so
    it never collides with a full run."""
    if out:
        return os.fspath(out)
    suffix = "-smoke" if cfg.runtime.smoke else ""
    if cfg.outputs.dir:
        return os.path.normpath(cfg.outputs.dir) + suffix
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


def _chunk_task(doc_yaml: str, case: int, reals: tuple, components=None, progress=None):
    """Run one chunk from a plain YAML document (picklable for dask workers)."""
    from .engine import run_chunk

    cfg = parse_config(yaml.safe_load(doc_yaml))
    # the plan's resolved case is scalar; a document with sweeps holds every case
    case_cfg = cfg.cases()[case].config if cfg.sweeps else cfg
    return run_chunk(case_cfg, case, reals, components=components, progress=progress)


def _validate_cases(cfg):
    """Every check of the run plan, before any folder is made (exit 2, nothing left behind).

    Returns
    -------
    mcengine.plan.RunPlan
    """
    return run_plan(cfg)


class _Progress:
    """Progress over frames of all chunks: a tqdm bar on a terminal, else a line with the ETA
    every :attr:`EVERY` seconds on stderr and in ``log`` (run.log)."""

    EVERY = 5.0

    def __init__(self, total, enabled, n_cases, log=None):
        self.bar = None
        self.total, self.done, self.log = int(total), 0, log
        self.enabled = bool(enabled)
        self.t0 = self.last = time.perf_counter()
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="frame", unit_scale=True,
                            desc=f"{n_cases} case(s)")

    def __call__(self, k):
        self.done += int(k)
        if self.bar is not None:
            self.bar.update(k)
            return
        now = time.perf_counter()
        if now - self.last >= self.EVERY and self.total:
            self.last = now
            self.line(now)

    def line(self, now=None):
        elapsed = (now or time.perf_counter()) - self.t0
        frac = self.done / self.total if self.total else 1.0
        eta = elapsed * (1.0 - frac) / frac if frac > 0 else float("nan")
        text = (f"mcengine: {100 * frac:.0f} % ({self.done}/{self.total} realisation-frames), "
                f"{elapsed:.0f} s elapsed, ETA {eta:.0f} s")
        if self.enabled:
            print(text, file=sys.stderr, flush=True)
        if self.log:
            with open(self.log, "a", encoding="utf-8") as fh:
                fh.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} {text}\n")

    def describe(self, text):
        if self.bar is not None:
            self.bar.set_description(text)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _worker_start():
    """Process-wide settings of a worker process (the entry point's job, as in the CLI)."""
    from ._alloc import keep_freed_memory

    return keep_freed_memory()


def _client(dist):
    from distributed import Client, LocalCluster

    if "address" in dist:
        client, cluster = Client(dist["address"]), None
    else:
        cluster = LocalCluster(n_workers=int(dist["local_workers"]),
                               threads_per_worker=int(dist.get("threads_per_worker", 1)),
                               processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
        client = Client(cluster)
    client.run(_worker_start)
    return client, cluster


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
    from .plan import print_warnings

    plan = _validate_cases(cfg)
    show = cfg.runtime.progress if progress is None else progress
    print_warnings(plan)
    if show:
        print(f"mcengine: {plan.describe().splitlines()[-1].strip()}", file=sys.stderr)
    folder = output_dir(cfg, out)
    try:
        created = prepare_folder(cfg, folder)
    except InputError as exc:
        text = str(exc)
        if out and text.startswith("outputs.dir:"):      # say what the user typed
            raise InputError("--out:" + text[len("outputs.dir:"):]) from None
        raise
    try:
        return _run(cfg, folder, components, progress, stop_after, results, plan)
    except InputError:
        # Bad input found late (e.g. by a subsystem at build time): leave nothing behind.
        if created:
            shutil.rmtree(folder, ignore_errors=True)
        raise


def _run(cfg, folder, components, progress, stop_after, results, plan):
    todo = [(c, r) for c, r in plan.chunks
            if not os.path.exists(_chunk_path(folder, c, r))]
    cases = plan.cases
    frames = {c.index: c.frames for c in cases}
    total = sum(frames[c] * len(r) for c, r in todo)
    bar = _Progress(total, cfg.runtime.progress if progress is None else progress, len(cases),
                    log=os.path.join(folder, "run.log"))
    # each case runs from the plan's resolved scalar document (table ends filled in)
    docs = {c.index: c.doc for c in cases}
    done = 0
    t_start = time.perf_counter()
    try:
        dist = cfg.runtime.distributed
        if dist is None or not todo:
            for case, reals in todo:
                bar.describe(f"case {case + 1}/{len(cases)}")
                arrays = _chunk_task(docs[case], case, reals, components,
                                     progress=lambda k, n=len(reals): bar(k * n))
                _atomic_savez(_chunk_path(folder, case, reals), arrays)
                done += 1
                if stop_after is not None and done >= stop_after:
                    return None, None
        else:
            from distributed import as_completed

            client, cluster = _client(dict(dist))
            try:
                futures = {client.submit(_chunk_task, docs[c], c, r, components,
                                         pure=False): (c, r) for c, r in todo}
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
    # what the plan warned about travels with the numbers
    ds.attrs["warnings"] = "\n".join(plan.warnings)
    # Wall time varies run to run, so it goes to run.log, not into the (reproducible) dataset.
    path = os.path.join(folder, f"{cfg.name}.nc")
    results.write_dataset(ds, path)
    with open(os.path.join(folder, "run.log"), "a", encoding="utf-8") as fh:
        fh.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} ran {len(todo)} chunk(s) in "
                 f"{elapsed:.1f} s\n")
    return ds, path
