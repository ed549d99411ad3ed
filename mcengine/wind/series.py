"""Wind-speed series for experiments: ``wind_series(wind, loop_rate, n_frames, keys)``.

``wind.model`` names a class of :data:`mcengine.registry.wind_models`
(:mod:`mcengine.wind.models`, or a plugin's); the built-ins are

``constant``  ``speed`` for every frame;
``jump``      ``v0`` before ``t_jump`` seconds, ``v1`` from it on (frame k at t = k / loop_rate);
``artfima``   ``|mean + std · x / √γ(0)|`` with x an exact ARTFIMA(``d``, ``lam``, ``phi``,
              ``theta``) draw at ``fs`` (``std`` is the stationary standard deviation);
``night``     a synthetic night (:data:`~mcengine.wind.presets.NIGHT_PRESETS`) of ``hours``
              hours at 20 Hz, cut into ``section``-long pieces ``separation`` seconds apart
              (the paper: six 5 s sections at least 10 minutes apart);
``measured``  a user's file (``file``), optionally Butterworth-filtered (``filter``,
              ``filter_cutoff``, ``filter_order``), cut into sections the same way.

Every model is resampled to the loop rate by linear interpolation, as the paper does.

Speeds stay ≥ 0: stochastic models are *reflected*, v = |v_raw| (a speed is a magnitude, and
reflection keeps the series continuous where clipping would stick it at 0); measured data are
checked to be ≥ 0 on reading.

Reproducibility: realisation r's series depends only on its key ``keys[r] = (seed, case, r)``
and the configuration — never on R, on the order of the keys or on chunking:

* ``artfima`` draws from ``numpy_generator(seed, case, r, stream="wind")``;
* ``night`` generates the whole night from ``numpy_generator(seed, NIGHT_KEY + i,
  stream="wind")`` — i is the preset's position in ``NIGHT_PRESETS``, so the three presets
  are independent nights, and the key has no case: cases that differ in something else
  (``atmosphere.L0: [24, 80]``) see the *same* night, as the paper's two L0 columns share
  their measured nights — and realisation r takes section r, starting at
  r · (section + separation) s; there must be a section r in the night, or an
  :class:`~mcengine.errors.InputError` names ``wind.hours``;
* ``measured`` takes section r of the (filtered) file the same way, or names ``wind.file``.
"""
from __future__ import annotations

import math
import os
import threading
from collections import OrderedDict
from functools import lru_cache
from typing import Sequence

import numpy as np
from .._torch import torch

from ..errors import InputError
from ..registry import builtin_names, is_named_plugin, resolve, wind_models
from ..schema import section_key
from ..seeding import numpy_generator
from .artfima import ARTFIMA
from .measured import butterworth_filter, read_wind_file
from .presets import NIGHT_PRESETS, night_preset

__all__ = ["wind_series", "wind_duration", "simulate_night", "section_start", "n_sections",
           "wind_model", "speed_model", "layer_wind_keys", "LAYER_SEED_STEP"]

#: Layer l of a layered run draws its wind from the realisation keys with the experiment seed
#: offset by l · LAYER_SEED_STEP, so the layers' stochastic winds are independent (night and
#: measured sections stay realisation r's).
LAYER_SEED_STEP = 1000003


def layer_wind_keys(keys, layer: int) -> list:
    """The wind keys of layer ``layer``: ``(seed + layer · LAYER_SEED_STEP, case, r)``."""
    return [(int(k[0]) + LAYER_SEED_STEP * int(layer), *(int(x) for x in k[1:])) for k in keys]

#: Offset of the night presets' seed keys: far above any realisation index, so a night never
#: shares its random stream with a realisation's.
NIGHT_KEY = 1 << 40

def _get(wind, key):
    return section_key(wind, "wind", key)


def speed_model(wind):
    """The class of a wind section's speed model (:data:`mcengine.registry.wind_models`;
    a plugin's ``module:Class`` path too)."""
    name = _get(wind, "model")
    if name not in wind_models and not is_named_plugin(wind_models, name):
        raise InputError(f"wind.model: expected one of {', '.join(builtin_names(wind_models))}"
                         f", got {name!r}")
    return resolve(wind_models, name)


def wind_duration(wind) -> float | None:
    """The run length the wind section implies, in s (the model's
    :meth:`~mcengine.wind.models.WindModel.duration`): the section length for ``night`` and
    ``measured``, otherwise ``wind.duration``; a ``jump`` without a duration runs twice its
    jump time (the paper's layout: as long after the jump as before it); ``None`` when
    nothing sets it."""
    return speed_model(wind).duration(wind)


