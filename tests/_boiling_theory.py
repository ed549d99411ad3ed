"""The boiling tests' atmosphere, estimator and theory (docs/physics.md, "Boiling"), shared by
tests/test_boiling.py (1-100 ms) and tests/test_boiling_long_lags.py (50-100 ms).

Each mode of the spectral sum is a stationary AR(1) process per frame, so the ensemble
covariance is C(s, ℓ) = ∫ W α(κ)^ℓ cos(2π κ·s) d²κ and the temporal structure function at one
point is D(τ) = 2 [C(0, 0) − C(v τ, τ/dt)]: for exponent 0 the closed form
2 [C(0) − e^{−τ/T} C(v τ)] with the von Kármán C, otherwise the integral over the generator's
own cells (:func:`~mcengine.turbulence.spectral.space_time_covariance`).
"""
import math

import numpy as np
import torch

from mcengine.turbulence import von_karman_covariance, von_karman_variance
from mcengine.turbulence.spectral import space_time_covariance

#: r0 (m), L0 (m), frame interval (s), wind speed (m/s), boiling timescale (s)
R0, L0, DT, V, T = 0.769, 8.0, 1e-3, 12.0, 0.2


def temporal_d(phi, lags):
    """Per-realisation D(τ) at ``lags`` frames: phi (R, F, n, n) -> (R, len(lags))."""
    # one realisation at a time: (F, n, n) temporaries, not the whole sample's
    return np.array([[float(((x[k:] - x[:-k]) ** 2).mean()) for k in lags] for x in phi])


def screen_frames(screens, shape, speed, frames):
    """``frames`` frames at a constant ``speed`` (blocks of 100: the innovations of a block
    are drawn at once, and the frames do not depend on the blocks), float64; ``shape`` is
    (R,) or (R, L) for layered screens."""
    assert frames % 100 == 0, frames
    v = torch.full((*shape, 100), speed)
    out = None
    for t in range(0, frames, 100):
        x = screens.steps(v)
        if out is None:
            out = torch.empty((x.shape[0], frames, *x.shape[2:]), dtype=torch.float64)
        out[:, t:t + 100] = x
    return out


def closed_form(speed, lags, timescale=T, r0=R0):
    """2 [C(0) − e^{−τ/T} C(v τ)] at ``lags`` frames (boiling exponent 0)."""
    tau = np.asarray(lags) * DT
    return 2 * (von_karman_variance(r0, L0)
                - np.exp(-tau / timescale) * von_karman_covariance(speed * tau, r0, L0))


def cell_integral(theta, speed, boiling, lags, grid, r0=R0):
    """2 [C(0, 0) − C(v τ ê, τ/dt)] at ``lags`` frames by quadrature over the cells of the
    generator's mode ``grid`` (modes_per_octave, k_max); ``boiling`` (T, p, κ0) or None."""
    tau = np.asarray(lags) * DT
    e = np.array([math.cos(math.radians(theta)), math.sin(math.radians(theta))])
    c0 = space_time_covariance([[0.0, 0.0]], 0, r0, L0, DT, None, **grid)[0]
    return 2 * (c0 - space_time_covariance(speed * tau[:, None] * e, np.asarray(lags), r0, L0,
                                           DT, boiling, **grid))
