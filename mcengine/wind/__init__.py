"""Wind speed: the paper's ARTFIMA model, PSD estimation and fits, night presets, series.

* :class:`ARTFIMA` — spectrum, exact autocovariance, exact batched simulation, Whittle fit;
* :mod:`.psd` — segment-averaged Lomb–Scargle / Welch PSDs (the paper's 10-minute segments);
* :data:`NIGHT_PRESETS` — synthetic stand-ins for Table 1's three classes (the measured TMT data
  are not available);
* :mod:`.measured` — CSV / netCDF readers, Butterworth filter, classification;
* :func:`wind_series` — the (R, T) speed tensor the engine consumes;
* :class:`WindModel`, :class:`DirectionModel` — what a speed or direction model declares
  (:mod:`.models`, :mod:`.direction`; registered in :mod:`mcengine.registry`).

The names are loaded on first use (PEP 562): the command line registers ``mcengine wind`` by
importing :mod:`.cli`, which must not pull scipy and torch in for ``--help``.
"""
import importlib as _importlib

#: public name -> the submodule that defines it
_EXPORTS = {
    **dict.fromkeys(("ARTFIMA", "PAPER_PARAMETERS", "EmbeddingError", "arma_acvf",
                     "tempered_acvf"), "artfima"),
    **dict.fromkeys(("DIRECTION_MODELS", "DirectionModel", "constant_direction",
                     "direction_model", "direction_series", "start_direction"), "direction"),
    **dict.fromkeys(("WindModel",), "models"),
    **dict.fromkeys(("CLASS_RULES", "WindRecord", "butterworth_filter", "butterworth_response",
                     "classify", "read_wind_file"), "measured"),
    **dict.fromkeys(("NIGHT_PRESETS", "NightPreset", "night_preset"), "presets"),
    **dict.fromkeys(("PSDEstimate", "average_psds", "lomb_scargle", "segment_psd", "welch_psd",
                     "whittle_fit_psd"), "psd"),
    **dict.fromkeys(("LAYER_SEED_STEP", "layer_wind_keys", "n_sections", "section_start",
                     "simulate_night", "speed_model", "wind_duration", "wind_model", "wind_series"),
                    "series"),
}

__all__ = [
    "ARTFIMA", "PAPER_PARAMETERS", "EmbeddingError", "arma_acvf", "tempered_acvf",
    "PSDEstimate", "lomb_scargle", "segment_psd", "average_psds", "welch_psd",
    "whittle_fit_psd",
    "NIGHT_PRESETS", "NightPreset", "night_preset",
    "WindRecord", "read_wind_file", "butterworth_filter", "butterworth_response", "classify",
    "CLASS_RULES",
    "wind_series", "wind_duration", "wind_model", "simulate_night", "section_start",
    "n_sections", "direction_series", "start_direction", "constant_direction",
    "DIRECTION_MODELS", "layer_wind_keys", "LAYER_SEED_STEP",
    "WindModel", "DirectionModel", "speed_model", "direction_model",
]


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(_importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value          # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
