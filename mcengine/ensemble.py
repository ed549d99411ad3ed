"""Ensembles: cases × realisation chunks, run in-process or on dask.distributed, resumable.

A case is one point of the sweep product (``ExperimentConfig.cases()``); each case runs
``ensemble.realisations`` realisations, split into chunks of ``ensemble.chunk`` (default: the
largest chunk whose estimated peak memory fits ``runtime.memory``; see :mod:`mcengine.plan`,
which resolves and checks everything before a folder is made). :func:`run_experiment` runs a
:class:`~mcengine.plan.RunPlan`: each chunk is its case's plan and realisations (a dask worker
receives the pickled :class:`~mcengine.plan.CasePlan`), and the finished chunks go to
:func:`mcengine.results.assemble` with the plan. Realisation ``r`` of case ``c`` is seeded by
``(ensemble.seed, c, r)``, so neither chunking nor the worker that runs a chunk changes its
numbers.

Resume: each finished chunk is written to ``<out>/chunks/`` atomically; ``<out>/run.json``
holds the fingerprint of everything that decides the numbers. Running the same configuration
again skips finished chunks; a different configuration refuses to reuse the folder, and so do
chunks written by other code (``run.json`` also holds a fingerprint of the package's source and
the torch version). Keys that only change how the run is executed (``outputs.dir``,
``outputs.figures``, ``runtime.progress``, ``runtime.distributed``) are left out of the
fingerprint, so a serial run may be resumed on a cluster and vice versa.

Each chunk verifies itself: it records the configuration and code
fingerprints, its case and realisations, the RLS kernel and compiler that computed it and a
SHA-256 of its arrays. Every existing chunk is checked before anything is computed: an
unreadable, altered or misnamed chunk is moved to ``chunks/rejected/`` and recomputed (one
line says so); a chunk of another configuration or other code, with or without ``run.json``,
makes the run refuse the folder; chunks of another RLS kernel than this run's are set aside
and recomputed, so a dataset never mixes kernels. One run at a time holds a folder (an
``flock`` on ``<out>/.lock``); a second one refuses it.
"""
from __future__ import annotations

import glob
import hashlib
import json
import logging
import os
import re
import shutil
import sys
import tempfile
import time
import warnings

import numpy as np
import torch

from ._alloc import keep_freed_memory, release_freed_memory
from ._reproducible import mkl_mode
# the fingerprint lives with the configuration (results uses it too); re-exported here
from .config import (ExperimentConfig, _plain, document_fields, fingerprint,
                     numbers_doc as _numbers_doc, parse_config)
from .engine import run_chunk, trial_plugins
from .errors import InputError, RunError, write_failure
from .plan import RunPlan, analysis_window, build_plan, print_warnings, run_duration
from .predictors.base import plugin_identities
from .predictors.ckernel import compiler_tag, record_kernels, rls_kernel, unavailable
from .registry import predictor_kinds
from .wind import speed_model

__all__ = ["run_experiment", "try_plugins", "smoke_doc", "output_dir", "folder_state",
           "prepare_folder", "load_chunks", "code_fingerprint", "fingerprint",
           "plugin_identities", "SMOKE"]

#: What ``--smoke`` shrinks a run to (same code path, seconds instead of minutes).
SMOKE = {"n": 12, "duration": 0.3, "realisations": 2}



def _as_plan(experiment):
    """A :class:`~mcengine.plan.RunPlan` as given, or the plan of an ``ExperimentConfig``."""

    return experiment if isinstance(experiment, RunPlan) else build_plan(experiment)


def try_plugins(plan) -> None:
    """Build every plugin predictor of every case and step it a few frames
    (:func:`mcengine.engine.trial_plugins`): ``validate``, ``plan`` and ``run`` refuse what the
    run would refuse of a plugin's constructor or output before anything starts.

    Raises
    ------
    PluginError
        One line naming the predictor, as the run would raise it.
    """

    for case in _as_plan(plan).cases:
        trial_plugins(case)


