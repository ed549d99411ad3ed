"""The compiled RLS kernel: the frame recursion with each filter's state held in cache.

``_rls_kernel.c`` applies k RLS frames to one filter at a time from a local copy of its
bordered state (see the file), so the state crosses memory once per block and no k × k
factorisation is needed. It is compiled on first use for each (regressor count, precision)
with the machine's C compiler (``$CC``, else ``cc``, ``gcc`` or ``clang``) and tuned to this
CPU (``-march=native``), then cached (``$MCENGINE_CACHE``, else ``$XDG_CACHE_HOME/mcengine``
or ``~/.cache/mcengine``) under a name that hashes the source, the compiler, the flags and
the CPU. Without a working compiler :func:`rls_kernel` returns None and the caller uses the
pure torch path; nothing else in the package needs a compiler.

Why C and not more torch: the block update in torch is a chain of small batched GEMMs and a
LAPACK Cholesky per filter (≈ 0.5 µs per filter-frame at n = 45 in float32 on one core, about
half of it waiting for memory between operators); the kernel does the same recursion at
≈ 0.17 µs, 134–138× padasip's ``FilterRLS`` (``benchmarks/bench_rls.py``).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import warnings
from pathlib import Path

import torch

__all__ = ["rls_kernel", "kernel_status", "compiler_tag", "cache_dir"]

SOURCE = Path(__file__).with_name("_rls_kernel.c")
FLAGS = ["-O3", "-std=c11", "-ffp-contract=fast", "-fno-math-errno", "-fPIC", "-shared"]
_TYPES = {torch.float32: ("float", "sqrtf"), torch.float64: ("double", "sqrt")}
#: largest regressor count compiled (the work buffer is (n + 1)² values per call)
MAX_N = 1024

_LOCK = threading.Lock()
_CACHE: dict = {}          # (n, dtype) -> ctypes function or None
_ERRORS: dict = {}         # (n, dtype) -> why it is unavailable
_COMPILER: list = []       # [(path, version line)] once looked up


def cache_dir() -> Path:
    """The folder compiled kernels are kept in (created on demand)."""
    root = os.environ.get("MCENGINE_CACHE")
    if root:
        return Path(root).expanduser() / "kernels"
    xdg = os.environ.get("XDG_CACHE_HOME")
    try:
        base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    except RuntimeError:                 # no home directory: the temporary folder below
        base = Path(tempfile.gettempdir())
    return base / "mcengine" / "kernels"


def _compiler():
    """(path, first line of ``--version``) of the C compiler, or None."""
    if not _COMPILER:
        found = None
        for name in ([os.environ["CC"]] if os.environ.get("CC") else []) + ["cc", "gcc", "clang"]:
            path = shutil.which(name)
            if path:
                try:
                    ver = subprocess.run([path, "--version"], capture_output=True, text=True,
                                         timeout=30).stdout.splitlines()[:1]
                except (OSError, subprocess.SubprocessError):
                    continue
                found = (path, ver[0] if ver else "")
                break
        _COMPILER.append(found)
    return _COMPILER[0]


def _cpu_tag() -> str:
    """What ``-march=native`` depends on: the CPU's model and feature flags."""
    tag = platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "model name", "Features", "CPU part")):
                    tag += line
                if line.strip() == "":
                    break
    except OSError:
        tag += platform.processor()
    return tag


def _build(n: int, dtype: torch.dtype) -> Path:
    """Compile (or find in the cache) the kernel for n regressors; returns the library path."""
    comp = _compiler()
    if comp is None:
        raise RuntimeError("no C compiler found ($CC, cc, gcc or clang)")
    cc, version = comp
    real, sqrt = _TYPES[dtype]
    defines = [f"-DNREG={n}", f"-DREAL={real}", f"-DSQRT={sqrt}"]
    source = SOURCE.read_bytes()
    last = ""
    for arch in (["-march=native"], []):          # a compiler without -march=native: generic
        flags = FLAGS + arch + defines
        key = hashlib.sha256(b"\0".join([source, version.encode(), " ".join(flags).encode(),
                                         _cpu_tag().encode()])).hexdigest()[:16]
        folder = cache_dir()
        lib = folder / f"rls_{real}_{n}_{key}.so"
        if lib.exists():
            return lib
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            uid = getattr(os, "getuid", lambda: "user")()
            folder = Path(tempfile.gettempdir()) / f"mcengine-kernels-{uid}"
            folder.mkdir(parents=True, exist_ok=True)
            lib = folder / lib.name
            if lib.exists():
                return lib
        # a temporary name, then rename: concurrent workers never load a half-written file
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=folder)
        os.close(fd)
        try:
            proc = subprocess.run([cc, *flags, "-o", tmp, str(SOURCE), "-lm"],
                                  capture_output=True, text=True, timeout=300)
            if proc.returncode == 0:
                os.replace(tmp, lib)
                return lib
            last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    raise RuntimeError(f"{cc} failed to compile {SOURCE.name}: {last}")