def wind_model(wind) -> ARTFIMA:
    """The ARTFIMA model of an ``artfima`` section (σ² scaled so that γ(0) = std²) or the
    preset's model of a ``night`` section."""
    if _get(wind, "model") == "night":
        return night_preset(_get(wind, "night")).model
    try:
        unit = ARTFIMA(d=_get(wind, "d"), lam=_get(wind, "lam"), phi=tuple(_get(wind, "phi")),
                       theta=tuple(_get(wind, "theta")), fs=_get(wind, "fs"))
    except ValueError as exc:
        # the model's own message starts with the parameter name: give it the key path
        raise InputError(f"wind.{exc}") from None
    std = float(_get(wind, "std"))
    return ARTFIMA(d=unit.d, lam=unit.lam, phi=unit.phi, theta=unit.theta,
                   sigma2=max(std * std, 1e-300) / unit.variance, fs=unit.fs)


def section_start(r: int, section: float, separation: float) -> float:
    """Start time (s) of section r: r · (section + separation)."""
    return r * (float(section) + float(separation))


def n_sections(total: float, section: float, separation: float) -> int:
    """How many sections fit in a record of ``total`` seconds."""
    if total < section:
        return 0
    return int(math.floor((total - section) / (section + separation) + 1e-9)) + 1


@lru_cache(maxsize=8)
def _night_cached(name, hours, seed):
    preset = night_preset(name)
    model = preset.model
    n = int(round(hours * 3600.0 * model.fs)) + 1
    gen = numpy_generator(seed, NIGHT_KEY + list(NIGHT_PRESETS).index(name), stream="wind")
    x = model.simulate(n, 1, seed=[gen])[0]
    v = np.abs(preset.mean + x)
    t = np.arange(n) / model.fs
    t.setflags(write=False)
    v.setflags(write=False)
    return t, v


def simulate_night(night, hours: float = 8.0, seed: int = 0):
    """A synthetic night of a preset, at the model rate (20 Hz).

    Parameters
    ----------
    night : str or date
        Preset name (``2007-06-15``, ``2008-05-09``, ``2006-11-22``).
    hours : float
        Night length.
    seed : int
        The night is drawn from ``numpy_generator(seed, NIGHT_KEY + i, stream="wind")``
        (i: the preset's position in ``NIGHT_PRESETS``): the night that ``wind_series`` cuts
        into sections for every case of an experiment with this seed.

    Returns
    -------
    t : ndarray (N,)
        s from the start of the night.
    v : ndarray (N,)
        m/s, ≥ 0 (reflected).
    """
    if not hours > 0:
        raise InputError(f"wind.hours: expected a positive night length in hours, got {hours}")
    return _night_cached(night_preset(night).name, float(hours), int(seed))


#: Bytes of ARTFIMA draws kept for reuse (:func:`_artfima_draws`): the plan draws every
#: realisation's wind to find its highest speed, and the chunks the same process runs then
#: interpolate those draws instead of drawing again (a draw is at the model's rate, 20 Hz in
#: the paper: 1.7 MB for six realisations of 30 minutes). Past the budget the oldest go (a
#: chunk then draws its own again: the same numbers, drawn twice); a dask worker draws its
#: chunks' own. Small beside the interpreter's resident memory, so the plan's memory model
#: leaves it out.
DRAW_CACHE_BYTES = 32 * 2 ** 20
_DRAWS: OrderedDict = OrderedDict()     # (model, mean, n, key) -> read-only row (n,)
_DRAWS_HELD = [0]                       # bytes in _DRAWS
_DRAWS_LOCK = threading.Lock()          # a dask worker may run chunks in threads


def _artfima_draws(m: ARTFIMA, mean: float, n: int, keys) -> np.ndarray:
    """``|mean + x|`` of ``m``'s samples, ndarray (R, n) at the model rate: realisation r
    drawn from ``numpy_generator(*keys[r], stream="wind")`` alone, so a row drawn before for
    the same model, mean, length and key is that row (and is reused)."""
    ident = (m.d, m.lam, m.phi, m.theta, m.sigma2, m.fs, mean, n)
    with _DRAWS_LOCK:
        rows = {key: _DRAWS.get((ident, key)) for key in keys}
    missing = [key for key, row in rows.items() if row is None]
    if missing:
        x = m.simulate(n, len(missing), seed=[numpy_generator(*key, stream="wind")
                                               for key in missing])
        x += mean
        np.abs(x, out=x)
        for key, row in zip(missing, x):
            rows[key] = row = row.copy()      # its own memory: one can go without the rest
            row.setflags(write=False)
    with _DRAWS_LOCK:
        for key, row in rows.items():
            old = _DRAWS.pop((ident, key), None)
            _DRAWS_HELD[0] += row.nbytes - (old.nbytes if old is not None else 0)
            _DRAWS[(ident, key)] = row        # the newest last
        while _DRAWS and _DRAWS_HELD[0] > DRAW_CACHE_BYTES:
            _DRAWS_HELD[0] -= _DRAWS.popitem(last=False)[1].nbytes
    return np.stack([rows[key] for key in keys])


