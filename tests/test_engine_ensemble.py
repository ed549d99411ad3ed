"""Ensembles: chunk planning, smoke shrinking, resume after interruption, dask equals serial."""
import os

import numpy as np
import pytest

from mcengine.config import parse_config
from mcengine.plan import build_plan
from mcengine.config import fingerprint
from mcengine.runs import run_experiment
from mcengine.smoke import smoke_doc
from mcengine.errors import InputError
from mcengine.results import open_dataset

from _engine_fakes import FakeComponents


def _doc(**ens):
    return {"name": "ens", "system": {"n": 5, "delay": 2},
            "atmosphere": {"L0": [24.0, 80.0]},
            "wind": {"model": "constant", "duration": 0.03},
            "ensemble": {"realisations": 3, "seed": 11, "chunk": 1, **ens},
            "predictors": [{"name": "classical", "kind": "classical", "spatial": 1,
                            "temporal": 1, "train": 0.005},
                           {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 5}],
            "runtime": {"progress": False}}


def test_plan_chunks():
    cfg = parse_config(_doc(chunk=2))
    assert build_plan(cfg).chunks == [(0, (0, 1)), (0, (2,)), (1, (0, 1)), (1, (2,))]
    cfg = parse_config(_doc(chunk=None))
    assert build_plan(cfg).chunks == [(0, (0, 1, 2)), (1, (0, 1, 2))]


def test_chunking_does_not_change_results(tmp_path):
    a, _ = run_experiment(parse_config(_doc(chunk=1)), str(tmp_path / "a"),
                          components=FakeComponents())
    b, _ = run_experiment(parse_config(_doc(chunk=3)), str(tmp_path / "b"),
                          components=FakeComponents())
    np.testing.assert_array_equal(a["residual_rms"].values, b["residual_rms"].values)


def test_interrupted_run_resumes_to_the_same_dataset(tmp_path):
    cfg = parse_config(_doc())
    ref, _ = run_experiment(cfg, str(tmp_path / "ref"), components=FakeComponents())
    out = str(tmp_path / "run")
    ds, path = run_experiment(cfg, out, components=FakeComponents(), stop_after=2)
    assert ds is None and len(os.listdir(os.path.join(out, "chunks"))) == 2
    ds, path = run_experiment(cfg, out, components=FakeComponents())
    assert "ran 4 chunk(s)" in open(os.path.join(out, "run.log")).read()
    back = open_dataset(path)
    back.attrs.pop("git_commit"), ref.attrs.pop("git_commit")  # the tree may change meanwhile
    assert back.identical(ref)


def test_chunks_of_other_code_refuse_to_resume(tmp_path):
    """A folder whose chunks another version of the code wrote is not mixed into a new run."""
    import json

    from mcengine.runs import code_fingerprint
    cfg = parse_config(_doc())
    out = str(tmp_path / "run")
    run_experiment(cfg, out, components=FakeComponents(), stop_after=1)
    meta = os.path.join(out, "run.json")
    info = json.load(open(meta))
    assert info["code"] == code_fingerprint()
    info["code"] = "0123456789abcdef"                    # as if written by another version
    json.dump(info, open(meta, "w"))
    with pytest.raises(InputError, match=r"run: its chunks were computed by other mcengine "
                                         r"code \(code fingerprint 0123456789abcdef"):
        run_experiment(cfg, out, components=FakeComponents())
    assert len(os.listdir(os.path.join(out, "chunks"))) == 1          # left as they were
    # with no finished chunk there is nothing to mix: the folder is taken over
    for f in os.listdir(os.path.join(out, "chunks")):
        os.remove(os.path.join(out, "chunks", f))
    ds, _ = run_experiment(cfg, out, components=FakeComponents())
    assert ds is not None and json.load(open(meta))["code"] == code_fingerprint()


def test_changed_config_refuses_to_resume(tmp_path):
    out = str(tmp_path / "run")
    run_experiment(parse_config(_doc()), out, components=FakeComponents(), stop_after=1)
    doc = _doc()
    doc["predictors"][0]["train"] = 0.01
    with pytest.raises(InputError, match=r"different configuration.*predictors\[0\]\.train"):
        run_experiment(parse_config(doc), out, components=FakeComponents())
    # execution-only keys do not count
    doc = _doc()
    doc["runtime"]["distributed"] = {"local_workers": 2}
    assert fingerprint(parse_config(doc)) == fingerprint(parse_config(_doc()))


def test_smoke_doc_shrinks_consistently():
    doc = {"name": "s", "system": {"n": 74},
           "wind": {"model": "jump", "duration": 10.0, "t_jump": 5.0},
           "ensemble": {"realisations": 10},
           "predictors": [{"name": "b", "kind": "reset_batch", "train": 2.5, "reset_every": 1.0}],
           "outputs": {"probes": [[37, 37]], "snapshots": [5.0]},
           "analysis": {"window": [2.0, 10.0]}}
    cfg = parse_config(smoke_doc(doc))
    assert cfg.system.n == 12 and cfg.ensemble.realisations == 2 and cfg.runtime.smoke
    f = cfg.wind.duration / 10.0
    assert cfg.wind.duration == pytest.approx(0.3)
    assert cfg.wind.t_jump == pytest.approx(5.0 * f)
    assert cfg.predictors[0].params["train"] == pytest.approx(2.5 * f)
    assert cfg.outputs.probes == ((6, 6),)
    assert cfg.analysis.window == pytest.approx((2.0 * f, 10.0 * f))


@pytest.mark.slow
def test_local_cluster_of_two_workers_equals_serial(tmp_path):
    serial, _ = run_experiment(parse_config(_doc()), str(tmp_path / "serial"),
                               components=FakeComponents())
    doc = _doc()
    doc["runtime"]["distributed"] = {"local_workers": 2}
    dist, path = run_experiment(parse_config(doc), str(tmp_path / "dist"),
                                components=FakeComponents())
    np.testing.assert_array_equal(dist["residual_rms"].values, serial["residual_rms"].values)
    np.testing.assert_array_equal(dist["wind_speed"].values, serial["wind_speed"].values)
    assert open_dataset(path)["residual_rms"].identical(serial["residual_rms"])


@pytest.mark.slow
@pytest.mark.exclusive
def test_scheduler_address_with_real_subsystems_equals_serial(tmp_path):
    """`{address: ...}` on an external cluster, the real screens/wind/predictors."""
    distributed = pytest.importorskip("distributed")
    doc = {"name": "real", "system": {"n": 8, "delay": 2},
           "atmosphere": {"L0": [24.0, 80.0]},
           "wind": {"model": "night", "night": "2008-05-09", "section": 0.1},
           "ensemble": {"realisations": 2, "seed": 3, "chunk": 1},
           "predictors": [{"name": "classical", "kind": "classical", "train": 0.02},
                          {"name": "forgetting", "kind": "rls", "spatial": 3, "temporal": 2,
                           "forgetting": 0.99},
                          {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 2,
                           "speed_step": 1.0}],
           "analysis": {"window": [0.02, 0.1]},    # the RLS start-up outlasts this run
           "runtime": {"threads": 1, "progress": False}}
    serial, _ = run_experiment(parse_config(doc), str(tmp_path / "serial"))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster:
        doc["runtime"]["distributed"] = {"address": cluster.scheduler_address}
        dist, _ = run_experiment(parse_config(doc), str(tmp_path / "dist"))
    np.testing.assert_array_equal(dist["residual_rms"].values, serial["residual_rms"].values)
    assert dist.drop_attrs().identical(serial.drop_attrs())
