"""mcengine: Monte-Carlo engine for data-driven wavefront prediction under time-variant turbulence.

The public API is small (:func:`run` takes an experiment and predictors from Python and
returns the results Dataset; plugins subclass :class:`Predictor`, see ``docs/predictors.md``); everything else is reachable through the subpackages
(:mod:`mcengine.turbulence`, :mod:`mcengine.wind`, :mod:`mcengine.predictors`).

The names below are loaded on first use (PEP 562), so ``import mcengine`` and the command
line's ``--help`` do not pay for torch, xarray and scipy until something needs them.
"""
from . import _reproducible

_reproducible.request()       # before anything can start MKL or torch's OpenMP threads

import importlib as _importlib  # noqa: E402
import importlib.util  # noqa: E402,F401  (find_spec)

from ._version import __version__  # noqa: E402,F401

#: public name -> the module that defines it
_EXPORTS = {
    "run": "api",
    "ConfigError": "config", "ExperimentConfig": "config", "load_config": "config",
    "parse_config": "config",
    "run_experiment": "runs",
    "InputError": "errors",
    "tracking_metrics": "metrics",
    "PREDICTORS": "predictors", "RLS": "predictors", "Field": "predictors",
    "Predictor": "predictors", "PredictorContext": "predictors",
    "build_predictor": "predictors",
    "open_dataset": "results", "write_dataset": "results",
    "MeasurementNoise": "turbulence", "PhaseGrid": "turbulence", "PhaseScreens": "turbulence",
    "von_karman_covariance": "turbulence", "von_karman_structure_function": "turbulence",
    "ARTFIMA": "wind", "wind_series": "wind",
}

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


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        # a subpackage not imported yet (``mcengine.turbulence`` after ``import mcengine``)
        if name.startswith("__") or _importlib.util.find_spec(f"{__name__}.{name}") is None:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        return _importlib.import_module(f".{name}", __name__)
    value = getattr(_importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value          # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
