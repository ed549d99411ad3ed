"""The typed sections of a validated experiment: one frozen dataclass per schema section.

Generated from :data:`mcengine.config.SCHEMA` by ``python -m mcengine.gen_sections``; do not
edit by hand (``tests/test_gen_sections.py`` fails when this file is not what the schema
generates). :mod:`mcengine.config` re-exports the classes. No schema key has a default here:
the validator fills every one from the schema, the one place defaults live.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .schema import FrozenMap

__all__ = [
    "SystemSection",
    "AtmosphereSection",
    "WindSection",
    "EnsembleSection",
    "AnalysisSection",
    "OutputsSection",
    "RuntimeSection",
]


@dataclass(frozen=True)
class SystemSection:
    """The validated ``system`` section: grid, timing and noise.

    Attributes
    ----------
    n : int
        an integer number of phase points across, at least 4 (default 74).
    pitch : float
        a positive number of metres (default 0.5).
    aperture : str
        one of square, circular, elt (default 'square').
    diameter : float or None
        a positive number of metres (default None).
    obstruction : float
        a fraction of the diameter in [0, 1) (default 0.0).
    sampling : str
        one of point, subaperture (default 'point').
    wavelength : float
        a positive wavelength in metres (default 2.2e-06).
    loop_rate : float
        a positive frame rate in Hz (default 1000.0).
    delay : int
        an integer number of frames, at least 1 (default 2).
    noise_ratio : float
        a non-negative fraction of the reference variance (default 0.02).
    noise_reference : str
        one of point, pupil (default 'point').
    noise_rms : float or None
        a non-negative noise RMS in rad (default None).
    """

    __section__ = "system"

    n: int
    pitch: float
    aperture: str
    diameter: float | None
    obstruction: float
    sampling: str
    wavelength: float
    loop_rate: float
    delay: int
    noise_ratio: float
    noise_reference: str
    noise_rms: float | None

    def __hash__(self):
        # hashed by the values' repr: a few values are lists of pairs or mappings
        return hash(("system", repr(self)))


@dataclass(frozen=True)
class AtmosphereSection:
    """The validated ``atmosphere`` section: turbulence and its generator.

    Attributes
    ----------
    r0 : float
        a positive number of metres (default 0.13).
    r0_wavelength : float
        a positive wavelength in metres (default 5e-07).
    L0 : float
        a positive number of metres (default 24.0).
    r0_model : Any or None
        null or {timescale: T [s], spread: sigma of ln r0} (default None).
    wind_direction : float
        an angle in degrees (default 0.0).
    layers : Any
        a list of {fraction, L0, wind} layers (default ()).
    boiling : Any or None
        null or {timescale, exponent, reference} (default None).
    modes_per_octave : int
        a positive number of modes per octave (default 4).
    backend : str
        one of torch, hcipy (default 'torch').
    resolution : float
        a positive along-wind screen step in metres (default 0.001).
    oversampling : int
        a positive integer number of hcipy pixels per pitch (default 1).
    statistics : str
        one of auto, theory, generator (default 'auto').
    statistics_step : float
        a positive speed step in m/s (default 1.0).
    statistics_frames : int
        an integer number of frames, at least 20 (default 250).
    statistics_realisations : int
        an integer number of realisations, at least 2 (default 8).
    extra : FrozenMap
        The keys a plugin model declares (also attributes: ``atmosphere.scale``).
    """

    __section__ = "atmosphere"

    r0: float
    r0_wavelength: float
    L0: float
    r0_model: Any
    wind_direction: float
    layers: Any
    boiling: Any
    modes_per_octave: int
    backend: str
    resolution: float
    oversampling: int
    statistics: str
    statistics_step: float
    statistics_frames: int
    statistics_realisations: int
    #: the keys a plugin model declares, not in the schema (read as attributes all the same)
    extra: FrozenMap = FrozenMap()

    def __getattr__(self, key):
        if key.startswith("__") or key == "extra":    # unpickling looks before extra is set
            raise AttributeError(key)
        extra = self.__dict__.get("extra") or {}
        if key in extra:
            return extra[key]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {key!r}")

    def __hash__(self):
        # hashed by the values' repr: a few values are lists of pairs or mappings
        return hash(("atmosphere", repr(self)))


@dataclass(frozen=True)
class WindSection:
    """The validated ``wind`` section: the speed and direction model.

    Attributes
    ----------
    model : str
        one of constant, jump, artfima, night, measured (default 'constant').
    duration : float or None
        a positive run length in seconds (default None).
    speed : float
        a non-negative speed in m/s (default 12.0).
    v0 : float
        a non-negative speed in m/s (default 5.0).
    v1 : float
        a non-negative speed in m/s (default 12.0).
    t_jump : float
        a non-negative time in seconds (default 2.5).
    mean : float
        a non-negative mean speed in m/s (default 10.0).
    std : float
        a non-negative standard deviation in m/s (default 2.0).
    d : float
        a fractional order d in (-1, 2) (default 0.91).
    lam : float
        a non-negative tempering parameter (default 0.016).
    phi : tuple[float, ...]
        a list of AR coefficients (default (0.999,)).
    theta : tuple[float, ...]
        a list of MA coefficients (default (1.0047,)).
    fs : float
        a positive model sampling rate in Hz (default 20.0).
    night : str
        a night preset 2007-06-15, 2008-05-09 or 2006-11-22 (default '2007-06-15').
    section : float
        a positive section length in seconds (default 5.0).
    separation : float
        a non-negative gap between sections in seconds (default 600.0).
    hours : float
        a positive night length in hours (default 8.0).
    file : str or None
        a path to a CSV or netCDF wind file (default None).
    filter : bool
        true or false (default True).
    filter_cutoff : float
        a positive cut-off frequency in Hz (default 10.0).
    filter_order : int
        a filter order between 1 and 12 (default 4).
    direction_model : str
        one of constant, turn, wander, night, measured (default 'constant').
    direction : float or None
        an angle in degrees (default None).
    direction_end : float
        an angle in degrees (default 90.0).
    t_turn : float
        a non-negative time in seconds (default 1.0).
    turn_time : float
        a non-negative turn duration in seconds (default 0.2).
    direction_std : float
        a non-negative standard deviation in degrees (default 50.0).
    direction_tau : float
        a positive correlation time in seconds (default 10.0).
    extra : FrozenMap
        The keys a plugin model declares (also attributes: ``wind.gust_period``).
    """

    __section__ = "wind"

    model: str
    duration: float | None
    speed: float
    v0: float
    v1: float
    t_jump: float
    mean: float
    std: float
    d: float
    lam: float
    phi: tuple[float, ...]
    theta: tuple[float, ...]
    fs: float
    night: str
    section: float
    separation: float
    hours: float
    file: str | None
    filter: bool
    filter_cutoff: float
    filter_order: int
    direction_model: str
    direction: float | None
    direction_end: float
    t_turn: float
    turn_time: float
    direction_std: float
    direction_tau: float
    #: the keys a plugin model declares, not in the schema (read as attributes all the same)
    extra: FrozenMap = FrozenMap()

    def __getattr__(self, key):
        if key.startswith("__") or key == "extra":    # unpickling looks before extra is set
            raise AttributeError(key)
        extra = self.__dict__.get("extra") or {}
        if key in extra:
            return extra[key]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {key!r}")

    def __hash__(self):
        # hashed by the values' repr: a few values are lists of pairs or mappings
        return hash(("wind", repr(self)))


@dataclass(frozen=True)
class EnsembleSection:
    """The validated ``ensemble`` section: realisations, seed, chunk.

    Attributes
    ----------
    realisations : int
        a positive integer (default 6).
    seed : int
        a non-negative integer (default 0).
    chunk : int or None
        a positive number of realisations per task (default None).
    """

    __section__ = "ensemble"

    realisations: int
    seed: int
    chunk: int | None

    def __hash__(self):
        # hashed by the values' repr: a few values are lists of pairs or mappings
        return hash(("ensemble", repr(self)))


@dataclass(frozen=True)
class AnalysisSection:
    """The validated ``analysis`` section: window and reference.

    Attributes
    ----------
    window : Any or None
        null or [start, end] in seconds (default None).
    reference : str or None
        the name or kind of a configured predictor (default None).
    """

    __section__ = "analysis"

    window: Any
    reference: str | None

    def __hash__(self):
        # hashed by the values' repr: a few values are lists of pairs or mappings
        return hash(("analysis", repr(self)))


@dataclass(frozen=True)
class OutputsSection:
    """The validated ``outputs`` section: folder, probes, snapshots.

    Attributes
    ----------
    dir : str or None
        a folder path (default None).
    figures : bool
        true or false (default True).
    probes : tuple[tuple[int, int], ...]
        a list of [row, column] phase-point indices (default ()).
    snapshots : tuple[float, ...]
        a list of times in seconds (default ()).
    wind_psd : bool
        true or false (default False).
    turbulence : bool
        true or false (default False).
    contrast : Any or None
        null or {every: k, pad: p, separation: [lo, hi]} (default None).
    """

    __section__ = "outputs"

    dir: str | None
    figures: bool
    probes: tuple[tuple[int, int], ...]
    snapshots: tuple[float, ...]
    wind_psd: bool
    turbulence: bool
    contrast: Any

    def __hash__(self):
        # hashed by the values' repr: a few values are lists of pairs or mappings
        return hash(("outputs", repr(self)))


@dataclass(frozen=True)
class RuntimeSection:
    """The validated ``runtime`` section: device, dtype, threads, kernel, memory.

    Attributes
    ----------
    device : str
        one of cpu, cuda (default 'cpu').
    dtype : str
        one of float64, float32 (default 'float64').
    threads : Any
        a positive number of CPU threads or 'auto' (default 'auto').
    distributed : Any or None
        null, {local_workers: N} or {address: ...} (default None).
    block : int
        a positive number of frames per block update (default 32).
    kernel : str
        one of auto, compiled, torch (default 'auto').
    progress : bool
        true or false (default True).
    smoke : bool
        true or false (default False).
    memory : float or None
        a positive memory budget in GiB (default None).
    """

    __section__ = "runtime"

    device: str
    dtype: str
    threads: Any
    distributed: Any
    block: int
    kernel: str
    progress: bool
    smoke: bool
    memory: float | None

    def __hash__(self):
        # hashed by the values' repr: a few values are lists of pairs or mappings
        return hash(("runtime", repr(self)))
