"""What the engine promises every predictor and demands of a plugin: inputs that no predictor
can change for the others, the documented protocol (optional members optional), one line and
nothing half-written on any plugin failure, and ``validate`` refusing what ``run`` would."""
import json
import os
import sys

import numpy as np
import pytest
import yaml

import mcengine
from mcengine.cli import main

# 8 x 8 points, 0.2 s: every refusal below comes from the real engine in a second or two.
TINY = {"name": "tiny", "system": {"n": 8, "noise_ratio": 0.02},
        "wind": {"model": "constant", "speed": 10.0, "duration": 0.2},
        "ensemble": {"realisations": 2, "seed": 5},
        "predictors": [{"name": "forgetting", "kind": "rls", "spatial": 3, "temporal": 2,
                        "forgetting": 0.99},
                       {"name": "classical", "kind": "classical", "train": 0.05}],
        "outputs": {"figures": False},
        # the forgetting filter's start-up (0.25 s) outlasts this run: a window of its own
        "analysis": {"window": [0.05, 0.2]},
        "runtime": {"threads": 1, "progress": False, "block": 16}}   # the frames named below

# Hostile and broken plugins. ``FROM`` is the first frame at which a late one misbehaves: after
# the few frames validate tries, so only the run itself meets it.
PLUGINS = '''
import torch
from mcengine.predictors import Field, Predictor, apply_coefficients

FROM = 16
FAULT = {"fault": Field("str", "none", "a misdeed's name")}


class Hold(Predictor):
    """The zero-order hold through the Predictor hooks; ``fault`` picks a misdeed."""
    parameters = FAULT

    def __init__(self, name, spatial, temporal, context, fault="none"):
        super().__init__(name, spatial, temporal, context)
        self.fault = fault
        self.reset_state()

    def reset_state(self):
        self.a = self.zoh_coefficients()

    def current_coefficients(self):
        return self.a

    def process(self, w_update, y, w_predict, learn, t0, wind_speed):
        out = apply_coefficients(w_predict, self.a)
        if self.fault == "regressors":
            w_update.mul_(2.0)              # the block shared with 'forgetting' (s3t2)
        if self.fault == "wind" and wind_speed is not None:
            wind_speed.add_(1.0)
        if self.fault == "late_regressors" and t0 >= FROM:
            w_predict.zero_()
        return out


class Bare:
    """The documented minimum: no Predictor base, no extra_outputs, coefficients, reset."""
    parameters = FAULT

    def __init__(self, name, spatial, temporal, context, fault="none"):
        self.fault = fault
        self.t = 0

    def step_block(self, M, wind_speed=None):
        k = M.shape[1]
        t0, self.t = self.t, self.t + k
        if self.fault == "measurement":
            M.mul_(0.5)                         # every later predictor would see half
        if self.fault == "late_measurement" and t0 >= FROM:
            M[:, 0] = 0.0
        if self.fault == "shape":
            return M[:, :, 0]
        if self.fault == "late_raise" and t0 >= FROM:
            raise ZeroDivisionError("division by zero")
        return M.clone()


class BadExtras(Bare):
    def extra_outputs(self):
        return [1.0, 2.0]


class BadWind(Bare):
    def observe_wind(self, speed, direction, fractions=None, L0=None):
        return {}["direction"]


class Boom(Bare):
    def __init__(self, name, spatial, temporal, context, fault="none"):
        raise RuntimeError("no licence for this predictor")


class BadMemory(Bare):
    @classmethod
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None):
        return params["missing"]
'''


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """A folder with hostile.py and experiments beside it; the module is not on sys.path."""
    (tmp_path / "hostile.py").write_text(PLUGINS)
    monkeypatch.delitem(sys.modules, "hostile", raising=False)
    yield tmp_path
    sys.modules.pop("hostile", None)


def _yaml(folder, *preds, name="exp.yaml", **over):
    doc = json.loads(json.dumps(TINY))
    doc["predictors"] = [dict(p) for p in preds] + doc["predictors"]
    for key, val in over.items():
        sec, k = key.split("__")
        doc.setdefault(sec, {})[k] = val
    path = folder / name
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def _error(capsys):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


