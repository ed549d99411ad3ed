"""`mcengine plan --out DIR` shows the folder run would use and what run would do with it
(new, resume k of N chunks, recompute bad ones, or refuse), and touches nothing."""
import os

import yaml

from mcengine.cli import main
from mcengine.config import load_config
from mcengine.runs import run_experiment

from _engine_fakes import FakeComponents

DOC = {"name": "po", "system": {"n": 5, "delay": 2},
       "atmosphere": {"L0": [24.0, 80.0]},
       "wind": {"model": "constant", "duration": 0.03},
       "ensemble": {"realisations": 3, "seed": 11, "chunk": 1},
       "predictors": [{"name": "classical", "kind": "classical", "spatial": 1, "temporal": 1,
                       "train": 0.005}],
       "runtime": {"progress": False}}


def _yaml(tmp_path):
    path = tmp_path / "po.yaml"
    path.write_text(yaml.safe_dump(DOC))
    return str(path)


def _tree(folder):
    """Every file under ``folder`` with its size and modification time."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            st = os.stat(os.path.join(root, f))
            out[os.path.relpath(os.path.join(root, f), folder)] = (st.st_size, st.st_mtime_ns)
    return out


def _plan(capsys, *args):
    rc = main(["plan", *args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_plan_out_shows_a_new_folder_and_makes_none(tmp_path, capsys):
    out = tmp_path / "new"
    rc, text, _ = _plan(capsys, _yaml(tmp_path), "--out", str(out))
    assert rc == 0 and f"output folder {out} (new)" in text
    assert not out.exists()


def test_plan_without_out_shows_the_default_folder(tmp_path, capsys, monkeypatch):
    path = _yaml(tmp_path)
    monkeypatch.chdir(tmp_path)
    rc, text, _ = _plan(capsys, path)
    assert rc == 0 and f"output folder {os.path.join('outputs', 'po')} (new)" in text
    rc, text, _ = _plan(capsys, path, "--smoke")
    assert rc == 0 and f"output folder {os.path.join('outputs', 'po-smoke')} (new)" in text


def test_plan_out_counts_what_run_would_resume_and_touches_nothing(tmp_path, capsys):
    path, out = _yaml(tmp_path), str(tmp_path / "run")
    run_experiment(load_config(path), out, components=FakeComponents(), stop_after=2)
    chunks = sorted(os.listdir(os.path.join(out, "chunks")))
    assert len(chunks) == 2
    with open(os.path.join(out, "chunks", chunks[0]), "r+b") as fh:   # a damaged chunk
        fh.seek(40)
        fh.write(b"\0" * 64)
    before = _tree(out)
    rc, text, err = _plan(capsys, path, "--out", out)
    assert rc == 0, err
    assert f"output folder {out} (resumes 1 of 6 chunk(s); 1 to recompute)" in text
    assert _tree(out) == before                     # nothing set aside, nothing written


def test_plan_out_refuses_what_run_refuses(tmp_path, capsys):
    path, out = _yaml(tmp_path), str(tmp_path / "run")
    run_experiment(load_config(path), out, components=FakeComponents(), stop_after=1)
    before = _tree(out)
    rc, _, err = _plan(capsys, path, "--out", out, "--set", "ensemble.seed=12")
    assert rc == 2 and err.count("\n") == 1
    assert "holds a run of a different configuration (it differs at ensemble.seed)" in err
    assert _tree(out) == before
    a_file = tmp_path / "file"
    a_file.write_text("x")
    rc, _, err = _plan(capsys, path, "--out", str(a_file))
    assert rc == 2 and err.startswith("mcengine: error: --out: expected a folder, got the file")
