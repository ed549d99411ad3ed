"""The compiled RLS kernel: the frame recursion with each filter's state held in cache.

``_rls_kernel.c`` applies k RLS frames to one filter at a time from a local copy of its
bordered state (see the file), so the state crosses memory once per block and no k × k
factorisation is needed. It is compiled on first use for each (regressor count, precision)
with the machine's C compiler (``$CC``, else ``cc``, ``gcc`` or ``clang``) and tuned to this
CPU (``-march=native``; ``$MCENGINE_MARCH`` names another CPU), then cached
(``$MCENGINE_CACHE``, else ``$XDG_CACHE_HOME/mcengine`` or ``~/.cache/mcengine``) under a
name that hashes the source, the compiler, the flags and the CPU. Without a working compiler
:func:`rls_kernel` returns None and the caller uses the pure torch path; nothing in the
package needs a compiler. The same library carries
copies and products that give their torch paths' bits, used where it loads and silently
replaced by torch where not: the point-major regressor gather (:func:`regressor_kernel`),
batched matrix-vector products (:func:`matvec`), and the frame kernels of
:mod:`.framekernels` (the batch kinds' moments, solves and predictions, the ideal's stencil);
and the fixed-order float32 products of the spectral screens, whose torch fallback
(``torch.bmm``) rounds differently.
A ``$CC`` that is not a working compiler is reported as such, never replaced by another one.

Code is never loaded from a place another user can write: the cache folder is created 0700
and refused (the kernel is then unavailable, saying why) if it or its parent is another
user's or group/world-writable; a library is loaded only if it is a regular file of this
user's, writable by nobody else, whose SHA-256 matches the one recorded when it was built —
otherwise it is rebuilt (a warning names it), so a truncated library cannot take the process
down with SIGBUS. Builds run under an ``flock`` on the cache's ``.lock``: N processes starting
together compile once.

Built on first use rather than at install time: the regressor count is a compile-time
constant (one library per filter order) and ``-march=native`` must match the CPU that runs it
(cluster nodes differ), neither known at install; a build takes ≈ 0.2 s.

Why C and not more torch: the block update in torch is a chain of small batched GEMMs and a
LAPACK Cholesky per filter (≈ 0.5 µs per filter-frame at n = 45 in float32 on one core, about
half of it waiting for memory between operators); the kernel does the same recursion at
≈ 0.17 µs, 134–138× padasip's ``FilterRLS`` (``benchmarks/bench_rls.py``).
"""
from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import platform
import shutil
import stat
import subprocess
import tempfile
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from .._torch import torch

__all__ = ["rls_kernel", "rls_frames_kernel", "regressor_kernel", "matvec", "kernel_status", "unavailable", "compiler_tag", "cache_dir", "record_kernels"]

SOURCE = Path(__file__).with_name("_rls_kernel.c")
FLAGS = ["-O3", "-std=c11", "-ffp-contract=fast", "-fno-math-errno", "-fPIC", "-shared"]
#: the C type and square root for a dtype, by its name (:func:`_type_name`)
_TYPES = {"float32": ("float", "sqrtf"), "float64": ("double", "sqrt")}
#: largest regressor count compiled (the work buffer is (n + 1)² values per call)
MAX_N = 1024

_LOCK = threading.Lock()
_CACHE: dict = {}          # (n, dtype) -> ctypes function or None
_ERRORS: dict = {}         # (n, dtype) -> why it is unavailable
_COMPILER: list = []       # [(path, version line) or None] once looked up
_COMPILER_WHY: list = []   # [why none was found]
_WARNED: set = set()       # (n, dtype) already warned about
_GATHER: dict = {}         # (n, dtype) -> ctypes regressor gather or None
_FRAMES: dict = {}         # (n, dtype) -> the RLS reading the frames, or None
_MATVEC: dict = {}         # (n, dtype) -> (product, transposed product) ctypes functions or None
_RECORD = threading.local()  # .used: the set of record_kernels() in this thread


