"""``runtime.threads: auto``: as many torch threads as this process has free cores.

A core counts as free when the host's one-minute load average leaves it idle: of the ``c``
cores this process may run on (``os.sched_getaffinity``), ``round(load · c / host cores)``
are taken as busy (the load average counts runnable processes over the whole host), and the
run gets the rest, at least one. Read once, when the run is planned, so every chunk of a run
uses the same count; the dataset records it (``threads``, ``threads_rule``).

A thread count changes results only by rounding (BLAS reductions), so an ``auto`` run resumed
on a busier host may mix chunks computed with another count; a number keeps a resumed dataset
bit-identical to an uninterrupted one.

Standard library only: :mod:`mcengine.config` validates the key with :func:`check_threads`
(and :mod:`mcengine.schema` its error) without importing torch.
"""
from __future__ import annotations

import os

from .schema import ConfigError

__all__ = ["AUTO", "check_threads", "free_cores", "resolve"]

AUTO = "auto"


def check_threads(value, path):
    """``runtime.threads``: a positive integer or ``'auto'``; the value unchanged."""
    if value == AUTO:
        return value
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        text = repr(value) if isinstance(value, str) else value
        raise ConfigError(f"{path}: expected a positive number of CPU threads or 'auto', "
                          f"got {text}")
    return value


def _affinity() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):      # not Linux
        return os.cpu_count() or 1


def _load() -> float | None:
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):      # no load average here (Windows)
        return None


def free_cores(cores: int | None = None, load: float | None = None,
               host: int | None = None) -> tuple[int, str]:
    """``(threads, rule)``: the cores of ``cores`` (default this process's affinity) the
    one-minute ``load`` of a ``host`` with that many cores in all leaves free, at least one.

    ``rule`` says what the count followed, e.g. ``auto, 1 of 2 cores free at 1-min load 1.30``.
    """
    cores = _affinity() if cores is None else int(cores)
    load = _load() if load is None else float(load)
    host = (os.cpu_count() or cores) if host is None else int(host)
    if load is None:
        return cores, f"auto, {cores} of {cores} cores (no load average here)"
    # the host's load shared evenly over its cores: the share that falls on ours is busy
    busy = min(cores, int(round(load * cores / max(host, cores))))
    free = max(1, cores - busy)
    return free, f"auto, {free} of {cores} cores free at 1-min load {load:.2f}"


def resolve(value) -> tuple[int, str]:
    """``(threads, rule)`` for a validated ``runtime.threads``."""
    if value == AUTO:
        return free_cores()
    return int(value), "runtime.threads"