def rls_kernel(n: int, dtype: torch.dtype):
    """The compiled block recursion for n regressors in ``dtype``, or None if unavailable.

    Parameters
    ----------
    n : int
    dtype : torch.float32 or torch.float64

    Returns
    -------
    callable or None
        ``fn(S, w_update, y, w_predict, scales, lam) -> Tensor (B, k) or None``, applying k
        frames in place to ``S`` (B, n + 1, n + 1) contiguous, with ``w_update`` (B, k, n),
        ``y`` (B, k), ``w_predict`` (B, k, n) or None (no predictions) read along their last
        axes (other layouts are copied first), and ``scales`` the k per-frame P scales. The GIL
        is released while it runs.
    """
    key = (int(n), dtype)
    if key in _CACHE:
        return _CACHE[key]
    with _LOCK:
        if key not in _CACHE:
            fn = None
            if dtype in _TYPES and 1 <= key[0] <= MAX_N:
                try:
                    fn = _wrap(ctypes.CDLL(str(_build(*key))).mce_rls_block, dtype)
                except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
                    _ERRORS[key] = str(exc)
                    warnings.warn(f"mcengine: compiled RLS kernel unavailable ({exc}); "
                                  f"using the torch block update", RuntimeWarning, stacklevel=3)
            else:
                _ERRORS[key] = f"no kernel for n = {n} in {dtype}"
            _CACHE[key] = fn
    return _CACHE[key]


def compiler_tag() -> str:
    """The compiler the kernels are built with (its ``--version`` line), or "no C compiler"."""
    comp = _compiler()
    return (comp[1] or comp[0]) if comp else "no C compiler"


def kernel_status(n: int = 45, dtype: torch.dtype = torch.float64) -> str:
    """One line: whether the compiled kernel is in use for (n, dtype), and if not, why."""
    if rls_kernel(n, dtype) is not None:
        return f"compiled ({compiler_tag()})"
    return f"torch (compiled kernel unavailable: {_ERRORS.get((int(n), dtype), 'unknown')})"


def _wrap(cfn, dtype):
    ptr, long_ = ctypes.c_void_p, ctypes.c_long
    cfn.argtypes = [ptr] * 5 + [long_] * 7 + [ptr, ctypes.c_double]
    cfn.restype = ctypes.c_int

    def run(S, w_update, y, w_predict, scales, lam):
        B, k, _ = w_update.shape
        if not (S.is_contiguous() and S.dtype == dtype):
            raise ValueError(f"rls kernel: S must be a contiguous {dtype} tensor")
        # the kernel reads rows along the last axis; other layouts get a copy
        w_update = _rows(w_update, dtype)
        w_predict = None if w_predict is None else _rows(w_predict, dtype)
        y = _rows(y, dtype)
        sc = torch.as_tensor(scales, dtype=torch.float64)
        out = None if w_predict is None else torch.empty((B, k), dtype=dtype)
        wp_args = (0, 0) if w_predict is None else (w_predict.stride(0), w_predict.stride(1))
        rc = cfn(S.data_ptr(), w_update.data_ptr(), y.data_ptr(),
                 None if w_predict is None else w_predict.data_ptr(),
                 None if out is None else out.data_ptr(), B, k,
                 w_update.stride(0), w_update.stride(1), y.stride(0), *wp_args,
                 sc.data_ptr(), float(lam))
        if rc != 0:
            raise MemoryError("rls kernel: could not allocate its work buffer")
        return out

    return run


def _rows(t, dtype):
    return t if t.dtype == dtype and t.stride(-1) == 1 else t.to(dtype).contiguous()
