"""The chunk store of a run folder: the chunk format, its verification, the folder's lock.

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
import os
import re
import shutil
import sys
import tempfile
import warnings

import numpy as np
from .._torch import torch

from .._reproducible import mkl_mode
from ..config import ExperimentConfig, numbers_doc as _numbers_doc
from ..errors import InputError, RunError, write_failure
from ..plan import RunPlan, build_plan
from ..predictors.ckernel import compiler_tag, rls_kernel, unavailable

__all__ = ["output_dir", "folder_state", "prepare_folder", "load_chunks", "code_fingerprint"]


def _as_plan(experiment):
    """A :class:`~mcengine.plan.RunPlan` as given, or the plan of an ``ExperimentConfig``."""

    return experiment if isinstance(experiment, RunPlan) else build_plan(experiment)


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
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))    # the package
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

        from ..results import default_file_mode     # lazily: see run_experiment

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
