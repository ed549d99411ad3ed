"""Turbulence: von Kármán theory, the phase-point grid, time-variant screens and noise."""
from .grid import PhaseGrid
from .noise import MeasurementNoise, noise_rms
from .layers import LayeredScreens
from .rotated import RotatedScreens
from .screens import PhaseScreens
from .spectral import SpectralScreens
from .von_karman import (
    r0_at_wavelength,
    von_karman_covariance,
    von_karman_psd,
    von_karman_structure_function,
    von_karman_variance,
)

__all__ = [
    "PhaseScreens",
    "SpectralScreens",
    "RotatedScreens",
    "LayeredScreens",
    "PhaseGrid",
    "MeasurementNoise",
    "noise_rms",
    "von_karman_covariance",
    "von_karman_structure_function",
    "von_karman_variance",
    "von_karman_psd",
    "r0_at_wavelength",
]
