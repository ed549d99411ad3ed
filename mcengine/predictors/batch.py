"""Batch LMMSE predictors: trained once (``batch``, ``classical``) or retrained (``reset_batch``).

Training accumulates, for every point and realisation, the sample moments
C = Σ w(t − d) w(t − d)ᵀ and c = Σ w(t − d) m(t) over the training pairs and solves C a = c by
the eigen-pseudo-inverse :func:`~mcengine.predictors.analytic.solve_psd` with the documented
cut-off: eigenvalues below ``rcond`` × the largest are discarded (edge points' structurally zero
regressors have eigenvalue 0 and get coefficient 0). A model trained on the pairs of frames
t < T is used from the prediction made at frame T − 1 on (update first, then predict, as for
RLS: the last pair, (w(T − 1 − d), m(T − 1)), is available when that prediction is made);
before the first model the output is the zero-order hold.
"""
from __future__ import annotations

import math

import torch

from ..schema import Field, positive
from .analytic import pattern_index, solve_psd
from .base import Predictor, apply_coefficients, register
from .ckernel import matvec

__all__ = ["BatchPredictor", "ClassicalPredictor", "ResetBatchPredictor"]


def _frames(seconds, dt):
    return max(1, int(round(seconds / dt)))


class _Moments:
    """Running sample moments of B filters: C (B, n, n) and c (B, n)."""

    def __init__(self, B, n, dtype, device):
        self.C = torch.zeros((B, n, n), dtype=dtype, device=device)
        self.c = torch.zeros((B, n), dtype=dtype, device=device)

    def add(self, w, y):
        """Add pairs: w Tensor (B, k, n), y Tensor (B, k)."""
        self.C.baddbmm_(w.mT, w)
        c = matvec(w, y, transpose=True)      # the same bits as the bmm, compiled
        self.c.add_(torch.bmm(w.mT, y.unsqueeze(2)).squeeze(2) if c is None else c)

    def copy(self):
        out = _Moments.__new__(_Moments)
        out.C, out.c = self.C.clone(), self.c.clone()
        return out

    def sub_(self, other):
        """Subtract another set in place (``other`` None = zero)."""
        if other is not None:
            self.C.sub_(other.C)
            self.c.sub_(other.c)
        return self

    def solve(self, rcond, active):
        """Tensor (B, n): the least-squares coefficients.

        ``active`` (B, n) 0/1 zeroes the structurally absent taps exactly (the pseudo-inverse
        leaves them at rounding level only).
        """
        return solve_psd(self.C, self.c, rcond) * active


@register("batch")
class BatchPredictor(Predictor):
    """Batch LMMSE: trained on the first ``train`` seconds of pairs, then static.

    Parameters
    ----------
    name : str
    spatial, temporal : int
    context : PredictorContext
    train : float
        Training length, s: the pairs of frames t < round(train / dt) are used.
    rcond : float
        Relative eigenvalue cut-off of the pseudo-inverse.
    """

    #: the kind's own keys (beside name, kind, spatial, temporal)
    warmup = "training"
    cost_per_nreg2 = 2.3e-10
    colour = "tab:green"

    @classmethod
    def paper_role(cls, spatial, temporal, params):
        # the paper's classical predictor is the s1t1 batch fit
        return "classical" if spatial == 1 and temporal == 1 else None

    @classmethod
    def plot_colour(cls, spatial, temporal):
        return "tab:red" if spatial == 1 and temporal == 1 else cls.colour

    parameters = {
        "train": positive("a positive training length in seconds", 2.5, unit="s", time_like=True,
                          doc="Length of the initial training, after which the filter is fixed."),
        "rcond": positive("a positive relative cut-off for the pseudo-inverse", 1e-10,
                          doc="Relative singular-value cut-off of the least-squares solve."),
    }

    def __init__(self, name, spatial, temporal, context, train=2.5, rcond=1e-10, pool=False):
        super().__init__(name, spatial, temporal, context)
        self.train, self.rcond = float(train), float(rcond)
        self.pool = bool(pool)
        self.train_frames = _frames(self.train, context.dt)
        self._active = self.available.repeat(self.R, 1).to(self.dtype)
        self._reset_state()

    @classmethod
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None, **_):
        """Coefficients plus the float64 training moments C (B, n, n), c (B, n) and the
        eigen-solve's copies of them at the end of a training (4 sets in all: measured peaks,
        docs in :mod:`mcengine.plan`); one set per realisation with ``pool``."""
        R, S = int(realisations), int(points)
        sets = R if (params or {}).get("pool") else S * R
        return S * R * n_reg * int(itemsize) + sets * (n_reg * n_reg + n_reg) * 8 * 4

    @classmethod
    def warmup_seconds(cls, params, dt, **_):
        """Its training: the zero-order hold until then, a static model after."""
        return float(dict(params)["train"])

    #: keep the training moments after solving (``moments``: C (B, n, n), c (B, n)); off by
    #: default since for 74² points they are as large as the RLS P matrices
    keep_moments = False

    def _reset_state(self):
        self.a = self.zoh_coefficients()
        self._moments = None
        self.moments = None
        self.trained = False

    def _coefficients(self):
        return self.a

    def _boundaries(self, t0, t1):
        return (self.train_frames,)

    def _pool_moments(self):
        """Replace each point's moments by the sum over the points of its realisation that
        share its availability pattern (one filter per realisation and pattern)."""

        _, idx = pattern_index(self.available)
        P = int(idx.max()) + 1
        n, R, S = self.n_reg, self.R, self.S
        for name in ("C", "c"):
            x = getattr(self._moments, name)
            x = x.reshape(R, S, -1)
            sums = torch.zeros((R, P, x.shape[-1]), dtype=x.dtype, device=x.device)
            sums.index_add_(1, idx, x)
            pooled = sums[:, idx].reshape((R * S,) + ((n, n) if name == "C" else (n,)))
            setattr(self._moments, name, pooled)

    def _process(self, w_update, y, w_predict, learn, t0, wind_speed):
        yhat = apply_coefficients(w_predict, self.a)
        if learn and t0 < self.train_frames:
            if self._moments is None:
                self._moments = _Moments(self.R * self.S, self.n_reg, self.dtype, self.device)
            self._moments.add(w_update, y)
            if t0 + y.shape[1] == self.train_frames:
                if self.pool:
                    self._pool_moments()
                self.a = self._moments.solve(self.rcond, self._active)
                if self.keep_moments:
                    self.moments = (self._moments.C, self._moments.c)
                self._moments = None
                self.trained = True
                yhat[:, -1] = torch.linalg.vecdot(w_predict[:, -1], self.a)
        return yhat


