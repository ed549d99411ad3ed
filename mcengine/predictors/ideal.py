"""The oracle bound: stationary analytic predictors applied at the true current wind speed.

A lookup table of analytic sNtM predictors (:func:`~mcengine.predictors.analytic.analytic_predictor`,
with noise; or from the generator's measured statistics, :mod:`mcengine.predictors.statistics`)
is built once over speeds 0, Δv, 2Δv, …, ``max_speed`` for every distinct
regressor-availability pattern (interior points share one; each edge/corner truncation, or each
aperture-edge shape, has its own), and interpolated linearly in speed at the frame's true speed.
Speeds outside [0, max_speed] are clamped to the table's ends, so an experiment's table must
reach its highest wind speed: :mod:`mcengine.plan` resolves ``max_speed: null`` to cover it and
refuses a set one that stops short.

A direction that changes, or layers: when the engine reports the true wind of the block with
:meth:`IdealPredictor.observe_wind` (each layer's speed and direction, the Cn² fractions and
outer scales), the oracle instead designs the analytic predictor of the layered covariance at
every frame's true velocities, rounded to the speed table's step and ``DIRECTION_STEP``
degrees and cached (each distinct rounded velocity solved once per run; no interpolation).
At 1° the shift over the 2-frame horizon and 5 lags moves by under 2 mm at 20 m/s.
"""
from __future__ import annotations

import math

import numpy as np
from .._torch import torch

from ..schema import positive
from .analytic import PatternClasses, analytic_predictor, pattern_index, solve_patterns
from .base import Predictor, register
from .framekernels import apply_points
from .lagmoments import FrameTail
from .regressors import frame_stencil, tap_points
from .statistics import TheoryStatistics

__all__ = ["IdealPredictor", "SpeedTable", "DEFAULT_MAX_SPEED", "DIRECTION_STEP"]

#: Table end (m/s) when none is given: the paper's wind speeds stay below it.
DEFAULT_MAX_SPEED = 25.0

#: Direction rounding (degrees) of the oracle's per-frame designs under a changing direction.
DIRECTION_STEP = 1.0


class SpeedTable:
    """Analytic predictors over a regular speed grid, linearly interpolated.

    Parameters
    ----------
    s, Q : int
    pitch, r0, L0, dt : float
    delay : int
    direction : float
        Degrees.
    noise_variance : float
        rad².
    patterns : Tensor (P, n_reg) bool
        Availability patterns.
    speed_step, max_speed : float
        Table step and end, m/s; ``max_speed`` None is :data:`DEFAULT_MAX_SPEED`.
    statistics : TheoryStatistics or GeneratorStatistics, optional
        Where the covariances come from (:mod:`mcengine.predictors.statistics`); default the
        von Kármán theory with the arguments above.

    Attributes
    ----------
    speeds : ndarray (V,)
    a : Tensor (V, P, n_reg) float64
    residual : Tensor (V, P) float64
    """

    def __init__(self, s, Q, pitch, r0, L0, dt, delay, direction, noise_variance, patterns,
                 speed_step=0.05, max_speed=None, statistics=None):
        self.step = float(speed_step)
        max_speed = DEFAULT_MAX_SPEED if max_speed is None else float(max_speed)
        V = int(math.floor(max_speed / self.step + 1e-9)) + 1
        self.speeds = np.arange(V) * self.step
        if self.speeds[-1] < max_speed - 1e-9:          # keep max_speed inside the table
            self.speeds = np.append(self.speeds, self.speeds[-1] + self.step)
        if statistics is None:
            statistics = TheoryStatistics(pitch, r0, L0, dt, direction)
        C_ww, c_wy, c00 = statistics.covariances(s, Q, self.speeds, delay, noise_variance)
        self.a, self.residual = solve_patterns(C_ww, c_wy, c00, patterns)

    def lookup(self, v, table=None):
        """Interpolate at speeds v.

        Parameters
        ----------
        v : Tensor (...,)
            Speeds, m/s.
        table : Tensor (V, ...), optional
            Table to interpolate (default the coefficients, already cast by the caller).

        Returns
        -------
        Tensor (..., P, n_reg)
        """
        table = self.a if table is None else table
        V = table.shape[0]
        x = (v / self.step).clamp(0.0, V - 1.0)
        i0 = x.floor().clamp(max=V - 2).long()
        f = (x - i0).to(table.dtype)
        f = f.reshape(f.shape + (1,) * (table.dim() - 1))
        return table[i0] * (1.0 - f) + table[i0 + 1] * f


def _patterns(n_reg, spatial):
    """Availability classes of a square grid: at most s² (n_reg when s is not given)."""
    return int(spatial) ** 2 if spatial else int(n_reg)


