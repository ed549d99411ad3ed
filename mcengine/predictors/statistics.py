"""Where a table or analytic predictor takes its second-order statistics from.

``TheoryStatistics`` gives the von Kármán covariances of frozen flow
(:func:`~mcengine.predictors.analytic.analytic_covariances`): right for the exact strip.
``GeneratorStatistics`` gives the covariances of the screens actually simulated, from the
structure function measured on the generator itself
(:func:`~mcengine.turbulence.statistics.measure_structure`), so that the ideal is the optimum
for those screens whatever the backend (hcipy's layer on the phase-point grid has a small
fraction of the sub-pitch power theory has, and a theory-built ideal is then beaten by a
trained batch predictor). Both answer ``covariances(s, Q, speeds, delay, noise_variance)`` in
the layout of ``analytic_covariances``.

Measurements are cached on disk (``<cache>/statistics/<key>.npz``, arrays only, no pickles)
under a hash of everything that decides them, so a run measures once per generator
configuration, speed grid, sample size and code version.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile

import numpy as np

from .._version import __version__
from ..turbulence.screens import screen_backend
from ..turbulence.statistics import measure_structure
from .analytic import _offsets, analytic_covariances

__all__ = ["TheoryStatistics", "GeneratorStatistics", "statistics_source"]


def statistics_source(atmosphere, search_dir=None) -> str:
    """``'theory'`` or ``'generator'``: where the table and analytic kinds take their
    covariances from (``atmosphere.statistics``; ``auto`` is what the backend's preferred
    generator declares: the theory for the exact strip, the generator for hcipy, whose layer
    does not have the von Kármán statistics; ``search_dir``: where a plugin backend lies)."""
    mode = atmosphere.statistics
    if mode == "auto":
        return screen_backend(atmosphere.backend, search_dir)[0].statistics
    return mode


class TheoryStatistics:
    """von Kármán frozen-flow covariances.

    Parameters
    ----------
    pitch, r0, L0, dt : float
        m, m, m, s.
    direction : float
        Wind direction in degrees.
    boiling : tuple (T, p, κ0), a sequence of them per layer, or None
        The screens' boiling (``analytic_covariances``): the exact space-time covariance of
        boiling screens; None: frozen flow.
    """

    source = "theory"

    def __init__(self, pitch, r0, L0, dt, direction=0.0, boiling=None):
        self.pitch, self.r0, self.L0, self.dt = float(pitch), float(r0), float(L0), float(dt)
        self.direction = float(direction)
        self.boiling = boiling

    def covariances(self, s, Q, speeds, delay, noise_variance):
        """C_ww (V, n, n) with noise, c_wy (V, n) and C(0), as ``analytic_covariances``."""
        boil = self.boiling
        if boil is not None and not isinstance(boil[0], (int, float)):
            boil = boil[0]                 # the single-layer table: the first layer's
        return analytic_covariances(s, Q, self.pitch, self.r0, self.L0, speeds, self.dt, delay,
                                    self.direction, noise_variance, boiling=boil)

    def describe(self) -> dict:
        return {"statistics_source": self.source, "statistics_max_relative_se": 0.0}


class GeneratorStatistics:
    """Covariances of a screen generator from its measured structure function.

    Parameters
    ----------
    D, se : ndarray (V, 2S+1, 2S+1, L+1)
        Structure function D(o, ℓ; v) and its standard error, rad² (layout of
        :func:`~mcengine.turbulence.statistics.measure_structure`).
    speeds : ndarray (V,)
        Increasing speeds D was measured at, m/s; requested speeds are interpolated linearly
        between them and must lie inside.
    c00 : float
        Variance used for K = c00 − D/2 (the piston-like part; see the turbulence module).
    """

    source = "generator"

    def __init__(self, D, se, speeds, c00):
        self.D, self.se = np.asarray(D, dtype=float), np.asarray(se, dtype=float)
        self.speeds = np.asarray(speeds, dtype=float)
        if self.speeds.ndim != 1 or np.any(np.diff(self.speeds) <= 0):
            raise ValueError("speeds: expected increasing measured speeds")
        self.c00 = float(c00)
        self.S = (self.D.shape[1] - 1) // 2
        self.L = self.D.shape[3] - 1

    @classmethod
    def measure(cls, make_screens, speeds, max_offset, max_lag, c00, frames=250,
                realisations=8, key=None, cache=None):
        """Measure (or load from the cache) a generator's statistics.

        Parameters
        ----------
        make_screens : callable
            ``make_screens(speed, realisations)`` -> screens (see ``measure_structure``).
        speeds : array_like (V,)
            Speed grid, m/s.
        max_offset, max_lag : int
            S and L of the measurement (at least s − 1 and Q − 1 + d of every predictor).
        c00 : float
            rad².
        frames, realisations : int
            Sample size per speed.
        key : dict, optional
            Everything else that decides the screens (backend, grid, r0, L0, dt, seed…); with
            ``cache`` it names the cached file.
        cache : str or Path, optional
            Folder of cached measurements; None measures every time.
        """
        speeds = np.asarray(speeds, dtype=float)
        path = None
        if cache is not None and key is not None:
            full = {**key, "speeds": speeds.tolist(), "S": int(max_offset), "L": int(max_lag),
                    "frames": int(frames), "realisations": int(realisations),
                    "version": __version__}
            text = json.dumps(full, sort_keys=True, default=str)
            name = hashlib.sha256(text.encode()).hexdigest()[:20]
            path = os.path.join(os.fspath(cache), f"{name}.npz")
            try:
                with np.load(path, allow_pickle=False) as z:
                    if str(z["key"]) == text:
                        return cls(z["D"], z["se"], z["speeds"], c00)
            except (OSError, KeyError, ValueError, EOFError):
                pass                         # absent or unreadable: measure it again
        D, se = measure_structure(make_screens, speeds, max_offset, max_lag, frames,
                                  realisations)
        if path is not None:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=os.path.dirname(path))
            try:
                with os.fdopen(fd, "wb") as fh:
                    np.savez(fh, D=D, se=se, speeds=speeds, key=np.asarray(text))
                os.replace(tmp, path)
            except OSError:
                if os.path.exists(tmp):
                    os.unlink(tmp)
        return cls(D, se, speeds, c00)

    def structure(self, speeds):
        """D and its standard error at ``speeds`` (V',), interpolated: (V', 2S+1, 2S+1, L+1)."""
        v = np.atleast_1d(np.asarray(speeds, dtype=float))
        lo, hi = self.speeds[0], self.speeds[-1]
        if np.any(v < lo - 1e-9) or np.any(v > hi + 1e-9):
            raise ValueError(f"speeds: the generator's statistics were measured for "
                             f"{lo:g}-{hi:g} m/s, got {v.min():g}-{v.max():g} m/s")
        if self.speeds.size == 1:
            return (np.repeat(self.D, v.size, axis=0), np.repeat(self.se, v.size, axis=0))
        i = np.clip(np.searchsorted(self.speeds, v, side="right") - 1, 0, self.speeds.size - 2)
        f = np.clip((v - self.speeds[i]) / (self.speeds[i + 1] - self.speeds[i]), 0.0, 1.0)
        f = f[:, None, None, None]
        D = self.D[i] * (1 - f) + self.D[i + 1] * f
        se = self.se[i] * (1 - f) + self.se[i + 1] * f
        return D, se

    def _K(self, D, oa, ob, lag):
        """K(o, ℓ) = c00 − D(o, ℓ)/2 with D(o, ℓ) = D(−o, −ℓ) for negative lags."""
        neg = lag < 0
        oa, ob, lag = np.where(neg, -oa, oa), np.where(neg, -ob, ob), np.abs(lag)
        if np.abs(oa).max() > self.S or np.abs(ob).max() > self.S or lag.max() > self.L:
            raise ValueError(f"the generator's statistics cover offsets up to {self.S} and lags "
                             f"up to {self.L}; this predictor needs more")
        return self.c00 - 0.5 * D[:, self.S + oa, self.S + ob, lag]

    def covariances(self, s, Q, speeds, delay, noise_variance):
        """C_ww (V, n, n) with noise, c_wy (V, n) and c00, as ``analytic_covariances``.

        ``C_ww[i, j] = K(x_i − x_j, q_j − q_i)`` and ``c_wy[i] = K(x_0 − x_i, q_i + d)``, with
        K(o, ℓ) = E[φ(x + o, t + ℓ) φ(x, t)].
        """
        D, _ = self.structure(speeds)
        q, a, b = _offsets(s, Q)
        C_ww = self._K(D, a[:, None] - a[None], b[:, None] - b[None], q[None] - q[:, None])
        C_ww = C_ww + noise_variance * np.eye(q.size)[None]
        c_wy = self._K(D, -a, -b, q + delay)
        return C_ww, c_wy, self.c00

    def describe(self) -> dict:
        """What the dataset records: the source and the measurement's largest relative error."""
        pos = self.D > 0
        rel = float(np.max(self.se[pos] / self.D[pos])) if pos.any() else 0.0
        return {"statistics_source": self.source,
                "statistics_speeds_m_s": f"{self.speeds[0]:g}-{self.speeds[-1]:g} "
                                         f"({self.speeds.size} speeds)",
                "statistics_max_relative_se": rel}
