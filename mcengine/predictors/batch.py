"""Batch LMMSE predictors: trained once (``batch``, ``classical``) or retrained (``reset_batch``).

Training accumulates, for every point and realisation, the sample moments
C = Σ w(t − d) w(t − d)ᵀ and c = Σ w(t − d) m(t) over the training pairs — as the running sums
of lagged frame products they are made of (:mod:`.lagmoments`), 143 per point for s3t5
instead of C's 2025 entries — and solves C a = c for the eigen-pseudo-inverse solution with the
documented cut-off, eigenvalues below ``rcond`` × the largest discarded, by a certified LDLᵀ
where that provably is the same solution (:func:`~.lagmoments.psd_solve`; edge points'
structurally zero regressors get coefficient 0). A model trained on the pairs of frames
t < T is used from the prediction made at frame T − 1 on (update first, then predict, as for
RLS: the last pair, (w(T − 1 − d), m(T − 1)), is available when that prediction is made);
before the first model the output is the zero-order hold.
"""
from __future__ import annotations

import math

from .._torch import torch

from ..schema import Field, positive
from . import framekernels
from .analytic import pattern_index
from .base import Predictor, apply_coefficients, register
from .lagmoments import FrameTail, LagLayout, lag_sums, solve_window
from .regressors import regressor_block

__all__ = ["BatchPredictor", "ClassicalPredictor", "ResetBatchPredictor"]


def _frames(seconds, dt):
    return max(1, int(round(seconds / dt)))


#: Seconds per filter and n_reg³ of one training's assembly and solve (two threads, quiet
#: host; ``benchmarks/bench_kinds.py``'s trainings at 74², s3t5), for the plan's time model
SEC_TRAIN_PER_NREG3 = 1.0e-10


def _trainings(frames, loop_rate, first, every=None):
    """How many trainings a run of ``frames`` holds: the first at ``first`` s, then one every
    ``every`` s."""
    T0 = _frames(first, 1.0 / loop_rate)
    if frames < T0:
        return 0
    return 1 if every is None else 1 + (frames - T0) // _frames(every, 1.0 / loop_rate)


