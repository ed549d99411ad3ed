"""Boiling screens against their exact space-time covariance (docs/physics.md, "Boiling").

Each mode of the spectral sum is a stationary AR(1) process per frame, so the ensemble
covariance is C(s, ℓ) = ∫ W α(κ)^ℓ cos(2π κ·s) d²κ and the temporal structure function at one
point is D(τ) = 2 [C(0, 0) − C(v τ, τ/dt)]. For p = 0 that is the closed form
2 [C(0) − e^{−τ/T} C(v τ)] with the von Kármán C; for p ≠ 0 the integral over the generator's
own cells (:func:`~mcengine.turbulence.spectral.space_time_covariance`).

Sample sizes. The runs use a coarse mode grid (2 modes per octave up to 500 m⁻¹: 3249 modes;
what is left out changes D(1 ms) by about 1e-3) and L0 = 8 m, so that a 2 s run of 12 m/s
travels over many outer scales: 16 realisations × 2000 frames of an 8 × 8 grid take about
4 s of one core. Measured spreads of D(τ)/theory at T = 0.2 s over three seeds (1 s runs):
standard errors of the 16-realisation mean 0.8–1.7 % at 1–10 ms (so ±5 % is about 3
standard errors, and each check also bounds the standard error so the tolerance binds) and
2–6 % at 50–100 ms (single realisations up to 70 % off at 100 ms), where squared increments
are correlated over the whole grid and run; there, as in tests/test_atmosphere.py, the mean
must lie within max(5 %, k s.e.), with k = 4 rather than 3 because 16 such heavy-tailed
values underestimate their own spread (deviations of 3.7 estimated s.e. occurred in 60
seed-lag pairs; ±5 % there would need about 20 times the sample, which
tests/test_boiling_long_lags.py takes, strict ±5 %, for these lags alone). Every realisation is
bounded too (single-realisation statistics, not only the mean). T = 0.2 s makes the boiling
term 30–80 % of D at every lag, so frozen amplitudes (α ignored) fail every lag.
"""
import math

import numpy as np
import pytest
import torch
from _boiling_theory import (DT, L0, R0, T, V, cell_integral, closed_form, screen_frames,
                             temporal_d as _temporal_d)

from mcengine.turbulence import (LayeredScreens, PhaseScreens, von_karman_structure_function,
                                 von_karman_variance)
from mcengine.turbulence.spectral import SpectralScreens

GRID = dict(modes_per_octave=2, k_max=500.0)
LAGS = (1, 2, 5, 10, 50, 100)                   # frames = ms


def ratio_ok(ratios, label, short):
    """Mean within ±5 % (and its s.e. below 2 %) at short lags, within max(5 %, 4 s.e.) at
    long ones; every realisation within 25 % (short) or 75 % (long)."""
    m = ratios.mean()
    sem = ratios.std(ddof=1) / math.sqrt(ratios.size)
    if short:
        assert abs(m - 1) < 0.05 and sem < 0.02, (label, m, sem)
    else:
        assert abs(m - 1) < max(0.05, 4 * sem), (label, m, sem)
    assert np.all(np.abs(ratios - 1) < (0.25 if short else 0.75)), (label, ratios)


def temporal_d(phi, lags=LAGS):
    return _temporal_d(phi, lags)


def run(screens, R, frames=2000, layers=None):
    return screen_frames(screens, (R,) if layers is None else (R, layers), V, frames)


def theory_p0(theta_speed, T=T, r0=R0):
    """Closed form 2 [C(0) − e^{−τ/T} C(v τ)] at the LAGS; theta_speed: speed in m/s."""
    return closed_form(theta_speed, LAGS, T, r0)


def theory_integral(theta, speed, boiling, r0=R0):
    """2 [C(0, 0) − C(v τ ê, τ/dt)] by quadrature over the generator's cells."""
    return cell_integral(theta, speed, boiling, LAGS, GRID, r0)


@pytest.mark.parametrize("theta", [0.0, 30.0])
def test_temporal_structure_function_p0_closed_form(theta):
    R = 16
    s = PhaseScreens(n=8, r0=R0, L0=L0, realisations=R, seed=[(41, int(theta), r) for r in range(R)],
                     wind_direction=theta, dtype=torch.float32, boiling_timescale=T, **GRID)
    assert isinstance(s, SpectralScreens)        # boiling never runs on the strip, even at 0°
    d = temporal_d(run(s, R))
    th = theory_p0(V)
    assert np.all(von_karman_structure_function(V * np.asarray(LAGS) * DT, R0, L0) < 0.75 * th)
    for i, k in enumerate(LAGS):
        ratio_ok(d[:, i] / th[i], (theta, k), short=k <= 10)


