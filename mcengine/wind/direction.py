"""Wind direction models: constant, a turn, a stochastic wander, a night preset, a measured file.

The direction θ (degrees, 0 along +x / columns, toward +y / rows) starts at ``wind.direction``
(or ``atmosphere.wind_direction`` when that is null). Models (``wind.direction_model``):

* ``constant`` — θ for the whole run (returns None: screens keep their constant direction,
  axis-aligned runs stay on the exact strip);
* ``turn`` — θ to ``direction_end`` linearly over ``turn_time`` seconds from ``t_turn``;
* ``wander`` — θ + X(t), X an Ornstein–Uhlenbeck process with stationary standard deviation
  ``direction_std`` and correlation time ``direction_tau``, sampled exactly at the loop rate
  (AR(1), a = e^(−dt/τ), stationary start), one stream per realisation;
* ``night`` — the preset's class (paper Table 1): 2006-11-22, *varying direction*, "large
  variance (± 100°)" for slow wind, is ``wander`` with σ = 50° (± 100° as the 2σ range) and
  τ = 10 s, which gives the paper's "fluctuations in wind direction (tens of degrees) at
  frequencies of 1 Hz or greater" (the OU increment over 1 s is σ √(2 (1 − e^(−0.1))) ≈ 22°);
  the other two presets have "small variance" without a number and stay constant;
* ``measured`` — the ``direction`` column of ``wind.file`` (unwrapped, then interpolated
  linearly at the loop rate, same sections as the speed).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

from ..errors import InputError
from ..schema import section_key
from ..seeding import numpy_generator
from .measured import read_wind_file
from .presets import night_preset
from .series import n_sections, section_start

__all__ = ["direction_series", "start_direction", "constant_direction", "DIRECTION_MODELS",
           "NIGHT_DIRECTION"]

DIRECTION_MODELS = ("constant", "turn", "wander", "night", "measured")

#: Night preset -> (std degrees, correlation time s) of its direction wander (module docstring).
NIGHT_DIRECTION = {"2006-11-22": (50.0, 10.0)}


def _get(wind, key):
    return section_key(wind, "wind", key)


def start_direction(wind, default: float) -> float:
    """A wind section's initial direction in degrees: ``wind.direction``, else ``default``
    (``atmosphere.wind_direction``)."""
    theta = _get(wind, "direction")
    return float(default if theta is None else theta)


def constant_direction(wind) -> bool:
    """Whether a wind section keeps one direction for the whole run (so the exact strip can
    serve an axis-aligned one)."""
    model = _get(wind, "direction_model")
    if model == "night":
        return night_preset(_get(wind, "night")).name not in NIGHT_DIRECTION
    return model == "constant"


def _wander(keys, T, dt, std, tau):
    """OU samples (R, T) in degrees: x0 ~ N(0, std²), x_t = a x_(t−1) + std √(1 − a²) ε_t."""
    from scipy.signal import lfilter     # slow to import; a constant direction needs none

    a = math.exp(-dt / tau)
    e = np.stack([numpy_generator(*key, stream="direction").standard_normal(T) for key in keys])
    e[:, 1:] *= math.sqrt(1.0 - a * a)
    return std * lfilter([1.0], [1.0, -a], e, axis=1)


def direction_series(wind, start: float, loop_rate: float, n_frames: int,
                     keys: Sequence[Sequence[int]], dtype=torch.float64, device="cpu"):
    """Wind direction of every frame, or None for a constant direction.

    Parameters
    ----------
    wind : Mapping
        A validated ``wind`` section.
    start : float
        Default initial direction, degrees (``atmosphere.wind_direction``).
    loop_rate : float
        Hz.
    n_frames : int
        T.
    keys : sequence of R tuples
        Realisation keys.

    Returns
    -------
    Tensor (R, T) degrees, or None
    """
    model = _get(wind, "direction_model") or "constant"
    theta0 = _get(wind, "direction")
    theta0 = float(start if theta0 is None else theta0)
    keys = [tuple(int(k) for k in key) for key in keys]
    R, T = len(keys), int(n_frames)
    t = np.arange(T) / float(loop_rate)
    if model == "night":
        night = str(_get(wind, "night"))
        name = night_preset(night).name
        if name not in NIGHT_DIRECTION:
            return None
        std, tau = NIGHT_DIRECTION[name]
        x = theta0 + _wander(keys, T, 1.0 / loop_rate, std, tau)
    elif model == "constant":
        return None
    elif model == "turn":
        t0, span = float(_get(wind, "t_turn")), float(_get(wind, "turn_time"))
        frac = np.clip((t - t0) / span, 0.0, 1.0) if span > 0 else (t >= t0).astype(float)
        end = float(_get(wind, "direction_end"))
        x = np.broadcast_to(theta0 + frac * (end - theta0), (R, T))
    elif model == "wander":
        x = theta0 + _wander(keys, T, 1.0 / loop_rate, float(_get(wind, "direction_std")),
                             float(_get(wind, "direction_tau")))
    elif model == "measured":
        path = _get(wind, "file")
        if not path:
            raise InputError("wind.file: expected a path to a CSV or netCDF wind file with a "
                             "direction column, got null")
        rec = read_wind_file(path)
        if rec.direction is None:
            raise InputError(f"{path}: expected a direction column for wind.direction_model "
                             f"measured, got none")
        section, sep = float(_get(wind, "section")), float(_get(wind, "separation"))
        ok = np.isfinite(rec.direction)          # gaps are bridged linearly, like the speed's
        if ok.sum() < 2:
            raise InputError(f"{path}: expected at least two finite directions, got {int(ok.sum())}")
        tdir = rec.t[ok]
        unwrapped = np.degrees(np.unwrap(np.radians(rec.direction[ok])))
        x = np.empty((R, T))
        for i, key in enumerate(keys):
            r = key[-1]
            if r >= n_sections(rec.t[-1] - rec.t[0], section, sep):
                raise InputError(f"{path}: expected a record with at least {r + 1} section(s) "
                                 f"of {section:g} s, got {rec.t[-1] - rec.t[0]:g} s")
            x[i] = np.interp(rec.t[0] + section_start(r, section, sep) + t, tdir, unwrapped)
    else:
        raise InputError(f"wind.direction_model: expected one of {', '.join(DIRECTION_MODELS)}, "
                         f"got {model!r}")
    return torch.as_tensor(np.array(x, dtype=float), device=device).to(dtype)
