"""mcengine: Monte-Carlo engine for data-driven wavefront prediction under time-variant turbulence.

The public API is small (:func:`run` takes an experiment and predictors from Python and
returns the results Dataset; plugins subclass :class:`Predictor`, see ``docs/predictors.md``); everything else is reachable through the subpackages
(:mod:`mcengine.turbulence`, :mod:`mcengine.wind`, :mod:`mcengine.predictors`).
"""
from . import _reproducible

_reproducible.request()       # before anything below can start MKL

from .api import run  # noqa: E402
from .config import ConfigError, ExperimentConfig, load_config, parse_config
from .ensemble import run_experiment
from .errors import InputError
from .metrics import tracking_metrics
from .predictors import PREDICTORS, RLS, Field, Predictor, PredictorContext, build_predictor
from .results import open_dataset, write_dataset
from .turbulence import (MeasurementNoise, PhaseGrid, PhaseScreens, von_karman_covariance,
                         von_karman_structure_function)
from .wind import ARTFIMA, wind_series

from ._version import __version__  # noqa: E402,F401

__all__ = [
    "run",
    "Predictor",
    "Field",
    "load_config",
    "parse_config",
    "ExperimentConfig",
    "ConfigError",
    "InputError",
    "run_experiment",
    "open_dataset",
    "write_dataset",
    "tracking_metrics",
    "PhaseScreens",
    "PhaseGrid",
    "MeasurementNoise",
    "von_karman_covariance",
    "von_karman_structure_function",
    "ARTFIMA",
    "wind_series",
    "RLS",
    "PREDICTORS",
    "PredictorContext",
    "build_predictor",
]
