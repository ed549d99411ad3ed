"""The common predictor interface, its build context and the name → class registry.

Timing convention (docs/physics.md): at frame t a predictor receives m(t), builds w(t) from
m(t), …, m(t − Q + 1) and returns ŷ(t + d) = aᵀ w(t). Learning kinds use only the pairs
(w(t − d), m(t)); a pair is used once w(t − d) is complete, i.e. from frame t = d + Q − 1 on
(earlier regressors would reach into the zero history before the first frame). At every frame the
update comes first, then the prediction.

Before a kind has a model it outputs the **zero-order hold**: its coefficients start as 1 on the
point's own newest measurement (index ``own_index(s)``) and 0 elsewhere, i.e. ŷ(t + d) = m(t).

Points outside the aperture mask output 0; their measurements are zeroed before they enter any
regressor.

``step_block`` cuts a block at the frames where a kind changes behaviour (first usable pair,
end of training, retraining) and into chunks of at most ``context.block`` frames, and otherwise
processes the whole chunk at once; ``step`` is ``step_block`` with k = 1, so the two agree up to
rounding.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..config import SCHEMA
from .regressors import FrameHistory, availability, own_index, regressor_block

__all__ = ["PredictorContext", "Predictor", "PREDICTORS", "register", "build_predictor",
           "apply_coefficients"]


def apply_coefficients(w: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Predictions aᵀ w of B filters over k frames.

    Parameters
    ----------
    w : Tensor (B, k, n_reg)
    a : Tensor (B, n_reg)

    Returns
    -------
    Tensor (B, k)

    Notes
    -----
    A batched matrix-vector product: on CPU it measured 1.5× faster than ``vecdot`` for
    B = 5476 × 6, n_reg = 45 (``vecdot`` forms the elementwise product first).
    """
    return torch.bmm(w, a.unsqueeze(2)).squeeze(2)


@dataclass
class PredictorContext:
    """What a predictor needs to know about the simulation it runs in.

    Attributes
    ----------
    grid : mcengine.turbulence.grid.PhaseGrid
    realisations : int
        R, the ensemble size processed at once.
    delay : int
        d, prediction horizon in frames.
    dt : float
        Frame interval, s.
    r0 : float
        Fried parameter at the sensing wavelength, m (analytic kinds).
    L0 : float
        Outer scale, m (analytic kinds).
    noise_variance : float
        σ_n², rad² per point (analytic kinds).
    wind_direction : float
        Degrees; 0 = toward +x (axis 1).
    device : torch.device or str
    dtype : torch.dtype
    block : int
        Largest number of frames processed in one block (default ``runtime.block``'s).
    kernel : str
        How RLS filters run on CPU: "auto", "compiled" or "torch" (:class:`~.rls.RLS`).
    statistics : object, optional
        Source of the second-order statistics for table and analytic kinds
        (:mod:`mcengine.predictors.statistics`); None: the von Kármán theory.
    """

    grid: Any
    realisations: int = 1
    delay: int = 2
    dt: float = 1e-3
    r0: float = 0.769
    L0: float = 24.0
    noise_variance: float = 0.0
    wind_direction: float = 0.0
    device: Any = "cpu"
    dtype: Any = torch.float64
    block: int = SCHEMA["runtime"]["block"].default
    kernel: str = SCHEMA["runtime"]["kernel"].default
    statistics: Any = None


#: kind -> Predictor subclass
PREDICTORS: dict = {}


def register(kind):
    """Class decorator: register a Predictor subclass under ``kind``."""
    def deco(cls):
        cls.kind = kind
        PREDICTORS[kind] = cls
        return cls
    return deco


def build_predictor(cfg, context: PredictorContext) -> "Predictor":
    """Build the predictor a :class:`~mcengine.config.PredictorConfig` describes.

    Parameters
    ----------
    cfg : PredictorConfig
        ``name``, ``kind``, ``spatial``, ``temporal`` and the kind's ``params``.
    context : PredictorContext

    Returns
    -------
    Predictor
    """
    try:
        cls = PREDICTORS[cfg.kind]
    except KeyError:
        raise ValueError(f"predictor {cfg.name!r}: unknown kind {cfg.kind!r}; "
                         f"known: {', '.join(sorted(PREDICTORS))}") from None
    return cls(cfg.name, cfg.spatial, cfg.temporal, context, **dict(cfg.params))


