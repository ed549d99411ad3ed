"""Checkpoints verify themselves: corrupt, renamed, foreign and other-kernel chunks are never
used, every chunk is checked before anything is computed, and one run at a time holds a
folder."""
import json
import os
import shutil

import numpy as np
import pytest

from mcengine.config import parse_config
from mcengine.runs import run_experiment
from mcengine.errors import InputError

from _engine_fakes import FakeComponents


def _doc(seed=11):
    return {"name": "ck", "system": {"n": 5, "delay": 2},
            "wind": {"model": "constant", "duration": 0.02},
            "ensemble": {"realisations": 3, "seed": seed, "chunk": 1},
            "predictors": [{"name": "classical", "kind": "classical", "spatial": 1,
                            "temporal": 1, "train": 0.005}],
            "runtime": {"progress": False}}


class Refuse(FakeComponents):
    """Fails as soon as anything is computed: what is checked before that is visible."""

    def grid(self, cfg):
        raise RuntimeError("computing started")


def _chunk(out, r):
    return os.path.join(out, "chunks", f"case0000_r{r:05d}-{r:05d}.npz")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run: (dataset, folder)."""
    out = str(tmp_path_factory.mktemp("ck") / "ref")
    ds, _ = run_experiment(parse_config(_doc()), out, components=FakeComponents())
    return ds, out


def _copy(reference, tmp_path):
    out = str(tmp_path / "run")
    shutil.copytree(reference[1], out)
    os.remove(os.path.join(out, "ck.nc"))
    return out


def _same(ds, ref):
    a, b = ds.copy(), ref.copy()
    a.attrs.pop("git_commit"), b.attrs.pop("git_commit")
    assert a.identical(b)


@pytest.mark.parametrize("damage", ["truncate", "bitflip", "garbage"])
def test_corrupt_chunk_is_set_aside_before_computing_and_recomputed(reference, tmp_path,
                                                                   damage):
    out = _copy(reference, tmp_path)
    os.remove(_chunk(out, 0))                       # missing: computed first, in plan order
    bad = _chunk(out, 2)
    data = bytearray(open(bad, "rb").read())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "bitflip":
        data[len(data) // 3] ^= 0x10
    else:
        data = b"not a zip file at all"
    open(bad, "wb").write(bytes(data))
    # the bad chunk (last in the plan) is found before the missing one (first) is computed
    with pytest.warns(RuntimeWarning, match=r"case0000_r00002-00002\.npz: .*moved to .*"
                                            r"rejected.*recomputing it") as rec:
        with pytest.raises(RuntimeError, match="computing started"):
            run_experiment(parse_config(_doc()), out, components=Refuse())
    assert len(rec) == 1 and "\n" not in str(rec[0].message)
    assert os.listdir(os.path.join(out, "chunks", "rejected")) == ["case0000_r00002-00002.npz"]
    ds, _ = run_experiment(parse_config(_doc()), out, components=FakeComponents())
    _same(ds, reference[0])
    assert "ran 2 chunk(s)" in open(os.path.join(out, "run.log")).read().splitlines()[-1]


def test_chunk_under_another_name_is_not_used(reference, tmp_path):
    out = _copy(reference, tmp_path)
    shutil.copy(_chunk(out, 2), _chunk(out, 1))     # a valid chunk, but realisation 2's
    with pytest.warns(RuntimeWarning, match=r"r00001-00001\.npz: holds case 0, realisations "
                                            r"2-2, not those its name says"):
        ds, _ = run_experiment(parse_config(_doc()), out, components=FakeComponents())
    _same(ds, reference[0])


def test_foreign_chunks_refuse_the_folder_even_without_run_json(reference, tmp_path):
    out = _copy(reference, tmp_path)
    os.remove(os.path.join(out, "run.json"))
    open(_chunk(out, 2), "wb").write(b"corrupt")
    before = sorted(os.listdir(os.path.join(out, "chunks")))
    config = open(os.path.join(out, "config.yaml")).read()
    with pytest.raises(InputError, match=r"r00000-00000\.npz: was computed for a different "
                                         r"configuration .*pass --out NEW_FOLDER"):
        run_experiment(parse_config(_doc(seed=12)), out, components=Refuse())
    # nothing touched: not the chunks, not the corrupt one, no run.json claiming the folder
    assert sorted(os.listdir(os.path.join(out, "chunks"))) == before
    assert not os.path.exists(os.path.join(out, "run.json"))
    assert open(os.path.join(out, "config.yaml")).read() == config


def test_chunk_of_other_code_refuses(reference, tmp_path):
    out = _copy(reference, tmp_path)
    os.remove(os.path.join(out, "run.json"))
    path = _chunk(out, 1)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    record = json.loads(str(arrays["__mcengine_chunk__"]))
    record["code"] = "0123456789abcdef"
    arrays["__mcengine_chunk__"] = np.asarray(json.dumps(record))
    np.savez(path, **arrays)
    with pytest.raises(InputError, match=r"r00001-00001\.npz: was computed by other mcengine "
                                         r"code \(code fingerprint 0123456789abcdef"):
        run_experiment(parse_config(_doc()), out, components=Refuse())


def test_chunks_of_another_kernel_are_recomputed_not_mixed(reference, tmp_path):
    out = _copy(reference, tmp_path)
    path = _chunk(out, 1)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    record = json.loads(str(arrays["__mcengine_chunk__"]))
    assert record["kernel"] == "torch" and record["kernels"] == []     # no RLS filter here
    record["kernel"] = "compiled"
    arrays["__mcengine_chunk__"] = np.asarray(json.dumps(record))
    np.savez(path, **arrays)
    with pytest.warns(RuntimeWarning, match=r"r00001-00001\.npz: computed with the compiled "
                                            r"RLS kernel, this run uses torch"):
        ds, _ = run_experiment(parse_config(_doc()), out, components=FakeComponents())
    _same(ds, reference[0])
    assert ds.attrs["rls_kernel"] == "torch"


def test_second_run_into_a_held_folder_refuses_and_stale_temporaries_go(reference, tmp_path):
    import fcntl

    out = _copy(reference, tmp_path)
    stale = [os.path.join(out, ".tmp-abc.nc"), os.path.join(out, "chunks", ".tmp-x.npz")]
    for p in stale:
        open(p, "w").write("half")
    with open(os.path.join(out, ".lock"), "w") as held:   # as another run holds it
        held.write("4242")
        held.flush()
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(InputError, match=r"another mcengine run \(pid 4242\) is using "
                                             r"this folder; wait for it.*--wait.*--out"):
            run_experiment(parse_config(_doc()), out, components=Refuse())
        assert all(os.path.exists(p) for p in stale)      # the refused run touched nothing
    ds, _ = run_experiment(parse_config(_doc()), out, components=FakeComponents())
    assert not any(os.path.exists(p) for p in stale)
    _same(ds, reference[0])


@pytest.mark.parametrize("kernel", ["auto", "compiled"])
def test_chunks_record_the_kernel_that_ran_and_a_resume_without_it_recomputes(tmp_path,
                                                                            monkeypatch,
                                                                            kernel):
    """Real RLS filters: the compiled kernel's chunks, resumed where it cannot be loaded (an
    unsafe cache), are set aside and recomputed with torch (one kernel per dataset); with
    ``kernel: compiled`` the resume is refused and the chunks stay."""
    from mcengine.predictors import ckernel

    if ckernel._compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("MCENGINE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(ckernel, "_CACHE", {})
    doc = {"name": "rk", "system": {"n": 6, "delay": 2},
           "wind": {"model": "constant", "speed": 10, "duration": 0.03},
           "ensemble": {"realisations": 2, "seed": 1, "chunk": 1},
           "predictors": [{"name": "f", "kind": "rls", "spatial": 1, "temporal": 2,
                           "forgetting": 0.99}],
           "analysis": {"window": [0.002, 0.03]},  # the RLS start-up outlasts this run
           "runtime": {"progress": False, "threads": 1, "kernel": kernel}}
    out = str(tmp_path / "run")
    run_experiment(parse_config(doc), out, stop_after=1)
    with np.load(_chunk(out, 0)) as z:
        record = json.loads(str(z["__mcengine_chunk__"]))
    assert record["kernel"] == "compiled" and record["kernels"] == ["compiled n=2 float64"]
    assert record["compiler"] == ckernel.compiler_tag()
    os.chmod(tmp_path / "cache" / "kernels", 0o777)      # now nobody may load from it
    monkeypatch.setattr(ckernel, "_CACHE", {})
    monkeypatch.setattr(ckernel, "_WARNED", set())
    if kernel == "compiled":
        with pytest.raises(InputError, match=r"^runtime.kernel: expected a C compiler .*"
                                             r"writable by others"):
            run_experiment(parse_config(doc), out)
        assert os.path.exists(_chunk(out, 0))
        return
    with pytest.warns(RuntimeWarning) as rec:
        ds, _ = run_experiment(parse_config(doc), out)
    text = [str(w.message) for w in rec]
    assert any("r00000-00000.npz: computed with the compiled RLS kernel, this run uses torch"
               in t for t in text), text
    assert ds.attrs["rls_kernel"] == "torch" and ds.attrs["rls_kernel_compiler"] == ""


def test_a_new_chunk_from_another_kernel_or_code_is_not_saved(tmp_path, monkeypatch):
    """As when one dask worker lacks the compiler, or runs other code."""
    import mcengine.runs.run as ens
    import mcengine.runs.task as task_mod
    from mcengine.errors import RunError

    real = task_mod._kernel_summary
    calls = []

    def flaky(used):
        calls.append(1)
        return {**real(used), **({"kernel": "compiled"} if len(calls) == 2 else {})}
    monkeypatch.setattr(task_mod, "_kernel_summary", flaky)
    out = str(tmp_path / "run")
    with pytest.raises(RunError, match=r"r00001-00001\.npz: computed with the compiled RLS "
                                       r"kernel, the run's other chunks with torch; not saved, "
                                       r"1 finished chunk\(s\) kept"):
        run_experiment(parse_config(_doc()), out, components=FakeComponents())
    assert sorted(os.listdir(os.path.join(out, "chunks"))) == ["case0000_r00000-00000.npz"]
    monkeypatch.setattr(task_mod, "_kernel_summary", real)
    task = ens._chunk_task

    def other_code(*a, **k):
        arrays = task(*a, **k)
        record = json.loads(str(arrays["__mcengine_chunk__"]))
        arrays["__mcengine_chunk__"] = np.asarray(json.dumps({**record, "code": "0" * 16}))
        return arrays
    monkeypatch.setattr(ens, "_chunk_task", other_code)
    out = str(tmp_path / "other")
    with pytest.raises(RunError, match=r"r00000-00000\.npz: computed by other mcengine code "
                                       r"\(code fingerprint 0000000000000000, this process"):
        run_experiment(parse_config(_doc()), out, components=FakeComponents())
    assert os.listdir(os.path.join(out, "chunks")) == []


def test_a_run_asked_to_wait_for_the_folder_waits(reference, tmp_path, capsys):
    import fcntl
    import threading

    out = _copy(reference, tmp_path)
    held = open(os.path.join(out, ".lock"), "w")
    held.write("4242")
    held.flush()
    fcntl.flock(held, fcntl.LOCK_EX)
    threading.Timer(0.5, held.close).start()           # the other run ends
    ds, _ = run_experiment(parse_config(_doc()), out, components=FakeComponents(), wait=True)
    err = capsys.readouterr().err
    assert err == f"mcengine: waiting for the run (pid 4242) that holds {out}\n"
    _same(ds, reference[0])
