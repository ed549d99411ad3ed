"""Faults end in one line: a full disk, a lost dask worker, a cluster that does not start,
SIGTERM, and `report` on a dataset that is incomplete or lacks what it reads."""
import os
import resource
import signal
import subprocess
import sys
import time

import pytest

from mcengine.cli import main
from mcengine.config import parse_config
from mcengine.ensemble import run_experiment
from mcengine.errors import RunError
from mcengine.results import write_dataset

from _engine_fakes import DyingComponents, FakeComponents

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), os.pardir))
EXP = """\
name: fault
system: {n: 8, delay: 2}
wind: {model: constant, speed: 10, duration: SECTION}
ensemble: {realisations: 3, seed: 5, chunk: 1}
predictors:
  - {name: classical, kind: classical, spatial: 1, temporal: 1, train: 0.05}
outputs: {figures: false}
runtime: {threads: 1, progress: false}
"""


def _cli(f, out, **kw):
    env = {**os.environ, "PYTHONPATH": REPO + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.Popen([sys.executable, "-m", "mcengine.cli", "run", str(f), "--out",
                             str(out)], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _finished(out):
    chunks = out / "chunks"
    # a chunk being written is a .tmp-*.npz until it is renamed: not finished yet
    return (sorted(p for p in os.listdir(chunks) if p.endswith(".npz")
                   and not p.startswith(".tmp-")) if chunks.exists() else [])


def _doc(**runtime):
    return {"name": "ff", "system": {"n": 5, "delay": 2},
            "wind": {"model": "constant", "duration": 0.02},
            "ensemble": {"realisations": 2, "seed": 3, "chunk": 1},
            "predictors": [{"name": "classical", "kind": "classical", "spatial": 1,
                            "temporal": 1, "train": 0.005}],
            "runtime": {"progress": False, **runtime}}


@pytest.mark.slow
def test_sigterm_is_an_interrupt_and_keeps_the_checkpoints(tmp_path):
    f = tmp_path / "f.yaml"
    f.write_text(EXP.replace("SECTION", "0.5"))
    out = tmp_path / "run"
    proc = _cli(f, out)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None and not _finished(out):
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and err == "mcengine: interrupted\n", err
    done = _finished(out)
    assert 1 <= len(done) < 3 and not (out / "fault.nc").exists()
    assert not [p for p in os.listdir(out / "chunks") if p.startswith(".tmp-")]
    assert main(["run", str(f), "--out", str(out)]) == 0           # resumes from them
    assert f"ran {3 - len(done)} chunk(s)" in (out / "run.log").read_text()


def _limit_file_size(limit):
    def preexec():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # a write past the limit: EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


@pytest.mark.slow
def test_full_disk_is_one_line_and_keeps_the_chunks(tmp_path):
    """Emulated with a file-size limit the chunks fit under and the dataset does not."""
    f = tmp_path / "f.yaml"
    f.write_text(EXP.replace("SECTION", "0.2"))
    out = tmp_path / "run"
    proc = _cli(f, out, preexec_fn=_limit_file_size(20_000))
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"mcengine: error: cannot write the dataset {out}/fault.nc (")
    assert "all 3 chunk(s) kept" in err and "rerun the same command" in err
    assert len(_finished(out)) == 3 and not (out / "fault.nc").exists()
    assert not [p for p in os.listdir(out) if p.startswith(".tmp-")]
    assert main(["run", str(f), "--out", str(out)]) == 0           # nothing recomputed
    assert "ran 0 chunk(s)" in (out / "run.log").read_text()


@pytest.mark.slow
def test_a_worker_lost_beyond_retries_is_one_line(tmp_path):
    dask = pytest.importorskip("dask")
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with pytest.raises(RunError) as err:
            run_experiment(parse_config(_doc(distributed={"local_workers": 1})),
                           str(tmp_path / "run"), components=DyingComponents())
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("a dask worker died running case 0, realisations")
    assert "KilledWorker" in msg and "0 finished chunk(s) kept" in msg
    assert (tmp_path / "run" / "run.json").exists()      # the folder stays, resumable


def test_a_cluster_that_does_not_start_is_one_line(tmp_path):
    dask = pytest.importorskip("dask")
    pytest.importorskip("distributed")
    with dask.config.set({"distributed.comm.timeouts.connect": "0.5s"}):
        with pytest.raises(RunError) as err:
            run_experiment(parse_config(_doc(distributed={"address": "tcp://127.0.0.1:9"})),
                           str(tmp_path / "run"), components=FakeComponents())
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("runtime.distributed: the dask cluster did not "
                                              "start (") and "nothing computed" in msg


def test_run_errors_exit_1_with_one_line_and_debug_adds_the_traceback(monkeypatch, capsys,
                                                                    tmp_path):
    import mcengine.ensemble as ens

    def fail(*a, **k):
        raise RunError("cannot write the checkpoint X (No space left on device); kept")
    monkeypatch.setattr(ens, "run_experiment", fail)
    f = tmp_path / "f.yaml"
    f.write_text(EXP.replace("SECTION", "0.2"))
    assert main(["run", str(f)]) == 1
    assert capsys.readouterr().err == ("mcengine: error: cannot write the checkpoint X (No "
                                       "space left on device); kept\n")
    assert main(["--debug", "run", str(f)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and err.endswith("mcengine: error: cannot write the checkpoint X "
                                               "(No space left on device); kept\n")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("faults") / "run"
    ds, path = run_experiment(parse_config(_doc()), str(out), components=FakeComponents())
    return ds, path


def _report(target, capsys):
    rc = main(["report", str(target)])
    err = capsys.readouterr().err
    return rc, err


def test_report_refuses_a_dataset_without_the_completeness_mark(dataset, tmp_path, capsys):
    ds, path = dataset
    assert _report(path, capsys)[0] == 0
    half = tmp_path / ".tmp-abc.nc"                 # as an interrupted write leaves it
    ds.to_netcdf(half, engine="netcdf4")
    rc, err = _report(half, capsys)
    assert rc == 2 and err.count("\n") == 1
    assert "not a complete mcengine dataset (it lacks the 'mcengine_complete' mark" in err
    cut = tmp_path / "cut.nc"
    cut.write_bytes(open(path, "rb").read()[:20000])
    rc, err = _report(cut, capsys)
    assert rc == 2 and err.count("\n") == 1 and "cannot read" in err
    rc, err = _report(tmp_path / "nothing", capsys)
    assert rc == 2 and "no such folder" in err


@pytest.mark.parametrize("strip", ["time", "wind_speed", "predictor", "attributes"])
def test_report_refuses_a_dataset_lacking_what_it_reads(dataset, tmp_path, capsys, strip):
    ds = dataset[0].copy()
    if strip == "attributes":
        ds.attrs = {}
        what = "attributes experiment, config, loop_rate_hz, delay_frames"
    else:
        ds = ds.drop_vars(strip)
        what = f"variables {strip}"
    path = write_dataset(ds, str(tmp_path / "x.nc"))
    rc, err = _report(path, capsys)
    assert rc == 2 and err.count("\n") == 1, err
    assert f"not a complete mcengine results dataset (it lacks the {what})" in err


def test_a_checkpoint_that_cannot_be_written_is_one_line(tmp_path, monkeypatch):
    import errno

    import mcengine.ensemble as ens

    calls = []

    def full(path, arrays):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(path, arrays)
    real = ens._atomic_savez
    monkeypatch.setattr(ens, "_atomic_savez", full)
    out = tmp_path / "run"
    with pytest.raises(RunError) as err:
        run_experiment(parse_config(_doc()), str(out), components=FakeComponents())
    assert str(err.value) == (f"cannot write the checkpoint {calls[1]} (No space left on "
                              f"device); 1 finished chunk(s) kept in {out}/chunks — free space "
                              f"and rerun the same command to resume")
