"""wind_series: models, loop-rate interpolation, non-negativity, per-realisation seeding."""
import math

import numpy as np
import pytest
import torch

from mcengine.config import SCHEMA, WindSection
from mcengine.errors import InputError
from mcengine.seeding import numpy_generator
from mcengine.wind import (NIGHT_PRESETS, n_sections, section_start, simulate_night,
                           wind_duration, wind_model, wind_series)


def section(**kw):
    """A wind section with the schema defaults, as the validated config provides it."""
    data = {k: f.default for k, f in SCHEMA["wind"].items()}
    data.update(kw)
    return WindSection(**data)


KEYS = [(3, 1, r) for r in range(5)]


def test_constant_and_jump():
    v = wind_series(section(model="constant", speed=7.5), 1000.0, 100, KEYS)
    assert v.shape == (5, 100) and v.dtype == torch.float64 and torch.all(v == 7.5)
    j = wind_series(section(model="jump", v0=5.0, v1=12.0, t_jump=0.05), 1000.0, 100, KEYS,
                    dtype=torch.float32)
    assert j.dtype == torch.float32
    assert torch.all(j[:, :50] == 5.0) and torch.all(j[:, 50:] == 12.0)


def test_artfima_is_interpolated_model_draw():
    """Frame k at t = k/1000 s is the linear interpolation of the 20 Hz draw of
    numpy_generator(seed, case, r, "wind"), shifted by the mean, std-scaled and reflected."""
    w = section(model="artfima", mean=1.0, std=3.0)
    v = wind_series(w, 1000.0, 2001, KEYS)
    m = wind_model(w)
    assert m.variance == pytest.approx(9.0, rel=1e-12)
    for i, key in enumerate(KEYS):
        x = m.simulate(42, 1, seed=[numpy_generator(*key, stream="wind")])[0]
        raw = np.abs(1.0 + x)
        t = np.arange(2001) / 1000.0
        np.testing.assert_allclose(v[i].numpy(), np.interp(t, np.arange(42) / 20.0, raw),
                                   rtol=1e-12)
    # mean 1 m/s, std 3 m/s: reflection is active and no speed is negative
    assert float(v.min()) >= 0.0


def test_artfima_with_zero_std_is_constant():
    v = wind_series(section(model="artfima", mean=7.0, std=0.0), 1000.0, 50, KEYS)
    assert torch.all(v == 7.0)


def test_reflection_keeps_distribution_of_abs():
    """Mean 0: v = |x| is half-normal with E v = σ√(2/π) (z-test over 4000 independent
    frame-0 values, level 1e-3)."""
    w = section(model="artfima", mean=0.0, std=2.0)
    v = wind_series(w, 1000.0, 2, [(0, 0, r) for r in range(4000)])[:, 0].numpy()
    assert v.min() >= 0
    sd = 2.0 * math.sqrt(1 - 2 / math.pi)
    assert abs(v.mean() - 2.0 * math.sqrt(2 / math.pi)) < 3.3 * sd / math.sqrt(v.size)


@pytest.mark.parametrize("model", ["artfima", "night"])
def test_realisation_depends_only_on_its_key(model):
    w = section(model=model, section=1.0, hours=1.0)
    full = wind_series(w, 500.0, 400, KEYS)
    part = wind_series(w, 500.0, 400, [KEYS[4], KEYS[2]])
    torch.testing.assert_close(part[0], full[4], rtol=0, atol=0)
    torch.testing.assert_close(part[1], full[2], rtol=0, atol=0)
    other_case = wind_series(w, 500.0, 400, [(3, 2, 2)])
    if model == "night":
        # one night per (seed, preset), shared by all cases (the paper's L0 columns)
        torch.testing.assert_close(other_case[0], full[2], rtol=0, atol=0)
        assert not torch.allclose(wind_series(w, 500.0, 400, [(4, 1, 2)])[0], full[2])
    else:
        assert not torch.allclose(other_case[0], full[2])
    assert not torch.allclose(full[0], full[1])


def test_night_sections_are_cut_from_one_night():
    w = section(model="night", night="2008-05-09", section=2.0, separation=600.0, hours=1.0)
    v = wind_series(w, 1000.0, 2000, KEYS)
    t, night = simulate_night("2008-05-09", 1.0, 3)
    for r in range(5):
        s0 = section_start(r, 2.0, 600.0)
        np.testing.assert_allclose(v[r].numpy(), np.interp(s0 + np.arange(2000) / 1000.0,
                                                           t, night), rtol=1e-12)
    assert wind_duration(w) == 2.0
    assert n_sections(3600.0, 2.0, 600.0) == 6


def test_night_presets_statistics():
    """Each synthetic night's mean and std match its documented values within 5 standard
    errors of an 8 h mean (long memory: the standard error of the mean is computed from γ)."""
    for name, p in NIGHT_PRESETS.items():
        t, v = simulate_night(name, 8.0, seed=0)
        assert v.min() >= 0
        n = v.size
        g = p.model.autocovariance(n - 1)
        lags = np.arange(1, n)
        se = math.sqrt((g[0] + 2 * np.sum((1 - lags / n) * g[1:])) / n)
        assert abs(v.mean() - p.mean) < 5 * se + 0.02, name
        assert v.std() == pytest.approx(p.std, rel=0.15), name


