"""Seeing that changes (``atmosphere.r0_model``): the log r0 series against the
Ornstein–Uhlenbeck theory, the phase scaled exactly by (r0(t)/r0)^(−5/6), the record, the
plan's memory, --smoke, and bad input refused in one line (docs/physics.md)."""
import math

import numpy as np
import pytest
import yaml

from mcengine.cli import main
from mcengine.config import fingerprint, numbers_doc, parse_config
from mcengine.engine import run_chunk
from mcengine.smoke import smoke_doc
from mcengine.plan import build_plan
from mcengine.turbulence.seeing import log_r0_series, r0_series, scale_correlation

DT = 1e-3


def _spaced(x, start, step):
    """Columns start, start + step, … of (R, T) series, flattened: with step ≫ the
    correlation time they are independent draws (correlation e^(−step dt / T))."""
    return x[:, start::step].reshape(-1)


def test_log_r0_mean_variance_and_lag_correlation_follow_the_ou_theory():
    """ln r0(t) = ln r0 + σ X, X unit OU: mean ln r0, variance σ², lag-k correlation
    e^(−k dt / T), two-sided.

    T = 10 frames; 100 realisations × 20 000 frames, read every 200th frame (neighbours
    correlate e^(−20) ≈ 2e−9): N = 10 000 independent draws and, for each lag k, N
    independent pairs. Standard errors: mean σ/√N = 0.004, variance σ² √(2/N) = 0.0023,
    correlation E[ab]/σ² (known mean and σ) √((1 + ρ²)/N) ≤ 0.014; the bounds are 5 of them
    (a fixed seed: no flake)."""
    sigma, tau, r0 = 0.4, 10 * DT, 0.13
    keys = [(11, 0, r) for r in range(100)]
    x = np.log(r0_series({"timescale": tau, "spread": sigma}, r0, DT, 20000, keys))
    step, N = 200, 10000
    z = _spaced(x, 0, step)
    assert z.size == N
    assert abs(z.mean() - math.log(r0)) < 5 * sigma / math.sqrt(N)
    assert abs(z.var() - sigma ** 2) < 5 * sigma ** 2 * math.sqrt(2 / N)
    for k in (1, 5, 10, 30):
        rho = math.exp(-k * DT / tau)
        a, b = _spaced(x, 0, step) - math.log(r0), _spaced(x, k, step) - math.log(r0)
        got = float(np.mean(a * b) / sigma ** 2)
        assert abs(got - rho) < 5 * math.sqrt((1 + rho ** 2) / N), (k, got, rho)


def test_log_r0_is_stationary_from_the_first_frame():
    """X(0) ~ N(0, 1), not 0: across 2000 realisations the variance of σX at frames 0, 1 and
    5 is σ² within 5 standard errors (σ² √(2/2000) = 3.2 % of σ² each)."""
    sigma = 0.5
    x = log_r0_series([(4, 2, r) for r in range(2000)], 6, DT, 20 * DT, sigma)
    for t in (0, 1, 5):
        assert abs(x[:, t].var() / sigma ** 2 - 1) < 5 * math.sqrt(2 / 2000), t


def test_a_realisations_r0_depends_on_its_key_only():
    m = {"timescale": 0.05, "spread": 0.3}
    keys = [(5, 1, r) for r in range(4)]
    full = r0_series(m, 0.1, DT, 300, keys)
    np.testing.assert_array_equal(full[2:3], r0_series(m, 0.1, DT, 300, keys[2:3]))
    np.testing.assert_array_equal(full[:, :120], r0_series(m, 0.1, DT, 120, keys))
    other = r0_series(m, 0.1, DT, 300, [(5, 2, 2)])          # another case
    assert not np.array_equal(full[2], other[0])
    assert r0_series(None, 0.1, DT, 300, keys) is None
    # σ = 0 is the constant r0, to the last bit
    assert np.all(r0_series({"timescale": 0.05, "spread": 0.0}, 0.1, DT, 50, keys) == 0.1)