# -- 1. a predictor cannot change what the others see ---------------------------------------
@pytest.mark.parametrize("entry, what", [
    # (a) the regressor block shared by predictors of the same orders
    ({"kind": "hostile:Hold", "spatial": 3, "temporal": 2, "fault": "regressors"},
     "modified the regressors (process's w_update, w_predict) in place at frames 0-"),
    # (b) the measurements handed to a step_block-only plugin
    ({"kind": "hostile:Bare", "fault": "measurement"},
     "modified the measurements M in place at frames 0-"),
    ({"kind": "hostile:Hold", "spatial": 1, "fault": "wind"},
     "modified the wind speed in place at frames 0-"),
])
def test_a_plugin_that_writes_into_its_inputs_is_refused_by_validate_and_run(
        folder, capsys, entry, what):
    """Placed first, each of these changed the later predictors' numbers silently (exit 0);
    now validate and run both refuse it in one line naming it, and nothing is written."""
    path = _yaml(folder, {"name": "evil", **entry})
    prefix = f"mcengine: error: predictor 'evil' ({entry['kind']}): {what}"
    assert main(["validate", path]) == 2
    err = _error(capsys)
    assert err.startswith(prefix) and "read-only" in err and "M = M.clone()" in err
    out = folder / "out"
    assert main(["run", path, "--out", str(out)]) == 2
    assert _error(capsys).startswith(prefix)
    assert not out.exists()


@pytest.mark.parametrize("fault, what", [
    ("late_regressors", "modified the regressors (process's w_update, w_predict) in place at "
                        "frames 16-31"),
    ("late_measurement", "modified the measurements M in place at frames 16-31"),
])
def test_a_write_into_the_inputs_during_the_run_stops_it(folder, capsys, fault, what):
    """Misbehaving only from frame 16 on, past what validate tries: the run itself refuses
    it, in one line, and leaves no folder."""
    kind = "hostile:Hold" if fault == "late_regressors" else "hostile:Bare"
    path = _yaml(folder, {"name": "evil", "kind": kind, "spatial": 3, "temporal": 2,
                          "fault": fault})
    assert main(["validate", path]) == 0
    capsys.readouterr()
    out = folder / "out"
    assert main(["run", path, "--out", str(out)]) == 2
    assert _error(capsys) == f"mcengine: error: predictor 'evil' ({kind}): {what}; the " \
        "inputs a predictor is handed are read-only (the other predictors see the same " \
        "tensors): work on a copy, e.g. M = M.clone() (docs/predictors.md)"
    assert not out.exists()


def test_every_built_in_kind_leaves_its_inputs_alone(monkeypatch):
    """Every built-in kind through the engine with the check on: several share a regressor
    block (s3t2), the direction wanders (the oracle observes the wind), snapshots read the
    coefficients; the check runs for every predictor and block and finds nothing."""
    from mcengine import engine
    from mcengine.config import PREDICTOR_KINDS, parse_config
    from mcengine.plan import build_plan

    orders = {"classical": (1, 1), "hold": (1, 1), "integrator": (1, 1)}
    extra = {"analytic": {"speed": 10.0}, "batch": {"train": 0.05},
             "reset_batch": {"train": 0.05, "reset_every": 0.03},
             "integrator": {"train": 0.05}}
    preds = [{"name": kind, "kind": kind, "spatial": orders.get(kind, (3, 2))[0],
              "temporal": orders.get(kind, (3, 2))[1], **extra.get(kind, {})}
             # the s1t1 group first: its shared block is gone before pooled and scheduled run
             for kind in sorted(PREDICTOR_KINDS, key=lambda k: orders.get(k) != (1, 1))]
    doc = dict(json.loads(json.dumps(TINY)), predictors=preds)
    doc["wind"].update(direction_model="wander", direction_std=20.0, direction_tau=0.05)
    doc["outputs"]["snapshots"] = [0.1]
    doc["atmosphere"] = {"statistics": "theory"}
    case = build_plan(parse_config(doc)).cases[0]
    seen = []
    check = engine._ReadOnly.check

    def counting(named, before, pred, entry, t0, t1):
        seen.append((entry.name, tuple(what for what, _ in named)))
        return check(named, before, pred, entry, t0, t1)

    monkeypatch.setattr(engine._ReadOnly, "check", staticmethod(counting))
    out = engine.run_chunk(case, [0, 1])
    assert np.isfinite(out["residual_rms"][:, :, 2:]).all()
    blocks = len(engine.frame_blocks(case.frames, case.config.runtime.block,
                                     case.snapshot_frames))
    assert sorted({name for name, _ in seen}) == sorted(PREDICTOR_KINDS)
    assert len(seen) == blocks * len(PREDICTOR_KINDS)
    # the measurements, the wind speed and direction are watched for each; the s1t1 group's
    # shared block for each member (pooled and scheduled build their own point-major layout,
    # the batch kinds learn and predict from the frames, the compiled RLS reads its
    # regressors from the frames, which leaves the analytic alone at s3t2)
    assert all({"the measurements M", "the wind speed", "the wind direction"} <= set(whats)
               for _, whats in seen)
    import torch
    from mcengine.predictors.ckernel import rls_frames_kernel
    group = {"hold", "integrator"}
    if rls_frames_kernel(18, torch.float64) is None:        # the torch RLS takes the block
        group |= {"rls", "analytic"}
    handed = {name for name, whats in seen if engine._REGRESSORS in whats}
    assert handed == group
    # the batch kinds and the ideal are never handed one (they work from the frames; they
    # watch the group's while it is alive)
    from mcengine.predictors import PREDICTORS
    assert not any(PREDICTORS[k].shares_regressors for k in ("batch", "reset_batch",
                                                                "classical", "ideal"))


