"""Seeing that changes: the Fried parameter r0(t) as a stationary log-normal process.

``atmosphere.r0_model: {timescale: T, spread: σ}`` (docs/physics.md, "Seeing that changes"):

    ln r0(t) = ln r0 + σ X(t),

X a unit-variance Ornstein–Uhlenbeck process of correlation time T, sampled exactly at the
loop rate (AR(1), a = e^(−dt/T), stationary start X(0) ~ N(0, 1)). ``atmosphere.r0`` is then
the *median* of r0(t) (its mean is r0 e^(σ²/2)). Each frame's phase is the constant-r0 phase
times

    s(t) = (r0(t) / r0)^(−5/6) = e^(−(5/6) σ X(t)),

the same factor for every layer (a common seeing change): the phase variance goes as
r0^(−5/3), so each frame is, given r0(t), exactly von Kármán at r0(t). X is independent of the
screens, so the scaled phase's space-time covariance is C(Δx, τ) · E[s(t) s(t+τ)], with
E[s(t) s(t+τ)] = exp((5/6)² σ² (1 + e^(−τ/T))) (:func:`scale_correlation`).

Realisation r draws X from ``numpy_generator(seed, case, r, stream="seeing")``: its numbers
depend on its key only, never on the chunk. The measurement noise, the noise_ratio it was set
from and every predictor's design stay at the median r0.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from .._torch import torch

from ..seeding import numpy_generator

__all__ = ["log_r0_series", "r0_series", "phase_scale", "scale_correlation", "seeing_bytes"]


def log_r0_series(keys: Sequence[Sequence[int]], T: int, dt: float, timescale: float,
                  spread: float) -> np.ndarray:
    """σ X(t): the log of r0(t)/r0 of every realisation and frame.

    Parameters
    ----------
    keys : sequence of R tuples
        Realisation keys ``(seed, case, realisation)``.
    T : int
        Frames.
    dt : float
        Frame interval, s.
    timescale, spread : float
        The OU correlation time T (s, > 0) and σ (≥ 0) of ln r0.

    Returns
    -------
    ndarray (R, T) float64
    """
    from scipy.signal import lfilter     # slow to import; a constant r0 needs none

    a = math.exp(-float(dt) / float(timescale))
    e = np.stack([numpy_generator(*key, stream="seeing").standard_normal(int(T))
                  for key in keys]) if len(keys) else np.zeros((0, int(T)))
    # x_0 = e_0 (stationary start), x_t = a x_(t−1) + √(1 − a²) e_t: unit variance at every t
    e[:, 1:] *= math.sqrt(1.0 - a * a)
    return float(spread) * lfilter([1.0], [1.0, -a], e, axis=1)


def r0_series(model, r0: float, dt: float, T: int, keys) -> np.ndarray | None:
    """r0(t) in metres, ndarray (R, T) float64, or None for a constant r0 (``model`` None).

    ``model`` is the validated ``atmosphere.r0_model`` mapping {timescale, spread}; ``r0`` the
    median (``atmosphere.r0`` at the sensing wavelength)."""
    if model is None:
        return None
    x = log_r0_series(keys, T, dt, model["timescale"], model["spread"])
    return float(r0) * np.exp(x)


def phase_scale(r0_t, r0: float, dtype=None, device="cpu") -> torch.Tensor:
    """s(t) = (r0(t)/r0)^(−5/6): the factor on each frame's phase, Tensor (R, T)."""
    r = torch.as_tensor(np.asarray(r0_t, dtype=np.float64) / float(r0))
    return r.pow(-5.0 / 6.0).to(device=device, dtype=torch.float64 if dtype is None else dtype)


def scale_correlation(tau, timescale: float, spread: float):
    """E[s(t) s(t+τ)] = exp((5/6)² σ² (1 + e^(−τ/T))) for the log-normal model (τ in s)."""
    rho = np.exp(-np.abs(np.asarray(tau, dtype=float)) / float(timescale))
    return np.exp((5.0 / 6.0) ** 2 * float(spread) ** 2 * (1.0 + rho))


def seeing_bytes(frames: int, block: int, points: int, b: int) -> int:
    """Bytes one realisation adds for r0(t): the innovations, the filtered series and r0(t)
    (float64, T each), the scale in the run's dtype (``b`` bytes) and the scaled block
    of ``block`` frames of ``points`` values (the record, float64, is counted with the
    per-frame records)."""
    return int(frames) * (3 * 8 + b) + int(block) * int(points) * b