def test_scale_correlation_is_the_log_normal_moment():
    """E[s(t) s(t+τ)] of s = e^(−(5/6) σ X): against a direct Monte-Carlo of (X_t, X_t+τ)
    pairs, 200 000 of them (relative SE ~0.3 %, bound 2 %)."""
    sigma, T = 0.4, 1.0
    g = np.random.default_rng(0)
    for tau in (0.0, 0.5, 3.0):
        rho = math.exp(-tau / T)
        a = g.standard_normal(200000)
        b = rho * a + math.sqrt(1 - rho ** 2) * g.standard_normal(200000)
        mc = np.mean(np.exp(-5 / 6 * sigma * (a + b)))
        assert scale_correlation(tau, T, sigma) == pytest.approx(mc, rel=0.02)
    assert scale_correlation(1e9, T, sigma) == pytest.approx(
        math.exp((5 / 6) ** 2 * sigma ** 2))


def _doc(r0_model=None, **over):
    doc = {"name": "seeing", "system": {"n": 10, "delay": 2},
           "atmosphere": {"r0": 0.13, "L0": 24.0},
           "wind": {"model": "constant", "speed": 8.0, "duration": 0.06},
           "ensemble": {"realisations": 2, "seed": 7},
           "predictors": [{"name": "zoh", "kind": "classical", "spatial": 1, "temporal": 1,
                           "train": 0.01}],
           "outputs": {"probes": [[4, 4], [6, 2]], "figures": False},
           "runtime": {"threads": 1, "progress": False, "dtype": "float64"}}
    if r0_model is not None:
        doc["atmosphere"]["r0_model"] = r0_model
    for k, v in over.items():
        sec, key = k.split("__")
        doc[sec][key] = v
    return doc


@pytest.mark.parametrize("over", [{}, {"atmosphere__wind_direction": 30.0}])
def test_each_frame_is_the_constant_r0_frame_times_the_seeing_factor(over):
    """Same seed with and without r0_model: every frame's phase is the constant-r0 phase
    times (r0(t)/r0)^(−5/6) (to rounding), so its structure function D(r) — here at one
    pitch, within the probes' 3 × 3 neighbourhoods — is the constant-r0 one times
    (r0(t)/r0)^(−5/3): each frame is von Kármán at r0(t). The noise is the same in both
    (it stays at the median r0). On the exact strip and on the spectral sum (30°)."""
    model = {"timescale": 0.02, "spread": 0.6}
    const = run_chunk(build_plan(parse_config(_doc(**over))).cases[0], [0, 1])
    var = run_chunk(build_plan(parse_config(_doc(model, **over))).cases[0], [0, 1])
    r0_t = var["fried_parameter"]                                    # (R, T) m
    assert "fried_parameter" not in const and r0_t.shape == (2, const["wind_speed"].shape[1])
    s = (r0_t / 0.13) ** (-5 / 6)
    assert s.min() < 0.8 and s.max() > 1.2                           # the seeing did change
    p0, p1 = const["probe_phase"], var["probe_phase"]                # (R, T, P, 3, 3)
    np.testing.assert_allclose(p1, p0 * s[:, :, None, None, None], rtol=1e-12, atol=0)
    d0 = np.mean(np.diff(p0, axis=-1) ** 2, axis=(2, 3, 4))
    d1 = np.mean(np.diff(p1, axis=-1) ** 2, axis=(2, 3, 4))
    np.testing.assert_allclose(d1 / d0, (r0_t / 0.13) ** (-5 / 3), rtol=1e-10)
    np.testing.assert_allclose(var["probe_measurement"] - p1, const["probe_measurement"] - p0,
                               rtol=0, atol=1e-12)
    assert var["noise_rms"] == const["noise_rms"]
    assert not np.array_equal(var["residual_rms"], const["residual_rms"])


