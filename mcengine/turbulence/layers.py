"""Layered frozen flow: independent von Kármán layers, each with its own wind path.

Layer l carries the Cn² fraction fₗ (Σ fₗ = 1), so r0ₗ = r0 · fₗ^(−3/5) and, with the
layers independent, C_total = Σₗ C(·; r0ₗ, L0ₗ) and D_total = Σₗ D(·; r0ₗ, L0ₗ), each with
its own displacement cₗ(t) − cₗ(t′) (physics.md, "Wind vectors and layers"). Each layer is a
:class:`~mcengine.turbulence.screens.PhaseScreens` (the strip when its direction is a constant
multiple of 90°, the spectral sum in the wind's frame for another constant angle, else the
spectral sum) with what that class makes exact; memory is the sum
of the layers'. A layer may boil (its own T, p, κ0; always the spectral sum). Layer 0 of realisation key k draws from k itself, layer l > 0 from (*k, l),
so a one-layer LayeredScreens equals PhaseScreens.
"""
from __future__ import annotations


import numpy as np
from .._torch import torch

from ..seeding import realisation_keys
from .screens import PhaseScreens

__all__ = ["LayeredScreens", "check_fractions"]


def check_fractions(fractions, path="atmosphere.layers"):
    """Validated Cn² fractions: a non-empty list of positive numbers summing to 1 (±1e-6)."""
    f = np.asarray(fractions, dtype=float).reshape(-1)
    if f.size == 0 or not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise ValueError(f"{path}: expected positive Cn2 fractions, got {list(fractions)!r}")
    if abs(f.sum() - 1.0) > 1e-6:
        raise ValueError(f"{path}: expected Cn2 fractions summing to 1, got "
                         f"{[float(x) for x in f]} (sum {f.sum():g})")
    return f