@register("classical")
class ClassicalPredictor(BatchPredictor):
    """The paper's classical reference: an s1t1 batch LMMSE trained on ``train`` (0.05 s).

    Always s = 1, Q = 1 (the configured orders are ignored): a pure temporal gain on the latest
    measurement of the point itself.

    With ``pool: false`` (default) every point gets its own gain, Σ m(t−d) m(t) / Σ m(t−d)²
    over the training frames. Over 50 frames the phase barely moves, so that gain is about
    φ_i² / (φ_i² + σ_n²): points that happen to sit near φ = 0 during training get gains
    well below 1 and large errors later. ``pool: true`` shares one gain per realisation (the
    moments summed over all valid points), like the paper's "closed-loop integrator with some
    gain"; which one the paper used is not stated.
    """

    #: the kind's own keys (beside name, kind, spatial, temporal)
    colour = "tab:red"

    parameters = {
        "train": positive("a positive training length in seconds", 0.05, unit="s", time_like=True,
                          doc="Length of the initial training of the per-point gain."),
        "rcond": positive("a positive relative cut-off for the pseudo-inverse", 1e-10,
                          doc="Relative singular-value cut-off of the least-squares solve."),
        "pool": Field("bool", False, "true (one gain shared by all points of a realisation) "
                      "or false (a gain per point)",
                      doc="Share one gain between all points of a realisation."),
    }

    def __init__(self, name, spatial, temporal, context, train=0.05, rcond=1e-10, pool=False):
        super().__init__(name, 1, 1, context, train=train, rcond=rcond, pool=pool)