def test_temporal_structure_function_p_nonzero_numerical_integral():
    """τ(κ) = T (|κ| / κ0)^(−2/3) (small scales decorrelate faster), κ0 = 1 m⁻¹, at 30°."""
    R, theta, boil = 16, 30.0, (T, 2.0 / 3.0, 1.0)
    s = PhaseScreens(n=8, r0=R0, L0=L0, realisations=R, seed=[(42, r) for r in range(R)],
                     wind_direction=theta, dtype=torch.float32, boiling_timescale=boil[0],
                     boiling_exponent=boil[1], boiling_reference=boil[2], **GRID)
    d = temporal_d(run(s, R))
    th = theory_integral(theta, V, boil)
    # the exponent matters: p = 0's D differs by more than the tolerance at every lag
    assert np.all(np.abs(theory_integral(theta, V, (T, 0.0, 1.0)) / th - 1) > 0.1)
    for i, k in enumerate(LAGS):
        ratio_ok(d[:, i] / th[i], k, short=k <= 10)


def test_two_layers_sum_their_space_time_structure():
    """Layer 0: 0°, p = 0, T; layer 1: 30°, its own T = 0.5 s and p = 1: D = D₀ + D₁."""
    R, f = 12, (0.6, 0.4)
    s = LayeredScreens(n=8, r0=R0, L0=L0, realisations=R, seed=[(43, r) for r in range(R)],
                       fractions=f, wind_direction=(0.0, 30.0), dtype=torch.float32,
                       boiling_timescale=(T, 0.5), boiling_exponent=(0.0, 1.0), **GRID)
    d = temporal_d(run(s, R, layers=2))
    r0s = R0 * np.asarray(f) ** (-3 / 5)
    th = theory_p0(V, T, r0s[0]) + theory_integral(30.0, V, (0.5, 1.0, 1.0), r0s[1])
    for i, k in enumerate(LAGS):
        ratio_ok(d[:, i] / th[i], k, short=k <= 10)


def test_pure_boiling_at_zero_speed():
    """v = 0: D(τ) = 2 C(0) (1 − e^{−τ/T}); frozen flow would give 0."""
    R = 16
    s = PhaseScreens(n=8, r0=R0, L0=L0, realisations=R, seed=[(44, r) for r in range(R)],
                     dtype=torch.float32, boiling_timescale=T, **GRID)
    d = temporal_d(screen_frames(s, (R,), 0.0, 2000))
    th = 2 * von_karman_variance(R0, L0) * (1 - np.exp(-np.asarray(LAGS) * DT / T))
    for i, k in enumerate(LAGS):
        ratio_ok(d[:, i] / th[i], k, short=k <= 10)


def test_spatial_structure_function_unchanged():
    """Boiling keeps the marginal statistics: D(r) within ±3 % of von Kármán. T = 1 ms makes
    frames 5 ms apart nearly independent draws of the amplitudes (correlation e⁻⁵), so each
    realisation averages over 60 screens and the mean over 24 realisations over their mode
    jitter (4 modes per octave here: per-realisation spread 3–6 %, s.e. 0.6–1.3 %)."""
    R, lags = 24, (1, 2, 4)                      # 0.5, 1, 2 m
    s = PhaseScreens(n=8, r0=R0, L0=L0, realisations=R, seed=[(45, r) for r in range(R)],
                     dtype=torch.float32, boiling_timescale=0.001, modes_per_octave=4,
                     k_max=500.0)
    phi = s.steps(torch.full((R, 300), 0.0))[:, ::5].double()
    for k in lags:
        dx = ((phi[..., k:] - phi[..., :-k]) ** 2).mean(dim=(1, 2, 3))
        dy = ((phi[..., k:, :] - phi[..., :-k, :]) ** 2).mean(dim=(1, 2, 3))
        ratios = (0.5 * (dx + dy)).numpy() / von_karman_structure_function(k * 0.5, R0, L0)
        m, sem = ratios.mean(), ratios.std(ddof=1) / math.sqrt(R)
        assert abs(m - 1) < 0.03 and sem < 0.015, (k, m, sem)
        assert np.all(np.abs(ratios - 1) < 0.2), (k, ratios)


def test_screen_generator_is_chosen_in_one_place(monkeypatch):
    """strip for a constant axis wind, spectral when it boils or turns or is oblique, hcipy
    refuses boiling; a generator added to the registry is what PhaseScreens builds."""
    from mcengine.turbulence import screens
    pick = screens.screen_generator
    assert pick("torch", 90.0, True, False).name == "strip"
    assert pick("torch", 90.0, True, True).name == "spectral"
    assert pick("torch", 90.0, False, False).name == "spectral"
    assert pick("torch", 30.0, True, False).name == "rotated"
    assert pick("torch", 30.0, False, False).name == "spectral"
    assert pick("torch", 30.0, True, True).name == "spectral"
    assert pick("hcipy", 0.0, True, False).name == "hcipy"
    with pytest.raises(ValueError, match="^boiling: the screens of backend 'hcipy' cannot boil"):
        pick("hcipy", 0.0, True, True)
    with pytest.raises(ValueError, match="^boiling: the screens of method 'strip' cannot boil"):
        PhaseScreens(n=8, method="strip", boiling_timescale=0.1)

    class Mine(SpectralScreens):
        pass

    mine = screens.ScreenGenerator("mine", "torch", Mine, can_boil=False, can_turn=False,
                                   exact_for=lambda theta, constant: theta == 45.0,
                                   memory=lambda *a: (0, 1))
    monkeypatch.setitem(screens.SCREEN_GENERATORS, "torch",
                        (mine, *screens.SCREEN_GENERATORS["torch"]))
    assert type(PhaseScreens(n=8, wind_direction=45.0)) is Mine
    assert type(PhaseScreens(n=8, wind_direction=45.0, boiling_timescale=0.1)) is SpectralScreens
    assert type(PhaseScreens(n=8, wind_direction=0.0)) is screens.PhaseScreens


