"""Second-order statistics of a screen generator, measured from its own frames.

A lookup-table (ideal, scheduled) or analytic predictor is optimal only for the statistics it is
built from. With the exact strip (:class:`~mcengine.turbulence.PhaseScreens`) those are the von
Kármán ones; hcipy's layer on the phase-point grid has far less sub-pitch power (its D(2 ms) is
about 0.3 of theory, ``docs/physics.md``), so a table built from theory is not the optimum for
the screens actually simulated and ratios to it mean nothing. This module measures what a
predictor needs from any generator: the space-time structure function at constant wind speed

    D(o, ℓ; v) = E[(φ(x + oΔ, t + ℓ) − φ(x, t))²],

for grid offsets o = (rows, columns) with |o| ≤ S on each axis and frame lags 0 ≤ ℓ ≤ L
(negative lags follow from D(o, ℓ) = D(−o, −ℓ)). Each speed runs ``realisations`` independent
screens for ``frames`` frames; the average is over all point pairs, frames and realisations, and
its standard error comes from the spread of the per-realisation averages (ddof = 1), which is
honest about the strong correlation of squared increments across points and frames.

Why the structure function and not the covariance: a sample covariance over a 37 m grid is
dominated by the largest scales (L0 of tens of metres) and fluctuates by several rad² between
realisations, which would swamp the sub-pitch structure (D(1 cm) ≈ 0.007 rad²) that decides
prediction; increments cancel those scales. The covariance follows as K = C0 − D/2 with C0 the
von Kármán variance; a different C0 changes only the piston-like part of a predictor, which the
piston-removed residual discards.
"""
from __future__ import annotations

import numpy as np
from .._torch import torch

__all__ = ["measure_structure"]


def measure_structure(make_screens, speeds, max_offset, max_lag, frames=250, realisations=8,
                      warmup=0):
    """Structure function D(o, ℓ; v) of a screen generator at constant speeds.

    Parameters
    ----------
    make_screens : callable
        ``make_screens(speed, realisations)`` returns screens with ``.steps(v (R, k)) ->
        Tensor (R, k, n, n)`` rad (a fresh, independently seeded set for each speed).
    speeds : array_like (V,)
        Wind speeds in m/s.
    max_offset : int
        S: offsets −S…S grid steps on each axis.
    max_lag : int
        L: lags 0…L frames.
    frames : int
        Frames simulated per speed and realisation (more than ``max_lag``).
    realisations : int
        Independent screens per speed (at least 2, for the standard error).
    warmup : int
        Frames discarded first (a generator that starts from a special state).

    Returns
    -------
    D : ndarray (V, 2S+1, 2S+1, L+1)
        rad²; index ``[v, S + o_rows, S + o_columns, ℓ]``.
    se : ndarray (V, 2S+1, 2S+1, L+1)
        Standard error of each entry, rad².
    """
    speeds = np.atleast_1d(np.asarray(speeds, dtype=float))
    S, L = int(max_offset), int(max_lag)
    if frames <= L or realisations < 2:
        raise ValueError(f"measure_structure: expected frames > max_lag ({L}) and at least 2 "
                         f"realisations, got {frames} and {realisations}")
    D = np.zeros((speeds.size, 2 * S + 1, 2 * S + 1, L + 1))
    se = np.zeros_like(D)
    for i, v in enumerate(speeds):
        screens = make_screens(float(v), int(realisations))
        wind = torch.full((realisations, frames + warmup), float(v), dtype=torch.float64)
        phi = screens.steps(wind)[:, warmup:].to(torch.float64)           # (R, F, n, n)
        n = phi.shape[-1]
        for lag in range(L + 1):
            later, now = phi[:, lag:], phi[:, : frames - lag]
            for a in range(-S, S + 1):
                ra, rb = slice(max(a, 0), n + min(a, 0)), slice(max(-a, 0), n - max(a, 0))
                for b in range(-S, S + 1):
                    ca, cb = slice(max(b, 0), n + min(b, 0)), slice(max(-b, 0), n - max(b, 0))
                    inc = later[:, :, ra, ca] - now[:, :, rb, cb]
                    per = inc.square().mean(dim=(1, 2, 3))                 # (R,)
                    D[i, S + a, S + b, lag] = float(per.mean())
                    se[i, S + a, S + b, lag] = float(per.std() / realisations ** 0.5)
        del phi
    return D, se
