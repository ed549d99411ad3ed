"""The run plan (mcengine.plan): every accepted experiment runs correctly or is refused up front
with one line and no folder; validate refuses what run refuses; chunks fit the memory budget;
guard rails warn and record; library calls leave process-wide settings alone."""
import os
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from mcengine.cli import main
from mcengine.config import load_config, parse_config
from mcengine.plan import build_plan

TINY = """\
name: tiny
system: {n: 8, delay: 2}
wind: {model: constant, speed: 10.0, duration: 0.05}
ensemble: {realisations: 2, seed: 3}
predictors:
  - {name: classical, kind: classical, spatial: 1, temporal: 1, train: 0.01}
  - {name: ideal, kind: ideal, spatial: 3, temporal: 1, speed_step: 0.5}
runtime: {threads: 1, progress: false}
"""


def _cli(argv, capsys):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _write(tmp_path, text, name="exp.yaml"):
    f = tmp_path / name
    f.write_text(text)
    return f


def _refused_everywhere(f, tmp_path, capsys, needle, extra=()):
    """validate, plan and run all exit 2 with the same single line; run leaves no folder."""
    out = tmp_path / "out"
    lines = set()
    for argv in (["validate", str(f)], ["plan", str(f)], ["run", str(f), "--out", str(out)]):
        rc, _, err = _cli(argv + list(extra), capsys)
        got = err.strip().splitlines()
        assert rc == 2 and len(got) == 1 and got[0].startswith("mcengine: error: "), err
        assert needle in got[0], got[0]
        lines.add(got[0])
    assert len(lines) == 1, lines
    assert not out.exists()


def test_still_wind_is_a_static_screen(tmp_path, capsys):
    """0 m/s, no noise: the phase never changes, so the zero-order hold, the trained
    classical and the ideal (the analytic predictor at 0 m/s: own tap 1) all predict it
    exactly; residuals are 0 to rounding from the first predicted frame on."""
    f = _write(tmp_path, TINY.replace("speed: 10.0", "speed: 0")
               .replace("delay: 2}", "delay: 2, noise_ratio: 0.0}"))
    out = tmp_path / "out"
    rc, _, err = _cli(["run", str(f), "--out", str(out)], capsys)
    assert rc == 0, err
    from mcengine import open_dataset

    ds = open_dataset(str(out / "tiny.nc"))
    rms = ds["residual_rms"].values                    # (P, R, T)
    assert np.isnan(rms[..., :2]).all()                # the first d frames have no prediction
    assert np.nanmax(np.abs(rms[..., 2:])) < 1e-6, np.nanmax(rms[..., 2:])
    assert float(ds["wind_speed"].max()) == 0.0


def test_huge_grid_is_refused_up_front_in_one_line(tmp_path, capsys):
    f = _write(tmp_path, TINY.replace("n: 8", "n: 20000"))
    t0 = time.perf_counter()
    _refused_everywhere(f, tmp_path, capsys, "runtime.memory: expected room for one realisation")
    assert time.perf_counter() - t0 < 60


def test_big_ensemble_is_chunked_to_the_budget():
    """74 x 74, 1000 realisations, 60 s: chunks of the size that fits, every realisation once,
    in order, each keyed (seed, case, r); only planned, not run."""
    doc = {"name": "big", "system": {"n": 74},
           "wind": {"model": "constant", "speed": 12.0, "duration": 60.0},
           "ensemble": {"realisations": 1000, "seed": 5},
           "predictors": [{"name": "b", "kind": "batch", "spatial": 3, "temporal": 5},
                          {"name": "f", "kind": "rls", "spatial": 3, "temporal": 5,
                           "forgetting": 0.999},
                          {"name": "i", "kind": "ideal", "spatial": 3, "temporal": 5}],
           "runtime": {"memory": 8.0}}
    plan = build_plan(parse_config(doc))
    budget = 8 * 2 ** 30
    (case,) = plan.cases
    assert plan.memory == budget and case.frames == 60000
    assert 10 < len(case.chunks) < 1000
    assert case.resources.chunk_peak <= budget
    # the largest chunk that fits: one more realisation would not
    size = len(case.chunks[0].realisations)
    assert case.resources.peak(size + 1) > budget
    reals = [r for c in case.chunks for r in c.realisations]
    assert reals == list(range(1000))
    assert all(k == (5, 0, r) for c in case.chunks for r, k in zip(c.realisations, c.keys))
    # the strip alone: n (duration v_max + n pitch + 2 L0) / h float32 values per realisation
    strip = 74 * (60 * 12 + 74 * 0.5 + 48) / 1e-3 * 4
    assert 0.9 < case.resources.parts["strip"] / strip < 1.1
    assert "estimated peak memory" in plan.describe()