def code_fingerprint() -> str:
    """SHA-256 of the package's source files, the torch version, the C compiler of the RLS
    kernel and MKL's rounding mode (:mod:`mcengine._reproducible`): the code that made a run.

    A chunk computed by other code (an upgrade, a local change, the kernel built by another
    compiler or not at all) may differ in the last bits or more, so a resumed dataset would
    silently mix two versions.
    """

    h = hashlib.sha256(torch.__version__.encode())
    h.update(compiler_tag().encode())
    h.update(f"MKL_CBWR {mkl_mode()}".encode())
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
    steps, and every time-like key (``Field.time_like``: the wind's jump and turn times, the
    wander's correlation time, each layer's wind, training windows and reset intervals of
    every predictor, plugins included, snapshots, the analysis window) scaled by the same
    factor, so the run keeps its shape. Frame-count floors keep the batch trainings longer
    than their regressor history.

    Parameters
    ----------
    doc : Mapping
        A configuration document (``cfg.raw`` or parsed YAML).

    Returns
    -------
    dict
        A new document; validate it with :func:`mcengine.config.parse_config`.
    """

    # validated first, so every key (defaults too) is in the document and scaled alike
    cfg = parse_config(_plain(doc))
    doc = _plain(cfg.raw)
    # At most two values of each sweep axis: still a multi-case dataset, in seconds.
    for sweep in cfg.sweeps:
        node = _at(doc, sweep.path)
        node[sweep.path[-1]] = list(node[sweep.path[-1]])[:2]
    cfg0 = parse_config(doc)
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
    # A generator-statistics measurement at smoke size: few frames, realisations and speeds.
    atm["statistics_frames"] = min(int(atm.get("statistics_frames", 250)), 30)
    atm["statistics_realisations"] = 2
    atm["statistics_step"] = max(float(atm.get("statistics_step", 1.0)), 30.0)
    rt = doc["runtime"]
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


#: the npz member holding a chunk's record (JSON); the other members are its arrays
_RECORD = "__mcengine_chunk__"
_CHUNK_NAME = re.compile(r"case(\d{4})_r(\d{5})-(\d{5})\.npz$")


def _arrays_digest(arrays) -> str:
    """SHA-256 over the arrays' names, dtypes, shapes and bytes (sorted by name)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _kernel_summary(used) -> dict:
    """The chunk record's kernel fields from :func:`ckernel.record_kernels`'s set.

    ``kernel`` is "compiled", "torch" (no compiled code ran: none asked for, none available,
    or no RLS filter) or "compiled+torch".
    """

    kinds = sorted({k for k, _, _ in used})
    kernel = "+".join(kinds) if kinds else "torch"
    return {"kernel": kernel, "compiler": compiler_tag() if "compiled" in kinds else "",
            "kernels": sorted(f"{k} n={n} {dt}" for k, n, dt in used)}


class _BadChunk(Exception):
    """A chunk that must not be used; ``str`` says why, ``refuse`` whether to stop the run."""

    def __init__(self, why, refuse=False):
        super().__init__(why)
        self.refuse = refuse


