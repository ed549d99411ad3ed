"""Keep freed large blocks in the process heap instead of returning them to the kernel.

glibc serves every allocation above its mmap threshold (at most 32 MB by default) with a fresh
``mmap`` and gives it back with ``munmap`` on free. The frame loop allocates tensors of
10–500 MB every block (regressors, P products), so each block page-faults and zero-fills all of
them again, and that kernel time is a large share of a paper-scale run
(benchmarks/bench_table2.py measures it). Raising the mmap and trim thresholds makes freed blocks reusable; the price is that the peak
resident memory stays reserved until the process exits.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["keep_freed_memory", "release_freed_memory"]

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_LIMIT = 2 ** 31 - 1            # mallopt takes an int
_done = False


def _glibc(name: str):
    """glibc's function ``name``, or None where there is none (macOS, Windows, musl)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        return getattr(ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6"), name)
    except (OSError, AttributeError):
        return None


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process (idempotent).

    Returns
    -------
    bool
        True when the allocator accepted the settings; False where there is no glibc
        (macOS, Windows, musl), in which case nothing changes.
    """
    global _done
    if _done:
        return True
    mallopt = _glibc("mallopt")
    if mallopt is None:
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    ok = bool(mallopt(_M_MMAP_THRESHOLD, _LIMIT)) and bool(mallopt(_M_TRIM_THRESHOLD, _LIMIT))
    _done = ok
    return ok


def release_freed_memory() -> bool:
    """Give the heap's free memory back to the kernel now (glibc ``malloc_trim``).

    Between chunks: what one chunk freed is then not carried, fragmented, under the next
    one's peak (a process running six paper-scale cases in a row held 8.1 GB without it,
    7.5 GB with it). Returns False where there is no glibc.
    """
    trim = _glibc("malloc_trim")
    if trim is None:
        return False
    trim.argtypes = [ctypes.c_size_t]
    trim(0)
    return True