def cache_dir() -> Path:
    """The folder compiled kernels are kept in (created on demand, mode 0700).

    ``$MCENGINE_CACHE/kernels``, else ``$XDG_CACHE_HOME/mcengine/kernels`` or
    ``~/.cache/mcengine/kernels``; with no home directory ``<tmp>/mcengine-<uid>/kernels``,
    per user, because a folder another user can write is never loaded from
    (:func:`_check_private`).
    """
    root = os.environ.get("MCENGINE_CACHE")
    if root:
        return Path(root).expanduser() / "kernels"
    xdg = os.environ.get("XDG_CACHE_HOME")
    try:
        base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    except RuntimeError:                 # no home directory: a per-user temporary folder
        return Path(tempfile.gettempdir()) / f"mcengine-{_uid()}" / "kernels"
    return base / "mcengine" / "kernels"


def _uid():
    return os.getuid() if hasattr(os, "getuid") else None


def _unsafe(st, what, owners=None) -> str | None:
    """Why a file/folder with stat ``st`` must not be trusted for code, or None.

    Trusted: owned by this user (or one of ``owners``) and writable by nobody else.
    """
    uid = _uid()
    if uid is not None and st.st_uid != uid and st.st_uid not in (owners or ()):
        return f"{what} is owned by uid {st.st_uid}, not by you (uid {uid})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"{what} is writable by {'others' if st.st_mode & stat.S_IWOTH else 'its group'}"
    return None


def _check_private(folder: Path) -> Path:
    """Create ``folder`` (mode 0700); check that nobody else can write it or its parent.

    The parent may also be root's, or a sticky folder like ``/tmp`` (nobody can rename
    another's entries there).

    Raises
    ------
    RuntimeError
        Saying which folder is unsafe and what to do; no code is loaded from it.
    """
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        checks = [(folder, os.stat(folder), None), (folder.parent, os.stat(folder.parent), (0,))]
    except OSError as exc:
        raise RuntimeError(f"cannot create the kernel cache '{folder}' "
                           f"({exc.strerror or exc}); set MCENGINE_CACHE") from None
    for f, st, owners in checks:
        if f != folder and st.st_mode & stat.S_ISVTX:
            continue
        why = _unsafe(st, f"the kernel cache folder '{f}'", owners)
        if why:
            raise RuntimeError(f"{why}; refusing to load code from it (chmod 700 it, or set "
                               f"MCENGINE_CACHE to a folder of your own)")
    return folder


