"""``runtime.threads: auto``: the free cores, read when the run is planned and stated in the plan's
time estimate, then followed during the run (the governor); the dataset records the word."""
import os

import pytest

from mcengine import _threads
from mcengine.config import ConfigError, parse_config
from mcengine.plan import build_plan

TINY = {"name": "t", "system": {"n": 8},
        "wind": {"model": "constant", "speed": 5.0, "duration": 0.02},
        "ensemble": {"realisations": 2, "seed": 3},
        "analysis": {"window": [0.005, 0.02]},
        "predictors": [{"name": "c", "kind": "classical", "spatial": 1, "temporal": 1,
                        "train": 0.005}],
        "runtime": {"progress": False}}


def _host(monkeypatch, cores, load, host=None):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)), raising=False)
    monkeypatch.setattr(os, "getloadavg", lambda: (load, load, load))
    monkeypatch.setattr(os, "cpu_count", lambda: host or cores)


@pytest.mark.parametrize("cores,load,host,expected", [
    (2, 0.1, None, 2),     # quiet: every core
    (2, 0.9, None, 1),     # one core's worth of other work
    (2, 1.6, None, 1),
    (2, 6.5, None, 1),     # overloaded: still one thread
    (8, 3.2, None, 5),
    (4, 8.0, 16, 2),       # 4 of 16 cores are ours: a quarter of the host's load falls on them
])
def test_auto_takes_the_cores_the_load_leaves_free(monkeypatch, cores, load, host, expected):
    _host(monkeypatch, cores, load, host)
    threads, rule = _threads.resolve("auto")
    assert threads == expected
    assert rule == f"auto, {expected} of {cores} cores free at 1-min load {load:.2f}"


def test_auto_without_a_load_average_takes_the_affinity(monkeypatch):
    _host(monkeypatch, 3, 0.0)

    def no_load():
        raise OSError("no load average")

    monkeypatch.setattr(os, "getloadavg", no_load)
    assert _threads.resolve("auto") == (3, "auto, 3 of 3 cores (no load average here)")


def test_a_number_is_taken_as_it_is(monkeypatch):
    _host(monkeypatch, 2, 9.0)
    assert _threads.resolve(3) == (3, "runtime.threads")


@pytest.mark.parametrize("bad,shown", [(0, "0"), ("two", "'two'"), (True, "True"),
                                       (1.5, "1.5")])
def test_threads_refused_in_one_line(bad, shown):
    with pytest.raises(ConfigError) as err:
        parse_config({**TINY, "runtime": {"threads": bad}})
    assert str(err.value) == (f"runtime.threads: expected a positive number of CPU threads "
                              f"or 'auto', got {shown}")


def test_the_plan_resolves_auto_once_and_says_what_it_assumed(monkeypatch):
    _host(monkeypatch, 2, 1.2)
    plan = build_plan(parse_config({**TINY, "runtime": {"threads": "auto", "progress": False}}))
    assert plan.threads == 1
    # the chunks get every core as their ceiling: the governor follows the live load
    assert all(c.config.runtime.threads == 2 and c.follow_load for c in plan.cases)
    assert plan.config.runtime.threads == "auto"       # the fingerprint keeps the user's word
    last = plan.describe().splitlines()[-1]
    assert last.endswith("(quiet host, 1 thread: auto, 1 of 2 cores free at 1-min load 1.20)")
    two = build_plan(parse_config({**TINY, "runtime": {"threads": 2, "progress": False}}))
    assert two.describe().splitlines()[-1].endswith("(quiet host, 2 threads)")
    # the time model was measured at two threads: one thread is estimated slower
    assert plan.seconds > 1.4 * two.seconds


def test_the_dataset_records_the_threads_and_their_rule(monkeypatch):
    from mcengine import run

    # auto: the word, not the load of the moment (an identical dataset on a resumed or
    # repeated run; run.log has the counts)
    _host(monkeypatch, 2, 0.2)
    ds = run({**TINY, "runtime": {"threads": "auto", "progress": False}})
    _host(monkeypatch, 2, 1.3)
    again = run({**TINY, "runtime": {"threads": "auto", "progress": False}})
    assert ds.attrs["threads"] == again.attrs["threads"] == "auto"
    assert ds.attrs["threads_rule"] == again.attrs["threads_rule"] == (
        "auto: at most the free cores, followed during the run (run.log says how the "
        "realisation-frames were shared)")
    ds = run({**TINY, "runtime": {"threads": 1, "progress": False}})
    assert (ds.attrs["threads"], ds.attrs["threads_rule"]) == (1, "runtime.threads")


