"""A realisation's numbers depend only on (seed, case, realisation) and the physics: not on the
chunk it runs in, the ensemble size or the worker (issue: strips sized from the chunk's maximum
speed changed the random field)."""
import hashlib
import json
import os

import numpy as np
import pytest
import torch

from mcengine.config import parse_config
from mcengine.runs import run_experiment
from mcengine.turbulence import PhaseScreens
from mcengine.turbulence.screens import speed_bound


def _doc(**ens):
    return {"name": "inv", "system": {"n": 10, "delay": 2},
            "atmosphere": {"L0": 24.0},
            # ARTFIMA speeds differ between realisations, so their maxima (and formerly the
            # chunk's strip) differ too
            "wind": {"model": "artfima", "mean": 10.0, "std": 3.0, "duration": 0.08},
            "ensemble": {"seed": 5, **ens},
            "predictors": [{"name": "classical", "kind": "classical", "spatial": 1,
                            "temporal": 1, "train": 0.01},
                           {"name": "rls", "kind": "rls", "spatial": 3, "temporal": 2,
                            "forgetting": 0.99},
                           {"name": "batch", "kind": "batch", "spatial": 3, "temporal": 2,
                            "train": 0.03},
                           {"name": "reset", "kind": "reset_batch", "spatial": 3,
                            "temporal": 2, "train": 0.02, "reset_every": 0.02},
                           {"name": "pooled", "kind": "pooled", "spatial": 3, "temporal": 2},
                           {"name": "scheduled", "kind": "scheduled", "spatial": 3,
                            "temporal": 2, "speed_step": 1.0},
                           {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 2,
                            "speed_step": 1.0},
                           {"name": "analytic", "kind": "analytic", "spatial": 3,
                            "temporal": 2}],
            "outputs": {"probes": [[4, 5]], "figures": False},
            "analysis": {"window": [0.03, 0.08]},   # the RLS start-up outlasts this run
            # tests/test_reproducible.py reruns this file with two threads
            "runtime": {"progress": False,
                        "threads": int(os.environ.get("MCENGINE_INVARIANCE_THREADS", "1"))}}


_VARS = ("residual_rms", "wind_speed", "probe_phase", "probe_measurement")


def _record(name, arrays):
    """Append the digest of a test's reference numbers to ``$MCENGINE_DIGESTS`` when set:
    tests/test_reproducible.py runs this file under stand-ins for other CPUs and compares
    the digests across them (a realisation's numbers must not depend on the CPU either)."""
    path = os.environ.get("MCENGINE_DIGESTS")
    if not path:
        return
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(json.dumps({name: h.hexdigest()}) + "\n")


def _first_two(ds):
    return {v: ds[v].sel(realisation=[0, 1]).values for v in _VARS}


def _assert_same(a, b, what):
    for v in _VARS:
        np.testing.assert_array_equal(a[v], b[v], err_msg=f"{v} differs with {what}")


@pytest.mark.slow
def test_chunking_and_ensemble_size_leave_realisations_unchanged(tmp_path):
    """Every built-in kind: batched reductions over realisations (a GEMM whose row count is
    the chunk's realisations) would round differently with another chunk size."""
    runs = {}
    for label, ens in (("chunk 1", {"realisations": 4, "chunk": 1}),
                       ("chunk 3", {"realisations": 4, "chunk": 3}),
                       ("chunk null", {"realisations": 4, "chunk": None}),
                       ("2 realisations", {"realisations": 2}),
                       ("6 realisations", {"realisations": 6, "chunk": 4})):
        ds, _ = run_experiment(parse_config(_doc(**ens)), str(tmp_path / label.replace(" ", "_")))
        runs[label] = _first_two(ds)
    speeds = runs["chunk 1"]["wind_speed"]
    assert speeds[0].max() != speeds[1].max()          # the case the old sizing got wrong
    ref = runs.pop("chunk 1")
    _record("every kind", [ref[v] for v in _VARS])
    for label, got in runs.items():
        _assert_same(ref, got, label)


@pytest.mark.slow
@pytest.mark.exclusive
def test_dask_workers_leave_realisations_unchanged(tmp_path):
    pytest.importorskip("distributed")
    serial, _ = run_experiment(parse_config(_doc(realisations=3, chunk=2)), str(tmp_path / "s"))
    doc = _doc(realisations=3, chunk=1)
    doc["runtime"]["distributed"] = {"local_workers": 2}
    dist, _ = run_experiment(parse_config(doc), str(tmp_path / "d"))
    _record("dask", [_first_two(dist)[v] for v in _VARS])
    _assert_same(_first_two(serial), _first_two(dist), "two dask workers")