def _digest(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _verified(lib: Path) -> str | None:
    """None when ``lib`` may be loaded in-process, else why not.

    A library is trusted only if it is a regular file owned by this user, writable by nobody
    else, and its SHA-256 matches the one written next to it (``<lib>.sha256``) when it was
    built, so a truncated or altered file is rebuilt instead of crashing the process (a
    truncated ``.so`` dies with SIGBUS inside ``dlopen``).
    """
    try:
        st = os.lstat(lib)
    except FileNotFoundError:
        return "missing"
    if not stat.S_ISREG(st.st_mode):
        return f"'{lib}' is not a regular file"
    why = _unsafe(st, f"'{lib}'")
    if why:
        return why
    side = lib.with_name(lib.name + ".sha256")
    try:
        sst = os.lstat(side)
        if not stat.S_ISREG(sst.st_mode) or _unsafe(sst, "its checksum"):
            return f"the checksum file of '{lib}' is not a private regular file"
        recorded = side.read_text().strip()
    except OSError:
        return f"'{lib}' has no recorded checksum"
    if _digest(lib) != recorded:
        return f"'{lib}' does not match its recorded checksum (truncated or altered)"
    return None


@contextlib.contextmanager
def _locked(folder: Path):
    """An exclusive ``flock`` on ``folder/.lock``: processes starting together build once."""
    try:
        import fcntl
    except ImportError:                  # pragma: no cover - not POSIX: no lock
        yield
        return
    fd = os.open(folder / ".lock", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)                     # closing releases the lock


def _compiler():
    """(path, first line of ``--version``) of the C compiler, or None (see :func:`_no_compiler`).

    ``$CC`` when set — a ``$CC`` that is not a working compiler is reported, never replaced
    by another compiler — else ``cc``, ``gcc`` or ``clang``.
    """
    if not _COMPILER:
        found, why = None, "no C compiler found (cc, gcc or clang)"
        cc = os.environ.get("CC", "").strip()
        names = [cc] if cc else ["cc", "gcc", "clang"]
        for name in names:
            path = shutil.which(name)
            if not path:
                if cc:
                    why = f"$CC={cc!r} is not an executable compiler"
                continue
            try:
                proc = subprocess.run([path, "--version"], capture_output=True, text=True,
                                      timeout=30)
            except (OSError, subprocess.SubprocessError) as exc:
                why = f"'{path} --version' failed ({exc})"
                continue
            if proc.returncode != 0:
                who = f"$CC={cc!r}" if cc else path
                why = (f"{who} is not a working C compiler ('{path} --version' exited with "
                       f"status {proc.returncode}: {_stderr_line(proc.stderr)})")
                continue
            ver = proc.stdout.splitlines()[:1]
            found = (path, ver[0] if ver else "")
            break
        _COMPILER.append(found)
        _COMPILER_WHY.append(why)
    return _COMPILER[0]


def _stderr_line(text: str) -> str:
    """The line of a compiler's stderr that says what failed: the first naming an error, else
    the first line, else that there was none."""
    lines = [l.strip() for l in (text or "").splitlines() if l.strip()]
    for line in lines:
        if "error" in line.lower():
            return line
    return lines[0] if lines else "no output on stderr"


def _no_compiler() -> str:
    """Why :func:`_compiler` found none."""
    return _COMPILER_WHY[0] if _COMPILER_WHY else "no C compiler found"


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


def _march() -> str:
    """``-march`` of the kernels: ``native``, or ``$MCENGINE_MARCH`` (a stand-in for another
    CPU: ``x86-64-v3`` is an AVX2 machine, ``x86-64-v2`` one without AVX; the tests build
    the frame kernels for each and compare their bits). It must name instructions this CPU
    has (``x86-64-v4`` on a CPU without AVX-512 stops the process with SIGILL); a name the
    compiler rejects gives the generic build, as a compiler without ``-march=native`` does."""
    value = os.environ.get("MCENGINE_MARCH", "").strip() or "native"
    if not value.replace("-", "").replace("_", "").replace(".", "").isalnum():
        raise RuntimeError(f"MCENGINE_MARCH={value!r} is not a -march name "
                           f"(e.g. native, x86-64-v3)")
    return value


def _build(n: int, dtype) -> Path:
    """Compile (or find verified in the cache) the kernel for n regressors; returns its path.

    The cache folder must be private (:func:`_check_private`); a cached library that fails
    :func:`_verified` is rebuilt (a warning names it). Building runs under the cache's lock
    with a temporary name, then ``os.replace``, so concurrent processes compile once and
    never see a half-written library.
    """
    comp = _compiler()
    if comp is None:
        raise RuntimeError(_no_compiler())
    cc, version = comp
    real, sqrt = _TYPES[_type_name(dtype)]
    defines = [f"-DNREG={n}", f"-DREAL={real}", f"-DSQRT={sqrt}"]
    source = SOURCE.read_bytes()
    folder = _check_private(cache_dir())
    last = ""
    for arch in ([f"-march={_march()}"], []):    # a compiler without -march=native: generic
        flags = FLAGS + arch + defines
        key = hashlib.sha256(b"\0".join([source, version.encode(), " ".join(flags).encode(),
                                         _cpu_tag().encode()])).hexdigest()[:16]
        lib = folder / f"rls_{real}_{n}_{key}.so"
        if _verified(lib) is None:
            return lib
        with _locked(folder):
            why = _verified(lib)
            if why is None:                       # another process built it meanwhile
                return lib
            if why != "missing":
                warnings.warn(f"mcengine: not loading the cached RLS kernel: {why}; "
                              f"rebuilding it", RuntimeWarning, stacklevel=4)
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=folder)
            os.close(fd)
            try:
                proc = subprocess.run([cc, *flags, "-o", tmp, str(SOURCE), "-lm"],
                                      capture_output=True, text=True, timeout=300)
                if proc.returncode == 0:
                    os.chmod(tmp, 0o700)
                    side = lib.with_name(lib.name + ".sha256")
                    side_tmp = Path(tmp + ".sha256")
                    side_tmp.write_text(_digest(tmp) + "\n")
                    os.chmod(side_tmp, 0o600)
                    os.replace(side_tmp, side)
                    os.replace(tmp, lib)
                    return lib
                command = " ".join([cc, *flags, "-o", "<library>", SOURCE.name, "-lm"])
                last = (f"'{command}' exited with status {proc.returncode}: "
                        f"{_stderr_line(proc.stderr)}")
            finally:
                for t in (tmp, tmp + ".sha256"):
                    if os.path.exists(t):
                        os.unlink(t)
    raise RuntimeError(f"the C compiler failed to build {SOURCE.name}: {last}")


