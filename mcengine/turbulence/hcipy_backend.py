"""hcipy's ``InfiniteAtmosphericLayer`` behind the :class:`PhaseScreens` interface.

A reference for benchmarks and fidelity comparisons, not for results: the layer lives on a
pixel grid (the phase-point pitch divided by ``oversampling``) and moves by an order-5 spline
sub-pixel shift, which has almost no temporal power above v / (2 pixel). At the 0.5 m pitch it
has only about 0.3 of the true D(2 ms) (docs/physics.md); `benchmarks/bench_screens.py` measures it.
The velocity is set every frame and the layer evolved by dt, so the displacement is the
rectangle-rule sum of the speeds.

How it moves, and what that does to D(τ): the layer is a screen on pixels of pitch/oversampling
that is extended row by row (Assémat-style extrusion) as it moves by whole pixels, and shifted by
the remaining sub-pixel fraction with an order-5 spline interpolation. The interpolation is a
low-pass filter at the pixel scale, so the sub-pixel motion of 1–10 ms (0.5–12 cm at 5–12 m/s)
carries far too little power. Measured here with
:func:`mcengine.turbulence.statistics.measure_structure` (32 × 32 points, 0.5 m pitch, 12 m/s,
L0 = 24 m, 3 realisations × 200 frames; ± one standard error):

============  ===============  ===============  ===============  ===============
oversampling  D(1 ms)/theory   D(2 ms)/theory   D(5 ms)/theory   D(10 ms)/theory
============  ===============  ===============  ===============  ===============
1             0.38 ± 0.05      0.39 ± 0.05      0.47 ± 0.05      0.59 ± 0.06
2             0.33 ± 0.02      0.40 ± 0.03      0.55 ± 0.03      0.71 ± 0.04
4             0.39 ± 0.005     0.50 ± 0.005     0.71 ± 0.007     0.88 ± 0.01
============  ===============  ===============  ===============  ===============

(physics.md's 74 × 74 figures, 0.26 / 0.30 / 0.52 at 1 / 2 / 10 ms on the pitch, are within two
standard errors of the first row at 10 ms and below it at 1–2 ms; the layer's small-scale
statistics depend on where the sub-pixel phase happens to be, so short samples scatter.) Because
of this deficit the ideal and analytic predictors are built from this generator's own measured
statistics by default (``atmosphere.statistics: auto``; :mod:`mcengine.predictors.statistics`).
"""
from __future__ import annotations

import math

import numpy as np
from .._torch import torch

from ..seeding import realisation_keys, seed_sequence

__all__ = ["HcipyScreens"]


class HcipyScreens:
    """R hcipy infinite layers, one per realisation, sampled at the phase points.

    Parameters are those of :class:`~mcengine.turbulence.PhaseScreens` plus ``oversampling``
    (hcipy pixels per phase-point pitch). ``duration``, ``max_speed``, ``resolution`` and the
    spectral sum's ``modes_per_octave`` and ``k_max`` are accepted for interface compatibility;
    the layer is endless. Only point sampling; no boiling.
    """

    def __init__(self, n=74, pitch=0.5, r0=0.769, L0=24.0, dt=1e-3, realisations=1, seed=0,
                 wind_direction=0.0, dtype=None, device="cpu", duration=None,
                 max_speed=None, sampling="point", resolution=None, oversampling=1,
                 backend="hcipy", modes_per_octave=None, k_max=None, boiling_timescale=None,
                 boiling_exponent=0.0, boiling_reference=1.0):
        import hcipy

        if boiling_timescale is not None:
            raise ValueError("boiling: the screens of backend 'hcipy' cannot boil; expected "
                             "backend torch")
        if sampling != "point":
            raise ValueError("sampling: the hcipy backend supports only 'point'")
        self.n, self.pitch, self.r0, self.L0, self.dt = int(n), float(pitch), float(r0), float(L0), float(dt)
        self.realisations = int(realisations)
        self.keys = realisation_keys(seed, self.realisations)
        self.oversampling = int(oversampling)
        self.dtype, self.device = torch.float64 if dtype is None else dtype, torch.device(device)
        self._direction = np.array([math.cos(math.radians(wind_direction)),
                                    math.sin(math.radians(wind_direction))])
        npix = self.n * self.oversampling
        grid = hcipy.make_pupil_grid(npix, self.n * self.pitch)
        wavelength = 500e-9  # any: Cn² and phase_for use the same one
        cn2 = hcipy.Cn_squared_from_fried_parameter(self.r0, wavelength)
        self._wavelength = wavelength
        self._layers = [
            hcipy.InfiniteAtmosphericLayer(grid, cn2, self.L0, velocity=0.0,
                                           seed=np.random.default_rng(seed_sequence(*k, stream="screen")))
            for k in self.keys]
        o = self.oversampling
        # pixel centres nearest the phase points (the point grid is centred like the pixels)
        self._take = np.arange(self.n) * o + o // 2
        self.reset()

    def reset(self):
        for layer in self._layers:
            layer.reset()
        self.frame = 0
        self.displacement = torch.zeros(self.realisations, dtype=torch.float64)

    @property
    def time(self) -> float:
        return self.frame * self.dt

    def steps(self, wind_speed):
        """Advance k frames: wind_speed Tensor (R, k) m/s -> Tensor (R, k, n, n) rad."""
        v = np.asarray(torch.as_tensor(wind_speed, dtype=torch.float64).cpu())
        R, k = v.shape
        npix = self.n * self.oversampling
        out = np.empty((R, k, self.n, self.n))
        for j in range(k):
            t = (self.frame + j) * self.dt
            for r, layer in enumerate(self._layers):
                if self.frame + j > 0:
                    layer.velocity = v[r, j] * self._direction
                    layer.evolve_until(t)
                ph = np.asarray(layer.phase_for(self._wavelength)).reshape(npix, npix)
                out[r, j] = ph[np.ix_(self._take, self._take)]
            if self.frame + j > 0:
                self.displacement += torch.as_tensor(v[:, j] * self.dt)
        self.frame += k
        return torch.as_tensor(out, dtype=self.dtype, device=self.device)

    def step(self, wind_speed):
        """Advance one frame: wind_speed Tensor (R,) -> Tensor (R, n, n)."""
        return self.steps(torch.as_tensor(wind_speed, dtype=torch.float64).reshape(-1, 1))[:, 0]
