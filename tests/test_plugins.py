"""Predictor plugins: 'module:Class' kinds, entry points, mcengine.run, the engine's contract
checks, the plugin fingerprint, and the two examples (EOF against the analytic optimum)."""
import json
import os
import sys

import numpy as np
import pytest

import mcengine
from mcengine.plan import build_plan
from mcengine.cli import main
from mcengine.config import ConfigError, parse_config
from mcengine.config import fingerprint
from mcengine.predictors.base import plugin_identities

ROOT = os.path.join(os.path.dirname(__file__), os.pardir)
EXAMPLES = os.path.abspath(os.path.join(ROOT, "examples"))

# A tiny stationary case: 8 x 8 points, 10 m/s, 0.4 s. Its "ideal" is the analytic LMMSE at
# the true (constant) speed, which is what the ideal kind looks up, without building a table.
TINY = {"name": "tiny", "system": {"n": 8, "noise_ratio": 0.02},
        "wind": {"model": "constant", "speed": 10.0, "duration": 0.4},
        "ensemble": {"realisations": 2, "seed": 5},
        "predictors": [{"name": "ideal", "kind": "analytic", "spatial": 3, "temporal": 2,
                        "speed": 10.0}],
        "analysis": {"reference": "ideal"},
        "outputs": {"figures": False},
        "runtime": {"threads": 1, "progress": False, "block": 16}}   # the frames named below

PLUGIN = '''
import os
import torch
from mcengine.predictors import Field, Predictor, apply_coefficients

class Gain(Predictor):
    """y = gain * zero-order hold; misbehaves on request (tests)."""
    version = "0.3"
    parameters = {"gain": Field("float", 1.0, "a gain in [0, 2]", low=0.0, high=2.0),
                  "fault": Field("choice", "none", "one of none, shape, nan, raise, inf, dtype, exit",
                                 choices=("none", "shape", "nan", "raise", "inf", "dtype",
                                          "exit"))}

    def __init__(self, name, spatial, temporal, context, gain=1.0, fault="none"):
        super().__init__(name, spatial, temporal, context)
        self.gain, self.fault = gain, fault
        self.reset_state()

    def reset_state(self):
        self.a = self.gain * self.zoh_coefficients()

    def current_coefficients(self):
        return self.a

    def process(self, w_update, y, w_predict, learn, t0, wind_speed):
        out = apply_coefficients(w_predict, self.a)
        # faults only in the chunk holding realisation 1, and only when asked by the
        # environment too (so a rerun without it resumes)
        if os.environ.get("PLUGIN_FAULT") and any(k[2] == 1 for k in self.ctx.keys) \\
                and t0 >= 16:
            if self.fault == "shape":
                return out[:, :1]
            if self.fault == "nan":
                out[3, 0] = float("nan")
            if self.fault == "inf":
                out[3, 0] = float("inf")
            if self.fault == "raise":
                raise ZeroDivisionError("division by zero")
            if self.fault == "dtype":
                return out.long()
            if self.fault == "exit":
                raise SystemExit(3)
        return out
'''


def _doc(*preds, **over):
    doc = json.loads(json.dumps(TINY))
    doc["predictors"] += list(preds)
    for key, val in over.items():
        sec, k = key.split("__")
        doc.setdefault(sec, {})[k] = val
    return doc


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    """A folder with plugmod.py and a YAML beside it; the module is not on sys.path."""
    (tmp_path / "plugmod.py").write_text(PLUGIN)
    monkeypatch.delitem(sys.modules, "plugmod", raising=False)
    monkeypatch.delenv("PLUGIN_FAULT", raising=False)
    yield tmp_path
    sys.modules.pop("plugmod", None)


def _yaml(folder, *preds, name="exp.yaml", **over):
    import yaml
    path = folder / name
    path.write_text(yaml.safe_dump(_doc(*preds, **over)))
    return str(path)


def _error(capsys):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