def test_explicit_chunk_that_does_not_fit_is_refused():
    doc = {"name": "big", "system": {"n": 74},
           "wind": {"model": "constant", "speed": 12.0, "duration": 60.0},
           "ensemble": {"realisations": 100, "chunk": 100},
           "predictors": [{"name": "f", "kind": "rls", "spatial": 3, "temporal": 5}],
           "runtime": {"memory": 8.0}}
    with pytest.raises(Exception, match=r"^ensemble.chunk: expected a chunk that fits"):
        build_plan(parse_config(doc))


def test_fast_wind_extends_the_table_warns_and_records_it(tmp_path, capsys):
    """200 m/s: the ideal's table follows the wind (null max_speed), the run warns about the
    speed and the noise, and the dataset records both; the ideal stays the ideal (ratio 1)."""
    f = _write(tmp_path, TINY.replace("speed: 10.0", "speed: 200.0")
               .replace("delay: 2}", "delay: 2, noise_ratio: 1.0e9}"))
    plan = build_plan(load_config(f))
    assert plan.cases[0].max_speed == 200.0
    assert plan.cases[0].tables["ideal"][1] >= 200.0
    assert plan.cases[0].config.predictors[1].params["max_speed"] >= 200.0
    out = tmp_path / "out"
    rc, _, err = _cli(["run", str(f), "--out", str(out)], capsys)
    assert rc == 0, err
    warn = [x for x in err.splitlines() if x.startswith("mcengine: warning: ")]
    assert len(warn) == 2 and "200 m/s" in warn[0] and "noise variance" in warn[1], err
    from mcengine import open_dataset

    ds = open_dataset(str(out / "tiny.nc"))
    assert ds.attrs["warnings"].splitlines() == [w[len("mcengine: warning: "):] for w in warn]


def test_short_table_is_refused(tmp_path, capsys):
    f = _write(tmp_path, TINY.replace("speed: 10.0", "speed: 30.0")
               .replace("speed_step: 0.5}", "speed_step: 0.5, max_speed: 25}"))
    _refused_everywhere(f, tmp_path, capsys, "predictors[1].max_speed: expected a table end of "
                                             "at least the highest wind speed, 30 m/s")


def test_highest_speed_of_a_stochastic_wind_is_the_series_maximum():
    doc = {"name": "a", "system": {"n": 8},
           "wind": {"model": "artfima", "mean": 10.0, "std": 3.0, "duration": 0.2},
           "ensemble": {"realisations": 3, "seed": 2},
           "predictors": [{"name": "i", "kind": "ideal", "spatial": 1, "temporal": 1}]}
    cfg = parse_config(doc)
    plan = build_plan(cfg)
    from mcengine.wind import wind_series

    v = wind_series(cfg.wind, loop_rate=1000.0, n_frames=200,
                    keys=[(2, 0, r) for r in range(3)])
    assert plan.cases[0].max_speed == pytest.approx(float(v.max()), rel=0, abs=1e-12)


@pytest.mark.parametrize("change,needle", [
    (("train: 0.01", "train: 0.08"), "predictors[0].train: expected a training shorter than "
                                     "the run (0.05 s)"),
    (("runtime:", "analysis: {window: [0.06, 0.1]}\nruntime:"),
     "analysis.window: expected a window that overlaps the run"),
])
def test_empty_analysis_window_is_refused(change, needle, tmp_path, capsys):
    f = _write(tmp_path, TINY.replace(*change))
    _refused_everywhere(f, tmp_path, capsys, needle)


