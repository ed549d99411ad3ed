"""What one task runs, in-process or on a dask worker: a chunk sealed with its record."""
from __future__ import annotations

import json

import numpy as np

from .._alloc import release_freed_memory
from ..engine import run_chunk
from ..predictors.ckernel import record_kernels
from .store import _RECORD, _arrays_digest, _kernel_summary, code_fingerprint


def _chunk_task(case, reals: tuple, fingerprint: str, components=None, progress=None):
    """Run one chunk of a case's plan (:class:`~mcengine.plan.CasePlan`, picklable for dask
    workers) under the experiment's ``fingerprint``.

    Returns its arrays plus the record :func:`~mcengine.runs.store._verify_chunk` checks
    (``_RECORD``), made where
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