def test_a_constant_r0_is_todays_run_bit_for_bit():
    """r0_model null: no scaling, no record, the same fingerprint as before the key."""
    a = run_chunk(build_plan(parse_config(_doc())).cases[0], [0, 1])
    doc = _doc()
    doc["atmosphere"]["r0_model"] = None
    cfg = parse_config(doc)
    b = run_chunk(build_plan(cfg).cases[0], [0, 1])
    np.testing.assert_array_equal(a["residual_rms"], b["residual_rms"])
    assert "r0_model" not in numbers_doc(cfg)["atmosphere"]
    assert fingerprint(cfg) != fingerprint(parse_config(_doc({"timescale": 1.0,
                                                               "spread": 0.1})))


def test_the_dataset_records_r0_of_every_frame(tmp_path):
    from mcengine.runs import run_experiment

    ds, _ = run_experiment(parse_config(_doc({"timescale": 0.02, "spread": 0.3})),
                           str(tmp_path / "o"), progress=False)
    v = ds["fried_parameter"]
    assert v.dims == ("realisation", "time") and v.attrs["units"] == "m"
    assert "median" in v.attrs["long_name"] and "timescale 0.02 s" in ds.attrs["seeing_note"]
    keys = [(7, 0, r) for r in range(2)]
    np.testing.assert_array_equal(v.values, r0_series({"timescale": 0.02, "spread": 0.3},
                                                      0.13, DT, v.sizes["time"], keys))
    const = run_experiment(parse_config(_doc()), str(tmp_path / "c"), progress=False)[0]
    assert "fried_parameter" not in const and "seeing_note" not in const.attrs


def test_the_plan_counts_r0_in_memory():
    """The series, the scaled block and the record (T · 8 bytes more per realisation)."""
    from mcengine.turbulence.seeing import seeing_bytes

    base = build_plan(parse_config(_doc())).cases[0]
    with_ = build_plan(parse_config(_doc({"timescale": 1.0, "spread": 0.2}))).cases[0]
    T, k = base.frames, min(base.config.runtime.block, base.frames)
    assert with_.resources.parts["seeing"] == seeing_bytes(T, k, 100, 8) > T * 32
    assert "seeing" not in base.resources.parts
    assert with_.resources.parts["records"] - base.resources.parts["records"] == T * 8


def test_smoke_scales_the_timescale_with_the_run():
    doc = _doc({"timescale": 600.0, "spread": 0.3}, wind__duration=4.0)
    cfg = parse_config(smoke_doc(doc))
    f = cfg.wind.duration / 4.0
    assert f < 0.1
    assert cfg.atmosphere.r0_model["timescale"] == pytest.approx(600.0 * f)
    assert cfg.atmosphere.r0_model["spread"] == 0.3


@pytest.mark.parametrize("model, message", [
    ({"timescale": 0, "spread": 0.3},
     "atmosphere.r0_model.timescale: expected a positive correlation time in seconds, got 0"),
    ({"timescale": -5.0, "spread": 0.3},
     "atmosphere.r0_model.timescale: expected a positive correlation time in seconds, got -5"),
    ({"timescale": 60.0, "spread": -0.1},
     "atmosphere.r0_model.spread: expected a non-negative standard deviation of ln r0, "
     "got -0.1"),
    ({"timescale": 60.0, "spread": float("nan")},
     "atmosphere.r0_model.spread: expected a non-negative standard deviation of ln r0, "
     "got nan"),
    ({"timescale": float("inf"), "spread": 0.2},
     "atmosphere.r0_model.timescale: expected a positive correlation time in seconds, "
     "got inf"),
    ({"timescale": 60.0, "spread": 0.2, "spred": 0.1},
     "atmosphere.r0_model.spred: unknown key; did you mean 'spread'?"),
    ({"timescale": 60.0},
     "atmosphere.r0_model.spread: required key is missing (a non-negative standard "
     "deviation of ln r0)"),
    (0.3, "atmosphere.r0_model: expected null or {timescale: T [s], spread: sigma of ln r0}, "
          "got 0.3"),
])
def test_bad_r0_model_is_one_line_exit_2(tmp_path, capsys, model, message):
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(_doc(model)))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"mcengine: error: exp.yaml: {message}"
    assert not out.exists()
