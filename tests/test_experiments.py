"""Every experiment YAML in experiments/ validates and runs with --smoke (same code path)."""
import glob
import os

import numpy as np
import pytest

from mcengine.cli import main
from mcengine.results import open_dataset

ROOT = os.path.join(os.path.dirname(__file__), os.pardir, "experiments")
# Every experiment, the beyond-the-paper ones included, is smoke-run in CI.
FILES = sorted(glob.glob(os.path.join(ROOT, "*.yaml"))
               + [f for sub in ("paper", "validation", "beyond")
                  for f in glob.glob(os.path.join(ROOT, sub, "*.yaml"))])


def test_there_are_experiments():
    names = {os.path.basename(f) for f in FILES}
    for want in ("quickstart.yaml", "stationary.yaml", "orders.yaml", "adaptive.yaml",
                 "table2.yaml", "noise.yaml", "wind_psd.yaml"):
        assert want in names


@pytest.mark.parametrize("path", FILES, ids=[os.path.relpath(f, ROOT) for f in FILES])
def test_validates(path):
    assert main(["validate", path]) == 0


@pytest.mark.slow
@pytest.mark.parametrize("path", FILES, ids=[os.path.relpath(f, ROOT) for f in FILES])
def test_smoke_run(path, tmp_path):
    out = tmp_path / "out"
    assert main(["run", path, "--smoke", "--out", str(out)]) == 0
    nc = [p for p in os.listdir(out) if p.endswith(".nc")]
    assert len(nc) == 1 and (out / "summary.md").exists() and (out / "rms_time.png").exists()
    ds = open_dataset(str(out / nc[0]))
    assert ds.attrs["smoke"] == 1 and ds.sizes["realisation"] == 2
    finite = ds["residual_rms"].isel(time=slice(ds.attrs["delay_frames"], None))
    assert bool(finite.notnull().all())


@pytest.mark.slow
def test_analysis_notebook_runs_on_a_smoke_dataset(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    out = tmp_path / "qs"
    assert main(["run", os.path.join(ROOT, "quickstart.yaml"), "--smoke", "--out", str(out)]) == 0
    monkeypatch.setenv("MCENGINE_DATASET", str(out / "quickstart.nc"))
    monkeypatch.delenv("MPLBACKEND", raising=False)   # the kernel's inline backend shows figures
    nb = nbformat.read(os.path.join(ROOT, "notebooks", "analysis.ipynb"), as_version=4)
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs)


def _get(doc, path):
    for key in path:
        doc = doc[key]
    return doc


@pytest.mark.parametrize("path", FILES, ids=[os.path.relpath(f, ROOT) for f in FILES])
def test_smoke_keeps_every_time_like_key_in_proportion(path):
    """Each time-like value (Field.time_like), wherever it lies in the document, keeps its
    place in the run: smoke value / smoke duration = value / duration (the predictors' times
    no shorter than the 20-frame floor)."""
    from mcengine.config import _plain, document_fields, load_config, parse_config
    from mcengine.smoke import smoke_doc
    from mcengine.plan import run_duration

    cfg = load_config(path)
    smoke = parse_config(smoke_doc(cfg.raw), source=cfg.source)
    full_doc, smoke_doc_ = _plain(cfg.raw), _plain(smoke.raw)
    D = run_duration(cfg.cases()[0].config.wind)
    d = run_duration(smoke.cases()[0].config.wind)
    floor = 20.0 / smoke.system.loop_rate
    checked = []
    for where, field in document_fields(full_doc):
        if not field.time_like or _get(full_doc, where) is None:
            continue
        full, small = _get(full_doc, where), _get(smoke_doc_, where)
        for v, s in zip(np.atleast_1d(full), np.atleast_1d(small)):
            want = v * d / D
            if where[0] == "predictors":
                want = max(want, floor)
            assert s == pytest.approx(want, rel=1e-12), where
        checked.append(where[-1])
    assert {"t_turn", "turn_time", "direction_tau"} <= set(checked)