# --- the governor: an auto run's threads follow the cores other processes leave free ---

class _Host:
    """A fake host: wall clock, busy CPU seconds of all cores, this process's CPU seconds."""

    def __init__(self):
        self.t = self.busy = self.own = 0.0

    def run(self, seconds, ours, others):
        """``seconds`` pass with ``ours`` and ``others`` cores' worth of work."""
        self.t += seconds
        self.own += ours * seconds
        self.busy += (ours + others) * seconds


def _governor(host, ceiling=2, cores=2, hostcores=None):
    applied = []
    gov = _threads.Governor(ceiling, applied.append, cores=cores, host=hostcores or cores,
                            busy=lambda: host.busy, own=lambda: host.own,
                            clock=lambda: host.t)
    return gov, applied


def test_the_governor_steps_down_while_others_take_a_core_and_back_when_they_go():
    host = _Host()
    gov, applied = _governor(host)
    gov.start()
    assert applied == [2]
    host.run(1.0, 2.0, 0.0)
    gov.tick(10)                     # before INTERVAL: no look
    host.run(1.5, 2.0, 0.0)
    gov.tick(10)                     # alone on the host: stays at two
    assert gov.threads == 2 and applied == [2]
    host.run(2.5, 1.3, 0.7)          # a busy process gets 0.7 of a core beside our spinning
    gov.tick(10)
    assert gov.threads == 1 and applied == [2, 1]
    host.run(2.5, 1.0, 1.0)
    gov.tick(10)
    assert gov.threads == 1
    host.run(2.5, 1.0, 0.1)          # it is gone; background noise stays below MARGIN
    gov.tick(10)
    assert gov.threads == 2 and applied == [2, 1, 2]
    # a block counts under the count it was computed with (the one before the look)
    assert gov.frames == {2: 30, 1: 20}
    assert gov.summary() == "2 threads for 60 %, 1 thread for 40 %"


@pytest.mark.parametrize("cores,hostcores,others,expected", [
    (2, 2, 0.2, 2), (2, 2, 0.3, 1), (2, 2, 5.0, 1),
    (8, 8, 3.0, 5),
    (4, 16, 8.0, 2),                 # a quarter of the host's other work falls on our 4 cores
])
def test_the_governor_leaves_the_others_their_cores(cores, hostcores, others, expected):
    host = _Host()
    gov, _ = _governor(host, ceiling=cores, cores=cores, hostcores=hostcores)
    gov.start()
    host.run(3.0, 1.0, others)
    gov.tick(1)
    assert gov.threads == expected


def test_the_governor_never_exceeds_its_ceiling_and_keeps_it_without_proc_stat():
    host = _Host()
    gov, applied = _governor(host, ceiling=1, cores=4)
    gov.start()
    host.run(3.0, 1.0, 0.0)
    gov.tick(1)
    assert gov.threads == 1 and applied == [1]
    blind = _threads.Governor(2, applied.append, cores=2, busy=lambda: None)
    blind.start()
    blind.tick(5)
    assert blind.threads == 2


def test_host_busy_seconds_reads_proc_stat(tmp_path):
    tick = os.sysconf("SC_CLK_TCK")
    stat = tmp_path / "stat"
    # user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text(f"cpu  {3 * tick} {tick} {2 * tick} {50 * tick} {4 * tick} 0 {tick} 0 0 0\n"
                    "cpu0 1 2 3 4 5 6 7 8 9 10\n")
    assert _threads.host_busy_seconds(str(stat)) == pytest.approx(7.0)
    stat.write_text("intr 1 2 3\n")
    assert _threads.host_busy_seconds(str(stat)) is None
    assert _threads.host_busy_seconds(str(tmp_path / "missing")) is None


