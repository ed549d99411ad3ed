"""Empirical Orthogonal Functions (EOF) predictor — an mcengine plugin written against the
public API only (``mcengine.predictors.Predictor``, ``Field``, ``apply_coefficients``).

Guyon & Males (2017), "Adaptive optics predictive control with empirical orthogonal functions
(EOFs)", cited by van Kooten et al., who note that their batch LMMSE "is very similar to the
Empirical Orthogonal Function approach with a slightly different implementation for the matrix
inversion": the prediction of each measurement d frames ahead is a linear filter on a wide
spatio-temporal history of measurements, the filter being the *regularised batch least-squares*
solution over a recent training history, recomputed periodically. With the history vectors
h(t) as the columns of H and the targets as the row p,

    F = p Hᵀ (H Hᵀ + α I)⁻¹,

which is this engine's regressor layout with w(t − d) as h and m(t) as p (the pairs a
predictor may learn from without seeing the future, docs/predictors.md). Here the filter is
local — one per phase point and realisation, on the s × s neighbourhood over Q frames (the
YAML's ``spatial`` and ``temporal``; EOF's "wide" history means larger s and Q than the
paper's s3t5) — which is how the method scales to 74 × 74 points.

Schedule: the model solved at frame T_j = history + j · retrain uses the pairs of frames
[T_j − history, T_j) (those from the first usable pair on); it predicts from the prediction
made at frame T_j − 1 on, as mcengine's batch kinds do. Before T_0 the output is the
zero-order hold. With history > retrain the windows overlap, and one set of moments is
accumulated per open window.

Regularisation: α = ``ridge`` × the mean diagonal of H Hᵀ over the point's available taps
(scale-free: the same ``ridge`` works at any r0 or noise level). Taps that never carry data
(neighbours outside the grid) have zero rows and get coefficient 0.

Moments are accumulated in float64 whatever the run's dtype: a sum over thousands of frames
in float32 would lose the digits the solve needs.

With ``ridge`` → 0 this is the built-in ``reset_batch`` with ``train = window = history`` and
``reset_every = retrain`` (the tests hold the two to 1e-8); what the example shows is that an
outside predictor with its own schedule, keys and regularisation runs through the public API.
"""
from __future__ import annotations

import math

import torch

from mcengine.predictors import Field, Predictor, apply_coefficients

__all__ = ["EOFPredictor"]


def _frames(seconds, dt):
    return max(1, int(round(seconds / dt)))