class LayeredScreens:
    """R realisations of L independent frozen-flow layers summed at the phase points.

    Parameters
    ----------
    n, pitch, r0, L0, dt, realisations, seed, dtype, duration, device, sampling, resolution
        As :class:`PhaseScreens`; ``r0`` is the total. ``L0`` a float or one per layer.
        (Positional order: n, pitch, r0, L0, dt, realisations, seed, fractions, dtype,
        duration, max_speed.)
    fractions : sequence of L floats
        Cn² fractions, summing to 1.
    max_speed : float, (R,) or (R, L)
        Highest speed of each layer (sizes the strips).
    wind_direction : float or sequence of L floats
        Each layer's (initial) direction, degrees.
    method : {'auto', 'strip', 'rotated', 'spectral'}, a screens class, or a sequence of L of them
        Per layer; a layer whose direction changes needs ``'spectral'``. A class (the
        generator :func:`~mcengine.turbulence.screens.screen_generator` chose) is built with
        the arguments of :class:`PhaseScreens` and that layer's ``options``.
    options : sequence of L dicts, optional
        Further constructor arguments of each layer's class (a generator's own keys).
    modes_per_octave, k_max
        Spectral layers' mode grid.
    boiling_timescale : float, None or sequence of L
        Each layer's boiling timescale T in s (None: that layer is frozen flow).
    boiling_exponent, boiling_reference : float or sequence of L
        Each layer's p and κ0 (cycles/m) of τ(κ) = T (|κ| / κ0)^(−p).

    Attributes
    ----------
    layers : list of L screens
    r0s : ndarray (L,)
        r0ₗ = r0 fₗ^(−3/5).
    """

    def __init__(self, n=74, pitch=0.5, r0=0.769, L0=24.0, dt=1e-3, realisations=1, seed=0,
                 fractions=(1.0,), dtype=None, duration=10.0, max_speed=25.0,
                 device="cpu", sampling="point", wind_direction=0.0, method="auto",
                 modes_per_octave=4, k_max=2000.0, resolution=1e-3, boiling_timescale=None,
                 boiling_exponent=0.0, boiling_reference=1.0, options=None):
        f = check_fractions(fractions, "fractions")
        L = f.size
        R = int(realisations)
        keys = realisation_keys(seed, R)
        L0s = np.broadcast_to(np.asarray(L0, dtype=float), (L,))
        dirs = np.broadcast_to(np.asarray(wind_direction, dtype=float), (L,))
        methods = [method] * L if isinstance(method, (str, type)) else list(method)
        if len(methods) != L:
            raise ValueError(f"method: expected one per layer ({L}), got {method!r}")
        options = [{}] * L if options is None else list(options)
        if len(options) != L:
            raise ValueError(f"options: expected one mapping per layer ({L}), got {options!r}")
        names = ("boiling_timescale", "boiling_exponent", "boiling_reference")
        boil = []
        for name, x in zip(names, (boiling_timescale, boiling_exponent, boiling_reference)):
            x = list(x) if isinstance(x, (list, tuple, np.ndarray)) else [x] * L
            if len(x) != L:
                raise ValueError(f"{name}: expected one value or one per layer ({L}), got {x!r}")
            boil.append(x)
        vmax = np.asarray(max_speed, dtype=float)
        vmax = np.broadcast_to(vmax[:, None] if vmax.ndim == 1 else vmax, (R, L))
        self.r0s = r0 * f ** (-3.0 / 5.0)
        self.fractions, self.realisations, self.n, self.dt = f, R, int(n), float(dt)
        self.layers = []
        for l in range(L):
            lk = keys if l == 0 else [(*k, l) for k in keys]
            make, how = (methods[l], {}) if isinstance(methods[l], type) else \
                (PhaseScreens, {"method": methods[l]})
            self.layers.append(make(
                n=n, pitch=pitch, r0=float(self.r0s[l]), L0=float(L0s[l]), dt=dt,
                realisations=R, seed=lk, wind_direction=float(dirs[l]), dtype=dtype,
                device=device, duration=duration, max_speed=vmax[:, l], sampling=sampling,
                modes_per_octave=modes_per_octave, k_max=k_max,
                resolution=resolution, boiling_timescale=boil[0][l],
                boiling_exponent=boil[1][l], boiling_reference=boil[2][l], **how,
                **options[l]))
        self.frame = 0

    def reset(self):
        """Every layer back to frame 0."""
        for s in self.layers:
            s.reset()
        self.frame = 0

    def steps(self, wind_speed, wind_direction=None):
        """Advance k frames.

        Parameters
        ----------
        wind_speed : Tensor (R, L, k)
            Each layer's speed, m/s.
        wind_direction : Tensor (R, L, k) or None
            Each layer's direction, degrees; None: each layer's constant direction.

        Returns
        -------
        Tensor (R, k, n, n)
            Sum of the layers' phase, rad.
        """
        v = torch.as_tensor(wind_speed, dtype=torch.float64)
        L = len(self.layers)
        if v.ndim != 3 or v.shape[:2] != (self.realisations, L):
            raise ValueError(f"wind_speed: expected a Tensor (R={self.realisations}, L={L}, k), "
                             f"got shape {tuple(v.shape)}")
        th = None if wind_direction is None else torch.as_tensor(wind_direction,
                                                                 dtype=torch.float64)
        if th is not None and th.shape != v.shape:
            raise ValueError(f"wind_direction: expected a Tensor (R, L, k) = {tuple(v.shape)}, "
                             f"got shape {tuple(th.shape)}")
        out = None
        for l, s in enumerate(self.layers):
            phi = s.steps(v[:, l], None if th is None else th[:, l])
            out = phi if out is None else out.add_(phi)
        self.frame += v.shape[2]
        return out

    def step(self, wind_speed, wind_direction=None):
        """One frame: ``wind_speed`` (R, L), ``wind_direction`` (R, L) or None -> (R, n, n)."""
        v = torch.as_tensor(wind_speed, dtype=torch.float64)[..., None]
        th = None if wind_direction is None else \
            torch.as_tensor(wind_direction, dtype=torch.float64)[..., None]
        return self.steps(v, th)[:, 0]