def _verify_chunk(path: str, config_fp: str, code: str) -> tuple:
    """Read a chunk and check it against its record, its file name and this run.

    Parameters
    ----------
    path : str
        ``.../chunks/caseCCCC_rAAAAA-BBBBB.npz``.
    config_fp, code : str
        This run's :func:`fingerprint` and :func:`code_fingerprint`.

    The record's own bytes are covered by the zip member's CRC-32, the arrays by the
    record's SHA-256.

    Returns
    -------
    (dict, dict)
        The arrays and the chunk's record.

    Raises
    ------
    _BadChunk
        Unreadable, no record, checksum or name mismatch (``refuse`` False: recompute it), or
        another configuration or other code (``refuse`` True).
    """
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}      # reading every member checks its CRC
    except Exception as exc:  # noqa: BLE001 - zip, zlib, EOF, format errors alike
        raise _BadChunk(f"unreadable ({type(exc).__name__}: {exc})") from None
    try:
        record = json.loads(str(arrays.pop(_RECORD)))
    except (KeyError, ValueError):
        raise _BadChunk("has no checkpoint record (not written by this mcengine)") from None
    if _arrays_digest(arrays) != record.get("checksum"):
        raise _BadChunk("its arrays do not match their recorded SHA-256 (altered or corrupt)")
    m = _CHUNK_NAME.search(os.path.basename(path))
    if m:
        named = (int(m.group(1)), int(m.group(2)), int(m.group(3)))
        reals = [int(r) for r in np.atleast_1d(arrays.get("realisations", []))]
        own = (record.get("case"), reals[0] if reals else None, reals[-1] if reals else None)
        if own != named or record.get("realisations") != reals:
            raise _BadChunk(f"holds case {own[0]}, realisations {own[1]}-{own[2]}, not those "
                            f"its name says")
    if record.get("fingerprint") != config_fp:
        raise _BadChunk(f"was computed for a different configuration (fingerprint "
                        f"{record.get('fingerprint')}, this run {config_fp})", refuse=True)
    if record.get("code") != code:
        raise _BadChunk(f"was computed by other mcengine code (code fingerprint "
                        f"{record.get('code')}, this one {code})", refuse=True)
    return arrays, record


def _set_aside(path, why) -> None:
    """Move a bad chunk to ``chunks/rejected/`` (kept for inspection) and say so."""
    folder = os.path.join(os.path.dirname(path), "rejected")
    os.makedirs(folder, exist_ok=True)
    dest = os.path.join(folder, os.path.basename(path))
    k = 1
    while os.path.exists(dest):
        dest = os.path.join(folder, f"{os.path.basename(path)}.{k}")
        k += 1
    os.replace(path, dest)
    warnings.warn(f"mcengine: {path}: {why}; moved to {dest}, recomputing it", RuntimeWarning,
                  stacklevel=3)


def _kernel_now(record, runtime) -> str:
    """The kernel this process would use for the filters ``record`` lists (``runtime``: the
    experiment's runtime section)."""
    if runtime.kernel == "torch" or str(runtime.device) != "cpu":
        return "torch"

    kinds = set()
    for entry in record.get("kernels", []):
        _, n, dt = entry.split()
        n, dtype = int(n.split("=")[1]), getattr(torch, dt)
        fn = rls_kernel(n, dtype, warn=False)
        if fn is None and runtime.kernel == "compiled":
            # refused before any chunk is set aside: fixing the compiler resumes them
            raise InputError(f"runtime.kernel: expected a C compiler that builds the RLS "
                             f"kernel for 'compiled', got: {unavailable(n, dtype)}; set CC "
                             f"to a working C compiler, or use auto (falls back to torch) "
                             f"or torch")
        kinds.add("compiled" if fn is not None else "torch")
    return "+".join(sorted(kinds)) if kinds else "torch"


def _sort_chunks(plan, folder) -> tuple:
    """Verify every existing chunk of the plan, touching nothing.

    Returns
    -------
    (dict, list)
        ``{(case, reals): record}`` of the chunks a run would keep, and ``(path, why)`` of
        those it would set aside and recompute: unreadable or altered ones, then those of
        another RLS kernel than this run's (a dataset comes from one kernel).

    Raises
    ------
    InputError
        A chunk of another configuration or other code: the folder is someone else's run.
    """
    fp, code = plan.fingerprint, code_fingerprint()
    kept, bad = {}, []
    for case, reals in plan.chunks:
        path = _chunk_path(folder, case, reals)
        if not os.path.exists(path):
            continue
        try:
            kept[(case, reals)] = _verify_chunk(path, fp, code)[1]
        except _BadChunk as exc:
            if exc.refuse:
                raise InputError(f"{path}: {exc}; refusing to use or overwrite it — pass "
                                 f"--out NEW_FOLDER, or delete {folder}") from None
            bad.append((path, exc))
    if kept:
        record = next(iter(kept.values()))
        now = _kernel_now(record, plan.config.runtime)
        other = [key for key, r in kept.items() if r.get("kernel") != now]
        for key in other:
            bad.append((_chunk_path(folder, *key), f"computed with the "
                        f"{kept[key].get('kernel')} RLS kernel, this run uses {now}"))
            del kept[key]
    return kept, bad


