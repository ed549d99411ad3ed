"""Boiling screens at 50 and 100 ms within a strict ±5 % of their exact space-time structure
function (docs/physics.md, "Boiling"), for every configuration tests/test_boiling.py checks at
1-10 ms: p = 0 at 0° and 30° (the closed form 2 [C(0) − e^{−τ/T} C(v τ)]), p = 2/3 (the
integral over the generator's cells, :func:`~mcengine.turbulence.spectral.space_time_covariance`),
two layers, and pure boiling at v = 0.

Sample sizes. At 50-100 ms the squared increments are correlated over the whole grid and run
(the large scales carry D there), so tests/test_boiling.py's 16 realisations of an 8 × 8 grid
give standard errors of 2-6 % and it can bound the mean only by max(5 %, 4 s.e.). Here the
sample is made for the long lags: a 16 × 16 grid (more of each screen averaged) and 64
realisations, with the mode grid cut at k_max = 10 m⁻¹ (the scales below 10 cm change D at
50-100 ms by 0.1 %, which the theory accounts for: it integrates the same cells, and is
checked against the closed form below). At 32 realisations the standard errors were 0.8 %
(50 ms) and 1.3 % (100 ms), too close to the 1.25 % this file requires; at 64 they are
0.6-0.8 % and 0.8-1.15 % over the five configurations (means within 1.6 % of theory, single
realisations within 28 %), so ±5 % is 4.3 standard errors or more, and each check also
requires the standard error below 1.25 % so the tolerance, not the sample, is what binds.
About 8 s of one core per configuration: marked slow. T = 0.2 s makes the boiling term
34-46 % of D at these lags (11-19 % with p = 2/3), so frozen amplitudes (α ignored) fail by
far, and so does an exponent ignored (checked).
"""
import math

import numpy as np
import pytest
import torch
from _boiling_theory import (DT, L0, R0, T, V, cell_integral, closed_form, screen_frames,
                             temporal_d as _temporal_d)

from mcengine.turbulence import LayeredScreens, PhaseScreens
from mcengine.turbulence.spectral import space_time_covariance

pytestmark = [pytest.mark.slow, pytest.mark.exclusive]

GRID = dict(modes_per_octave=2, k_max=10.0)
LAGS = (50, 100)                                 # frames = ms
N, R, FRAMES = 16, 64, 2000


def check(ratios, label):
    """Mean within ±5 % with its s.e. below 1.25 %; every realisation within 35 %."""
    m = ratios.mean()
    sem = ratios.std(ddof=1) / math.sqrt(ratios.size)
    assert abs(m - 1) < 0.05 and sem < 0.0125, (label, m, sem)
    assert np.all(np.abs(ratios - 1) < 0.35), (label, ratios)


def temporal_d(phi):
    return _temporal_d(phi, LAGS)


def frames(screens, speed, layers=None):
    return screen_frames(screens, (R,) if layers is None else (R, layers), speed, FRAMES)


def integral(theta, speed, boiling, r0=R0):
    """Over the generator's cells, k_max = 10 m⁻¹."""
    return cell_integral(theta, speed, boiling, LAGS, GRID, r0)


def test_the_cut_mode_grid_keeps_the_closed_form_at_long_lags():
    """What k_max = 10 m⁻¹ leaves out moves D(50-100 ms) by less than 0.3 %."""
    for theta in (0.0, 30.0):
        assert np.allclose(integral(theta, V, (T, 0.0, 1.0)), closed_form(V, LAGS), rtol=3e-3)


@pytest.mark.parametrize("theta", [0.0, 30.0])
def test_long_lags_p0_closed_form(theta):
    s = PhaseScreens(n=N, r0=R0, L0=L0, realisations=R, seed=[(51, int(theta), r)
                                                                for r in range(R)],
                     wind_direction=theta, dtype=torch.float32, boiling_timescale=T, **GRID)
    d = temporal_d(frames(s, V))
    th = integral(theta, V, (T, 0.0, 1.0))
    # without boiling D would be far lower: the check sees α
    frozen = integral(theta, V, None)
    assert np.all(frozen < 0.75 * th)
    for i, k in enumerate(LAGS):
        check(d[:, i] / th[i], (theta, k))


def test_long_lags_p_two_thirds():
    boil = (T, 2.0 / 3.0, 1.0)
    s = PhaseScreens(n=N, r0=R0, L0=L0, realisations=R, seed=[(52, r) for r in range(R)],
                     wind_direction=30.0, dtype=torch.float32, boiling_timescale=boil[0],
                     boiling_exponent=boil[1], boiling_reference=boil[2], **GRID)
    d = temporal_d(frames(s, V))
    th = integral(30.0, V, boil)
    # the exponent matters at these lags by more than the tolerance
    assert np.all(np.abs(integral(30.0, V, (T, 0.0, 1.0)) / th - 1) > 0.1)
    for i, k in enumerate(LAGS):
        check(d[:, i] / th[i], k)


def test_long_lags_two_layers():
    """Layer 0: 0°, p = 0, T; layer 1: 30°, T = 0.5 s, p = 1: D = D₀ + D₁."""
    f = (0.6, 0.4)
    s = LayeredScreens(n=N, r0=R0, L0=L0, realisations=R, seed=[(53, r) for r in range(R)],
                       fractions=f, wind_direction=(0.0, 30.0), dtype=torch.float32,
                       boiling_timescale=(T, 0.5), boiling_exponent=(0.0, 1.0), **GRID)
    d = temporal_d(frames(s, V, layers=2))
    r0s = R0 * np.asarray(f) ** (-3 / 5)
    th = integral(0.0, V, (T, 0.0, 1.0), r0s[0]) + integral(30.0, V, (0.5, 1.0, 1.0), r0s[1])
    for i, k in enumerate(LAGS):
        check(d[:, i] / th[i], k)


def test_long_lags_pure_boiling():
    """v = 0: D(τ) = 2 C(0) (1 − e^{−τ/T}) over the cells."""
    s = PhaseScreens(n=N, r0=R0, L0=L0, realisations=R, seed=[(54, r) for r in range(R)],
                     dtype=torch.float32, boiling_timescale=T, **GRID)
    d = temporal_d(frames(s, 0.0))
    th = integral(0.0, 0.0, (T, 0.0, 1.0))
    c0 = space_time_covariance([[0.0, 0.0]], 0, R0, L0, DT, None, **GRID)[0]
    assert np.allclose(th, 2 * c0 * (1 - np.exp(-np.asarray(LAGS) * DT / T)), rtol=1e-9)
    for i, k in enumerate(LAGS):
        check(d[:, i] / th[i], k)