class EOFPredictor(Predictor):
    """Regularised batch least squares on a spatio-temporal history, retrained periodically.

    Parameters
    ----------
    name : str
    spatial, temporal : int
        s (odd) and Q of the history vector (n_reg = Q · s² taps).
    context : mcengine.predictors.PredictorContext
    history : float
        Training window, s.
    retrain : float
        Interval between solves, s.
    ridge : float
        α relative to the mean diagonal of the moment matrix.
    """

    version = "1.0"
    default_name = "eof"
    # time_like: times within the run, which --smoke scales with the run's length
    parameters = {
        "history": Field("float", 1.0, "a positive training history in seconds", low=0.0,
                         low_open=True, unit="s", time_like=True,
                         doc="Length of the most recent data each retraining uses."),
        "retrain": Field("float", 0.5, "a positive retraining interval in seconds", low=0.0,
                         low_open=True, unit="s", time_like=True,
                         doc="Interval between retrainings."),
        "ridge": Field("float", 1e-3, "a non-negative relative regularisation", low=0.0,
                       doc="Ridge added to the moment matrix, relative to its mean diagonal."),
    }

    def __init__(self, name, spatial, temporal, context, history=1.0, retrain=0.5,
                 ridge=1e-3):
        super().__init__(name, spatial, temporal, context)
        self.history = _frames(history, context.dt)
        self.retrain = _frames(retrain, context.dt)
        self.ridge = float(ridge)
        self._active = self.available.repeat(self.R, 1).to(torch.float64)   # (B, n_reg)
        self.reset_state()

    @classmethod
    def memory_bytes(cls, points, realisations, n_reg, itemsize, params=None):
        """Coefficients plus one float64 (B, n_reg, n_reg) moment matrix per open window."""
        p = dict(params or {})
        windows = math.ceil(float(p.get("history", 1.0)) / float(p.get("retrain", 0.5)))
        B = int(points) * int(realisations)
        return B * n_reg * int(itemsize) + windows * B * (n_reg * n_reg + n_reg) * 8

    # -- the protocol ----------------------------------------------------------------------
    def reset_state(self):
        self.a = self.zoh_coefficients()          # (B, n_reg) in the run's dtype
        self._windows = {}                        # solve frame T_j -> [C (B, n, n), c (B, n)]
        self.solves = 0

    def current_coefficients(self):
        return self.a

    def boundaries(self, t0, t1):
        # window starts j · retrain and solve frames history + j · retrain
        out = []
        for base in (0, self.history):
            j = max(0, (t0 - base) // self.retrain)
            while base + j * self.retrain < t1:
                f = base + j * self.retrain
                if t0 < f < t1:
                    out.append(f)
                j += 1
        return out

    def process(self, w_update, y, w_predict, learn, t0, wind_speed):
        """w_update, w_predict: Tensor (B, k, n_reg); y: Tensor (B, k) -> Tensor (B, k)."""
        k = y.shape[1]
        t1 = t0 + k
        yhat = apply_coefficients(w_predict, self.a)
        if learn:
            # open windows: start T − history <= t0 and solve frame T >= t1 (chunks never
            # straddle a start or a solve frame: see boundaries)
            first = max(0, (t0 - self.history) // self.retrain + 1)
            last = t0 // self.retrain
            w64, y64 = w_update.to(torch.float64), y.to(torch.float64)
            C_add = torch.bmm(w64.mT, w64)                          # (B, n, n)
            c_add = torch.bmm(w64.mT, y64.unsqueeze(2)).squeeze(2)  # (B, n)
            for j in range(first, last + 1):
                T = self.history + j * self.retrain
                acc = self._windows.get(T)
                if acc is None:
                    self._windows[T] = [C_add.clone(), c_add.clone()]
                else:
                    acc[0].add_(C_add)
                    acc[1].add_(c_add)
        T = t1
        if T >= self.history and (T - self.history) % self.retrain == 0 and T in self._windows:
            C, c = self._windows.pop(T)
            self.a = self._solve(C, c).to(self.dtype)
            self.solves += 1
            yhat[:, -1] = (w_predict[:, -1] * self.a).sum(-1)
        return yhat

    # -- the regularised least squares -------------------------------------------------------
    def _solve(self, C, c):
        """a = (C + α I)⁻¹ c per filter, α = ridge · mean available diagonal; (B, n_reg)."""
        n_act = self._active.sum(-1).clamp(min=1)                          # (B,)
        scale = torch.diagonal(C, dim1=-2, dim2=-1).sum(-1) / n_act
        # a filter with no data (off the aperture) has C = 0: any α > 0 gives a = 0 there
        alpha = torch.where(scale > 0, self.ridge * scale, torch.ones_like(scale))
        eye = torch.eye(C.shape[-1], dtype=C.dtype, device=C.device)
        # taps that never carry data are pinned by the identity on their diagonal
        A = C + alpha[:, None, None] * eye + torch.diag_embed(1.0 - self._active)
        L, info = torch.linalg.cholesky_ex(A)
        a = torch.cholesky_solve(c.unsqueeze(2), L).squeeze(2)
        if bool((info > 0).any()):      # only with ridge 0 on a singular history
            a[info > 0] = torch.linalg.lstsq(A[info > 0], c[info > 0].unsqueeze(2)
                                             ).solution.squeeze(2)
        return a * self._active