def _check_chunks(plan, folder) -> dict:
    """Verify every existing chunk of the plan before anything is computed
    (:func:`_sort_chunks`); set the bad ones aside (:func:`_set_aside`) once none refuses
    the folder, so a refused folder is left as it was. Returns the records of the chunks
    kept, ``{(case, reals): record}``."""
    kept, bad = _sort_chunks(plan, folder)
    for path, why in bad:
        _set_aside(path, why)
    return kept


def _atomic_savez(path, arrays):
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=os.path.dirname(path))
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)

        from .results import default_file_mode     # lazily: see run_experiment

        os.chmod(tmp, default_file_mode())  # mkstemp makes 0600; honour the umask
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _lock(folder, wait=False):
    """Hold ``<folder>/.lock`` (``flock``) for this run; returns the descriptor to close.

    With ``wait``, a folder another run holds is waited for (a line on stderr says so).

    Raises
    ------
    InputError
        Another run holds the folder (and ``wait`` is False).
    """
    try:
        import fcntl
    except ImportError:                  # pragma: no cover - not POSIX: no lock
        return None
    fd = os.open(os.path.join(folder, ".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        pid = os.read(fd, 32).decode(errors="replace").strip() or "?"
        if not wait:
            os.close(fd)
            raise InputError(f"{folder}: another mcengine run (pid {pid}) is using this "
                             f"folder; wait for it to finish (--wait), or pass --out "
                             f"NEW_FOLDER") from None
        print(f"mcengine: waiting for the run (pid {pid}) that holds {folder}",
              file=sys.stderr, flush=True)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except BaseException:
            os.close(fd)
            raise
    os.ftruncate(fd, 0)
    os.write(fd, str(os.getpid()).encode())
    return fd


def _unlock(fd):
    if fd is not None:
        os.close(fd)                     # closing releases the flock


def _remove_stale(folder):
    """A killed run may leave half-written temporaries (chunks, dataset, run.json); none is
    ever read, so they go."""
    for pattern in (os.path.join(folder, "chunks", ".tmp-*"), os.path.join(folder, ".tmp-*"),
                    os.path.join(folder, "run.json.tmp")):
        for stale in glob.glob(pattern):
            os.unlink(stale)


def _check_meta(plan, folder, stacklevel=3) -> None:
    """Refuse a folder whose ``run.json`` is another configuration's, or whose chunks other
    code computed (:class:`InputError`); an unreadable ``run.json`` only warns (each chunk
    carries its own record, so the chunk checks lose nothing)."""
    meta = os.path.join(folder, "run.json")
    old = None
    if os.path.exists(meta):
        try:
            with open(meta, encoding="utf-8") as fh:
                old = json.load(fh)
        except (OSError, ValueError) as exc:
            warnings.warn(f"mcengine: {meta}: unreadable ({exc}); checking the chunks' own "
                          f"records instead", RuntimeWarning, stacklevel=stacklevel)
    # A folder without finished work (no chunk, no dataset: a run that failed before its
    # first chunk) is re-initialised for whatever configuration comes next.
    finished = (glob.glob(os.path.join(folder, "chunks", "*.npz"))
                or glob.glob(os.path.join(folder, "*.nc")))      # glob skips .tmp-* files
    if not isinstance(old, dict) or not finished:
        return
    if old.get("fingerprint") != plan.fingerprint:
        where = _first_difference(old.get("config", {}), _numbers_doc(plan.config))
        raise InputError(
            f"{folder}: holds a run of a different configuration"
            f"{f' (it differs at {where})' if where else ''}; refusing to resume "
            f"into it — pass --out NEW_FOLDER or delete the folder")
    code = code_fingerprint()
    if old.get("code") != code and glob.glob(os.path.join(folder, "chunks", "*.npz")):
        raise InputError(
            f"{folder}: its chunks were computed by other mcengine code (code "
            f"fingerprint {old.get('code')}, this one {code}); refusing to mix them "
            f"— pass --out NEW_FOLDER or delete the folder")


def folder_state(plan, out: str | None = None) -> str:
    """What ``run`` would do with its output folder, found without touching it: one line.

    Parameters
    ----------
    plan : mcengine.plan.RunPlan or ExperimentConfig
    out : str, optional
        ``--out``; the folder is :func:`output_dir` of the plan's configuration and ``out``.

    Returns
    -------
    str
        ``<folder> (new)``, ``<folder> (resumes k of N chunk(s); j to recompute)`` or
        ``<folder> (no finished chunk of N)``.

    Raises
    ------
    InputError
        Where ``run`` would refuse the folder (a file, another configuration's run, chunks
        of other code), worded as ``run`` words it.
    """
    plan = _as_plan(plan)
    folder = output_dir(plan.config, out)
    try:
        if not os.path.exists(folder):
            return f"{folder} (new)"
        if not os.path.isdir(folder):
            raise InputError(f"outputs.dir: expected a folder, got the file '{folder}'")
        _check_meta(plan, folder)
        kept, bad = _sort_chunks(plan, folder)
    except InputError as exc:
        raise _as_typed(exc, out) from None
    total = len(plan.chunks)
    state = (f"resumes {len(kept)} of {total} chunk(s)" if kept
             else f"no finished chunk of {total}")
    if bad:
        state += f"; {len(bad)} to recompute"
    return f"{folder} ({state})"


def prepare_folder(plan, folder: str) -> dict:
    """Create (or check for resuming) the run folder; return its usable finished chunks.

    ``plan`` is the :class:`~mcengine.plan.RunPlan` (an ``ExperimentConfig`` is planned).

    Checks ``run.json`` and every chunk (:func:`_check_chunks`) before it writes anything
    but stale temporaries away; a folder with no finished chunk and no dataset is
    re-initialised whatever configuration its ``run.json`` names (nothing there to mix). The
    caller must hold the folder's lock (:func:`run_experiment` does).

    Returns
    -------
    dict
        ``{(case, reals): record}`` of the verified chunks kept for this run.

    Raises
    ------
    InputError
        When the folder cannot be created or written, or holds a run of another
        configuration.
    """
    plan = _as_plan(plan)
    cfg = plan.config
    created = not os.path.exists(folder)
    if not created and not os.path.isdir(folder):
        raise InputError(f"outputs.dir: expected a folder, got the file '{folder}'")
    meta = os.path.join(folder, "run.json")
    code = code_fingerprint()
    _check_meta(plan, folder)
    kept = _check_chunks(plan, folder)
    try:
        os.makedirs(os.path.join(folder, "chunks"), exist_ok=True)
        _remove_stale(folder)
        # Rewritten on every start: the checks above passed, so the chunks to come (and any
        # there already) are this configuration's.
        tmp = meta + ".tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump({"fingerprint": plan.fingerprint, "code": code,
                       "config": _numbers_doc(cfg)}, fh, indent=1, default=str)
        os.replace(tmp, meta)
        with open(os.path.join(folder, "config.yaml"), "w", encoding="utf-8") as fh:
            fh.write(cfg.to_yaml())
    except OSError as exc:
        if created and os.path.isdir(folder):
            shutil.rmtree(folder, ignore_errors=True)
        raise InputError(f"outputs.dir: cannot write the output folder '{folder}' "
                         f"({exc.strerror or exc})") from None
    return kept


