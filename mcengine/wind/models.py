"""Wind-speed models (``wind.model``), each a class that declares its keys and what the run
needs to know of it; registered in :data:`mcengine.registry.wind_models`.

A model is asked, never named: the configuration takes its keys from ``parameters``, the plan
its run length (:meth:`WindModel.duration`), its highest speed (:meth:`WindModel.max_speed`,
which sizes the speed table) and the files it reads (:meth:`WindModel.files`), the engine its
series (:meth:`WindModel.series`) and the dataset its description (:meth:`WindModel.describe`).
A plugin subclasses :class:`WindModel` and is named ``model: "module:Class"`` or by an entry
point of the group ``mcengine.wind_models`` (docs/extending.md).

The models and their reproducibility are described in :mod:`mcengine.wind.series`.
"""
from __future__ import annotations

import math
import os
from typing import Sequence

import numpy as np
from .._torch import torch

from ..errors import InputError
from ..registry import wind_models
from ..schema import Field, nonnegative, positive, section_key
from ..seeding import numpy_generator
from .presets import NIGHT_PRESETS
from .series import (_artfima_draws, interp_regular, _record_cached, n_sections, section_start,
                     simulate_night, wind_model)

__all__ = ["WindModel", "ConstantSpeed", "JumpSpeed", "ArtfimaSpeed", "NightSpeed",
           "MeasuredSpeed", "register_wind_model"]


def register_wind_model(name: str):
    """Class decorator: register a built-in wind-speed model under ``name``."""
    def deco(cls):
        cls.name = name
        return wind_models.register(name, cls)
    return deco


def _get(wind, key):
    return section_key(wind, "wind", key)