@pytest.mark.parametrize("exponent", [0.0, pytest.param(2.0 / 3.0, marks=pytest.mark.slow)])
def test_ideal_is_no_worse_than_a_trained_batch_under_boiling(tmp_path, exponent):
    """The ideal's table uses the boiling screens' exact space-time covariance: it is the
    optimum for the screens simulated, so a batch predictor trained on 0.7 s of the run
    itself cannot beat it. Under T = 2 ms the ideal is 6 % better than the batch (p = 0);
    with frozen-flow covariances it was 10 % worse."""
    from mcengine.config import parse_config
    from mcengine.runs import run_experiment
    doc = {"name": "boil-ideal", "system": {"n": 10, "delay": 2},
           "atmosphere": {"L0": 24.0, "wind_direction": 30.0,
                          "boiling": {"timescale": 0.002, "exponent": exponent}},
           "wind": {"speed": 10.0, "duration": 1.0},
           "ensemble": {"seed": 7, "realisations": 3},
           "predictors": [{"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 3,
                           "speed_step": 1.0, "max_speed": 12.0},
                          {"name": "batch", "kind": "batch", "spatial": 3, "temporal": 3,
                           "train": 0.7}],
           "outputs": {"figures": False}, "analysis": {"window": [0.7, 1.0]},
           "runtime": {"progress": False, "threads": 1}}
    ds, _ = run_experiment(parse_config(doc), str(tmp_path / "run"))
    rms = ds["residual_rms"].sel(time=slice(0.7, 1.0))
    ideal = float(rms.sel(predictor="ideal").mean())
    batch = float(rms.sel(predictor="batch").mean())
    assert ideal <= batch, (ideal, batch)


def test_plan_counts_the_boiling_state():
    """The plan's memory model takes boiling's state from the generator the run uses."""
    from mcengine.config import parse_config
    from mcengine.plan import estimate_memory
    from mcengine.turbulence.spectral import spectral_memory
    base = {"name": "m", "system": {"n": 20}, "wind": {"duration": 1.0},
            "predictors": [{"name": "a", "kind": "rls"}]}
    frozen = parse_config(dict(base, atmosphere={"wind_direction": 30.0}))
    boiling = parse_config(dict(base, atmosphere={"wind_direction": 30.0,
                                                  "boiling": {"timescale": 0.1}}))
    preds = frozen.predictors
    from mcengine.turbulence.rotated import rotated_memory
    f = estimate_memory(frozen, 1000, 12.0, preds)[2]["strip"]
    b = estimate_memory(boiling, 1000, 12.0, preds)[2]["strip"]
    # frozen at a constant 30°: the wind-frame sum; boiling: the axis grid with its state
    assert f == rotated_memory(20, 24.0, 1)[1]
    assert b == spectral_memory(20, 24.0, 1, boiling=True) > spectral_memory(20, 24.0, 1)
    # at 0° the frozen run is on the strip, the boiling one on the spectral sum
    axis = parse_config(dict(base, atmosphere={"boiling": {"timescale": 0.1}}))
    assert estimate_memory(axis, 1000, 12.0, preds)[2]["strip"] == b


def block_peak_bytes(screens, R, k):
    """Peak live bytes torch allocates during one block of k frames (after a warm-up block)."""
    from torch.profiler import ProfilerActivity, profile
    v = torch.full((R, k), 12.0)
    screens.steps(v)
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        screens.steps(v)
    events = sorted((e.start_ns(), e.nbytes()) for e in prof.profiler.kineto_results.events()
                    if e.name() == "[memory]")
    live = peak = 0
    for _, nbytes in events:
        live += nbytes
        peak = max(peak, live)
    return peak


def test_boiling_block_holds_only_its_amplitudes():
    """A boiling block allocates at most its frames' amplitudes, 8 R k K² bytes, beyond the
    frozen block (the state, 24 R K², counted as headroom), which is what the plan's model adds:
    the amplitudes are drawn in the GEMMs' order, not copied into it."""
    from mcengine.turbulence.spectral import axis_cells, spectral_memory
    R, k, n = 2, 8, 32
    kw = dict(n=n, realisations=R, seed=1, wind_direction=30.0, dtype=torch.float32)
    K = axis_cells(24.0).size - 1
    frozen = block_peak_bytes(SpectralScreens(**kw), R, k)
    boiling = block_peak_bytes(SpectralScreens(boiling_timescale=0.1, **kw), R, k)
    model = 8 * R * k * K * K + 24 * R * K * K
    plan = spectral_memory(n, 24.0, R, block=k, boiling=True) - spectral_memory(n, 24.0, R, block=k)
    assert plan == model
    assert 8 * R * k * K * K <= boiling - frozen <= model, (boiling - frozen, model)