@lru_cache(maxsize=4)
def _record_cached(path, mtime, filt, cutoff, order):
    rec = read_wind_file(path)
    v = butterworth_filter(rec.t, rec.speed, cutoff, order) if filt else rec.speed
    # the filter can ring slightly below zero next to a calm patch
    v = np.abs(v)
    v.setflags(write=False)
    return rec.t, v


def interp_regular(x, fs, times, dtype=np.float64) -> np.ndarray:
    """Linear interpolation of (R, n) samples at rate fs onto ``times`` (T,) -> ndarray (R, T),
    computed in ``dtype`` (numpy's float32 or float64: the run's precision).

    When ``times`` is the loop's regular grid k / loop_rate and loop_rate / fs is an integer q
    (1000 / 20 = 50 in the paper), frame k = j q + i is x_j + (x_(j+1) − x_j) i / q: written
    as an (R, n, q) broadcast, which is several times faster than gathering. Each product and
    sum is rounded once in ``dtype`` (no fused multiply-add), so the values depend on no
    library's code path; the plan takes the highest speed from here without torch, and the run
    converts the same values.
    """
    x = np.asarray(x).astype(dtype)
    n = x.shape[1]
    times = np.asarray(times, float)
    T = times.size
    if n == 1:
        return np.repeat(x[:, :1], T, axis=1)
    dx = x[:, 1:] - x[:, :-1]
    out = np.empty((x.shape[0], T), dtype=dtype)
    done = 0
    if T > 1:
        q = 1.0 / ((times[1] - times[0]) * fs)
        qi = int(round(q))
        if qi >= 1 and abs(q - qi) < 1e-9 * q and times[0] == 0.0 and np.allclose(
                times, np.arange(T) / (qi * fs), rtol=0, atol=1e-12 * max(times[-1], 1.0)):
            nseg = min(T // qi, n - 1)
        else:
            nseg = 0
        if nseg > 0:
            frac = np.arange(qi, dtype=dtype) / dtype(qi)
            done = nseg * qi
            out[:, :done] = (dx[:, :nseg, None] * frac + x[:, :nseg, None]).reshape(-1, done)
    if done < T:
        pos = times[done:] * fs
        i0 = np.clip(np.floor(pos + 1e-9).astype(np.int64), 0, n - 2)
        w = (pos - i0).astype(dtype)
        out[:, done:] = x[:, i0] + dx[:, i0] * w
    return out


def wind_series(wind, loop_rate: float = 1000.0, n_frames: int | None = None,
                keys: Sequence[Sequence[int]] = ((0, 0, 0),), dtype=None,
                device="cpu") -> torch.Tensor:
    """Wind speed for every frame of every realisation.

    Parameters
    ----------
    wind : Mapping
        The validated ``wind`` configuration section (keys of ``SCHEMA["wind"]``; missing
        keys take the schema defaults).
    loop_rate : float
        AO loop rate in Hz; frame k is at t = k / loop_rate.
    n_frames : int
        T, frames per realisation.
    keys : sequence of R tuples
        ``(seed, case, realisation)`` per realisation.
    dtype, device : torch dtype (None: float64) and device of the result.

    Returns
    -------
    v : Tensor (R, T)
        m/s, ≥ 0.

    Raises
    ------
    InputError
        A night or file without a section r, a run longer than a section, or a bad file.
    """
    if n_frames is None or int(n_frames) < 1:
        raise InputError(f"n_frames: expected a positive number of frames, got {n_frames}")
    T = int(n_frames)
    if not loop_rate > 0:
        raise InputError(f"loop_rate: expected a positive rate in Hz, got {loop_rate}")
    keys = [tuple(int(k) for k in key) for key in keys]
    times = np.arange(T) / float(loop_rate)
    return speed_model(wind).series(wind, times, keys,
                                    torch.float64 if dtype is None else dtype, device)