def _sums_per_point(n_reg, spatial, delay):
    """K, the lagged sums per point of an sNtM fit (:class:`~.lagmoments.LagLayout`)."""
    s = int(spatial) if spatial else 1
    return LagLayout.count(s, max(1, int(n_reg) // (s * s)), int(delay))


class _LagTraining:
    """What both batch kinds keep to train and predict: the layout of the lagged sums and the
    last frames; they learn from the frames and predict from them too, so no regressor
    block is gathered for them (:attr:`~.base.Predictor.gathers_regressors`)."""

    shares_regressors = False
    gathers_regressors = False

    def _init_lags(self):
        self._layout = LagLayout(self.s, self.Q, self.d)
        self._tail = FrameTail(self._layout.pad, self._layout.kept, self.R, self.n,
                               self.dtype, self.device)
        self._taps = (None, None)       # (coefficients, their tap-major copy)

    def _predict(self, F, k, a, last=False):
        """Predictions (B, k) aᵀ w(t) of the chunk's frames from the padded frames F
        (R, kept + k, m, m) — or (B, 1) of its last frame only, with ``last``. The bits of
        :func:`~.base.apply_coefficients` on the gathered regressors (compiled, or that)."""
        lay, R, S, N, n = self._layout, self.R, self.S, self.n_reg, self.n
        j0, kk = (lay.kept + k - 1, 1) if last else (lay.kept, k)
        if self._taps[0] is not a:
            self._taps = (a, a.reshape(R, S, N).transpose(1, 2).reshape(R, N, n, n).contiguous())
        out = framekernels.apply_frames(F, self._taps[1], lay.pad, self.s, self.Q, j0, kk)
        if out is None:
            P = lay.pad
            frames = F[:, j0 - (self.Q - 1):j0 + kk, P:P + n, P:P + n]
            W = regressor_block(frames.contiguous(), self.s, self.Q).reshape(R * S, kk, N)
            return apply_coefficients(W, a)
        return out.reshape(R, kk, S).transpose(1, 2).reshape(R * S, kk)

    def _new_sums(self):
        return torch.zeros((self.R, self._layout.combos.shape[0], self.n, self.n),
                           dtype=self.dtype, device=self.device)

    def _add(self, G, F, k):
        """Add the chunk's k frames (the last k of the padded F) to the sums G."""
        D = self._layout.kept
        lag_sums(self._layout, F, G, D, D + k)


@register("batch")
class BatchPredictor(_LagTraining, Predictor):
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
    cost_per_nreg2 = 1.5e-11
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
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None, *, spatial=None,
                     delay=2, **_):
        """Coefficients, the training's lagged sums (R, K, S) (:func:`_sums_per_point`) and, at
        the end of the training, one realisation's moments C (n, n, S), c (n, S) — the solve
        works on them in place; ``pool`` adds the pooled copy."""
        R, S = int(realisations), int(points)
        K = _sums_per_point(n_reg, spatial, delay)
        sets = 2 if (params or {}).get("pool") else 1
        return (S * R * (n_reg + K) * int(itemsize)
                + S * (n_reg * n_reg + n_reg) * 8 * sets)

    @classmethod
    def warmup_seconds(cls, params, dt, **_):
        """Its training: the zero-order hold until then, a static model after."""
        return float(dict(params)["train"])

    @classmethod
    def extra_seconds(cls, params, frames, loop_rate, n_reg=1):
        """Its one training's assembly and solve, per realisation-point."""
        return _trainings(frames, loop_rate, dict(params)["train"]) * SEC_TRAIN_PER_NREG3 * \
            int(n_reg) ** 3

    #: keep the training moments after solving (``moments``: C (B, n, n), c (B, n)); off by
    #: default since for 74² points they are as large as the RLS P matrices
    keep_moments = False

    def _reset_state(self):
        self.a = self.zoh_coefficients()
        self._sums = None           # (G (R, K, n, n), the padded frames before its start)
        self._init_lags()
        self.moments = None
        self.trained = False

    def _coefficients(self):
        return self.a

    def _boundaries(self, t0, t1):
        return (self.train_frames,)

    def _pool_moments(self, C, c):
        """One realisation's tap-major moments (N, N, S), (N, S), each point's replaced by the
        sum over the points that share its availability pattern (one filter per pattern)."""
        _, idx = pattern_index(self.available)
        P = int(idx.max()) + 1
        out = []
        for x in (C, c):
            flat = x.reshape(-1, self.S)
            sums = torch.zeros((flat.shape[0], P), dtype=x.dtype, device=x.device)
            sums.index_add_(1, idx, flat)
            out.append(sums[:, idx].reshape(x.shape))
        return tuple(out)

    def _process(self, w_update, y, w_predict, learn, t0, wind_speed):
        k = y.shape[1]
        F = self._tail.extend(self._frames_of(y))
        yhat = self._predict(F, k, self.a)
        if self.trained:
            return yhat
        if learn and t0 < self.train_frames:
            if self._sums is None:
                self._sums = (self._new_sums(), F[:, :self._layout.kept].clone())
            G, start = self._sums
            self._add(G, F, k)
            if t0 + k == self.train_frames:
                solved = solve_window(self._layout, G, start, F[:, k:], self.n, self.rcond,
                                      self._active, self._pool_moments if self.pool else None,
                                      keep=self.keep_moments)
                self.a, self.moments = solved if self.keep_moments else (solved, None)
                self._sums = None
                self.trained = True
                yhat[:, -1:] = self._predict(F, k, self.a, last=True)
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
class ResetBatchPredictor(_LagTraining, Predictor):
    """Batch LMMSE retrained at regular intervals on the most recent window.

    First model at T_0 = round(train / dt) frames, trained on the pairs of frames
    [T_0 − W, T_0) and used from the prediction at frame T_0 − 1 on; then retrained at T_j = T_0 + j · round(reset_every / dt) on the pairs of
    [T_j − W, T_j), W = round(window / dt) (``window`` defaults to ``train``). Before T_0 the
    output is the zero-order hold.

    No history of regressors is stored, and overlapping windows do not each accumulate every
    pair: one running set of lagged sums (:mod:`.lagmoments`) since a base frame gets each
    chunk's frames once, a copy of it (and of the frames before it) is kept at every pending
    window's start, and a window's sums are the running ones minus its start's copy. After each training the base moves to the oldest pending start (the copies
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
    # per frame the lagged sums and the predictions (bench_kinds.py, its trainings taken out:
    # those are extra_seconds, each ∝ n_reg³)
    cost_per_nreg2 = 3.2e-11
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
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None, *, spatial=None,
                     delay=2, **_):
        """Coefficients, at most ⌈W / reset⌉ + 1 live sets of lagged sums (R, K, S) and, at a
        retraining, one realisation's moments (the solve works on them in place)."""
        p = dict(params or {})
        window = p.get("window") or p.get("train", 2.5)
        sets = math.ceil(float(window) / float(p.get("reset_every", 1.0))) + 1
        R, S = int(realisations), int(points)
        K = _sums_per_point(n_reg, spatial, delay)
        return (S * R * (n_reg + sets * K) * int(itemsize)
                + S * (n_reg * n_reg + n_reg) * 8)

    @classmethod
    def warmup_seconds(cls, params, dt, **_):
        """Its first training (the zero-order hold until then)."""
        return float(dict(params)["train"])

    @classmethod
    def extra_seconds(cls, params, frames, loop_rate, n_reg=1):
        """Its trainings' assembly and solves, per realisation-point."""
        p = dict(params)
        return _trainings(frames, loop_rate, p["train"], p["reset_every"]) * \
            SEC_TRAIN_PER_NREG3 * int(n_reg) ** 3

    def _reset_state(self):
        self.a = self.zoh_coefficients()
        self._init_lags()
        self._run = None          # lagged sums (R, K, n, n) of the frames since the base frame
        self._starts = {}         # window j -> (the run's sums at its start (None: zero),
        self.trainings = 0        #              the padded frames before its start)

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
        k = y.shape[1]
        F = self._tail.extend(self._frames_of(y))      # every chunk: a later window's edge
        yhat = self._predict(F, k, self.a)
        if not learn:
            return yhat
        # Windows j with T_j − W ≤ t0 < T_j; the chunk never crosses a window edge. A window
        # that starts before the first usable pair starts from zero there.
        j_lo = max(0, math.floor((t0 - self.T0) / self.Tr) + 1)
        j_hi = math.floor((t0 + self.Tw - self.T0) / self.Tr)
        for j in range(j_lo, j_hi + 1):
            if j not in self._starts:
                self._starts[j] = (None if self._run is None else self._run.clone(),
                                   F[:, :self._layout.kept].clone())
        if not self._starts:
            return yhat
        if self._run is None:
            self._run = self._new_sums()
        self._add(self._run, F, k)
        for j in sorted(self._starts):
            if self.retrain_time(j) == t0 + k:
                start, frames = self._starts.pop(j)
                G = self._run if start is None else self._run - start
                self.a = solve_window(self._layout, G, frames, F[:, k:], self.n, self.rcond,
                                      self._active)
                self.trainings += 1
                yhat[:, -1:] = self._predict(F, k, self.a, last=True)
                self._rebase()
        return yhat

    def _rebase(self):
        """Move the base to the oldest pending window start (or drop the run if none)."""
        if not self._starts:
            self._run = None
            return
        oldest = min(self._starts)
        base = self._starts[oldest][0]
        if base is None:
            return
        # Only the oldest start can be None (zero at the base), so every later one is a copy.
        self._run.sub_(base)
        for j, (start, _) in self._starts.items():
            if j != oldest:
                start.sub_(base)
        self._starts[oldest] = (None, self._starts[oldest][1])
