"""Measurement noise: white Gaussian per point, frame and realisation, from its own stream."""
from __future__ import annotations

from typing import Mapping

from .._torch import torch

from ..errors import InputError
from ..schema import section_key
from ..seeding import realisation_keys, torch_generator
from .von_karman import von_karman_variance

__all__ = ["MeasurementNoise", "noise_rms", "noise_reference_variance"]


def noise_reference_variance(reference: str, r0: float, L0: float, grid) -> float:
    """The variance the noise ratio multiplies, rad².

    ``'point'`` is C(0), the phase variance at a point; ``'pupil'`` the expected
    piston-removed variance over the grid's valid points (:meth:`PhaseGrid.pupil_variance`).
    The paper's "50 times smaller than the full wavefront phase variance" fits either
    (docs/physics.md), so every dataset records which one was used.
    """
    if reference == "point":
        return von_karman_variance(r0, L0)
    if reference == "pupil":
        return grid.pupil_variance(r0, L0)
    raise InputError(f"system.noise_reference: expected one of point, pupil, got {reference!r}")


def noise_rms(system: Mapping, r0: float, L0: float, grid) -> float:
    """Per-point noise RMS in rad for a validated ``system`` section.

    Parameters
    ----------
    system : SystemSection, or a Mapping with these keys
        Keys ``noise_rms`` (absolute, rad, wins when set), ``noise_ratio`` and
        ``noise_reference``.
    r0, L0 : float
        Fried parameter at the sensing wavelength and outer scale, metres.
    grid : PhaseGrid
        Needed for the ``'pupil'`` reference.
    """
    absolute = section_key(system, "system", "noise_rms")
    if absolute is not None:
        return float(absolute)
    ref = noise_reference_variance(section_key(system, "system", "noise_reference"), r0, L0,
                                   grid)
    return float((section_key(system, "system", "noise_ratio") * ref) ** 0.5)


class MeasurementNoise:
    """White Gaussian measurement noise, each realisation from its own seeded generator.

    Parameters
    ----------
    shape : tuple of int
        Shape of one frame, e.g. (n, n).
    rms : float
        Standard deviation in rad.
    keys : int or sequence of tuple
        Realisation keys as for :class:`PhaseScreens` (stream ``'noise'``).
    dtype, device : torch dtype and device of the samples.

    Notes
    -----
    The per-realisation loop is over RNG draws only, each a whole unit of frames: it is what
    makes realisation r's noise independent of how many realisations share the batch. (Drawing
    the realisations side by side on two threads halved a draw alone, 0.115 to 0.063 ms per
    realisation-frame at 74², but not in the frame loop, 0.12-0.15 ms either way: not done.)
    Draws are made in fixed units of :attr:`UNIT` frames and served from a buffer, so the
    stream is also independent of how many frames each call asks for (the engine's block):
    torch's normal sampler consumes its generator differently for different draw sizes
    unless they are multiples of 16 values (a 74 × 74 frame is not).
    """

    #: frames per generator draw (10: the engine's former block, so earlier results stand)
    UNIT = 10

    def __init__(self, shape, rms, keys, dtype=None, device="cpu", realisations=None):
        self.shape = tuple(int(s) for s in shape)
        self.rms = float(rms)
        if not self.rms >= 0:
            raise ValueError(f"rms: expected a non-negative noise RMS in rad, got {rms!r}")
        if realisations is None:
            realisations = 1 if isinstance(keys, int) else len(keys)
        self.keys = realisation_keys(keys, realisations)
        self.dtype, self.device = torch.float64 if dtype is None else dtype, torch.device(device)
        self._gens = [torch_generator(*k, stream="noise") for k in self.keys]
        self._buffer = torch.empty((len(self._gens), 0, *self.shape), dtype=torch.float64)

    @property
    def realisations(self) -> int:
        return len(self.keys)

    def sample(self, k: int = 1):
        """The next k frames of noise, Tensor (R, k, *shape) in rad."""
        have = self._buffer.shape[1]
        if have < k:
            units = -(-(k - have) // self.UNIT)
            new = torch.empty((len(self._gens), have + units * self.UNIT, *self.shape),
                              dtype=torch.float64)
            new[:, :have] = self._buffer
            for r, g in enumerate(self._gens):
                for u in range(units):
                    # randn's own fill (normal_ on a contiguous unit), in place: no copy
                    new[r, have + u * self.UNIT:have + (u + 1) * self.UNIT].normal_(generator=g)
            self._buffer = new
        out, self._buffer = self._buffer[:, :k], self._buffer[:, k:]
        return (out * self.rms).to(device=self.device, dtype=self.dtype)
