"""Kill a real `mcengine run` after its first checkpoint, rerun it, and get the dataset an
uninterrupted run gives."""
import os
import signal
import subprocess
import sys
import time

import pytest

from mcengine.cli import main
from mcengine.results import open_dataset

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), os.pardir))
EXP = """\
name: resume
system: {n: 8, delay: 2}
atmosphere: {L0: 24.0}
wind: {model: night, night: 2008-05-09, section: 1.0}
ensemble: {realisations: 4, seed: 5, chunk: 1}
predictors:
  - {name: classical, kind: classical, spatial: 1, temporal: 1, train: 0.05}
  - {name: forgetting, kind: rls, spatial: 3, temporal: 3, forgetting: 0.999}
outputs: {figures: false}
runtime: {threads: 1, progress: false}
"""


def _cmd(f, out):
    return [sys.executable, "-m", "mcengine.cli", "run", str(f), "--out", str(out)]


def _finished(chunks):
    return [p for p in os.listdir(chunks) if p.endswith(".npz") and not p.startswith(".tmp-")]


def _env():
    return {**os.environ, "PYTHONPATH": REPO + os.pathsep + os.environ.get("PYTHONPATH", "")}


@pytest.mark.slow
def test_kill_and_resume_equals_uninterrupted(tmp_path):
    f = tmp_path / "resume.yaml"
    f.write_text(EXP)
    ref = tmp_path / "ref"
    assert main(["run", str(f), "--out", str(ref)]) == 0      # uninterrupted, in-process

    # The kill is aimed by polling for the first checkpoint; on a loaded host the poller can be
    # descheduled past the last chunk (a chunk here is a fraction of a second), which tests
    # nothing, so such a miss is tried again in a fresh directory.
    for attempt in range(4):
        out = tmp_path / f"run{attempt}"
        proc = subprocess.Popen(_cmd(f, out), cwd=REPO, env=_env(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        chunks = out / "chunks"
        deadline = time.time() + 300
        while time.time() < deadline and proc.poll() is None:
            if chunks.exists() and _finished(chunks):
                break
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        done = _finished(chunks) if chunks.exists() else []
        if 1 <= len(done) < 4:
            break
    assert 1 <= len(done) < 4, "the run was not interrupted between chunks in 4 tries"
    assert not (out / "resume.nc").exists()

    subprocess.run(_cmd(f, out), check=True, cwd=REPO, env=_env(), capture_output=True)
    log = (out / "run.log").read_text()
    assert f"ran {4 - len(done)} chunk(s)" in log
    a = open_dataset(str(ref / "resume.nc"))
    b = open_dataset(str(out / "resume.nc"))
    # Provenance may differ between the two runs while others commit to this tree.
    a.attrs.pop("git_commit"), b.attrs.pop("git_commit")
    assert b.identical(a)
    assert not [p for p in os.listdir(chunks) if p.startswith(".tmp-")]  # stale temps cleared