def test_the_check_costs_no_numbers():
    """The read-only check changes no residual: the same run, bit for bit, with the check
    disabled."""
    from mcengine import engine
    from mcengine.config import parse_config
    from mcengine.plan import build_plan

    case = build_plan(parse_config(TINY)).cases[0]
    on = engine.run_chunk(case, [0, 1])["residual_rms"]
    start, check = engine._ReadOnly.start, engine._ReadOnly.check
    try:
        engine._ReadOnly.start = lambda self, extra=(): ([], [])
        engine._ReadOnly.check = staticmethod(lambda *a: None)
        off = engine.run_chunk(case, [0, 1])["residual_rms"]
    finally:
        engine._ReadOnly.start, engine._ReadOnly.check = start, check
    assert np.array_equal(on, off, equal_nan=True)


# -- 2. the protocol as documented ------------------------------------------------------------
def test_a_bare_step_block_class_runs_without_the_optional_members(folder, capsys):
    """Not derived from Predictor, no extra_outputs, coefficients, reset or observe_wind:
    it runs (it once crashed with an AttributeError traceback and left .lock, config.yaml and
    run.json behind); its coefficient snapshots are NaN, the others' are kept."""
    path = _yaml(folder, {"name": "bare", "kind": "hostile:Bare"},
                 outputs__snapshots=[0.1],
                 wind__direction_model="wander")
    out = folder / "out"
    assert main(["run", path, "--out", str(out)]) == 0
    ds = mcengine.open_dataset(str(out / "tiny.nc"))
    assert list(ds.predictor.values) == ["bare", "forgetting", "classical"]
    assert np.isnan(ds["coefficients_bare"].values).all()
    assert np.isfinite(ds["coefficients_forgetting"].values).all()
    # its prediction is the zero-order hold: finite residuals from the delay on
    assert np.isfinite(ds.residual_rms.sel(predictor="bare").values[:, 2:]).all()


@pytest.mark.parametrize("kind, message", [
    ("hostile:BadExtras", "predictor 'bare' (hostile:BadExtras): extra_outputs returned list, "
                          "expected a dict name -> Tensor (R, k) = (2, 2) at frames 0-1"),
    ("hostile:BadMemory", "predictor 'bare' (hostile:BadMemory): memory_bytes(points=64, "
                          "realisations=0, ...) raised KeyError: 'missing'; expected a number "
                          "of bytes"),
])
def test_a_broken_optional_member_is_one_line(folder, capsys, kind, message):
    path = _yaml(folder, {"name": "bare", "kind": kind})
    for argv in (["validate", path], ["run", path, "--out", str(folder / "out")]):
        assert main(argv) == 2
        assert _error(capsys) == f"mcengine: error: {message}"
    assert not (folder / "out").exists()


def test_observe_wind_runs_in_the_guard(folder, capsys):
    """Called only when the direction varies; it once raised a traceback past the guard."""
    path = _yaml(folder, {"name": "w", "kind": "hostile:BadWind"},
                 wind__direction_model="wander")
    assert main(["validate", path]) == 2
    assert _error(capsys) == ("mcengine: error: predictor 'w' (hostile:BadWind): observe_wind "
                              "raised KeyError: 'direction' at frames 0-1")
    assert main(["validate", _yaml(folder, {"name": "w", "kind": "hostile:BadWind"})]) == 0


