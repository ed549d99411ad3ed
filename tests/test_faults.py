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
from mcengine.runs import run_experiment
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
    import mcengine.runs as ens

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

    import mcengine.runs.store as ens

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


# -- a folder that refuses writes mid-run, and advice that fits the cause -------------------
# Tests run as root, where chmod does not deny writes, so the refusal is simulated where the
# run writes: the write raises PermissionError(EACCES) as a folder turned read-only would.

def _exp(tmp_path, seconds="0.1"):
    f = tmp_path / "f.yaml"
    f.write_text(EXP.replace("SECTION", seconds))
    return f


def _one_line(capsys):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def _denied(path):
    import errno
    return PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))


def test_a_run_log_the_folder_refuses_is_one_line_exit_2_and_keeps_the_dataset(
        tmp_path, monkeypatch, capsys):
    import builtins

    import mcengine.runs.run as ens

    real = builtins.open

    def refusing(file, mode="r", *a, **k):
        if str(file).endswith("run.log") and "a" in mode:
            raise _denied(file)
        return real(file, mode, *a, **k)
    monkeypatch.setattr(ens, "open", refusing, raising=False)
    out = tmp_path / "run"
    assert main(["run", str(_exp(tmp_path)), "--out", str(out)]) == 2
    err = _one_line(capsys)
    assert err.startswith(f"mcengine: error: cannot write {out}/run.log (Permission denied); "
                          f"the dataset {out}/fault.nc is complete — check that you may write "
                          f"to {out}"), err
    assert "free space" not in err
    assert (out / "fault.nc").exists() and len(_finished(out)) == 3      # the data is kept


def test_a_checkpoint_the_folder_refuses_says_permission_not_free_space(tmp_path, monkeypatch,
                                                                       capsys):
    import mcengine.runs.store as ens

    real, calls = ens._atomic_savez, []

    def refusing(path, arrays):
        calls.append(path)
        if len(calls) == 2:
            raise _denied(path)
        real(path, arrays)
    monkeypatch.setattr(ens, "_atomic_savez", refusing)
    out = tmp_path / "run"
    assert main(["run", str(_exp(tmp_path)), "--out", str(out)]) == 2
    err = _one_line(capsys)
    assert err == (f"mcengine: error: cannot write the checkpoint {calls[1]} (Permission "
                   f"denied); 1 finished chunk(s) kept in {out}/chunks — check that you may "
                   f"write to {out}/chunks (its permissions, a read-only mount), then rerun "
                   f"the same command to resume\n")
    assert len(_finished(out)) == 1


def test_a_report_the_folder_refuses_says_permission_and_keeps_the_dataset(tmp_path,
                                                                          monkeypatch, capsys):
    import mcengine.plots as plots

    def refusing(ds, path):
        raise _denied(path)
    monkeypatch.setattr(plots, "write_summary", refusing)
    out = tmp_path / "run"
    assert main(["run", str(_exp(tmp_path)), "--out", str(out)]) == 2
    err = _one_line(capsys)
    assert err == (f"mcengine: error: cannot write the report into {out} (Permission denied); "
                   f"the dataset {out}/fault.nc is complete — check that you may write to "
                   f"{out} (its permissions, a read-only mount), then run 'mcengine report "
                   f"{out}'\n")


def test_a_full_disk_still_says_free_space():
    import errno

    from mcengine.errors import WriteDenied, write_failure

    full = write_failure(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), "X", "kept", "D",
                         "rerun")
    assert str(full) == "cannot write X (No space left on device); kept — free space and rerun"
    assert full.status == 1 and not isinstance(full, WriteDenied)
    # netCDF4 raises RuntimeError with the errno in its text
    ro = write_failure(RuntimeError("[Errno 30] Read-only file system: b'/x.nc'"), "X", "kept",
                       "D", "rerun")
    assert isinstance(ro, WriteDenied) and ro.status == 2 and "check that you may write to D" \
        in str(ro)


# -- a C compiler that fails: what failed and what to do ------------------------------------

def _kernel_cli(tmp_path, cc, *args):
    env = {**os.environ, "CC": str(cc), "MCENGINE_CACHE": str(tmp_path / "cache"),
           "PYTHONPATH": REPO + os.pathsep + os.environ.get("PYTHONPATH", "")}
    f = tmp_path / "k.yaml"
    f.write_text(EXP.replace("SECTION", "0.05").replace(
        "kind: classical, spatial: 1, temporal: 1, train: 0.05",
        "kind: rls, spatial: 1, temporal: 2, forgetting: 0.9"))
    return subprocess.run([sys.executable, "-m", "mcengine.cli", *args[:1], str(f),
                           *args[1:]], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=300)


def test_cc_false_names_the_failing_command_and_what_to_do(tmp_path):
    proc = _kernel_cli(tmp_path, "/bin/false", "validate", "--set", "runtime.kernel=compiled")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "(no message)" not in proc.stderr
    assert ("got: $CC='/bin/false' is not a working C compiler ('/bin/false --version' exited "
            "with status 1: no output on stderr); set CC to a working C compiler, or use auto "
            "(falls back to torch) or torch") in proc.stderr, proc.stderr
    # auto falls back to torch and says so, with what the user can do
    proc = _kernel_cli(tmp_path, "/bin/false", "run", "--out", str(tmp_path / "run"))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(
        "mcengine: warning: compiled RLS kernel unavailable ($CC='/bin/false' is not a working")
    assert "using the torch block update (slower); set CC to a working C compiler, or " \
           "runtime.kernel: torch to skip it" in proc.stderr


def test_a_compiler_that_fails_to_build_reports_command_status_and_stderr(tmp_path):
    cc = tmp_path / "cc.sh"
    cc.write_text('#!/bin/sh\nif [ "$1" = --version ]; then echo "fakecc 1.0"; exit 0; fi\n'
                  'echo "k.c: In function f:" >&2\necho "k.c:3: error: no luck" >&2\nexit 4\n')
    cc.chmod(0o755)
    proc = _kernel_cli(tmp_path, cc, "validate", "--set", "runtime.kernel=compiled")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert f"the C compiler failed to build _rls_kernel.c: '{cc} -O3 " in proc.stderr
    assert "-o <library> _rls_kernel.c -lm' exited with status 4: k.c:3: error: no luck; set " \
           "CC to a working C compiler" in proc.stderr, proc.stderr


def test_a_progress_line_the_folder_refuses_mid_run_keeps_the_chunks(tmp_path, monkeypatch,
                                                                    capsys):
    import builtins

    import mcengine.runs.run as ens

    real = builtins.open

    def refusing(file, mode="r", *a, **k):
        if str(file).endswith("run.log") and "a" in mode:
            raise _denied(file)
        return real(file, mode, *a, **k)
    monkeypatch.setattr(ens, "open", refusing, raising=False)
    monkeypatch.setattr(ens._Progress, "EVERY", 0.0)     # a progress line at every block
    out = tmp_path / "run"
    assert main(["run", str(_exp(tmp_path)), "--out", str(out), "--set",
                 "runtime.progress=true"]) == 2
    err = capsys.readouterr().err.splitlines()
    # the estimate and the progress line the run printed before it wrote run.log, then one
    assert err[0].startswith("mcengine: estimated peak memory") and "Traceback" not in err
    assert err[-1].startswith(f"mcengine: error: cannot write {out}/run.log (Permission "
                              f"denied); "), err
    assert err[-1].endswith(f"finished chunk(s) kept in {out}/chunks — check that you may "
                            f"write to {out} (its permissions, a read-only mount), then rerun "
                            f"the same command to resume"), err
    assert sum(line.startswith("mcengine: error:") for line in err) == 1