# -- module:Class from YAML ----------------------------------------------------------------------
def test_module_class_beside_the_yaml_runs_with_validated_parameters(plugin_dir, capsys):
    path = _yaml(plugin_dir, {"name": "half", "kind": "plugmod:Gain", "spatial": 1,
                              "gain": 0.5})
    out = plugin_dir / "out"
    assert main(["run", path, "--out", str(out)]) == 0
    ds = mcengine.open_dataset(str(out / "tiny.nc"))
    assert list(ds.predictor_kind.values) == ["analytic", "plugmod:Gain"]
    # a half-gain hold leaves half the phase: its residual RMS is well above the ideal's
    r = ds.rms_window_mean.values
    assert r[1] > 2 * r[0]
    assert ds.attrs["config"].count("gain: 0.5") == 1


HEAVY = """
from mcengine.predictors import Field, Predictor, apply_coefficients

class Heavy(Predictor):
    parameters = {"mib": Field("float", 1.0, "MiB of state per point and realisation", low=0.0)}

    def __init__(self, name, spatial, temporal, context, mib=1.0):
        super().__init__(name, spatial, temporal, context)
        self.reset_state()

    def reset_state(self):
        self.a = self.zoh_coefficients()

    def current_coefficients(self):
        return self.a

    def process(self, w_update, y, w_predict, learn, t0, wind_speed):
        return apply_coefficients(w_predict, self.a)

    @classmethod
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None):
        return int(points * realisations * params["mib"] * 2 ** 20)
"""


def test_plan_counts_a_plugins_declared_memory(plugin_dir, capsys, monkeypatch):
    """A plugin's memory_bytes enters the chunk size, and a realisation that cannot fit is
    refused up front naming the predictors' share."""
    (plugin_dir / "heavymod.py").write_text(HEAVY)
    monkeypatch.delitem(sys.modules, "heavymod", raising=False)
    base = build_plan(parse_config(_doc(), str(plugin_dir / "x.yaml")), memory=2 ** 30)
    light = {"name": "h", "kind": "heavymod:Heavy", "spatial": 1, "mib": 0.0}
    heavy = dict(light, mib=1.0)                 # 64 points: 64 MiB per realisation
    pl = build_plan(parse_config(_doc(light), str(plugin_dir / "x.yaml")), memory=2 ** 30)
    ph = build_plan(parse_config(_doc(heavy), str(plugin_dir / "x.yaml")), memory=2 ** 30)
    extra = ph.cases[0].resources.per_realisation - pl.cases[0].resources.per_realisation
    assert extra == 64 * 2 ** 20
    assert pl.cases[0].resources.per_realisation >= base.cases[0].resources.per_realisation
    path = _yaml(plugin_dir, dict(light, mib=2.0 ** 14))      # 1 TiB per realisation
    assert main(["validate", path]) == 2
    err = _error(capsys)
    assert "runtime.memory: expected room for one realisation" in err and "predictors" in err


@pytest.mark.slow
def test_a_dask_worker_imports_the_plugin_beside_the_yaml(plugin_dir):
    """Workers get the pickled case plan, not the YAML: they find plugmod.py by the plan's
    source folder, and compute what the serial run computes."""
    pytest.importorskip("distributed")
    entry = {"name": "half", "kind": "plugmod:Gain", "spatial": 1, "gain": 0.5}
    serial = _yaml(plugin_dir, entry, name="serial.yaml")
    dist = _yaml(plugin_dir, entry, name="dist.yaml",
                 runtime__distributed={"local_workers": 1})
    assert main(["run", serial, "--out", str(plugin_dir / "a")]) == 0
    assert main(["run", dist, "--out", str(plugin_dir / "b")]) == 0
    a = mcengine.open_dataset(str(plugin_dir / "a" / "tiny.nc"))
    b = mcengine.open_dataset(str(plugin_dir / "b" / "tiny.nc"))
    np.testing.assert_array_equal(a.residual_rms.values, b.residual_rms.values)


