"""``runtime.threads: auto``: the free cores, read when the run is planned, stated in the plan's
time estimate and recorded in the dataset."""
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
    assert all(c.config.runtime.threads == 1 for c in plan.cases)   # what the engine sets
    assert plan.config.runtime.threads == "auto"       # the fingerprint keeps the user's word
    last = plan.describe().splitlines()[-1]
    assert last.endswith("(quiet host, 1 thread: auto, 1 of 2 cores free at 1-min load 1.20)")
    two = build_plan(parse_config({**TINY, "runtime": {"threads": 2, "progress": False}}))
    assert two.describe().splitlines()[-1].endswith("(quiet host, 2 threads)")
    # the time model was measured at two threads: one thread is estimated slower
    assert plan.seconds > 1.5 * two.seconds


def test_the_dataset_records_the_threads_and_their_rule(monkeypatch):
    from mcengine import run

    _host(monkeypatch, 2, 0.2)
    ds = run({**TINY, "runtime": {"threads": "auto", "progress": False}})
    assert ds.attrs["threads"] == 2
    assert ds.attrs["threads_rule"] == "auto, 2 of 2 cores free at 1-min load 0.20"
    ds = run({**TINY, "runtime": {"threads": 1, "progress": False}})
    assert (ds.attrs["threads"], ds.attrs["threads_rule"]) == (1, "runtime.threads")
