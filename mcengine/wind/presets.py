"""Synthetic stand-ins for the paper's three classes of night (its Table 1).

**The measured TMT sonic-anemometer series are not available**; these presets are synthetic.
Each is the paper's ARTFIMA shape (Eq. 3, fs = 20 Hz) with a class-specific mean, spread and
PSD gain chosen from the paper's text:

* ``2007-06-15`` — *varying wind speed*: mean 10 m/s, std 4 m/s, σ² = 16/γ ≈ 0.44. Table 1
  says "large variance (0–20 m/s)"; mean ± 2.5 std spans 0–20 m/s.
* ``2008-05-09`` — *realistic frozen flow*: mean 12 m/s, std 2 m/s, σ² = 4/γ ≈ 0.11.
  "Fast (> 8 m/s), medium variance"; 12 m/s is also the paper's stationary speed.
* ``2006-11-22`` — *varying wind direction*: mean 3 m/s, std 1 m/s, σ² = 1/γ ≈ 0.028.
  "Slow (< 5 m/s)"; its defining feature, the ± 100° direction swings, is simulated when
  ``wind.direction_model: night`` (an Ornstein–Uhlenbeck wander, σ = 50°, τ = 10 s;
  :mod:`mcengine.wind.direction`); the default ``constant`` keeps the paper's speed-only runs.

(γ = γ(0) of the unit-σ² paper model, ≈ 36.1.) The gains span a factor 16, matching "the gain of
the nightly PSD does vary by one order of magnitude". The PSD *shape* is the same for all
three, as the paper reports. The paper ignores directions; ``direction_spread`` records
Table 1 for :func:`~mcengine.wind.measured.classify`, and only the varying-direction night has
a direction model (the other two classes' "small variance" has no number to simulate).

Speeds are kept non-negative by reflection, v = |mean + x| (a speed is a magnitude); for the
varying-speed night about 0.6 % of samples are reflected, which raises the mean by ≈ 0.016 m/s.
"""
from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from types import MappingProxyType

from ..errors import InputError
from .artfima import ARTFIMA

__all__ = ["NightPreset", "NIGHT_PRESETS", "night_preset", "PAPER_MODEL"]

#: The paper's Eq. 3 model with unit innovation variance.
PAPER_MODEL = ARTFIMA()


@dataclass(frozen=True)
class NightPreset:
    """One synthetic night class.

    Attributes
    ----------
    name : str
        The example night of Table 1 (``YYYY-MM-DD``).
    classification : str
        Table 1's class.
    mean, std : float
        Target stationary mean and standard deviation of the speed, m/s.
    direction_spread : float
        Table 1's direction variability, degrees (descriptive only).
    """

    name: str
    classification: str
    mean: float
    std: float
    direction_spread: float

    @property
    def model(self) -> ARTFIMA:
        """The paper's shape with σ² set so that γ(0) = std² (the PSD gain)."""
        gain = self.std ** 2 / PAPER_MODEL.variance
        return ARTFIMA(d=PAPER_MODEL.d, lam=PAPER_MODEL.lam, phi=PAPER_MODEL.phi,
                       theta=PAPER_MODEL.theta, sigma2=gain, fs=PAPER_MODEL.fs)

    @property
    def gain(self) -> float:
        """σ² of :attr:`model` (the one-sided PSD is gain × the unit-σ² paper PSD)."""
        return self.model.sigma2


NIGHT_PRESETS = MappingProxyType({
    "2007-06-15": NightPreset("2007-06-15", "varying wind speed", 10.0, 4.0, 10.0),
    "2008-05-09": NightPreset("2008-05-09", "realistic frozen flow", 12.0, 2.0, 10.0),
    "2006-11-22": NightPreset("2006-11-22", "varying wind direction", 3.0, 1.0, 100.0),
})

_ALIASES = {"varying-speed": "2007-06-15", "varying_speed": "2007-06-15",
            "frozen-flow": "2008-05-09", "frozen_flow": "2008-05-09",
            "varying-direction": "2006-11-22", "varying_direction": "2006-11-22"}


def night_preset(name, path: str = "wind.night") -> NightPreset:
    """Look a preset up by date (``2007-06-15``, ``2007.06.15``, a ``datetime.date``) or class.

    Raises
    ------
    InputError
        ``wind.night: expected a night preset ..., got ...``.
    """

    key = name.isoformat() if isinstance(name, (_dt.date, _dt.datetime)) else str(name).strip()
    key = key[:10] if isinstance(name, _dt.datetime) else key
    key = key.replace(".", "-").replace("/", "-")
    key = _ALIASES.get(key.lower(), key)
    if key not in NIGHT_PRESETS:
        raise InputError(f"{path}: expected a night preset {', '.join(NIGHT_PRESETS)} (or "
                         f"varying-speed, frozen-flow, varying-direction), got {name!r}")
    return NIGHT_PRESETS[key]