class Predictor:
    """Base class: regressor history, block splitting, zero-order-hold start.

    Parameters
    ----------
    name : str
    spatial : int
        s, odd.
    temporal : int
        Q.
    context : PredictorContext

    Subclasses implement :meth:`_process` and, if they change behaviour at given frames,
    :meth:`_boundaries`.
    """

    kind = None
    #: whether the kind consumes the point-major block of :meth:`regressors` (the engine only
    #: shares it between kinds that do)
    shares_regressors = True

    def __init__(self, name, spatial, temporal, context: PredictorContext):
        if spatial < 1 or spatial % 2 != 1:
            raise ValueError(f"{name}: spatial order must be odd and >= 1, got {spatial}")
        if temporal < 1:
            raise ValueError(f"{name}: temporal order must be >= 1, got {temporal}")
        self.name = name
        self.s, self.Q = int(spatial), int(temporal)
        self.ctx = context
        self.n = int(context.grid.n)
        self.R = int(context.realisations)
        self.S = self.n * self.n
        self.n_reg = self.Q * self.s * self.s
        self.d = int(context.delay)
        self.dtype = context.dtype
        self.device = torch.device(context.device)
        mask = np.asarray(context.grid.mask, dtype=bool)
        self._mask_np = mask
        self.mask = torch.as_tensor(mask, dtype=self.dtype, device=self.device)
        #: Tensor (S, n_reg) bool: regressor entries that can carry data
        self.available = availability(mask, self.s, self.Q).to(self.device)
        self._history = FrameHistory(self.R, self.n, self.Q - 1 + self.d, self.mask,
                                     self.dtype, self.device)
        self.t = 0
        self.first_update = self.d + self.Q - 1

    # -- interface -------------------------------------------------------------------------
    def reset(self):
        """Forget everything learned and all past frames; back to frame 0."""
        self._history.reset()
        self.t = 0
        self._reset_state()

    def _reset_state(self):
        raise NotImplementedError

    def zoh_coefficients(self) -> torch.Tensor:
        """Tensor (R·S, n_reg): the zero-order hold (1 on the own newest measurement; 0 off-aperture)."""
        a = torch.zeros((self.S, self.n_reg), dtype=self.dtype, device=self.device)
        # points outside the aperture have no own measurement: coefficient 0 there
        a[:, own_index(self.s)] = self.available[:, own_index(self.s)].to(self.dtype)
        return a.repeat(self.R, 1)

    @property
    def coefficients(self) -> torch.Tensor:
        """Tensor (R, S, n_reg): the coefficients used for the latest prediction."""
        return self._coefficients().reshape(self.R, self.S, self.n_reg)

    def _coefficients(self):
        raise NotImplementedError

    def extra_outputs(self) -> dict:
        """Extra per-frame records of the last block, name -> Tensor (R, k); none by default."""
        return {}

    def step(self, m: torch.Tensor, wind_speed=None) -> torch.Tensor:
        """One frame.

        Parameters
        ----------
        m : Tensor (R, n, n)
            Measurement at frame t.
        wind_speed : Tensor (R,), optional
            True speed, used by oracle kinds only.

        Returns
        -------
        Tensor (R, n, n)
            Prediction of the phase at t + d.
        """
        ws = None if wind_speed is None else torch.as_tensor(wind_speed)
        if ws is not None and ws.ndim == 1:
            ws = ws.reshape(self.R, 1)
        return self.step_block(m.unsqueeze(1), ws)[:, 0]

    def regressors(self, M: torch.Tensor) -> torch.Tensor:
        """The regressor block this predictor would build for the next k frames.

        Predictors of the same (s, Q) that have seen the same frames build the same block, so
        the engine builds it once and passes it to each :meth:`step_block` (for s3t5 on 74²
        points it is the largest tensor of a frame). The history is not advanced.

        Parameters
        ----------
        M : Tensor (R, k, n, n)
            Measurements of frames t … t + k − 1.

        Returns
        -------
        Tensor (R, S, d + k, n_reg)
            Index j holds w(t − d + j): the first k are the update regressors w(t − d) … and
            the last k the prediction regressors w(t) … w(t + k − 1).
        """
        M = torch.as_tensor(M).to(device=self.device, dtype=self.dtype)
        return regressor_block(self._history.extend(M, advance=False), self.s, self.Q)

    def step_block(self, M: torch.Tensor, wind_speed=None, regressors=None) -> torch.Tensor:
        """k frames at once; identical (to rounding) to k calls of :meth:`step`.

        Parameters
        ----------
        M : Tensor (R, k, n, n)
            Measurements of frames t … t + k − 1.
        wind_speed : Tensor (R, k), optional
            True speeds, used by oracle kinds only.
        regressors : Tensor (R, S, d + k, n_reg), optional
            The block :meth:`regressors` returns for ``M`` (possibly from another predictor of
            the same orders fed the same frames); built here when not given.

        Returns
        -------
        Tensor (R, k, n, n)
            Predictions of frames t + d … t + k − 1 + d.
        """
        M = torch.as_tensor(M).to(device=self.device, dtype=self.dtype)
        R, k = M.shape[:2]
        if R != self.R or M.shape[2:] != (self.n, self.n):
            raise ValueError(f"{self.name}: expected measurements ({self.R}, k, {self.n}, "
                             f"{self.n}), got {tuple(M.shape)}")
        if wind_speed is not None:
            wind_speed = torch.as_tensor(wind_speed).to(device=self.device, dtype=self.dtype)
            if wind_speed.ndim == 0:            # one speed for every realisation and frame
                wind_speed = wind_speed.expand(self.R, k)
            wind_speed = wind_speed.reshape(self.R, k)
        cuts = {0, k}
        for b in (self.first_update, *self._boundaries(self.t, self.t + k)):
            if self.t < b < self.t + k:
                cuts.add(b - self.t)
        if regressors is not None and tuple(regressors.shape) != (R, self.S, self.d + k,
                                                                   self.n_reg):
            raise ValueError(f"{self.name}: expected regressors ({R}, {self.S}, {self.d + k}, "
                             f"{self.n_reg}), got {tuple(regressors.shape)}")
        edges = sorted(cuts)
        pieces = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            for c0 in range(lo, hi, max(1, int(self.ctx.block))):
                c1 = min(hi, c0 + max(1, int(self.ctx.block)))
                ws = None if wind_speed is None else wind_speed[:, c0:c1]
                W = None if regressors is None else regressors[:, :, c0:c1 + self.d]
                pieces.append(self._chunk(M[:, c0:c1], ws, W))
        return torch.cat(pieces, dim=1)

    # -- internals ---------------------------------------------------------------------------
    def _boundaries(self, t0, t1):
        """Frame indices in (t0, t1) at which the kind's behaviour changes.

        A chunk never spans one: a chunk starting at such a frame is the first to behave anew.
        """
        return ()

    def _chunk(self, M, wind_speed, W=None):
        k = M.shape[1]
        frames = self._history.extend(M)                  # (R, Q − 1 + d + k, n, n)
        if W is None:
            W = regressor_block(frames, self.s, self.Q)    # (R, S, d + k, n_reg)
        B = self.R * self.S
        W = W.reshape(B, self.d + k, self.n_reg)
        w_update, w_predict = W[:, :k], W[:, self.d:]
        y = (M * self.mask).reshape(self.R, k, self.S).transpose(1, 2).reshape(B, k)
        learn = self.t >= self.first_update
        t0 = self.t
        yhat = self._process(w_update, y, w_predict, learn, t0, wind_speed)   # (B, k)
        self.t += k
        out = yhat.reshape(self.R, self.S, k).transpose(1, 2).reshape(self.R, k, self.n, self.n)
        return out * self.mask

    def _process(self, w_update, y, w_predict, learn, t0, wind_speed):
        """Update (if ``learn``) and predict a chunk with uniform behaviour.

        Parameters
        ----------
        w_update : Tensor (B, k, n_reg)
            w(t − d) for the chunk's frames t0 … t0 + k − 1 (B = R·S, realisation-major).
        y : Tensor (B, k)
            m(t), the targets of those pairs.
        w_predict : Tensor (B, k, n_reg)
            w(t), the regressors of the predictions.
        learn : bool
            Whether the pairs are usable (t0 ≥ d + Q − 1).
        t0 : int
            Frame index of the chunk's first frame.
        wind_speed : Tensor (R, k) or None

        Returns
        -------
        Tensor (B, k)
        """
        raise NotImplementedError

    def __repr__(self):
        return f"{type(self).__name__}(name={self.name!r}, s={self.s}, Q={self.Q})"