def test_relative_wind_file_is_relative_to_the_yaml(tmp_path, capsys, monkeypatch):
    """From another folder holding a different wind.csv, the YAML's own file is used; when it
    is missing, validate refuses exactly as run does."""
    exp, elsewhere = tmp_path / "exp", tmp_path / "elsewhere"
    exp.mkdir()
    elsewhere.mkdir()
    t = np.arange(0, 2.0, 0.05)
    for folder, speed in ((exp, 7.0), (elsewhere, 19.0)):
        (folder / "wind.csv").write_text("time,speed\n" + "\n".join(
            f"{a:.3f},{speed}" for a in t) + "\n")
    text = TINY.replace("{model: constant, speed: 10.0, duration: 0.05}",
                        "{model: measured, file: wind.csv, section: 0.05, separation: 0.1, filter: false}")
    f = _write(exp, text)
    monkeypatch.chdir(elsewhere)
    cfg = load_config(f)
    assert cfg.wind.file == str(exp / "wind.csv")
    assert build_plan(cfg).cases[0].max_speed == pytest.approx(7.0)
    (exp / "wind.csv").unlink()
    _refused_everywhere(f, tmp_path, capsys, "wind.file: expected an existing CSV or netCDF")


def test_plan_command_prints_cases_frames_chunks_memory_and_time(tmp_path, capsys):
    f = _write(tmp_path, TINY + "atmosphere: {L0: [24, 80]}\n")
    rc, out, err = _cli(["plan", str(f)], capsys)
    assert rc == 0, err
    assert "2 case(s)" in out and "case 1 (L0=80.0)" in out and "50 frames" in out
    assert "chunk(s) of 2" in out and "estimated peak memory" in out and "wall time" in out
    rc, out, _ = _cli(["validate", str(f)], capsys)
    assert rc == 0 and "valid (2 case(s)" in out and "peak" in out


def test_out_is_named_when_the_user_typed_it(tmp_path, capsys):
    f = _write(tmp_path, TINY)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc, _, err = _cli(["run", str(f), "--out", str(blocker)], capsys)
    assert rc == 2 and err.startswith("mcengine: error: --out: expected a folder"), err


def test_smoke_honours_out_and_outputs_dir():
    from mcengine.runs import output_dir

    cfg = parse_config({"name": "s", "outputs": {"dir": "results/s"}, "runtime": {"smoke": True},
                        "predictors": [{"name": "p", "kind": "rls"}]})
    assert output_dir(cfg, "mine") == "mine"
    assert output_dir(cfg) == os.path.normpath("results/s") + "-smoke"
    plain = parse_config({"name": "s", "predictors": [{"name": "p", "kind": "rls"}]})
    assert output_dir(plain) == os.path.join("outputs", "s")


def test_run_experiment_leaves_threads_and_matplotlib_backend_alone(tmp_path):
    """A notebook's settings survive a run and its report: torch's thread count (the chunk
    runs with runtime.threads and gives it back) and matplotlib's backend (pdf here: any
    backend but the Agg the CLI picks)."""
    import matplotlib
    import yaml

    from mcengine import run_experiment
    from mcengine.plots import make_report

    cfg = parse_config({**yaml.safe_load(TINY), "runtime": {"threads": 1, "progress": False}})
    threads, backend = torch.get_num_threads(), matplotlib.get_backend()
    torch.set_num_threads(threads + 1)
    matplotlib.use("pdf")
    try:
        ds, _ = run_experiment(cfg, str(tmp_path / "out"))
        make_report(ds, str(tmp_path / "out"))
        assert torch.get_num_threads() == threads + 1
        assert matplotlib.get_backend() == "pdf"
    finally:
        torch.set_num_threads(threads)
        matplotlib.use(backend)


def test_progress_lines_with_eta_without_a_terminal(tmp_path, capsys, monkeypatch):
    from mcengine import run_experiment
    from mcengine.runs import run as ensemble

    monkeypatch.setattr(ensemble._Progress, "EVERY", 0.0)
    import yaml

    cfg = parse_config({**yaml.safe_load(TINY), "runtime": {"threads": 1, "progress": True}})
    run_experiment(cfg, str(tmp_path / "out"))
    err = capsys.readouterr().err
    assert "mcengine: estimated peak memory" in err
    assert any("ETA" in line for line in err.splitlines()), err
    log = (tmp_path / "out" / "run.log").read_text()
    assert "ETA" in log and "ran 1 chunk(s)" in log


# The peak is VmHWM (the high-water mark of this process's own address space), not
# ru_maxrss: Linux carries the parent's high-water mark into the child's ru_maxrss across
# fork/vfork + exec, so under a pytest process that had grown to 2.4 GB the "fresh" child
# reported 2.4 GB for a 1.3 GB chunk.
_MEASURE = """
import json, sys
from mcengine._alloc import keep_freed_memory
from mcengine.config import parse_config
from mcengine.engine import run_chunk
from mcengine.plan import build_plan
keep_freed_memory()
case = build_plan(parse_config(json.loads(sys.argv[1]))).cases[0]
run_chunk(case, tuple(range(case.config.ensemble.realisations)))
hwm = next(int(ln.split()[1]) for ln in open("/proc/self/status") if ln.startswith("VmHWM:"))
print(hwm * 1024, case.resources.chunk_peak)
"""