def rls_kernel(n: int, dtype: torch.dtype, warn: bool = True):
    """The compiled block recursion for n regressors in ``dtype``, or None if unavailable.

    Parameters
    ----------
    n : int
    dtype : torch.float32 or torch.float64
    warn : bool
        Warn (once per (n, dtype)) when the kernel is unavailable; callers that turn the
        absence into an error pass False, so the user reads one line, not two.

    Returns
    -------
    callable or None
        ``fn(S, w_update, y, w_predict, scales, lam) -> Tensor (B, k) or None``, applying k
        frames in place to ``S`` (B, n + 1, n + 1) contiguous, with ``w_update`` (B, k, n),
        ``y`` (B, k), ``w_predict`` (B, k, n) or None (no predictions) read along their last
        axes (other layouts are copied first), and ``scales`` the k per-frame P scales. The GIL
        is released while it runs. Every call is noted by an active :func:`record_kernels`.
    """
    key = (int(n), dtype)
    if key not in _CACHE:
        with _LOCK:
            if key not in _CACHE:
                fn = None
                if _type_name(dtype) in _TYPES and 1 <= key[0] <= MAX_N:
                    try:
                        fn = _wrap(ctypes.CDLL(str(_build(*key))).mce_rls_block, dtype)
                    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
                        _ERRORS[key] = str(exc)
                else:
                    _ERRORS[key] = f"no kernel for n = {n} in {dtype}"
                _CACHE[key] = fn
    fn = _CACHE[key]
    if fn is None and warn and key not in _WARNED:
        _WARNED.add(key)
        warnings.warn(f"mcengine: compiled RLS kernel unavailable ({_ERRORS.get(key)}); "
                      f"using the torch block update (slower); set CC to a working C "
                      f"compiler, or runtime.kernel: torch to skip it", RuntimeWarning,
                      stacklevel=2)
    rec = getattr(_RECORD, "used", None)
    if rec is not None:
        rec.add(("compiled" if fn is not None else "torch", key[0], str(dtype).split(".")[-1]))
    return fn


def rls_frames_kernel(n: int, dtype: torch.dtype):
    """The compiled block recursion with each filter's regressors gathered from the frames, or
    None where :func:`rls_kernel` is unavailable (it never warns: the caller then gathers a
    block and runs :func:`rls_kernel`, which does).

    Returns
    -------
    callable or None
        ``fn(S, F, y, b0, s, Q, d, scales, lam) -> Tensor (B, k)``: :func:`rls_kernel`'s k
        frames and predictions for the filters b0 … b0 + B − 1 of ``S`` (B, n + 1, n + 1)
        contiguous, the B = R·N² realisation-major points of ``F`` (R, Q − 1 + d + k, m, m)
        contiguous, the zero-padded masked frames (m = N + s − 1), with the regressors of
        :func:`mcengine.predictors.regressors.regressor_block` (a copy: the same values), the
        update rows w(t − d) and the prediction rows w(t); ``y`` (B, k). The GIL is released
        while it runs.
    """
    key = (int(n), dtype)
    if rls_kernel(n, dtype, warn=False) is None:
        return None
    if key not in _FRAMES:
        with _LOCK:
            if key not in _FRAMES:
                try:
                    fn = _wrap_frames(ctypes.CDLL(str(_build(*key))).mce_rls_frames, dtype)
                except (OSError, RuntimeError, subprocess.SubprocessError, AttributeError):
                    fn = None
                _FRAMES[key] = fn
    fn = _FRAMES[key]
    rec = getattr(_RECORD, "used", None)
    if rec is not None and fn is not None:
        rec.add(("compiled", key[0], str(dtype).split(".")[-1]))
    return fn


