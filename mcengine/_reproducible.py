"""Conditional numerical reproducibility: MKL told before it starts to round the same way always.

torch's x86-64 CPU build does its matrix products, factorisations and FFTs in MKL, which picks a
code path by CPU, instruction set and memory alignment. A realisation's filters are solved in
batches whose size and memory layout follow the chunk it runs in, so with MKL's defaults the same
realisation rounds differently in another chunk (seen on AMD EPYC with AVX-512: relative 1e-8 in
the pooled and ideal predictors' residuals) and on another CPU. With conditional numerical
reproducibility (CNR) every call takes one code path, whatever the batch, alignment or CPU.

MKL reads ``MKL_CBWR`` once, when it first computes. Importing :mod:`mcengine` sets it, unless
the environment already does, before mcengine computes anything; subprocesses and dask workers
inherit it. MKL can no longer be switched after it has computed (a torch matrix product before
``import mcengine``): :func:`check` then says so, and the run records it in its warnings and in
the dataset's ``mkl_cbwr`` attribute. ``COMPATIBLE`` is the one branch MKL offers on every
x86-64 CPU (Intel and AMD alike; ``AVX2`` is refused on AMD), so numbers agree across CPUs, not
only across chunks; its cost per kind is measured by ``benchmarks/bench_reproducible.py``.
Builds without MKL (aarch64's OpenBLAS) have nothing to set: :func:`mkl_mode` says ``none``.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import sys

__all__ = ["DEFAULT", "request", "mkl_mode", "check", "one_mkl_thread"]

#: The MKL_CBWR value mcengine asks for when the environment sets none.
DEFAULT = "COMPATIBLE"

# mkl_service.h
_ALL = -1
_STRICT = 0x10000
_NAMES = {0: "OFF", 1: "OFF", 2: "AUTO", 3: "COMPATIBLE", 4: "SSE2", 6: "SSSE3", 7: "SSE4_1",
          8: "SSE4_2", 9: "AVX", 10: "AVX2", 11: "AVX512_MIC", 12: "AVX512",
          13: "AVX512_MIC_E1", 14: "AVX512_E1"}
_CODES = {"AUTO": 2, "COMPATIBLE": 3, "SSE2": 4, "SSSE3": 6, "SSE4_1": 7, "SSE4_2": 8,
          "AVX": 9, "AVX2": 10, "AVX512": 12, "AVX512_E1": 14}
_MODE_CHANGE_FAILURE = -8

_service = None


def request() -> None:
    """Ask MKL for CNR through the environment, before it starts (``import mcengine`` does).

    OpenMP's wait policy is left to the environment: libgomp's default lets idle workers spin,
    which is the fast setting on idle cores, and an ``auto`` run (the default) steps down to
    one thread while other processes want the cores (:mod:`mcengine._threads`), where nothing
    is left to spin. A fixed ``runtime.threads`` above one on cores shared with other busy
    processes is the case for ``OMP_WAIT_POLICY=PASSIVE`` in the environment
    (``benchmarks/bench_load.py`` measures both).
    """
    os.environ.setdefault("MKL_CBWR", DEFAULT)


def _mkl():
    """torch's MKL service functions, or False where this torch has no MKL."""
    global _service
    if _service is None:
        _service = False
        try:
            import torch
            lib = ctypes.CDLL(os.path.join(os.path.dirname(torch.__file__), "lib",
                                           "libtorch_cpu.so"))
            get, set_ = lib.mkl_serv_cbwr_get, lib.mkl_serv_cbwr_set
            local = lib.mkl_serv_set_num_threads_local
        except (OSError, AttributeError):
            return _service
        for f in (get, set_, local):
            f.argtypes, f.restype = [ctypes.c_int], ctypes.c_int
        _service = (get, set_, local)
    return _service


@contextlib.contextmanager
def one_mkl_thread():
    """Run the MKL calls inside on one thread (of the calling thread only; torch's own
    threads are left alone).

    CNR makes MKL reproducible for a given thread count only: a triangular solve with many
    right-hand sides (an inverse) splits its columns among MKL's threads, and how it splits
    changes the rounding (1e-16 relative for 18 x 18 factors on two threads against one). A
    realisation's numbers must not depend on ``runtime.threads``, so such calls run on one.
    """
    service = _mkl()
    if not service:
        yield
        return
    before = service[2](1)
    try:
        yield
    finally:
        service[2](before)


def mkl_mode() -> str:
    """The rounding mode MKL runs in: ``COMPATIBLE``, ``AUTO``, ..., ``OFF``, or ``none``
    without MKL; ``,STRICT`` is appended where MKL's strict mode is on. Starts MKL (reading
    ``MKL_CBWR``) if it has not started."""
    service = _mkl()
    if not service:
        return "none"
    code = service[0](_ALL)
    name = _NAMES.get(code & ~_STRICT, f"code {code}")
    return name + (",STRICT" if code & _STRICT else "")


def check() -> str | None:
    """None when MKL rounds reproducibly (or there is no MKL), else a one-line warning.

    Where MKL started without CNR and can still be switched (nothing computed yet), it is
    switched to :data:`DEFAULT` here. Before torch is imported its MKL has not started, so the
    mode it will start in is the one ``MKL_CBWR`` names: that is checked instead, and
    ``mcengine validate`` needs no torch.
    """
    wanted = os.environ.get("MKL_CBWR", DEFAULT).split(",")[0].strip().upper()
    code = _CODES.get(wanted)
    if "torch" in sys.modules:
        if mkl_mode() != "OFF":
            return None
        if code is not None and _mkl()[1](code) == 0:
            return None
    elif code is not None:
        return None
    if wanted == "OFF":
        why = "MKL_CBWR=OFF is set"
    elif code is None:
        why = f"MKL ignored MKL_CBWR={os.environ.get('MKL_CBWR')!r}"
    else:
        why = "MKL had computed before mcengine was imported"
    return (f"MKL runs without conditional numerical reproducibility ({why}): a realisation's "
            f"numbers may depend on its chunk and the CPU; import mcengine before any torch "
            f"computation, or set MKL_CBWR={DEFAULT} in the environment")