@pytest.mark.parametrize("entry, message", [
    ({"gian": 0.5}, "predictors[1].gian: unknown key; did you mean 'gain'? "
                    "(predictor 'p', kind plugmod:Gain)"),
    ({"gain": 3.0}, "predictors[1].gain: expected a gain in [0, 2], got 3"),
    ({"kind": "plugmod:Gian"}, "predictors[1].kind: module 'plugmod' has no class 'Gian'; "
                               "did you mean 'plugmod:Gain'?"),
    ({"kind": "plugmd:Gain"}, "predictors[1].kind: cannot import module 'plugmd' of "
                              "'plugmd:Gain' (ModuleNotFoundError: No module named 'plugmd') "
                              "(predictor 'p')"),
    ({"kind": "plugmod:os"}, "expected plugmod:os to be a class"),
    ({"kind": "rsl"}, "did you mean 'rls'?"),
])
def test_bad_plugin_configuration_is_one_line(plugin_dir, capsys, entry, message):
    path = _yaml(plugin_dir, {"name": "p", "kind": "plugmod:Gain", **entry})
    assert main(["validate", path]) == 2
    assert message in _error(capsys)


def test_plugin_module_that_fails_to_import_is_one_line(tmp_path, capsys, monkeypatch):
    (tmp_path / "broken.py").write_text("import numpy\nraise ImportError('needs libfoo')\n")
    monkeypatch.delitem(sys.modules, "broken", raising=False)
    path = _yaml(tmp_path, {"name": "b", "kind": "broken:Thing"})
    assert main(["validate", path]) == 2
    assert ("predictors[1].kind: cannot import module 'broken' of 'broken:Thing' "
            "(ImportError: needs libfoo) (predictor 'b')") in _error(capsys)


@pytest.mark.parametrize("fault, message", [
    ("shape", "process returned (64, 1), expected shape (64, 16) (B = R·S filters, k frames) "
              "at frames 16-31"),
    ("nan", "step_block returned NaN for frame 16 (realisation index 0 of the chunk); "
            "expected finite predictions"),
    ("inf", "step_block returned inf for frame 16"),
    ("raise", "step_block raised ZeroDivisionError: division by zero at frames 16-31"),
    # an integer result was once truncated silently (the mask product made it float again)
    ("dtype", "process returned dtype torch.int64, expected a floating-point Tensor at frames "
              "16-31"),
    ("exit", "step_block raised SystemExit: 3 at frames 16-31"),   # once a silent exit 3
])
def test_misbehaving_plugin_stops_with_one_line_and_keeps_finished_chunks(
        plugin_dir, capsys, monkeypatch, fault, message):
    path = _yaml(plugin_dir, {"name": "bad", "kind": "plugmod:Gain", "fault": fault},
                 ensemble__chunk=1)
    out = plugin_dir / "out"
    monkeypatch.setenv("PLUGIN_FAULT", "1")
    assert main(["run", path, "--out", str(out)]) == 2
    err = _error(capsys)
    assert err.startswith("mcengine: error: predictor 'bad' (plugmod:Gain): ") and message in err
    # realisation 0's chunk finished before realisation 1's failed: it is kept, and resumed
    assert "1 finished chunk(s) kept" in err
    assert len(os.listdir(out / "chunks")) == 1 and not (out / "tiny.nc").exists()
    monkeypatch.delenv("PLUGIN_FAULT")
    assert main(["run", path, "--out", str(out)]) == 0
    assert "ran 1 chunk(s)" in (out / "run.log").read_text()


def test_a_failure_in_the_first_chunk_leaves_nothing(plugin_dir, capsys, monkeypatch):
    path = _yaml(plugin_dir, {"name": "bad", "kind": "plugmod:Gain", "fault": "nan"})
    monkeypatch.setenv("PLUGIN_FAULT", "1")
    assert main(["run", path, "--out", str(plugin_dir / "out")]) == 2
    assert "NaN" in _error(capsys) and not (plugin_dir / "out").exists()


