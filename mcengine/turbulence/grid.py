"""Phase-point grid of the idealised wavefront sensor, and its aperture.

The paper's sensor measures the phase at the centres of 74 × 74 subapertures of 0.5 m
(square aperture). ``sampling='subaperture'`` instead reports the mean phase over each
0.5 m × 0.5 m subaperture; the screens implement it exactly in the spectral domain.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .von_karman import von_karman_covariance, von_karman_variance

__all__ = ["PhaseGrid", "APERTURES", "SAMPLINGS"]

APERTURES = ("square", "circular", "elt")
SAMPLINGS = ("point", "subaperture")


def _frozen(a: np.ndarray) -> np.ndarray:
    """``a`` made read-only: one grid is every predictor's (PredictorContext.grid) and the
    engine's, so a predictor that wrote into its mask would change what the others score."""
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class PhaseGrid:
    """An n × n grid of phase points at ``pitch`` metres, centred on the optical axis.

    Parameters
    ----------
    n : int
        Points across (74 for the paper's METIS-scale system).
    pitch : float
        Point spacing in metres (0.5).
    aperture : {'square', 'circular', 'elt'}
        Which points are valid. ``square`` keeps all of them (as the paper); ``circular`` keeps
        points within ``diameter``/2 and outside ``obstruction`` · ``diameter``/2; ``elt`` uses
        hcipy's ``make_elt_aperture`` (scaled to ``diameter``), a subaperture counting as valid
        when at least half of it is lit.
    diameter : float, optional
        Aperture diameter in metres; default ``n * pitch``.
    obstruction : float
        Central obstruction as a fraction of the diameter (circular aperture).
    sampling : {'point', 'subaperture'}
        Point samples (the paper's idealised sensor) or subaperture averages.
    """

    n: int = 74
    pitch: float = 0.5
    aperture: str = "square"
    diameter: float | None = None
    obstruction: float = 0.0
    sampling: str = "point"

    def __post_init__(self):
        if int(self.n) != self.n or self.n < 2:
            raise ValueError(f"n: expected an integer >= 2, got {self.n!r}")
        if not self.pitch > 0:
            raise ValueError(f"pitch: expected a positive number of metres, got {self.pitch!r}")
        if self.aperture not in APERTURES:
            raise ValueError(f"aperture: expected one of {', '.join(APERTURES)}, got {self.aperture!r}")
        if self.sampling not in SAMPLINGS:
            raise ValueError(f"sampling: expected one of {', '.join(SAMPLINGS)}, got {self.sampling!r}")
        if not 0 <= self.obstruction < 1:
            raise ValueError(f"obstruction: expected a fraction in [0, 1), got {self.obstruction!r}")

    @property
    def size(self) -> float:
        """Side of the square the points tile, in metres (n · pitch)."""
        return self.n * self.pitch

    @property
    def D(self) -> float:
        """Aperture diameter in metres."""
        return self.size if self.diameter is None else float(self.diameter)

    @cached_property
    def coords(self):
        """Point coordinates ``(x, y)``, each ndarray (n, n) in metres; x varies along axis 1."""
        c = (np.arange(self.n) - (self.n - 1) / 2.0) * self.pitch
        y, x = np.meshgrid(c, c, indexing="ij")
        return _frozen(x), _frozen(y)

    @cached_property
    def mask(self) -> np.ndarray:
        """Valid points, bool ndarray (n, n), read-only."""
        return _frozen(self._mask())

    def _mask(self) -> np.ndarray:
        if self.aperture == "square":
            return np.ones((self.n, self.n), dtype=bool)
        if self.aperture == "circular":
            x, y = self.coords
            r = np.hypot(x, y)
            return (r <= self.D / 2.0) & (r >= self.obstruction * self.D / 2.0)
        import hcipy

        grid = hcipy.make_pupil_grid(self.n, self.size)
        elt = hcipy.make_elt_aperture(normalized=True)
        lit = hcipy.evaluate_supersampled(
            lambda g: elt(g.scaled(1.0 / self.D)), grid, 8)
        return np.asarray(lit).reshape(self.n, self.n) >= 0.5

    @property
    def valid_count(self) -> int:
        """Number of valid points."""
        return int(self.mask.sum())

    def pupil_variance(self, r0: float, L0: float) -> float:
        """Expected piston-removed phase variance over the valid points (point samples).

        ``E[(1/N) Σ (φ_i − φ̄)²] = C(0) − (1/N²) Σ_ij C(|x_i − x_j|)``, summed exactly over
        point pairs through the mask's autocorrelation.

        Parameters
        ----------
        r0, L0 : float
            Fried parameter (at the sensing wavelength) and outer scale, metres.

        Returns
        -------
        float
            Variance in rad².
        """
        m = self.mask.astype(float)
        N = m.sum()
        size = 2 * self.n - 1
        f = np.fft.rfft2(m, s=(size, size))
        counts = np.fft.irfft2(f * np.conj(f), s=(size, size))
        counts = np.fft.fftshift(np.rint(counts))
        off = (np.arange(size) - (self.n - 1)) * self.pitch
        dy, dx = np.meshgrid(off, off, indexing="ij")
        cov = von_karman_covariance(np.hypot(dx, dy), r0, L0)
        return float(von_karman_variance(r0, L0) - (counts * cov).sum() / N ** 2)