def test_screen_depends_only_on_its_own_max_speed():
    kw = dict(n=8, pitch=0.5, r0=0.769, L0=24.0, dt=1e-3, duration=0.05, dtype=torch.float64)
    keys = [(1, 0, 0), (1, 0, 1), (1, 0, 2)]
    wide = PhaseScreens(realisations=3, seed=keys, max_speed=[10.0, 20.0, 5.0], **kw)
    alone = PhaseScreens(realisations=1, seed=keys[:1], max_speed=10.0, **kw)
    v = torch.full((3, 20), 4.0)
    np.testing.assert_array_equal(wide.steps(v)[:1].numpy(), alone.steps(v[:1]).numpy())
    # and realisation 1 alone, with its own bound, equals its place in the chunk
    one = PhaseScreens(realisations=1, seed=keys[1:2], max_speed=20.0, **kw)
    wide.reset()
    np.testing.assert_array_equal(wide.steps(v)[1:2].numpy(), one.steps(v[:1]).numpy())


def test_strip_is_checked_per_realisation():
    s = PhaseScreens(n=6, realisations=2, seed=0, duration=0.01, max_speed=[1.0, 30.0],
                     dtype=torch.float64)
    s.steps(torch.tensor([[0.5] * 10, [25.0] * 10]))
    s.reset()
    with pytest.raises(RuntimeError, match="realisation 0 travelled"):
        s.steps(torch.tensor([[25.0] * 10, [25.0] * 10]))


def test_static_screen_is_valid():
    s = PhaseScreens(n=6, realisations=2, seed=0, duration=0.01, max_speed=0.0,
                     dtype=torch.float64)
    phi = s.steps(torch.zeros(2, 5))
    assert torch.all(phi == phi[:, :1])                 # frozen in place
    assert float(phi.std()) > 0


def test_speed_bound_ladder():
    b = speed_bound([0.0, 0.5, 0.51, 10.0, 10.9, 25.0])
    assert np.all(b >= np.maximum([0.0, 0.5, 0.51, 10.0, 10.9, 25.0], 0.5))
    assert np.all(b <= np.maximum([0.0, 0.5, 0.51, 10.0, 10.9, 25.0], 0.5) * 2 ** (1 / 8) + 1e-12)
    assert b[0] == b[1] == 0.5
    assert speed_bound([10.0])[0] == speed_bound([10.0])[0]   # a function of the value only


@pytest.mark.slow
@pytest.mark.parametrize("name", ["layers", "direction"])
def test_turning_and_layered_winds_leave_realisations_unchanged(tmp_path, repo_root, name):
    """The spectral screens and the ideal's design at every frame's wind vector: each new
    velocity is solved once per chunk, so the batches solved differ with the chunking (a
    velocity alone in its batch once rounded differently). The shipped experiments at smoke
    size, one chunk per realisation against one chunk for both."""
    from mcengine.config import load_config
    from mcengine.smoke import smoke_doc

    path = os.path.join(repo_root, "experiments", "beyond", f"{name}.yaml")
    runs = {}
    for chunk in (1, 2):
        doc = smoke_doc(load_config(path).raw)
        doc["ensemble"]["chunk"] = chunk
        doc["outputs"]["figures"] = False
        if "MCENGINE_INVARIANCE_THREADS" in os.environ:
            doc.setdefault("runtime", {})["threads"] = int(
                os.environ["MCENGINE_INVARIANCE_THREADS"])
        ds, _ = run_experiment(parse_config(doc, path), str(tmp_path / f"c{chunk}"),
                               progress=False)
        runs[chunk] = ds["residual_rms"].values
    _record(name, [runs[1]])
    np.testing.assert_array_equal(runs[1], runs[2])