class WindModel:
    """A wind-speed model: the speed of every frame of every realisation.

    Subclasses set ``parameters`` (key -> :class:`~mcengine.schema.Field`, keys of the
    ``wind`` section beside ``model``, ``duration``, ``direction_model`` and ``direction``;
    mark times within the run ``time_like=True`` so ``--smoke`` scales them) and implement
    :meth:`series`. Every method takes the validated ``wind`` section (a typed section, or a
    mapping holding every key read; a plugin's own keys are ``wind.<key>`` too).
    """

    #: the name the model is registered under (set by :func:`register_wind_model`)
    name: str = ""
    #: key -> Field: the wind-section keys this model reads
    parameters: dict = {}
    #: the key whose value is the run length (``duration``; ``section`` for a record cut into
    #: sections, where ``wind.duration`` is not used)
    length_key: str = "duration"
    #: what ``wind.file`` must be for this model, or None when it reads no file
    needs_file: str | None = None
    #: whether its cases are the paper's Table 2 nights (``wind.night``): the report then
    #: sets the paper's values beside its own
    paper_nights: bool = False

    @classmethod
    def duration(cls, wind) -> float | None:
        """Run length in s this section implies (None when nothing sets it)."""
        d = _get(wind, cls.length_key)
        return None if d is None else float(d)

    @classmethod
    def files(cls, wind) -> tuple:
        """Paths of the wind files the model reads (each must exist before a run starts)."""
        path = _get(wind, "file") if cls.needs_file else None
        return (path,) if path else ()

    @classmethod
    def max_speed(cls, wind, loop_rate: float, n_frames: int, keys) -> float:
        """The highest speed of the series over ``keys`` in m/s (it sizes the speed table);
        the default draws the series a few realisations at a time."""
        step = max(1, int(4_000_000 // max(n_frames, 1)))   # bounded temporaries
        top = 0.0
        times = np.arange(int(n_frames)) / float(loop_rate)
        for lo in range(0, len(keys), step):
            v = cls.numpy_series(wind, times, keys[lo:lo + step], np.float64)
            if v is None:
                v = cls.series(wind, times, keys[lo:lo + step], torch.float64, "cpu")
            top = max(top, float(v.max()))
        return top

    @classmethod
    def numpy_series(cls, wind, times: np.ndarray, keys: Sequence[tuple], dtype):
        """:meth:`series` as ``ndarray (R, T)`` in numpy's ``dtype`` (float32 or float64), or
        None where the model has only the torch series. With it the plan finds the highest
        speed without importing torch; :meth:`series` may then convert these values."""
        return None

    @classmethod
    def series(cls, wind, times: np.ndarray, keys: Sequence[tuple], dtype,
               device) -> torch.Tensor:
        """Speeds ``v : Tensor (R, T)`` in m/s, ≥ 0, at ``times : ndarray (T,)`` s for the R
        realisation keys ``(seed, case, r)``; realisation r's row depends on its key only."""
        raise NotImplementedError

    @classmethod
    def describe(cls, wind) -> str:
        """The speed model in a few words (the dataset's ``wind_note``)."""
        return f"wind model '{_get(wind, 'model')}'"

    @classmethod
    def note(cls, wind) -> str:
        """What the dataset says of a single-layer run's wind."""
        return f"wind model '{_get(wind, 'model')}'"

    @classmethod
    def attrs(cls, wind) -> dict:
        """Dataset attributes the model adds (``wind_jump_time_s`` for a jump)."""
        return {}


def _numpy_dtype(dtype):
    """numpy's float32 or float64 for the torch dtype of a run."""
    return np.float32 if dtype == torch.float32 else np.float64


@register_wind_model("constant")
class ConstantSpeed(WindModel):
    """``speed`` for every frame."""

    parameters = {
        "speed": nonnegative("a non-negative speed in m/s", 12.0, sweep=True, unit="m/s",
                             doc="Speed of the constant model."),
    }

    @classmethod
    def max_speed(cls, wind, loop_rate, n_frames, keys):
        return float(_get(wind, "speed"))

    @classmethod
    def series(cls, wind, times, keys, dtype, device):
        return torch.full((len(keys), len(times)), float(_get(wind, "speed")), dtype=dtype,
                          device=device)

    @classmethod
    def describe(cls, wind):
        return f"constant {_get(wind, 'speed'):g} m/s"


@register_wind_model("jump")
class JumpSpeed(WindModel):
    """``v0`` before ``t_jump`` seconds, ``v1`` from it on; without a duration the run lasts
    twice its jump time (as long after the jump as before it, the paper's layout)."""

    parameters = {
        "v0": nonnegative("a non-negative speed in m/s", 5.0, unit="m/s",
                          doc="Speed before the jump (model jump)."),
        "v1": nonnegative("a non-negative speed in m/s", 12.0, sweep=True, unit="m/s",
                          doc="Speed after the jump (model jump)."),
        "t_jump": nonnegative("a non-negative time in seconds", 2.5, unit="s", time_like=True,
                              doc="Time of the jump (model jump)."),
    }

    @classmethod
    def duration(cls, wind):
        d = _get(wind, "duration")
        if d is None and _get(wind, "t_jump") > 0:
            return 2.0 * float(_get(wind, "t_jump"))
        return None if d is None else float(d)

    @classmethod
    def max_speed(cls, wind, loop_rate, n_frames, keys):
        last = (n_frames - 1) / loop_rate    # frame k is at k / loop_rate
        v0, v1 = _get(wind, "v0"), _get(wind, "v1")
        return float(max(v0, v1)) if last >= _get(wind, "t_jump") - 1e-12 else float(v0)

    @classmethod
    def series(cls, wind, times, keys, dtype, device):
        tj = float(_get(wind, "t_jump"))
        row = torch.where(torch.as_tensor(times < tj - 1e-12, device=device),
                          torch.tensor(float(_get(wind, "v0")), dtype=dtype, device=device),
                          torch.tensor(float(_get(wind, "v1")), dtype=dtype, device=device))
        return row.to(dtype).expand(len(keys), len(times)).clone()

    @classmethod
    def describe(cls, wind):
        return (f"jump {_get(wind, 'v0'):g} -> {_get(wind, 'v1'):g} m/s at "
                f"{_get(wind, 't_jump'):g} s")

    @classmethod
    def attrs(cls, wind):
        return {"wind_jump_time_s": float(_get(wind, "t_jump"))}


@register_wind_model("artfima")
class ArtfimaSpeed(WindModel):
    """``|mean + std · x / √γ(0)|`` with x an exact ARTFIMA(d, lam, phi, theta) draw at
    ``fs`` from ``numpy_generator(seed, case, r, stream="wind")``, interpolated linearly to
    the loop rate."""

    parameters = {
        "mean": nonnegative("a non-negative mean speed in m/s", 10.0, sweep=True, unit="m/s",
                            doc="Mean speed of the artfima model."),
        "std": nonnegative("a non-negative standard deviation in m/s", 2.0, sweep=True,
                           unit="m/s",
                           doc="Standard deviation of the artfima model's speed (0: constant)."),
        "d": Field("float", 0.91, "a fractional order d in (-1, 2)", low=-1.0, high=2.0,
                   low_open=True, high_open=True,
                   doc="Fractional differencing order of the artfima model."),
        "lam": nonnegative("a non-negative tempering parameter", 0.016,
                           doc="Tempering parameter λ of the artfima model."),
        "phi": Field("floats", (0.999,), "a list of AR coefficients",
                     doc="Autoregressive coefficients of the artfima model."),
        "theta": Field("floats", (1.0047,), "a list of MA coefficients",
                       doc="Moving-average coefficients of the artfima model."),
        "fs": positive("a positive model sampling rate in Hz", 20.0, unit="Hz",
                       doc="Sampling rate of the artfima model (interpolated to the loop rate)."),
    }

    @classmethod
    def numpy_series(cls, wind, times, keys, dtype):
        R, T = len(keys), len(times)
        if float(_get(wind, "std")) == 0.0:
            return np.full((R, T), float(_get(wind, "mean")), dtype=dtype)
        m = wind_model(wind)
        n = int(math.floor(times[-1] * m.fs + 1e-9)) + 2
        x = _artfima_draws(m, float(_get(wind, "mean")), n, keys)
        return interp_regular(x, m.fs, times, dtype)

    @classmethod
    def series(cls, wind, times, keys, dtype, device):
        return torch.as_tensor(cls.numpy_series(wind, times, keys, _numpy_dtype(dtype)),
                               device=device)

    @classmethod
    def describe(cls, wind):
        return f"ARTFIMA speed, mean {_get(wind, 'mean'):g} m/s, std {_get(wind, 'std'):g} m/s"


_SECTION_KEYS = {
    "section": positive("a positive section length in seconds", 5.0, unit="s", time_like=True,
                        doc="Length of the piece each realisation takes from the night or the "
                        "measured record."),
    # An offset into the night or the record, not a time of the run: --smoke keeps it.
    "separation": nonnegative("a non-negative gap between sections in seconds", 600.0,
                              unit="s", time_like=False,
                              doc="Gap between the sections of consecutive realisations."),
}


class _Sections(WindModel):
    """A record cut into ``section``-long pieces ``separation`` seconds apart; realisation r
    takes piece r (the paper: six 5 s sections at least 10 minutes apart)."""

    length_key = "section"

    @classmethod
    def record(cls, wind, key) -> tuple:
        """``(t, v, where)``: the record's times (s) and speeds (m/s) for realisation key
        ``key``, and the key or file a too-short record is reported under."""
        raise NotImplementedError

    @classmethod
    def series(cls, wind, times, keys, dtype, device):
        return torch.as_tensor(cls.numpy_series(wind, times, keys, _numpy_dtype(dtype)),
                               device=device)

    @classmethod
    def numpy_series(cls, wind, times, keys, dtype):
        section = float(_get(wind, "section"))
        sep = float(_get(wind, "separation"))
        if times[-1] > section + 1e-9:
            raise InputError(f"wind.section: expected at least the run length "
                             f"{times[-1]:g} s, got {section:g}")
        out = np.empty((len(keys), len(times)))
        for i, key in enumerate(keys):
            t, v, where = cls.record(wind, key)
            r = key[-1]
            s0 = section_start(r, section, sep)
            have = n_sections(t[-1] - t[0], section, sep)
            if r >= have:
                raise InputError(
                    f"{where}: expected a record with at least {r + 1} section(s) of "
                    f"{section:g} s every {section + sep:g} s "
                    f"({section_start(r, section, sep) + section:g} s), got "
                    f"{t[-1] - t[0]:g} s ({have} section(s))")
            out[i] = np.interp(t[0] + s0 + times, t, v)
        return out.astype(dtype)


#: the night preset key, read by the night speed model and the night direction model alike
NIGHT_KEY_FIELD = Field("date", "2007-06-15", "a night preset 2007-06-15, 2008-05-09 or 2006-11-22",
                        choices=tuple(NIGHT_PRESETS), sweep=True,
                        doc="Night preset of the night model (paper Table 1).")


@register_wind_model("night")
class NightSpeed(_Sections):
    """A synthetic night (:data:`~mcengine.wind.presets.NIGHT_PRESETS`) of ``hours`` hours at
    20 Hz; the night depends on the experiment seed only, so every case sees the same one."""

    paper_nights = True
    parameters = {
        "night": NIGHT_KEY_FIELD,
        **_SECTION_KEYS,
        # Night length (sections are cut from it; see mcengine.wind.series).
        "hours": positive("a positive night length in hours", 8.0, unit="h", time_like=False,
                          doc="Length of the synthetic night the sections are cut from."),
    }

    @classmethod
    def record(cls, wind, key):
        # (seed, case, r): the night depends on the seed only (see mcengine.wind.series)
        t, v = simulate_night(_get(wind, "night"), float(_get(wind, "hours")), key[0])
        return t, v, "wind.hours"

    @classmethod
    def describe(cls, wind):
        return f"night preset {_get(wind, 'night')} (synthetic)"

    @classmethod
    def note(cls, wind):
        return ("night presets are synthetic stand-ins drawn from the ARTFIMA model with each "
                "class's mean and spread, not the measured TMT series")


#: the wind file, read by the measured speed model and the measured direction model alike
FILE_FIELD = Field("str", None, "a path to a CSV or netCDF wind file", nullable=True,
                   doc="Wind record of the measured models, relative to the experiment file.")


@register_wind_model("measured")
class MeasuredSpeed(_Sections):
    """A user's file (``file``), optionally Butterworth-filtered, cut into sections."""

    needs_file = "a path to a CSV or netCDF wind file"
    parameters = {
        **_SECTION_KEYS,
        "file": FILE_FIELD,
        "filter": Field("bool", True, "true or false",
                        doc="Low-pass filter the measured record before use."),
        # Butterworth low-pass for measured files (removes the anemometer's 20 Hz artefact).
        "filter_cutoff": positive("a positive cut-off frequency in Hz", 10.0, unit="Hz",
                                  doc="Cut-off of the Butterworth low-pass for measured "
                                  "records."),
        "filter_order": Field("int", 4, "a filter order between 1 and 12", low=1, high=12,
                              doc="Order of the Butterworth low-pass for measured records."),
    }

    @classmethod
    def record(cls, wind, key):
        path = _get(wind, "file")
        if not path:
            raise InputError("wind.file: expected a path to a CSV or netCDF wind file, got null")
        try:
            mtime = os.stat(path).st_mtime_ns
        except OSError:
            mtime = None
        t, v = _record_cached(os.fspath(path), mtime, bool(_get(wind, "filter")),
                              float(_get(wind, "filter_cutoff")), int(_get(wind, "filter_order")))
        return t, v, f"{path}"

    @classmethod
    def describe(cls, wind):
        return f"measured file {os.path.basename(str(_get(wind, 'file')))}"