def load_chunks(folder: str, plan) -> dict:
    """Finished, verified chunks of ``plan`` (a RunPlan or an ExperimentConfig) in ``folder``:
    ``{(case, reals): arrays}``.

    Raises
    ------
    RunError
        A chunk fails :func:`_verify_chunk` (it changed after the run's start-up check).
    """
    return _load_verified(folder, _as_plan(plan))[0]


def _load_verified(folder, plan):
    """(arrays, records) of the finished chunks, each ``{(case, reals): ...}``."""
    out, records = {}, {}
    fp, code = plan.fingerprint, code_fingerprint()
    for case, reals in plan.chunks:
        path = _chunk_path(folder, case, reals)
        if os.path.exists(path):
            try:
                out[(case, reals)], records[(case, reals)] = _verify_chunk(path, fp, code)
            except _BadChunk as bad:
                raise RunError(f"{path}: {bad}; rerun the same command to recompute it") \
                    from None
    return out, records


def _chunk_task(case, reals: tuple, fingerprint: str, components=None, progress=None):
    """Run one chunk of a case's plan (:class:`~mcengine.plan.CasePlan`, picklable for dask
    workers) under the experiment's ``fingerprint``.

    Returns its arrays plus the record :func:`_verify_chunk` checks (``_RECORD``), made where
    the chunk ran: this process's code fingerprint, kernel and compiler.
    """

    with record_kernels() as used:
        arrays = dict(run_chunk(case, reals, components=components, progress=progress))
    release_freed_memory()
    record = {"format": 1, "fingerprint": fingerprint, "code": code_fingerprint(),
              "case": int(case.index), "realisations": [int(r) for r in reals],
              "threads": int(case.config.runtime.threads),
              **_kernel_summary(used), "checksum": _arrays_digest(arrays)}
    arrays[_RECORD] = np.asarray(json.dumps(record))
    return arrays


