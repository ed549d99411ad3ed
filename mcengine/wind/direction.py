"""Wind direction models: constant, a turn, a stochastic wander, a night preset, a measured file.

The direction θ (degrees, 0 along +x / columns, toward +y / rows) starts at ``wind.direction``
(or ``atmosphere.wind_direction`` when that is null). ``wind.direction_model`` names a class of
:data:`mcengine.registry.direction_models` (a :class:`DirectionModel`: its keys, whether it
keeps one direction, its series; a plugin's ``module:Class`` path too). The built-ins:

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
from .._torch import torch

from ..errors import InputError
from ..registry import builtin_names, direction_models, is_named_plugin, resolve
from ..schema import Field, nonnegative, positive, section_key
from ..seeding import numpy_generator
from .measured import read_wind_file
from .models import FILE_FIELD, NIGHT_KEY_FIELD, _SECTION_KEYS
from .presets import night_preset
from .series import n_sections, section_start

__all__ = ["direction_series", "start_direction", "constant_direction", "direction_model",
           "DirectionModel", "DIRECTION_MODELS", "NIGHT_DIRECTION"]

#: Night preset -> (std degrees, correlation time s) of its direction wander (module docstring).
NIGHT_DIRECTION = {"2006-11-22": (50.0, 10.0)}


def _get(wind, key):
    return section_key(wind, "wind", key)


def _register(name: str):
    def deco(cls):
        cls.name = name
        return direction_models.register(name, cls)
    return deco


def start_direction(wind, default: float) -> float:
    """A wind section's initial direction in degrees: ``wind.direction``, else ``default``
    (``atmosphere.wind_direction``)."""
    theta = _get(wind, "direction")
    return float(default if theta is None else theta)


def direction_model(wind):
    """The class of a wind section's direction model (a plugin's ``module:Class`` too)."""
    name = _get(wind, "direction_model") or "constant"
    if name not in direction_models and not is_named_plugin(direction_models, name):
        raise InputError(f"wind.direction_model: expected one of "
                         f"{', '.join(builtin_names(direction_models))}, got {name!r}")
    return resolve(direction_models, name)


def constant_direction(wind) -> bool:
    """Whether a wind section keeps one direction for the whole run (so the exact strip can
    serve an axis-aligned one)."""
    return direction_model(wind).constant(wind)


def _wander(keys, T, dt, std, tau):
    """OU samples (R, T) in degrees: x0 ~ N(0, std²), x_t = a x_(t−1) + std √(1 − a²) ε_t."""
    from scipy.signal import lfilter     # slow to import; a constant direction needs none

    a = math.exp(-dt / tau)
    e = np.stack([numpy_generator(*key, stream="direction").standard_normal(T) for key in keys])
    e[:, 1:] *= math.sqrt(1.0 - a * a)
    return std * lfilter([1.0], [1.0, -a], e, axis=1)


class DirectionModel:
    """A wind-direction model: the direction of every frame of every realisation.

    Subclasses set ``parameters`` (key -> :class:`~mcengine.schema.Field` of the ``wind``
    section; ``direction``, the start, is the section's own) and implement :meth:`series`.
    """

    #: the name it is registered under
    name: str = ""
    #: key -> Field: the wind-section keys this model reads
    parameters: dict = {}
    #: False only for a model that never turns the wind (the hcipy backend takes no other)
    moves: bool = True
    #: what ``wind.file`` must be for this model, or None when it reads no file
    needs_file: str | None = None

    @classmethod
    def constant(cls, wind) -> bool:
        """Whether this section keeps one direction for the whole run."""
        return not cls.moves

    @classmethod
    def files(cls, wind) -> tuple:
        """Paths of the wind files the model reads."""
        path = _get(wind, "file") if cls.needs_file else None
        return (path,) if path else ()

    @classmethod
    def series(cls, wind, theta0: float, times: np.ndarray, keys: Sequence[tuple]):
        """Directions ``ndarray (R, T)`` in degrees at ``times (T,)`` s from ``theta0``, or
        None for a constant direction."""
        raise NotImplementedError

    @classmethod
    def describe(cls, wind, theta0: float) -> str:
        """The direction path in a few words (the dataset's ``wind_note``)."""
        return f"direction model '{_get(wind, 'direction_model')}' from {theta0:g} deg"

    @classmethod
    def warnings(cls, wind, key: str, last: float, where: str) -> list:
        """Likely mistakes worth a warning, for a run whose last frame is at ``last`` s
        (``key``: the section's key path, ``where``: `` (case i)`` or empty)."""
        return []


@_register("constant")
class ConstantDirection(DirectionModel):
    """θ for the whole run (screens keep their constant direction)."""

    moves = False

    @classmethod
    def series(cls, wind, theta0, times, keys):
        return None

    @classmethod
    def describe(cls, wind, theta0):
        return f"toward {theta0:g} deg"


@_register("turn")
class TurnDirection(DirectionModel):
    """θ to ``direction_end`` linearly over ``turn_time`` seconds from ``t_turn``."""

    parameters = {
        "direction_end": Field("float", 90.0, "an angle in degrees", unit="deg",
                               doc="Direction after the turn (direction_model turn)."),
        "t_turn": nonnegative("a non-negative time in seconds", 1.0, unit="s", time_like=True,
                              doc="Start of the turn (direction_model turn)."),
        "turn_time": nonnegative("a non-negative turn duration in seconds", 0.2, unit="s",
                                 time_like=True,
                                 doc="Duration of the turn; 0 turns at once (direction_model "
                                 "turn)."),
    }

    @classmethod
    def series(cls, wind, theta0, times, keys):
        t0, span = float(_get(wind, "t_turn")), float(_get(wind, "turn_time"))
        frac = (np.clip((times - t0) / span, 0.0, 1.0) if span > 0
                else (times >= t0).astype(float))
        end = float(_get(wind, "direction_end"))
        return np.broadcast_to(theta0 + frac * (end - theta0), (len(keys), len(times)))

    @classmethod
    def describe(cls, wind, theta0):
        return (f"turning {theta0:g} -> {_get(wind, 'direction_end'):g} deg from "
                f"{_get(wind, 't_turn'):g} s over {_get(wind, 'turn_time'):g} s")

    @classmethod
    def warnings(cls, wind, key, last, where):
        t_turn, span = float(_get(wind, "t_turn")), float(_get(wind, "turn_time"))
        done = (min(max((last - t_turn) / span, 0.0), 1.0) if span > 0
                else float(last >= t_turn))
        if done == 0.0:
            return [f"{key}.t_turn: the turn{where} starts at {t_turn:g} s, after the "
                    f"last frame of the run ({last:g} s); the direction never changes"]
        if done < 1.0:
            return [f"{key}.turn_time: the turn{where} ends at {t_turn + span:g} s, after the "
                    f"last frame of the run ({last:g} s); it gets {done:.0%} of the way to "
                    f"direction_end"]
        return []


@_register("wander")
class WanderDirection(DirectionModel):
    """θ + X(t), X an Ornstein–Uhlenbeck process (``direction_std``, ``direction_tau``)."""

    parameters = {
        "direction_std": nonnegative("a non-negative standard deviation in degrees", 50.0,
                                     unit="deg", doc="Stationary standard deviation of the "
                                     "wander (direction_model wander)."),
        "direction_tau": positive("a positive correlation time in seconds", 10.0, unit="s",
                                  time_like=True, doc="Correlation time of the wander "
                                  "(direction_model wander)."),
    }

    @classmethod
    def series(cls, wind, theta0, times, keys):
        dt = times[1] - times[0] if len(times) > 1 else 1.0
        return theta0 + _wander(keys, len(times), dt, float(_get(wind, "direction_std")),
                                float(_get(wind, "direction_tau")))

    @classmethod
    def describe(cls, wind, theta0):
        return (f"wandering around {theta0:g} deg (std {_get(wind, 'direction_std'):g} deg, "
                f"tau {_get(wind, 'direction_tau'):g} s)")


@_register("night")
class NightDirection(DirectionModel):
    """The preset's class: a wander for 2006-11-22 (:data:`NIGHT_DIRECTION`), else constant."""

    parameters = {"night": NIGHT_KEY_FIELD}

    @classmethod
    def constant(cls, wind):
        return night_preset(_get(wind, "night")).name not in NIGHT_DIRECTION

    @classmethod
    def series(cls, wind, theta0, times, keys):
        name = night_preset(str(_get(wind, "night"))).name
        if name not in NIGHT_DIRECTION:
            return None
        std, tau = NIGHT_DIRECTION[name]
        dt = times[1] - times[0] if len(times) > 1 else 1.0
        return theta0 + _wander(keys, len(times), dt, std, tau)

    @classmethod
    def describe(cls, wind, theta0):
        return f"direction of night {_get(wind, 'night')} from {theta0:g} deg"


@_register("measured")
class MeasuredDirection(DirectionModel):
    """The ``direction`` column of ``wind.file``, unwrapped, in the speed's sections."""

    needs_file = "a path to a CSV or netCDF wind file with a direction column"
    parameters = {**_SECTION_KEYS, "file": FILE_FIELD}

    @classmethod
    def series(cls, wind, theta0, times, keys):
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
        x = np.empty((len(keys), len(times)))
        for i, key in enumerate(keys):
            r = key[-1]
            if r >= n_sections(rec.t[-1] - rec.t[0], section, sep):
                raise InputError(f"{path}: expected a record with at least {r + 1} section(s) "
                                 f"of {section:g} s, got {rec.t[-1] - rec.t[0]:g} s")
            x[i] = np.interp(rec.t[0] + section_start(r, section, sep) + times, tdir, unwrapped)
        return x

    @classmethod
    def describe(cls, wind, theta0):
        return "measured direction"


#: The built-in direction models' names, in registration order (the one list of them).
DIRECTION_MODELS = builtin_names(direction_models)


def direction_series(wind, start: float, loop_rate: float, n_frames: int,
                     keys: Sequence[Sequence[int]], dtype=None, device="cpu"):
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
    cls = direction_model(wind)
    theta0 = start_direction(wind, start)
    keys = [tuple(int(k) for k in key) for key in keys]
    t = np.arange(int(n_frames)) / float(loop_rate)
    x = cls.series(wind, theta0, t, keys)
    if x is None:
        return None
    return torch.as_tensor(np.array(x, dtype=float), device=device).to(
        torch.float64 if dtype is None else dtype)