# -- the built-in path is the built-in --------------------------------------------------------
def test_module_class_path_of_rls_is_bit_identical_to_kind_rls():
    rls = {"spatial": 3, "temporal": 2, "forgetting": 0.99}
    ds = mcengine.run(_doc({"name": "a", "kind": "rls", **rls},
                           {"name": "b", "kind": "mcengine.predictors.rls:RLSPredictor",
                            **rls}))
    a, b = (ds.residual_rms.sel(predictor=p).values for p in "ab")
    assert np.isfinite(a[:, 2:]).all() and np.array_equal(a, b, equal_nan=True)
    assert list(ds.predictor_kind.values) == ["analytic", "rls", "rls"]
    # one configuration, spelled two ways
    one = parse_config(_doc({"name": "a", "kind": "rls"}))
    two = parse_config(_doc({"name": "a", "kind": "mcengine.predictors.rls:RLSPredictor"}))
    assert fingerprint(one) == fingerprint(two) and not plugin_identities(one)


# -- entry points ----------------------------------------------------------------------------
def test_entry_point_plugin_from_an_installed_package(tmp_path, monkeypatch):
    site = tmp_path / "site"
    (site / "gainplug").mkdir(parents=True)
    (site / "gainplug" / "__init__.py").write_text(PLUGIN)
    info = site / "gainplug-0.3.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: gainplug\nVersion: 0.3.1\n")
    (info / "top_level.txt").write_text("gainplug\n")
    (info / "entry_points.txt").write_text("[mcengine.predictors]\ngain = gainplug:Gain\n"
                                           "broken = gainplug:Nope\n")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.delenv("PLUGIN_FAULT", raising=False)
    cfg = parse_config(_doc({"name": "g", "kind": "gain", "spatial": 1, "gain": 0.0}))
    assert cfg.predictors[1].kind == "gain" and cfg.predictors[1].params["gain"] == 0.0
    assert plugin_identities(cfg)["g"]["class"] == "gainplug:Gain"
    assert plugin_identities(cfg)["g"]["version"] == "0.3"       # the class's own
    with pytest.raises(ConfigError, match=r"predictors\[1\]\.kind: cannot load the plugin "
                       r"'broken' registered as 'gainplug:Nope' \(AttributeError"):
        parse_config(_doc({"name": "x", "kind": "broken"}))
    with pytest.raises(ConfigError, match="did you mean 'gain'"):
        parse_config(_doc({"name": "x", "kind": "gian"}))
    ds = mcengine.run(cfg)
    # gain 0 predicts zero: the residual is the piston-removed phase itself, far above ideal
    assert float(ds.ratio_to_ideal.sel(predictor="g")) > 3
    sys.modules.pop("gainplug", None)


# -- fingerprint -----------------------------------------------------------------------------
def test_plugin_source_and_version_enter_the_fingerprint(plugin_dir):
    path = _yaml(plugin_dir, {"name": "g", "kind": "plugmod:Gain"})
    cfg = mcengine.load_config(path)
    before = fingerprint(cfg)
    ident = plugin_identities(cfg)["g"]
    assert ident["version"] == "0.3" and len(ident["source"]) == 16
    with open(plugin_dir / "plugmod.py", "a") as fh:
        fh.write("\n# an edit\n")
    assert fingerprint(cfg) != before
    # and a resume of a folder with a finished chunk refuses, naming where it differs
    out = plugin_dir / "out"
    from mcengine.runs import prepare_folder
    with open(plugin_dir / "plugmod.py", "w") as fh:
        fh.write(PLUGIN)
    assert main(["run", path, "--out", str(out)]) == 0
    with open(plugin_dir / "plugmod.py", "a") as fh:
        fh.write("\n# an edit\n")
    with pytest.raises(mcengine.InputError, match=r"differs at plugins\.g\.source"):
        prepare_folder(cfg, str(out))


