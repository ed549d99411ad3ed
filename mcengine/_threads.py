"""``runtime.threads: auto`` (the default): torch threads that follow the free cores.

When the run is planned, a core counts as free when the host's one-minute load average leaves
it idle: of the ``c`` cores this process may run on (``os.sched_getaffinity``),
``round(load · c / host cores)`` are taken as busy (the load average counts runnable processes
over the whole host), and the run gets the rest, at least one: what the plan's time estimate
assumes (``threads``, ``threads_rule`` in the plan; the dataset records ``auto``). The
one-minute average lags, so the run's chunks get every core of the affinity as their ceiling
and during the run a
:class:`Governor` looks again between blocks of frames, every :attr:`Governor.INTERVAL`
seconds: the host's busy CPU time (``/proc/stat``) less this process's own is what other work
takes, and the torch threads drop to the cores it leaves (at least one) and climb back to the
ceiling when it goes.

Why follow the load instead of asking OpenMP to wait passively: torch's OpenMP workers spin
between parallel regions, which is what makes two threads fast on idle cores and ruinous on
cores other processes want (``benchmarks/bench_load.py``); a passive wait gives the cores back
but costs the idle host 1.5-2× at 74² (every parallel region wakes a sleeping worker), more
than one thread loses. One thread has no worker to spin, so a run that steps down to one
thread while others are busy is as fair as a passive one and as fast as the default when the
host is idle.

A thread count does not change the numbers: MKL's conditional reproducibility
(:mod:`mcengine._reproducible`) and single-threaded multi-column solves make every product,
factorisation and reduction round the same on 1, 2, 3 or 4 threads (the invariance
tests rerun on two threads, ``tests/test_reproducible.py``; a run switching between one and
two threads between blocks, ``tests/test_threads.py``), so the count is not part of the
experiment's fingerprint and a resumed run may mix chunks computed with other counts.

Standard library only: :mod:`mcengine.config` validates the key with :func:`check_threads`
(and :mod:`mcengine.schema` its error) without importing torch.
"""
from __future__ import annotations

import math
import os
import time

from .schema import ConfigError

__all__ = ["AUTO", "Governor", "ceiling", "check_threads", "free_cores", "host_busy_seconds",
           "resolve"]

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
    """``(threads, rule)`` for a validated ``runtime.threads``: what the plan's time estimate
    assumes (``auto``: the cores the load average leaves free now)."""
    if value == AUTO:
        return free_cores()
    return int(value), "runtime.threads"


def ceiling(value) -> int:
    """The most threads a chunk of a run with this ``runtime.threads`` uses: a number as it
    is, ``auto`` every core of this process's affinity (its :class:`Governor` takes fewer
    while other work takes cores)."""
    return _affinity() if value == AUTO else int(value)


def host_busy_seconds(path: str = "/proc/stat") -> float | None:
    """CPU seconds every core of the host has spent busy since boot (user, nice, system,
    irq, softirq, steal of ``/proc/stat``'s ``cpu`` line), or None where there is no such
    file (not Linux) or it cannot be read."""
    try:
        with open(path, encoding="ascii") as fh:
            fields = fh.readline().split()
        ticks = os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, AttributeError):
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    try:
        user, nice, system, _idle, _iowait, irq, softirq, steal = map(int, fields[1:9])
    except ValueError:
        return None
    return (user + nice + system + irq + softirq + steal) / ticks


class Governor:
    """The torch threads of an ``auto`` run, re-decided between blocks from the cores other
    work leaves free.

    Parameters
    ----------
    ceiling : int
        The most threads (the plan's ``auto`` count).
    set_threads : callable(int)
        Applies a count (``torch.set_num_threads``; this module does not import torch).
    cores, host : int, optional
        The cores this process may run on and the host's cores (default: the affinity and
        ``os.cpu_count()``).
    busy, own, clock : callable, optional
        The host's busy CPU seconds (:func:`host_busy_seconds`), this process's CPU seconds
        (``time.process_time``) and a wall clock (``time.monotonic``); tests pass fakes.

    Attributes
    ----------
    threads : int
        The count in force.
    frames : dict
        {thread count: realisation-frames computed with it} (run.log reports it).
    """

    #: seconds between two looks at the host (a look costs one small file read)
    INTERVAL = 2.0
    #: a core other work keeps busy this much of the time is taken as theirs
    MARGIN = 0.25

    def __init__(self, ceiling, set_threads, cores=None, host=None, busy=host_busy_seconds,
                 own=time.process_time, clock=time.monotonic):
        self.ceiling = max(1, int(ceiling))
        self.cores = _affinity() if cores is None else int(cores)
        self.host = max((os.cpu_count() or self.cores) if host is None else int(host),
                        self.cores)
        self._set, self._busy, self._own, self._clock = set_threads, busy, own, clock
        self.threads = self.ceiling
        self.frames: dict = {}
        self._last = None

    def start(self) -> None:
        """Apply the count in force (a chunk starts) and take the first look's baseline."""
        self._set(self.threads)
        if self._last is None:
            self._last = self._sample()

    def _sample(self):
        busy = self._busy()
        return None if busy is None else (self._clock(), busy, self._own())

    def others(self, then, now) -> float:
        """Cores' worth of CPU other processes took on this process's cores between two
        samples ``(wall, host busy, own)``."""
        wall = now[0] - then[0]
        other = max(0.0, (now[1] - then[1]) - (now[2] - then[2])) / wall
        return other * self.cores / self.host     # spread evenly over the host's cores

    def decide(self, others: float) -> int:
        """The thread count that leaves ``others`` cores' worth of work its cores."""
        return max(1, min(self.ceiling, math.floor(self.cores - others + self.MARGIN)))

    def tick(self, frames: int = 0) -> None:
        """After a block of ``frames`` realisation-frames: count them, and every
        :attr:`INTERVAL` seconds look at the host and apply the count it leaves room for."""
        self.frames[self.threads] = self.frames.get(self.threads, 0) + int(frames)
        if self._last is None:
            return                      # no /proc/stat here: the ceiling stays
        now = self._clock()
        if now - self._last[0] < self.INTERVAL:
            return
        sample = self._sample()
        if sample is None:
            return
        want = self.decide(self.others(self._last, sample))
        self._last = sample
        if want != self.threads:
            self.threads = want
            self._set(want)

    def summary(self) -> str:
        """What the run.log says: the share of realisation-frames each count computed."""
        total = sum(self.frames.values())
        if not total:
            return f"{self.threads} thread(s)"
        return ", ".join(f"{t} thread{'s' if t != 1 else ''} for "
                         f"{100 * f / total:.0f} %" for t, f in sorted(self.frames.items(),
                                                                       reverse=True) if f)