class _Progress:
    """Progress over frames of all chunks: a tqdm bar on a terminal, else a line with the ETA
    every :attr:`EVERY` seconds on stderr and in ``log`` (run.log)."""

    EVERY = 5.0

    def __init__(self, total, enabled, n_cases, log=None, kept=lambda: 0):
        self.bar = None
        self.total, self.done, self.log, self.kept = int(total), 0, log, kept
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
            _log(self.log, text, f"{self.kept()} finished chunk(s) kept in "
                 f"{os.path.dirname(self.log)}/chunks", "rerun the same command to resume")

    def describe(self, text):
        if self.bar is not None:
            self.bar.set_description(text)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _worker_start():
    """Process-wide settings of a worker process (the entry point's job, as in the CLI)."""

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


def run_experiment(plan, out: str | None = None, components=None,
                   progress: bool | None = None, stop_after: int | None = None,
                   wait: bool = False):
    """Run (or resume) every chunk of an experiment, then assemble and write its dataset.

    Parameters
    ----------
    plan : mcengine.plan.RunPlan or ExperimentConfig
        The run plan (:func:`mcengine.plan.build_plan`); a validated experiment is planned
        here, which refuses, before any folder is made, whatever the run would refuse.
    out : str, optional
        Output folder; see :func:`output_dir`.
    components : mcengine.engine.Components, optional
        Physics factory (tests pass fakes; must be picklable for distributed runs).
    progress : bool, optional
        Show a progress bar (on a terminal only); default ``runtime.progress``.
    stop_after : int, optional
        Stop after this many newly finished chunks, leaving the run resumable (tests).
    wait : bool
        When another run holds the folder, wait for it (then resume from its chunks)
        instead of refusing.

    Returns
    -------
    (xarray.Dataset, str)
        The dataset and the path of ``<out>/<name>.nc``; the dataset is None when
        ``stop_after`` interrupted the run.
    """
    # xarray (results) is slow to import and only a run writes a dataset: `mcengine validate`
    # goes through this module (try_plugins) without it
    from . import results

    plan = _as_plan(plan)
    cfg = plan.config
    show = cfg.runtime.progress if progress is None else progress
    print_warnings(plan)
    try_plugins(plan)             # before the folder: a plugin that cannot run leaves nothing
    folder = output_dir(cfg, out)
    try:
        created = not os.path.exists(folder)
        if not created and not os.path.isdir(folder):
            raise InputError(f"outputs.dir: expected a folder, got the file '{folder}'")
        try:
            os.makedirs(folder, exist_ok=True)
            lock = _lock(folder, wait)
        except OSError as exc:
            if created:
                shutil.rmtree(folder, ignore_errors=True)
            raise InputError(f"outputs.dir: cannot write the output folder '{folder}' "
                             f"({exc.strerror or exc})") from None
    except InputError as exc:
        raise _as_typed(exc, out) from None
    try:
        try:
            kept = prepare_folder(plan, folder)
        except InputError as exc:
            if created:
                shutil.rmtree(folder, ignore_errors=True)
            raise _as_typed(exc, out) from None
        if show:
            # after every start-up check: a refused run prints its one line and nothing else
            print(f"mcengine: {plan.describe().splitlines()[-1].strip()}", file=sys.stderr)
        try:
            return _run(plan, folder, components, progress, stop_after, results, kept)
        except InputError as exc:
            # Bad input found late (e.g. by a subsystem at build time): leave nothing behind —
            # unless chunks finished before it (a plugin failing later on): they stay
            # resumable.
            done = glob.glob(os.path.join(folder, "chunks", "*.npz"))
            if created and not done:
                shutil.rmtree(folder, ignore_errors=True)
            exc = _as_typed(exc, out)
            if done:
                raise type(exc)(f"{exc}; {len(done)} finished chunk(s) kept in '{folder}' "
                                "(run again to resume)") from None
            raise exc from None
        except RunError:
            raise           # a fault says what it kept; the folder stays reusable either way
        except Exception:
            # any other failure (a bug) before the first chunk leaves no folder either
            if created and not glob.glob(os.path.join(folder, "chunks", "*.npz")):
                shutil.rmtree(folder, ignore_errors=True)
            raise
    finally:
        _unlock(lock)