@pytest.mark.skipif(not os.path.exists("/proc/stat"), reason="needs Linux's /proc/stat")
@pytest.mark.exclusive
def test_the_governor_sees_a_busy_process_and_not_this_one():
    """Against the real host: a spinning child is seen as other work (at least what its own
    CPU time says it took), this process's own spinning is not."""
    import resource
    import subprocess
    import sys
    import time

    gov = _threads.Governor(2, lambda n: None)
    cores_share = gov.cores / gov.host

    def look(seconds, work):
        then = gov._sample()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            work()
        return gov.others(then, gov._sample())

    quiet = look(1.0, lambda: time.sleep(0.01))
    if quiet > 0.5:
        pytest.skip(f"the host is busy ({quiet:.2f} cores of other work)")
    ours = look(1.0, lambda: sum(range(1000)))           # this process spins
    assert ours < quiet + 0.3, (quiet, ours)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    child = subprocess.Popen([sys.executable, "-c", "import time\nt = time.time()\n"
                              "while time.time() - t < 2.0: pass"])
    time.sleep(0.3)
    seen = look(1.2, lambda: time.sleep(0.01))
    child.wait()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    took = (after.ru_utime - before.ru_utime) / 2.0 * cores_share   # its mean share
    assert seen > 0.6 * cores_share, (seen, took)
    assert seen < took + quiet + 0.35, (seen, took)


def test_an_auto_run_switching_threads_between_blocks_gives_the_same_numbers(tmp_path,
                                                                             monkeypatch):
    """Every built-in kind, an oblique wind: an auto run whose governor is told another process
    comes and goes between every two blocks (so torch runs one block on two threads, the next
    on one) gives the numbers of a one-thread and of a three-thread run bit for bit, and its
    run.log says what it ran on. (The same at 74² on 1, 2, 3 and 4 threads was checked by
    hand for this release: the suite keeps a grid that runs in seconds.)"""
    import numpy as np
    import torch
    import xarray as xr

    from mcengine import engine, run

    kinds = [{"kind": "hold"}, {"kind": "integrator", "gain": 0.4},
             {"kind": "classical", "spatial": 1, "temporal": 1, "train": 0.02},
             {"kind": "batch", "spatial": 3, "temporal": 3, "train": 0.04},
             {"kind": "reset_batch", "spatial": 3, "temporal": 3, "train": 0.04,
              "reset_every": 0.04},
             {"kind": "rls", "spatial": 3, "temporal": 3, "forgetting": 0.999},
             {"kind": "pooled", "spatial": 3, "temporal": 3},
             {"kind": "scheduled", "spatial": 3, "temporal": 3},
             {"kind": "ideal", "spatial": 3, "temporal": 3},
             {"kind": "analytic", "spatial": 3, "temporal": 3}]
    doc = {"name": "sw", "system": {"n": 28},
           "wind": {"model": "constant", "speed": 8.0, "direction": 30.0, "duration": 0.12},
           "ensemble": {"realisations": 3, "seed": 5}, "analysis": {"window": [0.06, 0.12]},
           "predictors": [{"name": f"p{i}", **k} for i, k in enumerate(kinds)]}

    _host(monkeypatch, 2, 0.1)       # the plan's ceiling: two threads
    looks = {"n": 0}

    def busy():                      # every other look: 1.5 cores of other work since the last
        looks["n"] += 1
        return 1.5 * (looks["n"] // 2)

    applied = []

    def apply(n):
        applied.append(n)
        torch.set_num_threads(n)

    clock = iter(range(10 ** 6))
    gov = _threads.Governor(2, apply, cores=2, host=2, busy=busy, own=lambda: 0.0,
                            clock=lambda: float(next(clock)))
    gov.frames[1] = 999              # an earlier run in this process: not this run's
    saved = dict(engine._GOVERNORS)
    engine._GOVERNORS.clear()
    engine._GOVERNORS[2] = gov
    try:
        auto = run({**doc, "runtime": {"threads": "auto", "progress": False, "block": 8}},
                   out=str(tmp_path / "auto"))
    finally:
        engine._GOVERNORS.clear()
        engine._GOVERNORS.update(saved)
    one = run({**doc, "runtime": {"threads": 1, "progress": False, "block": 8}},
              out=str(tmp_path / "one"))
    three = run({**doc, "runtime": {"threads": 3, "progress": False, "block": 8}},
                out=str(tmp_path / "three"))
    assert {1, 2} <= set(applied) and set(gov.frames) == {1, 2}, (applied, gov.frames)
    assert sum(gov.frames.values()) == 3 * 120      # realisations × frames of this run
    for other in (one, three):
        for name, var in auto.data_vars.items():
            assert np.array_equal(var.values, other[name].values, equal_nan=True), name
    log = (tmp_path / "auto" / "run.log").read_text()
    assert "thread for" in log and "threads for" in log, log
    assert auto.attrs["config_fingerprint"] == one.attrs["config_fingerprint"] \
        == three.attrs["config_fingerprint"]