def test_boiling_screens_depend_only_on_their_key():
    """Boiling innovations come from each realisation's own stream, one draw per frame: the
    ensemble it shares and how its frames are split into blocks leave it unchanged."""
    from mcengine.turbulence import SpectralScreens
    kw = dict(n=8, wind_direction=30.0, boiling_timescale=0.01, boiling_exponent=0.5,
              boiling_reference=0.5)
    keys = [(2, 1, 0), (2, 1, 1), (2, 1, 2)]
    wide = SpectralScreens(realisations=3, seed=keys, **kw)
    alone = SpectralScreens(realisations=1, seed=keys[1:2], **kw)
    v = torch.full((3, 24), 8.0)
    split = torch.cat([alone.steps(v[:1, :5]), alone.steps(v[:1, 5:16]), alone.steps(v[:1, 16:])], 1)
    np.testing.assert_array_equal(wide.steps(v)[1:2].numpy(), split.numpy())
    frozen = SpectralScreens(realisations=1, seed=keys[1:2], n=8, wind_direction=30.0)
    f = frozen.steps(v[:1])
    assert torch.equal(f[0, 0], split[0, 0]) and not torch.allclose(f[0, -1], split[0, -1])


def test_boiling_runs_leave_realisations_unchanged(tmp_path):
    """A boiling layered run: chunks and ensemble size leave realisations 0, 1 unchanged, and
    the frame block leaves their screens unchanged (the RLS rounds differently per block
    with or without boiling, so only the probed phase is compared there)."""
    def doc(ens, block=16):
        d = {"name": "boil", "system": {"n": 10, "delay": 2},
             "atmosphere": {"boiling": {"timescale": 0.02, "exponent": 0.6},
                            "layers": [{"fraction": 0.7, "wind": {"speed": 9.0}},
                                       {"fraction": 0.3, "wind": {"speed": 14.0, "direction": 30.0},
                                        "boiling": {"timescale": 0.1}}]},
             "wind": {"duration": 0.06},
             "ensemble": {"seed": 3, **ens},
             "predictors": [{"name": "rls", "kind": "rls", "spatial": 3, "temporal": 2,
                             "forgetting": 0.99}],
             "outputs": {"probes": [[4, 5]], "figures": False},
             "analysis": {"window": [0.02, 0.06]},
             "runtime": {"progress": False, "block": block,
                         "threads": int(os.environ.get("MCENGINE_INVARIANCE_THREADS", "1"))}}
        return parse_config(d)
    variables = ("residual_rms", "probe_phase")
    runs = {}
    for label, ens, block in (("chunk 1", {"realisations": 3, "chunk": 1}, 16),
                              ("chunk 3", {"realisations": 3, "chunk": 3}, 16),
                              ("2 realisations", {"realisations": 2}, 16),
                              ("block 7", {"realisations": 3, "chunk": 2}, 7)):
        ds, _ = run_experiment(doc(ens, block), str(tmp_path / label.replace(" ", "_")))
        runs[label] = {v: ds[v].sel(realisation=[0, 1]).values for v in variables}
    ref = runs.pop("chunk 1")
    _record("boiling", [ref[v] for v in variables])
    for label, got in runs.items():
        for v in variables[1:] if label == "block 7" else variables:
            np.testing.assert_array_equal(ref[v], got[v], err_msg=f"{v} differs with {label}")


@pytest.mark.slow
def test_changing_seeing_leaves_realisations_unchanged(tmp_path):
    """atmosphere.r0_model: each realisation's r0(t) comes from its own stream (seed, case,
    realisation), so neither r0(t) nor the residuals depend on the chunking or the ensemble
    size; the classical and the ideal kinds, on a smaller grid than :func:`_doc`'s run."""
    doc = _doc()
    doc["atmosphere"]["r0_model"] = {"timescale": 0.02, "spread": 0.5}
    doc["wind"]["duration"] = 0.04
    doc["predictors"] = [doc["predictors"][0], doc["predictors"][6]]
    doc["analysis"] = {"window": [0.02, 0.04]}
    runs = {}
    for label, ens in (("chunk 1", {"realisations": 3, "chunk": 1}),
                       ("chunk 3", {"realisations": 3, "chunk": 3}),
                       ("2 realisations", {"realisations": 2})):
        d = dict(doc, ensemble={"seed": 5, **ens})
        ds, _ = run_experiment(parse_config(d), str(tmp_path / label.replace(" ", "_")))
        runs[label] = {v: ds[v].sel(realisation=[0, 1]).values
                       for v in ("fried_parameter", "residual_rms", "probe_phase")}
    ref = runs.pop("chunk 1")
    assert np.ptp(ref["fried_parameter"]) > 0.02
    _record("seeing", [ref[v] for v in ("fried_parameter", "residual_rms")])
    for label, got in runs.items():
        for v, arr in got.items():
            np.testing.assert_array_equal(ref[v], arr, err_msg=f"{v} differs with {label}")
