"""Wind speed: the paper's ARTFIMA model, PSD estimation and fits, night presets, series.

* :class:`ARTFIMA` — spectrum, exact autocovariance, exact batched simulation, Whittle fit;
* :mod:`.psd` — segment-averaged Lomb–Scargle / Welch PSDs (the paper's 10-minute segments);
* :data:`NIGHT_PRESETS` — synthetic stand-ins for Table 1's three classes (the measured TMT data
  are not available);
* :mod:`.measured` — CSV / netCDF readers, Butterworth filter, classification;
* :func:`wind_series` — the (R, T) speed tensor the engine consumes.
"""
from .artfima import ARTFIMA, PAPER_PARAMETERS, EmbeddingError, arma_acvf, tempered_acvf
from .direction import DIRECTION_MODELS, constant_direction, direction_series, start_direction
from .measured import (CLASS_RULES, WindRecord, butterworth_filter, butterworth_response,
                       classify, read_wind_file)
from .presets import NIGHT_PRESETS, NightPreset, night_preset
from .psd import (PSDEstimate, average_psds, lomb_scargle, segment_psd, welch_psd,
                  whittle_fit_psd)
from .series import LAYER_SEED_STEP, layer_wind_keys, n_sections, section_start, \
    simulate_night, wind_duration, wind_model, wind_series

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
]