_CHUNKS = {
    # regressor blocks, batch moments and RLS states dominate
    "s3t5 batch + RLS, 48 x 48": {
        "name": "m", "system": {"n": 48},
        "wind": {"model": "constant", "speed": 10.0, "duration": 0.06},
        "ensemble": {"realisations": 3},
        "predictors": [{"name": "b", "kind": "batch", "spatial": 3, "temporal": 5,
                        "train": 0.03},
                       {"name": "f", "kind": "rls", "spatial": 3, "temporal": 5}],
        "analysis": {"window": [0.03, 0.06]},      # the RLS start-up is longer than the run
        "runtime": {"threads": 1, "progress": False, "kernel": "torch"}},
    # the strip's spectrum dominates: 8 s at 25 m/s with an 80 m outer scale
    "long strip, 16 x 16": {
        "name": "s", "system": {"n": 16}, "atmosphere": {"L0": 80.0},
        "wind": {"model": "constant", "speed": 25.0, "duration": 8.0},
        "ensemble": {"realisations": 1},
        "predictors": [{"name": "c", "kind": "classical", "spatial": 1, "temporal": 1}],
        "runtime": {"threads": 1, "progress": False, "block": 64}},
    # the wind-frame sums' fields dominate: three constant oblique layers, 8 realisations
    "wind-frame sums, 3 layers, 74 x 74": {
        "name": "w", "system": {"n": 74},
        "atmosphere": {"layers": [
            {"fraction": 0.5, "wind": {"model": "constant", "speed": 12.0, "direction": 10.0}},
            {"fraction": 0.3, "wind": {"model": "constant", "speed": 8.0, "direction": 60.0}},
            {"fraction": 0.2, "wind": {"model": "constant", "speed": 20.0,
                                       "direction": 135.0}}]},
        "wind": {"duration": 0.064},
        "ensemble": {"realisations": 8},
        "predictors": [{"name": "h", "kind": "hold"}],
        "runtime": {"threads": 1, "progress": False}},
}


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="VmHWM is in Linux /proc only")
@pytest.mark.parametrize("what", list(_CHUNKS))
@pytest.mark.exclusive
def test_memory_estimate_against_a_measured_chunk(repo_root, what):
    """The estimate of a chunk against the resident peak of a fresh process running it
    (interpreter included): within a factor 0.8-1.5."""
    import json
    proc = subprocess.run([sys.executable, "-c", _MEASURE, json.dumps(_CHUNKS[what])],
                          cwd=repo_root, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    measured, estimate = map(int, proc.stdout.split())
    assert 0.8 < estimate / measured < 1.5, (measured, estimate)


def test_every_shipped_experiment_plans(repo_root):
    """validate = run for what the repository ships: every experiment builds its plan (a fixed
    64 GiB budget, so the answer does not depend on this machine)."""
    import glob

    files = glob.glob(os.path.join(repo_root, "experiments", "**", "*.yaml"), recursive=True)
    assert files
    for f in files:
        plan = build_plan(load_config(f), memory=64 * 2 ** 30)
        assert plan.chunks and not plan.warnings, (f, plan.warnings)


def test_spectral_screens_memory_is_in_the_plan():
    """An oblique wind runs on a spectral sum (the wind's frame for a constant direction, the
    axis grid for a turning one): the plan counts its state, not a strip."""
    from mcengine.turbulence.rotated import rotated_memory
    from mcengine.turbulence.spectral import spectral_memory

    doc = {"name": "o", "system": {"n": 24}, "atmosphere": {"wind_direction": 30.0},
           "wind": {"model": "constant", "speed": 10.0, "duration": 0.1},
           "predictors": [{"name": "i", "kind": "ideal", "spatial": 3, "temporal": 2}]}
    parts = build_plan(parse_config(doc)).cases[0].resources.parts
    assert parts["strip"] == rotated_memory(24, 24.0, 1, block=32)[1]   # runtime.block's default
    turning = dict(doc, wind={"model": "constant", "speed": 10.0, "duration": 0.1,
                              "direction_model": "wander", "direction": 30.0,
                              "direction_std": 30.0, "direction_tau": 0.2})
    parts = build_plan(parse_config(turning)).cases[0].resources.parts
    assert parts["strip"] == spectral_memory(24, 24.0, 1, block=32)
    doc["atmosphere"]["wind_direction"] = 90.0
    strip = build_plan(parse_config(doc)).cases[0].resources.parts["strip"]
    assert strip != parts["strip"] and strip > 24 * 24 * 100


# -- the default window starts after every predictor's warm-up ------------------------------

RLS_ONLY = """\
name: warm
system: {n: 8, delay: 2}
wind: {model: constant, speed: 10.0, duration: 1.0}
ensemble: {realisations: 1, seed: 3}
predictors:
  - {name: forgetting, kind: rls, spatial: 3, temporal: 5, forgetting: 0.99}
  - {name: ideal, kind: ideal, spatial: 3, temporal: 5, speed_step: 0.5}
outputs: {figures: false}
runtime: {threads: 1, progress: false}
"""


def test_with_only_a_forgetting_rls_the_window_starts_after_its_start_up():
    from mcengine.predictors import RLSPredictor

    plan = build_plan(parse_config(__import__("yaml").safe_load(RLS_ONLY)))
    a, b, rule = plan.window
    warm = RLSPredictor.warmup_seconds({"forgetting": 0.99, "delta": 1e3}, 1e-3, n_reg=45,
                                       delay=2, temporal=5)
    # λ = 0.99: a memory of 100 frames; the start-up lasts a few of them
    assert a == pytest.approx(warm) and a >= 3 * 100e-3 and b == 1.0
    assert rule.startswith("after the warm-up of 'forgetting' (rls, forgetting 0.99: its "
                           "start-up adds under 5 % to its RMS after "), rule
    # a longer memory starts later; a sweep takes the longest over its cases
    swept = build_plan(parse_config(__import__("yaml").safe_load(
        RLS_ONLY.replace("forgetting: 0.99", "forgetting: [0.95, 0.995]"))))
    assert len(swept.cases) == 2 and swept.window[0] > a
    assert {c.window for c in swept.cases} == {swept.window}


def test_a_start_up_longer_than_the_run_is_refused(tmp_path, capsys):
    f = _write(tmp_path, RLS_ONLY.replace("forgetting: 0.99", "forgetting: 0.9999"))
    _refused_everywhere(f, tmp_path, capsys, "predictors[0].forgetting: expected a start-up "
                        "shorter than the run (1 s), so that the analysis window after it is "
                        "not empty, got 0.9999 (rls s3t5: ")
    # an explicit window is the user's choice, start-up included
    ok = _write(tmp_path, RLS_ONLY.replace("forgetting: 0.99", "forgetting: 0.9999") +
                "analysis: {window: [0.1, 1.0]}\n", name="ok.yaml")
    assert build_plan(load_config(ok)).window == (0.1, 1.0, "analysis.window")


WARM_PLUGIN = '''
from mcengine.predictors import Predictor, apply_coefficients

class Slow(Predictor):
    """The zero-order hold, declaring a warm-up of WARM s."""
    def __init__(self, name, spatial, temporal, context):
        super().__init__(name, spatial, temporal, context)
        self.a = self.zoh_coefficients()

    @classmethod
    def warmup_seconds(cls, params, dt):
        return WARM

    def reset_state(self):
        self.a = self.zoh_coefficients()

    def current_coefficients(self):
        return self.a

    def process(self, w_update, y, w_predict, learn, t0, wind_speed):
        return apply_coefficients(w_predict, self.a)
'''


def test_a_plugins_declared_warm_up_moves_the_window_and_the_summary_says_why(
        tmp_path, capsys, monkeypatch):
    monkeypatch.delitem(sys.modules, "slowmod", raising=False)
    (tmp_path / "slowmod.py").write_text(WARM_PLUGIN.replace("WARM", "0.03"))
    text = TINY.replace("ensemble:", "outputs: {figures: false}\nensemble:").replace(
        "  - {name: ideal", "  - {name: slow, kind: 'slowmod:Slow', spatial: 1, temporal: 1}\n"
        "  - {name: ideal")
    f = _write(tmp_path, text)
    plan = build_plan(load_config(f))
    assert plan.window[:2] == (0.03, 0.05)
    assert plan.window[2] == ("after the warm-up of 'slow' (slowmod:Slow: 0.03 s declared by "
                              "its warmup_seconds), the longest of the predictors'")
    out = tmp_path / "ran"
    assert main(["run", str(f), "--out", str(out)]) == 0
    summary = (out / "summary.md").read_text()
    assert ("Analysis window: 0.03 – 0.05 s (after the warm-up of 'slow' (slowmod:Slow: "
            "0.03 s declared by its warmup_seconds)") in summary
    # without the plugin, the classical's training (0.01 s) sets it, and the summary says so
    base = build_plan(load_config(_write(tmp_path, TINY, name="base.yaml")))
    assert base.window[:2] == (0.01, 0.05) and "'classical' (classical: its training)" in \
        base.window[2]
    # a declared warm-up past the end of the run is refused like a training
    sys.modules.pop("slowmod", None)
    (tmp_path / "slowmod.py").write_text(WARM_PLUGIN.replace("WARM", "0.5"))
    capsys.readouterr()
    _refused_everywhere(f, tmp_path, capsys, "predictors[1].kind: expected a warm-up shorter "
                        "than the run (0.05 s), so that the analysis window after it is not "
                        "empty, got 0.5 s declared by slowmod:Slow's warmup_seconds")
    sys.modules.pop("slowmod", None)


def test_smoke_keeps_the_full_runs_default_window_in_proportion(repo_root):
    from mcengine.smoke import smoke_doc

    cfg = load_config(os.path.join(repo_root, "experiments", "quickstart.yaml"))
    full = build_plan(cfg).window
    smoke = build_plan(parse_config(smoke_doc(cfg.raw), cfg.source))
    f = smoke.cases[0].duration / full[1]
    assert smoke.window[:2] == pytest.approx((full[0] * f, full[1] * f))


def test_an_absolute_noise_rms_plans_and_is_the_noise_run():
    """``system.noise_rms`` alone: the plan re-parses each case's filled-in document, whose
    default noise_ratio must not read as a second noise setting (it was refused as 'both')."""
    from mcengine.config import parse_config
    from mcengine.plan import build_plan

    doc = {"name": "x", "system": {"n": 8, "noise_rms": 0.2},
           "wind": {"model": "constant", "speed": 10.0, "duration": 0.05},
           "predictors": [{"name": "a", "kind": "ideal", "speed_step": 0.5}],
           "runtime": {"threads": 1}}
    case = build_plan(parse_config(doc)).cases[0]
    assert case.noise_rms == pytest.approx(0.2)


def test_the_time_model_counts_the_spectral_sums_products():
    """An oblique wind costs the plan its spectral sum's products beyond the strip case's loop
    (a constant one the wind-frame sum's 4 K n² flops, a boiling one the axis grid's and its
    innovations): the generators' own statements (mcengine.turbulence.rotated.rotated_seconds,
    mcengine.turbulence.spectral.spectral_seconds), realisation-frames times them."""
    from mcengine.turbulence import rotated
    from mcengine.turbulence.spectral import axis_cells, spectral_seconds

    def seconds(direction, boiling=None):
        atm = {"wind_direction": direction, "L0": 24.0}
        if boiling is not None:
            atm["boiling"] = {"timescale": boiling}
        doc = {"name": "t", "system": {"n": 16}, "atmosphere": atm,
               "wind": {"model": "constant", "speed": 10.0, "duration": 0.2},
               "ensemble": {"realisations": 3}, "analysis": {"window": [0.0, 0.2]},
               "predictors": [{"name": "h", "kind": "hold"}], "runtime": {"threads": 2}}
        case = build_plan(parse_config(doc)).cases[0]
        return case.resources.seconds, case.frames

    strip, T = seconds(0.0)
    oblique, _ = seconds(30.0)
    boiling, _ = seconds(30.0, boiling=0.1)
    per = spectral_seconds(16, 24.0)
    K = axis_cells(24.0).size - 1
    assert oblique - strip == pytest.approx(3 * T * rotated.rotated_seconds(16, 24.0), rel=1e-9)
    assert rotated.rotated_seconds(16, 24.0) == pytest.approx(
        4 * K * 16 * 16 * rotated.SEC_PER_FLOP)
    assert boiling - strip == pytest.approx(3 * T * (per + 2 * K * K * 7.0e-9), rel=1e-9)
    assert per == pytest.approx((8 * K * K * 16 + 4 * K * 16 * 16) * 1.2e-11)