@register("reset_batch")
class ResetBatchPredictor(Predictor):
    """Batch LMMSE retrained at regular intervals on the most recent window.

    First model at T_0 = round(train / dt) frames, trained on the pairs of frames
    [T_0 − W, T_0) and used from the prediction at frame T_0 − 1 on; then retrained at T_j = T_0 + j · round(reset_every / dt) on the pairs of
    [T_j − W, T_j), W = round(window / dt) (``window`` defaults to ``train``). Before T_0 the
    output is the zero-order hold.

    No history of regressors is stored, and overlapping windows do not each accumulate every
    pair: one running sum since a base frame gets each chunk's pairs once, a copy of it is kept
    at every pending window's start, and a window's moments are the running sum minus its
    start's copy. After each training the base moves to the oldest pending start (the copies
    are re-based by subtraction), so the sums never span more than W + reset and the difference
    loses no more precision than summing the window directly. At most ⌈W / reset⌉ + 1 moment
    sets are live; the pair products cost one accumulation per chunk instead of one per window.

    Parameters
    ----------
    name : str
    spatial, temporal : int
    context : PredictorContext
    train, reset_every : float
        Seconds.
    window : float, optional
        Seconds; default ``train``.
    rcond : float
        Relative eigenvalue cut-off.
    """

    #: the kind's own keys (beside name, kind, spatial, temporal)
    warmup = "first training"
    # its cost follows the retraining rate (each retraining solves every point and copies
    # the moments): calibrated on the whole table2.yaml run (2.5 s windows every 1 s),
    # between bench_kinds.py's one training in the timed frames and a retraining every 0.1 s
    cost_per_nreg2 = 3.4e-10
    colour = "tab:green"
    lmmse = True

    @classmethod
    def paper_role(cls, spatial, temporal, params):
        return "batch"                  # the paper's batch predictor (Table 2)

    parameters = {
        "train": positive("a positive training length in seconds", 2.5, unit="s", time_like=True,
                          doc="Length of the initial training."),
        "reset_every": positive("a positive retraining interval in seconds", 1.0, unit="s",
                                time_like=True, doc="Interval between retrainings after the "
                                "initial training."),
        "window": positive("a positive training window in seconds", None, nullable=True, unit="s",
                           time_like=True, doc="Length of the most recent data each retraining "
                           "uses; null: train."),
        "rcond": positive("a positive relative cut-off for the pseudo-inverse", 1e-10,
                          doc="Relative singular-value cut-off of the least-squares solve."),
    }

    def __init__(self, name, spatial, temporal, context, train=2.5, reset_every=1.0,
                 window=None, rcond=1e-10):
        super().__init__(name, spatial, temporal, context)
        self.train, self.reset_every = float(train), float(reset_every)
        self.window = self.train if window is None else float(window)
        self.rcond = float(rcond)
        self.T0 = _frames(self.train, context.dt)
        self.Tr = _frames(self.reset_every, context.dt)
        self.Tw = _frames(self.window, context.dt)
        self._active = self.available.repeat(self.R, 1).to(self.dtype)
        self._reset_state()

    @classmethod
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None, **_):
        """Coefficients plus at most ⌈W / reset⌉ + 1 live float64 moment sets (C, c) and, at
        a retraining, the solve's 3 copies of one (as :class:`BatchPredictor`'s 4 sets).
        Measured at 74², R = 6, W = 2.5 s, reset 1 s: 6.85 GiB with the other Table 2
        kinds, 6.6 GiB estimated (max(4, sets) had given 5.0)."""
        p = dict(params or {})
        window = p.get("window") or p.get("train", 2.5)
        sets = math.ceil(float(window) / float(p.get("reset_every", 1.0))) + 1 + 3
        B = int(points) * int(realisations)
        return B * n_reg * int(itemsize) + sets * B * (n_reg * n_reg + n_reg) * 8

    @classmethod
    def warmup_seconds(cls, params, dt, **_):
        """Its first training (the zero-order hold until then)."""
        return float(dict(params)["train"])

    def _reset_state(self):
        self.a = self.zoh_coefficients()
        self._run = None          # _Moments of the pairs since the base frame
        self._starts = {}         # window j -> _Moments of the run at its start (None: zero)
        self.trainings = 0

    def _coefficients(self):
        return self.a

    def retrain_time(self, j):
        """Frame of the j-th (re)training."""
        return self.T0 + j * self.Tr

    def _boundaries(self, t0, t1):
        out = []
        j = max(0, (t0 - self.T0) // self.Tr)
        while True:
            T = self.retrain_time(j)
            if T - self.Tw >= t1:
                break
            out += [T, T - self.Tw]
            j += 1
        return out

    def _process(self, w_update, y, w_predict, learn, t0, wind_speed):
        yhat = apply_coefficients(w_predict, self.a)
        if not learn:
            return yhat
        k = y.shape[1]
        # Windows j with T_j − W ≤ t0 < T_j; the chunk never crosses a window edge. A window
        # that starts before the first usable pair starts from zero.
        j_lo = max(0, math.floor((t0 - self.T0) / self.Tr) + 1)
        j_hi = math.floor((t0 + self.Tw - self.T0) / self.Tr)
        for j in range(j_lo, j_hi + 1):
            if j not in self._starts:
                self._starts[j] = None if self._run is None else self._run.copy()
        if not self._starts:
            return yhat
        if self._run is None:
            self._run = _Moments(self.R * self.S, self.n_reg, self.dtype, self.device)
        self._run.add(w_update, y)
        for j in sorted(self._starts):
            if self.retrain_time(j) == t0 + k:
                start = self._starts.pop(j)
                window = self._run if start is None else self._run.copy().sub_(start)
                self.a = window.solve(self.rcond, self._active)
                self.trainings += 1
                yhat[:, -1] = torch.linalg.vecdot(w_predict[:, -1], self.a)
                self._rebase()
        return yhat

    def _rebase(self):
        """Move the base to the oldest pending window start (or drop the run if none)."""
        if not self._starts:
            self._run = None
            return
        oldest = min(self._starts)
        base = self._starts[oldest]
        if base is None:
            return
        # Only the oldest start can be None (zero at the base), so every later one is a copy.
        self._run.sub_(base)
        for j, start in self._starts.items():
            if j != oldest:
                start.sub_(base)
        self._starts[oldest] = None