def _save_chunk(folder, case, reals, arrays, kernel, n_kept, code):
    """Write a finished chunk after checking that it ran this process's code (``code``,
    :func:`code_fingerprint`) and the run's kernel.

    ``kernel`` is a list holding the run's kernel, or empty until the first chunk (when no
    kept chunk set it) fills it.

    Raises
    ------
    RunError
        The chunk ran other code or another kernel, or it cannot be written (disk full, file
        too large).
    """
    path = _chunk_path(folder, case, reals)
    record = json.loads(str(arrays[_RECORD]))
    if record["code"] != code:
        raise RunError(f"{path}: computed by other mcengine code (code fingerprint "
                       f"{record['code']}, this process {code}: the worker has another "
                       f"mcengine, torch, C compiler or MKL_CBWR); not saved, {n_kept} finished chunk(s) "
                       f"kept in {os.path.dirname(path)} — run the same software everywhere")
    if not kernel:
        kernel.append(record["kernel"])
    if record["kernel"] != kernel[0]:
        raise RunError(f"{path}: computed with the {record['kernel']} RLS kernel, the run's "
                       f"other chunks with {kernel[0]}; not saved, {n_kept} finished chunk(s) "
                       f"kept in {os.path.dirname(path)} — give every worker the same C "
                       f"compiler (or set runtime.kernel: torch in a new folder)")
    try:
        _atomic_savez(path, arrays)
    except OSError as exc:
        raise write_failure(exc, f"the checkpoint {path}", f"{n_kept} finished chunk(s) kept "
                            f"in {os.path.dirname(path)}", os.path.dirname(path),
                            "rerun the same command to resume") from None


def _as_typed(exc: InputError, out) -> InputError:
    """``exc`` worded with ``--out`` when the user typed it (the folder came from there)."""
    text = str(exc)
    if out and text.startswith("outputs.dir:"):
        return InputError("--out:" + text[len("outputs.dir:"):])
    return exc