def _wrap_frames(cfn, dtype):
    ptr, long_ = ctypes.c_void_p, ctypes.c_long
    cfn.argtypes = [ptr] * 4 + [long_] * 10 + [ptr, ctypes.c_double]
    cfn.restype = ctypes.c_int

    def run(S, F, y, b0, s, Q, d, scales, lam):
        B, k = y.shape
        R, T, m, _ = F.shape
        if not (S.is_contiguous() and S.dtype == dtype and F.is_contiguous()
                and F.dtype == dtype):
            raise ValueError(f"rls kernel: S and F must be contiguous {dtype} tensors")
        y = _rows(y, dtype)
        nside = m - s + 1
        if not (0 <= b0 and b0 + B <= R * nside * nside):
            raise ValueError(f"rls kernel: filters {b0}-{b0 + B - 1} outside the {R} x "
                             f"{nside}^2 points of the frames")
        sc = torch.as_tensor(scales, dtype=torch.float64)
        out = torch.empty((B, k), dtype=dtype)
        rc = cfn(S.data_ptr(), F.data_ptr(), y.data_ptr(), out.data_ptr(), B, k, y.stride(0),
                 b0, T, m, nside, s, Q, d, sc.data_ptr(), float(lam))
        if rc == -2:
            raise ValueError(f"rls kernel: frames {tuple(F.shape)} do not hold Q - 1 + d + k "
                             f"= {Q - 1 + d + k} frames of the s = {s} padding for Q s^2 "
                             f"regressors")
        if rc != 0:
            raise MemoryError("rls kernel: could not allocate its work buffer")
        return out

    return run


#: (pid, threads, name) -> the pool of that many Python threads (:func:`_pool`)
_POOLS: dict = {}
#: ``.shared``: the :class:`SharedSlices` this thread's :func:`_over_slices` posts to, if any
_SHARING = threading.local()


def _pool(threads, name="mcengine-rls"):
    """The process's pool of ``threads`` Python threads called ``name`` (a forked child gets
    its own)."""
    key = (os.getpid(), int(threads), name)
    if key not in _POOLS:
        with _LOCK:
            if key not in _POOLS:
                _POOLS[key] = ThreadPoolExecutor(key[1], thread_name_prefix=name)
    return _POOLS[key]


class _Job:
    """One :func:`_over_slices` call posted to a :class:`SharedSlices`."""

    __slots__ = ("work", "slices", "taken", "running", "error")

    def __init__(self, work, slices):
        self.work, self.slices, self.taken, self.running, self.error = work, slices, 0, 0, None

    def open(self):
        return self.taken < len(self.slices) and self.error is None