def test_a_failed_run_leaves_an_existing_folder_reusable_after_the_plugin_changes(
        folder, capsys):
    """A plugin failing in the first chunk of a run into an existing folder: one line, exit
    2, no chunk and no dataset, the lock released; the fixed plugin (a changed source, so a
    changed fingerprint) then runs into the same folder, which holds no finished work."""
    path = _yaml(folder, {"name": "bare", "kind": "hostile:Bare", "fault": "late_raise"})
    out = folder / "out"
    out.mkdir()
    assert main(["run", path, "--out", str(out)]) == 2
    assert _error(capsys) == ("mcengine: error: predictor 'bare' (hostile:Bare): step_block "
                              "raised ZeroDivisionError: division by zero at frames 16-31")
    assert os.listdir(out / "chunks") == [] and not list(out.glob("*.nc"))
    # fixed: the same class, a different source
    (folder / "hostile.py").write_text(PLUGINS.replace("FROM = 16", "FROM = 10 ** 9"))
    sys.modules.pop("hostile", None)
    assert main(["run", path, "--out", str(out)]) == 0        # takes the lock again
    assert (out / "tiny.nc").exists() and len(os.listdir(out / "chunks")) == 1
    # with a finished chunk the folder is that configuration's: a change is refused
    (folder / "hostile.py").write_text(PLUGINS)
    sys.modules.pop("hostile", None)
    capsys.readouterr()
    assert main(["run", path, "--out", str(out)]) == 2
    assert "differs at plugins.bare.source" in _error(capsys)


def test_an_unexpected_failure_before_the_first_chunk_leaves_no_folder(folder, monkeypatch):
    """Whatever stops a run before its first chunk (here a stand-in for a bug), the folder it
    created goes: no .lock, config.yaml or run.json left behind."""
    from mcengine import engine

    def bug(self):
        raise RuntimeError("a bug")

    monkeypatch.setattr(engine._Records, "arrays", bug)
    path = _yaml(folder, {"name": "bare", "kind": "hostile:Bare"})
    with pytest.raises(RuntimeError, match="a bug"):
        main(["run", path, "--out", str(folder / "out")])
    assert not (folder / "out").exists()


# -- 3. validate refuses what run would --------------------------------------------------------
@pytest.mark.parametrize("kind, message", [
    ("hostile:Boom", "predictor 'p' (hostile:Boom): failed to build (RuntimeError: no licence "
                     "for this predictor)"),
    ("hostile:Bare", "predictor 'p' (hostile:Bare): step_block returned shape (2, 2, 8), "
                     "expected (2, 2, 8, 8) (R, k, n, n) at frames 0-1"),
])
def test_validate_builds_and_steps_every_plugin(folder, capsys, kind, message):
    """A constructor that raises and an output of the wrong shape: validate said valid and
    run failed; now both refuse them, with the same line, before any folder exists."""
    path = _yaml(folder, {"name": "p", "kind": kind, "fault": "shape"})
    assert main(["validate", path]) == 2
    assert _error(capsys) == f"mcengine: error: {message}"
    assert main(["plan", path]) == 2
    assert _error(capsys) == f"mcengine: error: {message}"
    assert main(["run", path, "--out", str(folder / "out")]) == 2
    assert _error(capsys) == f"mcengine: error: {message}"
    assert not (folder / "out").exists()


def test_validate_tries_every_case_of_a_sweep(folder, capsys):
    """The trial runs per case: a plugin that fails only at L0 = 80 m (the second case of a
    sweep) is refused."""
    (folder / "picky.py").write_text(
        "class Picky:\n"
        "    def __init__(self, name, spatial, temporal, context):\n"
        "        if context.L0 > 50:\n"
        "            raise ValueError('an outer scale above 50 m is not supported')\n"
        "    def step_block(self, M, wind_speed=None):\n"
        "        return M.clone()\n")
    sys.modules.pop("picky", None)
    path = _yaml(folder, {"name": "p", "kind": "picky:Picky"}, atmosphere__L0=[24.0, 80.0])
    try:
        assert main(["validate", path]) == 2
    finally:
        sys.modules.pop("picky", None)
    assert _error(capsys) == ("mcengine: error: predictor 'p' (picky:Picky): failed to build "
                              "(ValueError: an outer scale above 50 m is not supported)")


def test_the_shared_grid_cannot_be_written():
    """Every predictor's context holds the engine's own PhaseGrid: a predictor writing into its
    mask or coordinates would change which points everyone is scored on."""
    from mcengine.turbulence import PhaseGrid

    g = PhaseGrid(n=6, pitch=0.5, aperture="circular")
    for a in (g.mask, *g.coords):
        with pytest.raises(ValueError, match="read-only"):
            a[0, 0] = 1