def test_presets_are_independent_nights():
    """Same (seed, case), different presets: different random streams, not scaled copies."""
    a = simulate_night("2007-06-15", 0.5, 0)[1]
    b = simulate_night("2008-05-09", 0.5, 0)[1]
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.5


def test_night_errors():
    w = section(model="night", section=5.0, separation=600.0, hours=0.5)
    with pytest.raises(InputError, match="wind.hours: expected a record with at least 4"):
        wind_series(w, 1000.0, 100, [(0, 0, 3)])
    with pytest.raises(InputError, match="wind.section: expected at least the run length"):
        wind_series(w, 1000.0, 6001, [(0, 0, 0)])
    with pytest.raises(InputError, match="wind.phi: expected a stationary AR polynomial"):
        wind_series(section(model="artfima", phi=[1.01]), 1000.0, 10, [(0, 0, 0)])
    with pytest.raises(InputError, match="wind.lam: expected > 0 when d >= 0.5"):
        wind_series(section(model="artfima", lam=0.0), 1000.0, 10, [(0, 0, 0)])
    with pytest.raises(InputError, match="wind.night: expected a night preset"):
        wind_series(section(model="night", night="2001-01-01"), 1000.0, 10, [(0, 0, 0)])


def test_measured_sections_and_errors(tmp_path):
    t = np.arange(0, 700.0, 1 / 25.0)
    v = 6 + np.sin(2 * np.pi * t / 50.0)
    p = tmp_path / "night.csv"
    p.write_text("time,speed\n" + "\n".join(f"{a:.6f},{b:.9f}" for a, b in zip(t, v)))
    w = section(model="measured", file=str(p), section=5.0, separation=600.0, filter=False)
    out = wind_series(w, 1000.0, 5000, [(0, 0, 0), (0, 0, 1)])
    for r in range(2):
        tt = section_start(r, 5.0, 600.0) + np.arange(5000) / 1000.0
        np.testing.assert_allclose(out[r].numpy(), np.interp(tt, t, v), rtol=1e-9)
    with pytest.raises(InputError, match=r"night.csv: expected a record with at least 3"):
        wind_series(w, 1000.0, 5000, [(0, 0, 2)])
    filtered = wind_series(section(model="measured", file=str(p), filter=True), 1000.0, 100,
                           [(0, 0, 0)])
    assert float(filtered.min()) > 0
    with pytest.raises(InputError, match="wind.file: expected a path"):
        wind_series(section(model="measured", file=None), 1000.0, 10, [(0, 0, 0)])
    with pytest.raises(InputError, match="no such file"):
        wind_series(section(model="measured", file=str(tmp_path / "x.csv")), 1000.0, 10,
                    [(0, 0, 0)])


def test_schema_has_wind_keys():
    for key in ("hours", "filter_cutoff", "filter_order", "model", "night", "section"):
        assert key in SCHEMA["wind"]
    assert wind_duration(section(model="artfima", duration=3.0)) == 3.0
    assert wind_duration(section(model="constant", duration=None)) is None


@pytest.mark.parametrize("rate,T", [(1000.0, 1234), (333.0, 400), (50.0, 3)])
def test_interpolation_fast_and_general_paths(rate, T):
    """Integer loop/model rate ratios use an in-place broadcast, others a gather: both are
    np.interp of the model-rate draw (to rounding)."""
    w = section(model="artfima", mean=10.0, std=2.0)
    v = wind_series(w, rate, T, [(1, 0, 0)])
    m = wind_model(w)
    t = np.arange(T) / rate
    n = int(math.floor(t[-1] * m.fs + 1e-9)) + 2
    x = np.abs(10.0 + m.simulate(n, 1, seed=[numpy_generator(1, 0, 0, stream="wind")])[0])
    np.testing.assert_allclose(v[0].numpy(), np.interp(t, np.arange(n) / m.fs, x), rtol=1e-12)


@pytest.mark.parametrize("rate,T", [(1000.0, 1234), (333.0, 400)])
def test_float32_series_is_interpolated_in_float32(rate, T):
    """A float32 run's speeds are the interpolation done in float32 (each operation rounded
    once there): within a few float32 ulps of the float64 series, not its rounding."""
    w = section(model="artfima", mean=10.0, std=2.0)
    v64 = wind_series(w, rate, T, KEYS)
    v32 = wind_series(w, rate, T, KEYS, dtype=torch.float32)
    assert v32.dtype == torch.float32
    err = (v32.double() - v64).abs() / v64.abs().clamp_min(1.0)
    assert 0 < float(err.max()) < 4 * 2.0 ** -23


@pytest.mark.parametrize("model,extra", [("artfima", {"mean": 9.0, "std": 3.0}),
                                         ("artfima", {"mean": 9.0, "std": 0.0}),
                                         ("night", {"night": "2007-06-15"}),
                                         ("jump", {}), ("constant", {})])
@pytest.mark.parametrize("frames", [1000, 1237])
def test_the_plans_highest_speed_is_the_series_highest(model, extra, frames):
    """The plan takes each case's highest speed without torch (``max_speed``); it is the
    highest value of the very series a run draws, bit for bit, on the regular and the
    gathering paths of the interpolation (1237 frames end between two model samples)."""
    from mcengine.wind import speed_model
    w = section(model=model, **extra)
    keys = [(5, 2, r) for r in range(4)]
    got = speed_model(w).max_speed(w, 1000.0, frames, keys)
    assert got == float(wind_series(w, 1000.0, frames, keys).max())