class SharedSlices:
    """Slices of kernel work that other threads may take: how a predictor's turn on a second
    thread shares its cores with the engine's thread (:mod:`mcengine.engine`).

    The thread that runs the turn sets this as its :func:`sharing` target; its
    :func:`_over_slices` calls then post their slices here and run them, and so do ``extra``
    pool threads and any thread that calls :meth:`help` (the engine's, once its own turns are
    done), each taking the next slice until none is left. Every slice is computed by exactly
    the same code whichever thread takes it, so the bits do not depend on who helps.

    Parameters
    ----------
    extra : int
        Pool threads that join every posted job (beyond the posting thread and the helpers).
    """

    def __init__(self, extra=0):
        self.extra = max(0, int(extra))
        self._cond = threading.Condition()
        self._jobs = []
        self._closed = False

    def _step(self, job):
        """Take and run ``job``'s next slice; False when none was left."""
        with self._cond:
            if not job.open():
                return False
            sl = job.slices[job.taken]
            job.taken += 1
            job.running += 1
        try:
            job.work(sl)
        except BaseException as exc:  # noqa: BLE001 - raised in the posting thread
            with self._cond:
                if job.error is None:
                    job.error = exc
        finally:
            with self._cond:
                job.running -= 1
                self._cond.notify_all()
        return True

    def _drain(self, job):
        while self._step(job):
            pass

    def run(self, work, slices):
        """Run ``work`` over ``slices`` with whoever helps; returns when every slice is done,
        raising the first slice's exception."""
        job = _Job(work, slices)
        with self._cond:
            self._jobs.append(job)
            self._cond.notify_all()
        extra = [_pool(self.extra).submit(self._drain, job)
                 for _ in range(min(self.extra, len(slices) - 1))]
        self._drain(job)
        for f in extra:
            f.result()
        with self._cond:
            while job.running:
                self._cond.wait()
            self._jobs.remove(job)
        if job.error is not None:
            raise job.error

    def close(self):
        """No more jobs will be posted: :meth:`help` returns once the open ones are taken."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def help(self):
        """Take slices of the posted jobs until :meth:`close` and none is left."""
        while True:
            with self._cond:
                job = next((j for j in self._jobs if j.open()), None)
                if job is None:
                    if self._closed:
                        return
                    self._cond.wait()
                    continue
            self._step(job)


@contextlib.contextmanager
def sharing(shared):
    """Within: this thread's :func:`_over_slices` calls post to ``shared``
    (:class:`SharedSlices`) instead of using the pool."""
    prev = getattr(_SHARING, "shared", None)
    _SHARING.shared = shared
    try:
        yield shared
    finally:
        _SHARING.shared = prev


def _over_slices(work, B, size):
    """``work(slice)`` over the batch cut into slices of about ``size``, on torch's CPU threads.

    With T > 1 intra-op threads the slices go to T Python threads (the GIL is released inside
    operators) while torch's intra-op parallelism is set to 1, and restored afterwards. In a
    thread :func:`sharing` a :class:`SharedSlices` they go there instead, taken by whoever
    helps. Slices are independent (each filter's or row's values are its own), so neither
    their count nor who runs them changes a bit.
    """
    shared = getattr(_SHARING, "shared", None)
    threads = 1 if shared is not None else torch.get_num_threads()
    parts = max(1, -(-B // max(1, size)))
    if threads > 1 and parts > 1:
        # whole rounds for the threads (shared slices are taken as they come: no rounds)
        parts = -(-parts // threads) * threads
    edges = [B * i // parts for i in range(parts + 1)]
    slices = [slice(edges[i], edges[i + 1]) for i in range(parts)]
    if shared is not None:
        shared.run(work, slices)
        return
    if threads == 1 or parts == 1:
        for sl in slices:
            work(sl)
        return
    pool = _pool(threads)
    torch.set_num_threads(1)
    try:
        for f in [pool.submit(work, sl) for sl in slices]:
            f.result()
    finally:
        torch.set_num_threads(threads)


def regressor_kernel(n: int, dtype: torch.dtype):
    """The compiled point-major regressor gather for n = Q·s² regressors, or None.

    Returns
    -------
    callable or None
        ``fn(padded, out, s, Q, row0, row1)``: fills grid rows ``row0 … row1 − 1`` (of the
        R·n rows) of ``out`` (R, n², K, n_reg) contiguous from ``padded`` (R, T, m, m)
        contiguous (:func:`mcengine.predictors.regressors.regressor_block`'s layout). A copy:
        the values are the torch path's, so its absence is silent (the torch path runs). The
        GIL is released while it runs.
    """
    key = (int(n), dtype)
    if key not in _GATHER:
        with _LOCK:
            if key not in _GATHER:
                fn = None
                if _type_name(dtype) in _TYPES and 1 <= key[0] <= MAX_N:
                    try:
                        cfn = ctypes.CDLL(str(_build(*key))).mce_regressors
                        fn = _wrap_gather(cfn)
                    except (OSError, RuntimeError, subprocess.SubprocessError, AttributeError):
                        fn = None
                _GATHER[key] = fn
    return _GATHER[key]


def _matvec_functions(n, dtype):
    key = (int(n), dtype)
    if key not in _MATVEC:
        with _LOCK:
            if key not in _MATVEC:
                fns = None
                if _type_name(dtype) in _TYPES and 1 <= key[0] <= MAX_N:
                    try:
                        lib = ctypes.CDLL(str(_build(*key)))
                        fns = (lib.mce_matvec, lib.mce_matvec_t)
                        for f in fns:
                            f.argtypes = [ctypes.c_void_p] * 3 + [ctypes.c_long] * 7
                            f.restype = ctypes.c_int
                    except (OSError, RuntimeError, subprocess.SubprocessError, AttributeError):
                        fns = None
                _MATVEC[key] = fns
    return _MATVEC[key]


def matvec(A: torch.Tensor, x: torch.Tensor, transpose: bool = False):
    """Batched matrix-vector product, compiled, rounding as ``torch.bmm`` does under
    :mod:`mcengine._reproducible` (sums in index order, no fused multiply-add); None where
    it does not apply (another device or dtype, autograd, no compiler): use ``torch.bmm``.

    Parameters
    ----------
    A : Tensor (B, r, c)
        Last axis contiguous (other layouts are copied).
    x : Tensor (B, c), or (B, r) with ``transpose``
    transpose : bool
        Aᵀ x instead of A x.

    Returns
    -------
    Tensor (B, r), or (B, c) with ``transpose``; None when not compiled.

    Notes
    -----
    torch.bmm hands each of the B small products to a GEMM call of its own (microseconds
    each); here they run at the speed of reading A. The batch is shared out to torch's
    threads in slices (a filter's arithmetic does not depend on them).
    """
    if (A.device.type != "cpu" or A.requires_grad or x.requires_grad or A.dtype != x.dtype
            or A.ndim != 3):
        return None
    B, r, c = A.shape
    fns = _matvec_functions(c, A.dtype)
    if fns is None:
        return None
    A = _rows(A, A.dtype)
    x = x.contiguous()
    out = torch.empty((B, c if transpose else r), dtype=A.dtype)
    fn = fns[1] if transpose else fns[0]
    item = A.element_size()

    def work(sl):
        fn(A.data_ptr() + sl.start * A.stride(0) * item, x.data_ptr() + sl.start * x.stride(0) * item,
           out.data_ptr() + sl.start * out.stride(0) * item, sl.stop - sl.start, r, c, A.stride(0),
           A.stride(1), x.stride(0), out.stride(0))

    _over_slices(work, B, -(-B // torch.get_num_threads()))
    return out


def _wrap_gather(cfn):
    ptr, long_ = ctypes.c_void_p, ctypes.c_long
    cfn.argtypes = [ptr, ptr] + [long_] * 7
    cfn.restype = ctypes.c_int

    def run(padded, out, s, Q, row0, row1):
        R, T, m, _ = padded.shape
        if cfn(padded.data_ptr(), out.data_ptr(), R, T, m - s + 1, s, Q, row0, row1) != 0:
            raise ValueError(f"regressor kernel: expected Q s^2 regressors, got s = {s}, "
                             f"Q = {Q}")

    return run


@contextlib.contextmanager
def record_kernels(used=None):
    """Note, in this thread, every kernel :func:`rls_kernel` hands out.

    Yields a set that fills with ``(kind, n, dtype name)``, ``kind`` "compiled" or "torch"
    (asked for, unavailable). A filter that never asks (``kernel="torch"``, a GPU) adds
    nothing: no compiled code ran for it. ``used``: note into that set instead (another
    thread's, :func:`recording`).
    """
    prev = getattr(_RECORD, "used", None)
    _RECORD.used = set() if used is None else used
    try:
        yield _RECORD.used
    finally:
        _RECORD.used = prev


def recording():
    """The set an active :func:`record_kernels` of this thread fills, or None."""
    return getattr(_RECORD, "used", None)


def compiler_tag() -> str:
    """The compiler the kernels are built with (its ``--version`` line), or why there is none."""
    comp = _compiler()
    if not comp:
        return f"no C compiler ({_no_compiler()})"
    try:
        march = _march()
    except RuntimeError:                 # the kernels are unavailable; say what was asked
        march = f"<not a name: {os.environ.get('MCENGINE_MARCH')!r}>"
    return (comp[1] or comp[0]) + ("" if march == "native" else f", -march={march}")


def unavailable(n: int, dtype: torch.dtype) -> str:
    """Why the compiled kernel for (n, dtype) is unavailable ("" when it is available)."""
    if rls_kernel(n, dtype, warn=False) is not None:
        return ""
    return _ERRORS.get((int(n), dtype), "unknown")


def kernel_status(n: int = 45, dtype=None) -> str:
    """One line: whether the compiled kernel is in use for (n, dtype), and if not, why
    (dtype None: float64)."""
    dtype = torch.float64 if dtype is None else dtype
    if rls_kernel(n, dtype, warn=False) is not None:
        return f"compiled ({compiler_tag()})"
    return f"torch (compiled kernel unavailable: {_ERRORS.get((int(n), dtype), 'unknown')})"


def _type_name(dtype) -> str:
    """"float32" or "float64" for a torch dtype or its name: the C library needs no torch."""
    return str(dtype).rpartition(".")[2]


def load_problem(n: int, dtype) -> str:
    """Why the library for n regressors in ``dtype`` (a torch dtype or its name) cannot be built
    and loaded, "" when it can. Without torch: the plan refuses ``runtime.kernel: compiled``
    with it before a run imports torch. Not cached: a cached library is found and verified
    in about a millisecond."""
    name = _type_name(dtype)
    if name not in _TYPES or not 1 <= int(n) <= MAX_N:
        return f"no kernel for n = {n} in {name}"
    try:
        with _LOCK:
            ctypes.CDLL(str(_build(int(n), name))).mce_rls_block
    except (OSError, RuntimeError, subprocess.SubprocessError, AttributeError) as exc:
        return str(exc)
    return ""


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