# -- mcengine.run -----------------------------------------------------------------------------
def test_run_takes_classes_and_configured_entries_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    from mcengine.predictors import Predictor, apply_coefficients

    class Hold(Predictor):                      # defined in a function: not importable
        def reset_state(self):
            pass

        def current_coefficients(self):
            return self.zoh_coefficients()

        def process(self, w_update, y, w_predict, learn, t0, wind_speed):
            return apply_coefficients(w_predict, self.zoh_coefficients())

    ds = mcengine.run(TINY, predictors=[Hold, {"name": "hold3", "kind": Hold, "temporal": 3}])
    assert list(ds.predictor.values) == ["ideal", "Hold", "hold3"]
    assert os.listdir(tmp_path) == []
    r = ds.residual_rms.values
    # the zero-order hold two ways: bit for bit the same residuals, well above the ideal's
    assert np.array_equal(r[1], r[2], equal_nan=True)
    assert float(ds.ratio_to_ideal.sel(predictor="Hold")) > 1.3
    with pytest.raises(ConfigError, match=r"predictors\[1\]\.tempral: unknown key; did you "
                                          r"mean 'temporal'\?"):
        mcengine.run(TINY, predictors=[{"name": "x", "kind": Hold, "tempral": 3}])
    ds2 = mcengine.run(TINY, predictors=[Hold], out=tmp_path / "o", report=False)
    assert (tmp_path / "o" / "tiny.nc").exists()
    assert np.array_equal(ds2.residual_rms.values, r[:2], equal_nan=True)


def test_generators_are_per_realisation_and_per_predictor():
    from mcengine.predictors import PredictorContext, RLSPredictor
    from mcengine.turbulence import PhaseGrid

    def draws(name, keys):
        ctx = PredictorContext(grid=PhaseGrid(4, 0.5), realisations=len(keys), keys=keys)
        p = RLSPredictor(name, 1, 1, ctx)
        import torch
        return [torch.rand(3, generator=g) for g in p.generators()]

    a = draws("x", [(1, 0, 0), (1, 0, 1)])
    b = draws("x", [(1, 0, 1)])
    c = draws("y", [(1, 0, 1)])
    assert a[1].equal(b[0]) and not a[0].equal(a[1]) and not b[0].equal(c[0])


# -- the examples ------------------------------------------------------------------------------
@pytest.fixture
def examples_path(monkeypatch):
    monkeypatch.syspath_prepend(EXAMPLES)


def test_minimal_example_is_at_most_40_lines_and_learns(examples_path):
    """The forgetting LS closes most of the gap between the zero-order hold and the analytic
    optimum (measured on this case: ZOH 1.63 x the ideal's RMS, ForgettingLS 1.04 x over
    1 s) and does not depend on the block size."""
    with open(os.path.join(EXAMPLES, "minimal_predictor.py")) as fh:
        assert len(fh.read().splitlines()) <= 40
    from minimal_predictor import ForgettingLS
    preds = [{"name": "fls", "kind": ForgettingLS, "spatial": 3, "temporal": 2},
             {"name": "zoh", "kind": "analytic", "spatial": 1, "speed": 0.0}]
    ds = mcengine.run(TINY, predictors=preds, set=["analysis.window=[0.25, 0.4]"])
    ratio = {p: float(ds.ratio_to_ideal.sel(predictor=p)) for p in ("fls", "zoh")}
    assert 1.5 < ratio["zoh"] < 1.8 and 1.0 < ratio["fls"] < 1.15
    # blocks of 7 frames: the same up to the rounding of sums in another order, amplified by
    # the nearly singular first solves (17 pairs for 18 taps): measured 2.6e-7; using a later
    # frame of a chunk would show at the 1e-2 level
    one = mcengine.run(TINY, predictors=preds[:1], set=["runtime.block=7"])
    assert np.allclose(one.residual_rms.sel(predictor="fls"),
                       ds.residual_rms.sel(predictor="fls"), rtol=1e-5, atol=0, equal_nan=True)