def table_bytes(params, patterns: int, n_reg: int) -> int:
    """Bytes of a speed table (float64, coefficients and their slopes) for ``params``'
    ``speed_step`` and ``max_speed`` (null: :data:`DEFAULT_MAX_SPEED`)."""
    p = dict(params or {})
    end = p.get("max_speed") or DEFAULT_MAX_SPEED
    step = float(p.get("speed_step") or 0.05)
    return int(float(end) / step + 2) * int(patterns) * int(n_reg) * 8 * 2


#: The speed table's keys, shared by every kind that looks filters up by wind speed (ideal,
#: scheduled).
TABLE_PARAMETERS = {
    "speed_step": positive("a positive table step in m/s", 0.05, unit="m/s",
                           doc="Speed step of the table of optimal filters."),
    # null: the experiment's highest wind speed (mcengine.plan); a set value below it is
    # refused, since the table would clamp faster winds to its end
    "max_speed": positive("a positive table end in m/s, or null for the highest wind speed",
                          None, nullable=True, unit="m/s",
                          doc="Highest speed of the filter table; null: the run's highest "
                          "wind speed."),
}


@register("ideal")
class IdealPredictor(Predictor):
    """Oracle: the stationary optimal predictor at the true wind speed of every frame.

    Needs ``wind_speed`` (R, k) in every ``step_block``; never learns.

    Parameters
    ----------
    name : str
    spatial, temporal : int
    context : PredictorContext
    speed_step, max_speed : float
        Table grid, m/s.
    """

    #: the kind's own keys (beside name, kind, spatial, temporal)
    needs_table = True
    uses_statistics = True
    oracle = True
    # predicts from the frames (the interior class as one stencil per frame, the few edge
    # points from their own regressors): no regressor block is gathered for it
    shares_regressors = False
    gathers_regressors = False
    warmup = "fill"
    colour = "tab:blue"
    parameters = dict(TABLE_PARAMETERS)

    @classmethod
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None, *, block=32,
                     spatial=None):
        """The speed table (once per chunk), each realisation's interpolated block of it and
        its coefficients."""
        pat = _patterns(n_reg, spatial)
        return (table_bytes(params, pat, n_reg)
                + int(realisations) * (2 * int(block) * pat * n_reg * int(itemsize)
                                       + int(points) * n_reg * int(itemsize)))

    def __init__(self, name, spatial, temporal, context, speed_step=0.05, max_speed=None):
        super().__init__(name, spatial, temporal, context)
        self.patterns, self.point_pattern = pattern_index(self.available)
        self.classes = PatternClasses(self.point_pattern, self.patterns.shape[0])
        c = context
        self.table = SpeedTable(self.s, self.Q, c.grid.pitch, c.r0, c.L0, c.dt, self.d,
                                c.wind_direction, c.noise_variance, self.patterns,
                                speed_step, max_speed, c.statistics)
        self._a_table = self.table.a.to(self.device, self.dtype)
        self._reset_state()

    def _reset_state(self):
        self._last = None
        self._last_speed = None
        self._wind = None
        self._last_a = None
        # the last Q − 1 masked frames, padded by s // 2 (a tap outside the grid reads zero)
        self._tail = FrameTail(self.s // 2, self.Q - 1, self.R, self.n, self.dtype,
                               self.device)
        self._designs = {}     # rounded velocities -> coefficients (P, n_reg), kept across runs

    def observe_wind(self, speed, direction, fractions=None, L0=None):
        """The true wind of the next block (called by the engine before ``step_block``).

        Parameters
        ----------
        speed, direction : Tensor (R, k) or (R, L, k)
            m/s and degrees; (R, L, k) with ``fractions`` (L,) Cn² fractions and ``L0`` (L,).
        """
        # designed on the host: speed and direction come back in one copy
        v = torch.as_tensor(speed, dtype=torch.float64)
        th = torch.as_tensor(direction, dtype=torch.float64, device=v.device)
        v, th = torch.stack([v, th]).cpu() if v.shape == th.shape else (v.cpu(), th.cpu())
        self._wind = (self.t, v.shape[-1], v, th, fractions, L0)

    def _observed(self, t0, k):
        """Whether observe_wind covered frames t0 .. t0 + k − 1."""
        return self._wind is not None and self._wind[0] <= t0 and t0 + k <= self._wind[0] + self._wind[1]

    def _design_block(self, t0, k):
        """Coefficients (R, k, P, n_reg) at every frame's true layer velocities."""
        start, _, v, th, fractions, L0 = self._wind
        v, th = v[..., t0 - start:t0 - start + k], th[..., t0 - start:t0 - start + k]
        c = self.ctx
        if fractions is None:
            R, k = v.shape
            sp, di = v.reshape(-1).numpy(), th.reshape(-1).numpy()
            L0 = c.L0
        else:
            R, _, k = v.shape
            sp = v.permute(0, 2, 1).reshape(R * k, -1).numpy()
            di = th.permute(0, 2, 1).reshape(R * k, -1).numpy()
        # Designs at the velocity rounded to the speed table's step and DIRECTION_STEP, each
        # distinct one solved once (a night revisits the same few thousand velocities).
        sp = np.round(np.asarray(sp) / self.table.step) * self.table.step
        di = np.round(np.asarray(di) / DIRECTION_STEP) * DIRECTION_STEP
        rows = np.concatenate([sp.reshape(sp.shape[0], -1), di.reshape(di.shape[0], -1)], 1)
        uniq, inv = np.unique(rows, axis=0, return_inverse=True)
        cache = self._designs
        new = [i for i, row in enumerate(map(tuple, uniq)) if row not in cache]
        if new:
            half = rows.shape[1] // 2
            us, ud = uniq[new, :half], uniq[new, half:]
            if fractions is None:
                us, ud = us[:, 0], ud[:, 0]
            boil = getattr(c.statistics, "boiling", None)
            if boil is not None and fractions is None and not isinstance(boil[0], (int, float)):
                boil = boil[0]
            a, _ = analytic_predictor(self.s, self.Q, c.grid.pitch, c.r0, L0, us, c.dt,
                                      self.d, ud, c.noise_variance, self.patterns,
                                      fractions=fractions, boiling=boil)
            for j, i in enumerate(new):
                cache[tuple(uniq[i])] = a[j]
        a = torch.stack([cache[tuple(row)] for row in uniq])[torch.as_tensor(inv.reshape(-1))]
        return a.reshape(R, k, *a.shape[1:]).to(self.device, self.dtype)

    def coefficients_at(self, v):
        """Coefficients of every point at per-realisation speeds.

        Parameters
        ----------
        v : Tensor (R,) or (R, k)

        Returns
        -------
        Tensor (R, S, n_reg) or (R, k, S, n_reg)
        """
        v = torch.as_tensor(v, dtype=self.dtype, device=self.device)
        return self.table.lookup(v, self._a_table)[..., self.point_pattern, :]

    def _coefficients(self):
        if self._last_a is not None:
            return self._last_a[..., self.point_pattern, :].reshape(self.R * self.S, self.n_reg)
        if self._last_speed is None:
            return self.zoh_coefficients()
        return self.coefficients_at(self._last_speed).reshape(self.R * self.S, self.n_reg)

    def extra_outputs(self):
        return {}

    def _process(self, w_update, y, w_predict, learn, t0, wind_speed):
        if wind_speed is None:
            raise ValueError(f"{self.name}: the ideal (oracle) predictor needs the true wind_speed")
        k = wind_speed.shape[1]
        if self._observed(t0, k):
            A = self._design_block(t0, k)                             # (R, k, P, n_reg)
            self._last_a = A[:, -1]
        else:
            A = self.table.lookup(wind_speed, self._a_table)          # (R, k, P, n_reg)
            self._last_a = None
        self._last_speed = wind_speed[:, -1]
        # from the frames even when a regressor block is handed over: the same bits either way
        return self._from_frames(y, A)

    def _from_frames(self, y, A):
        """Predictions (B, k) from the chunk's masked frames y (B, k) and the per-class
        coefficients A (R, k, P, n_reg): the main class as one stencil per frame
        (:func:`~.regressors.frame_stencil`), the edge classes from their own regressors."""
        R, S, n, k, h, Q = self.R, self.S, self.n, y.shape[1], self.s // 2, self.Q
        F = self._tail.extend(self._frames_of(y))                       # (R, Q − 1 + k, m, m)
        main = A[:, :, self.classes.main].contiguous()                  # (R, k, n_reg)
        out = frame_stencil(F, main, h, self.s, Q, Q - 1, k).reshape(R, k, S).transpose(1, 2)
        out = out.contiguous()
        cl = self.classes
        if cl.others.numel():
            # compiled from the frames (torch's einsum runs a small product per point and
            # frame); the same bits
            edge = apply_points(F, A, cl.others, cl._others_class, h, self.s, Q, Q - 1, k)
            if edge is None:
                frames = F[:, :, h:h + n, h:h + n]
                w = tap_points(frames, self.s, Q, cl.others)           # (R, k, n_reg, S_edge)
                edge = torch.einsum("rekn,rken->rek", w.permute(0, 3, 1, 2),
                                    A[:, :, cl._others_class])
            out[:, cl.others] = edge
        return out.reshape(R * S, k)
