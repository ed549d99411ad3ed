"""Turns on a second thread (``Predictor.runs_alongside``, docs/predictors.md): with two or more
threads the RLS takes its turn beside the other predictors' and the engine's thread then helps
with its kernel slices. Checked here: the numbers are the serial run's bit for bit (both
precisions, the compiled and the torch path, two such kinds at once), every slice is computed
once whoever takes it, a kind alongside works on its own copies of the inputs (a hostile one
cannot reach the others'), an error on either thread stops the run in one line with nothing
left running and the thread count given back, and the chunk's record still names the kernel."""
import json
import sys
import threading

import numpy as np
import pytest
import torch

from mcengine import engine
from mcengine.config import parse_config
from mcengine.plan import build_plan
from mcengine.predictors import RLSPredictor
from mcengine.predictors.base import PluginError
from mcengine.predictors.ckernel import (SharedSlices, _over_slices, record_kernels,
                                         rls_frames_kernel, sharing)

# 12 x 12 points, 0.2 s in blocks of 16: a few dozen blocks, each with an RLS turn alongside
TINY = {"name": "side", "system": {"n": 12, "noise_ratio": 0.02},
        "wind": {"model": "constant", "speed": 10.0, "duration": 0.2},
        "ensemble": {"realisations": 2, "seed": 11},
        "predictors": [{"name": "classical", "kind": "classical", "train": 0.05},
                       {"name": "forgetting", "kind": "rls", "spatial": 3, "temporal": 2,
                        "forgetting": 0.99},
                       {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 2}],
        "analysis": {"window": [0.05, 0.2]},
        "runtime": {"threads": 2, "progress": False, "block": 16}}

PLUGINS = '''
from mcengine.predictors import Field

FROM = 48


class Bare:
    """A step_block-only predictor (the hold); ``fault`` picks a misdeed."""
    parameters = {"fault": Field("str", "none", "a misdeed's name")}

    def __init__(self, name, spatial, temporal, context, fault="none"):
        self.fault, self.t = fault, 0

    def step_block(self, M, wind_speed=None):
        t0, self.t = self.t, self.t + M.shape[1]
        if self.fault == "raise" and t0 >= FROM:
            raise ZeroDivisionError("division by zero")
        if self.fault == "scribble":
            M.data.zero_()              # past the version counter: the others' M if shared
        if self.fault == "write" and t0 >= FROM:
            M.mul_(0.5)
        return M.clone()


class Side(Bare):
    runs_alongside = True

    def step_block(self, M, wind_speed=None):
        if self.fault == "record":
            from mcengine.predictors.ckernel import recording
            SEEN.append(recording())
        return super().step_block(M, wind_speed)


SEEN = []
'''


def _case(**over):
    doc = json.loads(json.dumps(TINY))
    for key, val in over.items():
        sec, k = key.split("__")
        doc.setdefault(sec, {})[k] = val
    return build_plan(parse_config(doc)).cases[0]


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    (tmp_path / "side_plugins.py").write_text(PLUGINS)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "side_plugins", raising=False)
    yield
    sys.modules.pop("side_plugins", None)


@pytest.fixture
def jobs(monkeypatch):
    """Every block's :class:`engine._Alongside`, as made."""
    made = []
    init, wait = engine._Alongside.__init__, engine._Alongside.wait

    def spy(self, turns):
        init(self, turns)
        made.append(self)

    def waited(self):
        wait(self)
        # the engine's thread has its threads back for the block's records and the next one
        self.after = torch.get_num_threads()

    monkeypatch.setattr(engine._Alongside, "__init__", spy)
    monkeypatch.setattr(engine._Alongside, "wait", waited)
    return made


def _same(a, b):
    assert sorted(a) == sorted(b)
    for key in a:
        assert np.array_equal(np.asarray(a[key]), np.asarray(b[key]), equal_nan=True), key


@pytest.mark.parametrize("over", [
    {},
    {"runtime__dtype": "float32"},
    {"runtime__kernel": "torch"},           # the torch block update's slices are shared too
])
def test_turns_alongside_give_the_serial_bits(monkeypatch, jobs, over):
    """Two threads with the RLS alongside, two threads with it in line, one thread: every
    array of the chunk identical; and the alongside run did run alongside, every block."""
    case = _case(**over)
    side = engine.run_chunk(case, [0, 1])
    blocks = len(engine.frame_blocks(case.frames, case.config.runtime.block,
                                     case.snapshot_frames))
    assert len(jobs) == blocks
    monkeypatch.setattr(RLSPredictor, "runs_alongside", False)
    inline = engine.run_chunk(case, [0, 1])
    assert len(jobs) == blocks
    one = engine.run_chunk(_case(runtime__threads=1, **over), [0, 1])
    _same(side, inline)
    _same(side, one)
    assert all(j.future.done() and j.after == 2 for j in jobs)


def test_two_kinds_alongside_take_their_turns_in_order(monkeypatch, jobs):
    """Two RLS filters (two forgetting factors) both on the second thread, in their order,
    beside the others: the serial numbers."""
    doc = json.loads(json.dumps(TINY))
    doc["predictors"].append({"name": "faster", "kind": "rls", "spatial": 3, "temporal": 2,
                              "forgetting": 0.95})
    case = build_plan(parse_config(doc)).cases[0]
    side = engine.run_chunk(case, [0, 1])
    assert jobs and all(len(j.future.result()) == 2 for j in jobs)
    monkeypatch.setattr(RLSPredictor, "runs_alongside", False)
    _same(side, engine.run_chunk(case, [0, 1]))