@pytest.mark.slow
def test_eof_equals_reset_batch_lmmse_and_approaches_the_analytic_optimum(examples_path):
    """EOF without ridge solves the normal equations of the reset batch LMMSE on the same
    windows (history = train = window, retrain = reset_every), so the two agree to rounding;
    with a 2 s history on stationary turbulence it gets within 10 % of the analytic optimum's
    RMS, while the zero-order hold is 1.5-1.8 x above it (measured: EOF 1.050 x, ZOH 1.631 x)."""
    doc = _doc({"name": "zoh", "kind": "analytic", "spatial": 1, "speed": 0.0},
               {"name": "batch", "kind": "reset_batch", "spatial": 3, "temporal": 2,
                "train": 2.0, "reset_every": 0.3},
               {"name": "eof", "kind": "eof_predictor:EOFPredictor", "spatial": 3,
                "temporal": 2, "history": 2.0, "retrain": 0.3, "ridge": 1e-12},
               wind__duration=2.6, ensemble__realisations=3, ensemble__seed=3,
               analysis__window=[2.0, 2.6])
    ds = mcengine.run(doc)
    r = ds.residual_rms.sel(time=slice(2.0, None))
    eof, batch = r.sel(predictor="eof"), r.sel(predictor="batch")
    assert float(abs(eof - batch).max() / batch.mean()) < 1e-8     # measured 1.2e-11
    ratio = {p: float(ds.ratio_to_ideal.sel(predictor=p)) for p in ("zoh", "eof")}
    assert 1.5 < ratio["zoh"] < 1.8                       # the analytic margin to be won
    assert 0.99 < ratio["eof"] < 1.10


def test_eof_does_not_depend_on_the_block_size_and_retrains(examples_path):
    """Chunks are cut at every window start and solve: block 1 and block 16 agree (no use of
    later rows of a chunk), and the model is solved history/retrain-wise."""
    from eof_predictor import EOFPredictor
    e = {"name": "eof", "kind": EOFPredictor, "spatial": 3, "temporal": 2, "history": 0.05,
         "retrain": 0.02, "ridge": 1e-3}
    one = mcengine.run(TINY, predictors=[e], set=["runtime.block=1", "wind.duration=0.12"])
    many = mcengine.run(TINY, predictors=[e], set=["runtime.block=16", "wind.duration=0.12"])
    a, b = (d.residual_rms.sel(predictor="eof").values for d in (one, many))
    assert np.allclose(a, b, rtol=1e-10, atol=0, equal_nan=True)
    assert EOFPredictor.memory_bytes(64, 2, 18, 8, {"history": 0.05, "retrain": 0.02}) == \
        64 * 2 * 18 * 8 + 3 * 64 * 2 * (18 * 18 + 18) * 8


def test_eof_boundaries_and_solves(examples_path):
    from eof_predictor import EOFPredictor
    from mcengine.predictors import PredictorContext
    from mcengine.turbulence import PhaseGrid
    import torch

    ctx = PredictorContext(grid=PhaseGrid(4, 0.5), realisations=1, dt=1e-3)
    p = EOFPredictor("e", 1, 2, ctx, history=0.010, retrain=0.004)
    assert p.boundaries(0, 20) == [4, 8, 12, 16, 10, 14, 18]
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        p.step_block(torch.randn(1, 10, 4, 4, generator=g, dtype=torch.float64))
    # solves at frames 10, 14, …, 30 (t = 30 frames seen)
    assert p.t == 30 and p.solves == 6
    p.reset()
    assert p.t == 0 and p.solves == 0 and torch.equal(p.a, p.zoh_coefficients())


def test_example_yamls_validate(capsys):
    for name in ("eof.yaml", "eof_jump.yaml"):
        assert main(["validate", os.path.join(EXAMPLES, name)]) == 0
    assert "7 predictor(s)" in capsys.readouterr().out


# -- the notebook ----------------------------------------------------------------------------
@pytest.mark.slow
def test_plugins_notebook_runs(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    # the kernel imports this checkout's mcengine, whatever is installed
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [os.path.abspath(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    monkeypatch.delenv("MPLBACKEND", raising=False)
    nb = nbformat.read(os.path.join(ROOT, "experiments", "notebooks", "plugins.ipynb"),
                       as_version=4)
    nbclient.NotebookClient(nb, timeout=180, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs)
    assert os.listdir(tmp_path) == []          # mcengine.run wrote nothing
