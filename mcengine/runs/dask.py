"""Chunks on dask.distributed: the cluster, and the finished chunks as they come back."""
from __future__ import annotations

import logging

from .._alloc import keep_freed_memory
from ..errors import RunError
from .task import _chunk_task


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


def _first_line(exc) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__




def chunks(dist, cases, todo, fingerprint, components, folder, kept):
    """Run the ``todo`` chunks on the cluster ``dist`` (``runtime.distributed``); yield each
    finished one as ``(case, reals, arrays)``, in the order they finish.

    ``kept`` returns the number of finished chunks kept so far (for the messages). Closing the
    generator (the run stops early, or failed saving a chunk) cancels the chunks still out and
    closes the client and any local cluster.

    Raises
    ------
    RunError
        The cluster did not start, or a worker died running a chunk more often than the
        scheduler retries.
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    try:
        client, cluster = _client(dist)
    except Exception as exc:  # noqa: BLE001 - any start-up failure, one line
        raise RunError(f"runtime.distributed: the dask cluster did not start "
                       f"({_first_line(exc)}); nothing computed, {kept()} finished "
                       f"chunk(s) kept in {folder}/chunks") from None
    futures = {}
    try:
        futures = {client.submit(_chunk_task, cases[c], r, fingerprint,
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
                    f"({_first_line(exc)}); {kept()} finished chunk(s) kept "
                    f"in {folder}/chunks — rerun the same command to resume") from None
            yield case, reals, arrays
    except GeneratorExit:
        for other in futures:
            other.cancel()
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