def test_chunks_run_side_by_side_in_one_process_keep_their_bits(jobs):
    """Two chunks at once from two threads (a dask worker with two threads): each has its
    own second thread and slices, and each gives its serial numbers."""
    case = _case()
    alone = [engine.run_chunk(case, [r]) for r in (0, 1)]
    out = [None, None]

    def run(r):
        out[r] = engine.run_chunk(case, [r])

    threads = [threading.Thread(target=run, args=(r,)) for r in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert len({id(j.shared) for j in jobs}) == len(jobs)
    for r in (0, 1):
        _same(out[r], alone[r])


def test_no_second_thread_without_a_second_core_or_another_kind(jobs):
    """One thread, or the RLS alone: its turn stays on the engine's thread (nothing would
    take turns meanwhile)."""
    engine.run_chunk(_case(runtime__threads=1), [0])
    doc = json.loads(json.dumps(TINY))
    doc["predictors"] = [p for p in doc["predictors"] if p["kind"] == "rls"]
    engine.run_chunk(build_plan(parse_config(doc)).cases[0], [0])
    assert jobs == []


def test_every_slice_is_computed_once_whoever_takes_it():
    """A helper thread takes slices of the job the posting thread runs: each slice exactly
    once, both threads took some (the first slice waits until the helper has one), and
    ``help`` returns once the work is closed."""
    shared = SharedSlices()
    taken, lock, helped = [], threading.Lock(), threading.Event()

    def work(sl):
        with lock:
            taken.append((sl.start, threading.current_thread().name))
        if threading.current_thread().name == "helper":
            helped.set()
        elif sl.start == 0:
            assert helped.wait(10)

    helper = threading.Thread(target=shared.help, name="helper")
    helper.start()
    with sharing(shared):
        _over_slices(work, 100, 5)
    shared.close()
    helper.join(10)
    assert not helper.is_alive()
    assert sorted(s for s, _ in taken) == list(range(0, 100, 5))
    assert {name for _, name in taken} == {"helper", threading.current_thread().name}


def test_a_slice_that_raises_raises_in_the_posting_thread():
    """Whoever ran it, a slice's exception is raised by the call that posted the work, and no
    slice starts after it."""
    shared = SharedSlices()
    helper = threading.Thread(target=shared.help)
    helper.start()

    def work(sl):
        if sl.start == 40:
            raise ValueError("slice 40")

    with pytest.raises(ValueError, match="slice 40"), sharing(shared):
        _over_slices(work, 100, 10)
    shared.close()
    helper.join(10)
    assert not helper.is_alive()


@pytest.mark.parametrize("kind", ["side_plugins:Bare", "side_plugins:Side"])
def test_an_error_on_either_thread_stops_the_run_with_nothing_left_running(
        plugins, jobs, kind):
    """A plugin raising at frame 48 on the engine's thread (Bare) or alongside (Side): the
    run stops in the same one line, no turn is still running and the threads are given
    back."""
    doc = json.loads(json.dumps(TINY))
    doc["predictors"].insert(0, {"name": "p", "kind": kind, "fault": "raise"})
    case = build_plan(parse_config(doc)).cases[0]
    before = torch.get_num_threads()
    with pytest.raises(PluginError) as err:
        engine.run_chunk(case, [0, 1])
    assert str(err.value) == (f"predictor 'p' ({kind}): step_block raised "
                              f"ZeroDivisionError: division by zero at frames 48-63")
    assert jobs and all(j.future.done() and j.after == 2 for j in jobs)
    assert torch.get_num_threads() == before


def test_a_kind_alongside_works_on_its_own_copies(plugins):
    """A hostile plugin alongside that zeroes M past the version counter (``.data``): the
    other predictors' numbers are those of a run with a harmless plugin in its place; and
    one that writes M in place is refused as on the engine's thread."""
    def run(kind, fault):
        doc = json.loads(json.dumps(TINY))
        doc["predictors"].insert(0, {"name": "p", "kind": kind, "fault": fault})
        return engine.run_chunk(build_plan(parse_config(doc)).cases[0], [0, 1])

    hostile = run("side_plugins:Side", "scribble")["residual_rms"]
    calm = run("side_plugins:Bare", "none")["residual_rms"]
    assert np.array_equal(hostile[1:], calm[1:], equal_nan=True)
    with pytest.raises(PluginError, match=r"^predictor 'p' \(side_plugins:Side\): modified "
                                          r"the measurements M in place at frames 48-63"):
        run("side_plugins:Side", "write")


def test_the_chunk_record_reaches_the_second_thread(plugins, jobs):
    """The kernels a chunk ran are recorded per thread (``record_kernels``); a turn alongside
    notes into the chunk's record, not into a set of its own or none."""
    doc = json.loads(json.dumps(TINY))
    doc["predictors"].insert(0, {"name": "p", "kind": "side_plugins:Side", "fault": "record"})
    case = build_plan(parse_config(doc)).cases[0]
    with record_kernels() as used:
        engine.run_chunk(case, [0])
    seen = sys.modules["side_plugins"].SEEN
    assert jobs and len(seen) == len(jobs) and all(s is used for s in seen)
    if rls_frames_kernel(18, torch.float64) is not None:
        assert ("compiled", 18, "float64") in used