def _first_line(exc) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _run(plan, folder, components, progress, stop_after, results, kept):
    cfg = plan.config
    todo = [(c, r) for c, r in plan.chunks if (c, r) not in kept]
    cases = plan.cases
    frames = {c.index: c.frames for c in cases}
    total = sum(frames[c] * len(r) for c, r in todo)
    done = 0
    bar = _Progress(total, cfg.runtime.progress if progress is None else progress, len(cases),
                    log=os.path.join(folder, "run.log"), kept=lambda: len(kept) + done)
    kernel = [next(iter(kept.values()))["kernel"]] if kept else []
    code = code_fingerprint()
    t_start = time.perf_counter()
    try:
        dist = cfg.runtime.distributed
        if dist is None or not todo:
            for case, reals in todo:
                bar.describe(f"case {case + 1}/{len(cases)}")
                arrays = _chunk_task(cases[case], reals, plan.fingerprint, components,
                                     progress=lambda k, n=len(reals): bar(k * n))
                _save_chunk(folder, case, reals, arrays, kernel, len(kept) + done, code)
                done += 1
                if stop_after is not None and done >= stop_after:
                    return None, None
        else:
            from distributed import as_completed
            from distributed.scheduler import KilledWorker

            try:
                client, cluster = _client(dict(dist))
            except Exception as exc:  # noqa: BLE001 - any start-up failure, one line
                raise RunError(f"runtime.distributed: the dask cluster did not start "
                               f"({_first_line(exc)}); nothing computed, {len(kept)} finished "
                               f"chunk(s) kept in {folder}/chunks") from None
            try:
                futures = {client.submit(_chunk_task, cases[c], r, plan.fingerprint,
                                         components, pure=False): (c, r)
                           for c, r in todo}
                for fut in as_completed(futures):
                    case, reals = futures[fut]
                    try:
                        arrays = fut.result()
                    except KilledWorker as exc:
                        raise RunError(
                            f"a dask worker died running case {case}, realisations "
                            f"{reals[0]}-{reals[-1]}, more often than the scheduler retries "
                            f"({_first_line(exc)}); {len(kept) + done} finished chunk(s) kept "
                            f"in {folder}/chunks — rerun the same command to resume") from None
                    _save_chunk(folder, case, reals, arrays, kernel, len(kept) + done, code)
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
    parts, records = _load_verified(folder, plan)
    ds = results.assemble(plan, parts)
    # One kernel per dataset (_check_chunks, _save_chunk): the one every chunk records.
    ds.attrs["rls_kernel"] = "; ".join(sorted({r["kernel"] for r in records.values()}))
    ds.attrs["rls_kernel_compiler"] = "; ".join(sorted({r["compiler"] for r in records.values()
                                                        if r["compiler"]}))
    ds.attrs["mkl_cbwr"] = mkl_mode()       # the same in every chunk: code_fingerprint has it
    # an auto run resumed on a busier host may have chunks of another thread count: say so
    counts = sorted({int(r.get("threads", plan.threads)) for r in records.values()})
    if len(counts) > 1:
        ds.attrs["threads"] = "; ".join(map(str, counts))
    # what the plan warned about travels with the numbers
    ds.attrs["warnings"] = "\n".join(plan.warnings)
    # Wall time varies run to run, so it goes to run.log, not into the (reproducible) dataset.
    path = os.path.join(folder, f"{cfg.name}.nc")
    try:
        results.write_dataset(ds, path)
    except (OSError, RuntimeError) as exc:   # netCDF4 reports a full disk as RuntimeError
        raise write_failure(exc, f"the dataset {path}", f"all {len(parts)} chunk(s) kept in "
                            f"{folder}/chunks", folder, "rerun the same command: it "
                            "assembles them without recomputing") from None
    _log(os.path.join(folder, "run.log"), f"ran {len(todo)} chunk(s) in {elapsed:.1f} s",
         f"the dataset {path} is complete", "rerun the same command: it recomputes nothing")
    return ds, path


def _log(path, text, kept, then):
    """Append a time-stamped line to ``run.log``; a refused write is one line
    (:func:`~mcengine.errors.write_failure`) saying what is kept."""
    try:
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} {text}\n")
    except OSError as exc:
        raise write_failure(exc, path, kept, os.path.dirname(path), then) from None
