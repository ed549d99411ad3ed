"""A per-frame metric (YAML: ``kind: "prediction_rms:HoldWithPredictionRMS"``): the
piston-removed RMS of each frame's prediction, kept beside the residual as the dataset
variable ``extra_prediction_rms`` (predictor, realisation, time), NaN for the predictors that
do not record it.

A per-frame record is a predictor's ``extra_outputs`` (name -> Tensor (R, k) for the last
block), declared in ``frame_records`` so that the plan's memory model counts it."""
import numpy as np
import torch

from mcengine.engine import piston_removed_rms

from scaled_hold import ScaledHold


class HoldWithPredictionRMS(ScaledHold):
    frame_records = ("prediction_rms",)

    def step_block(self, M, wind_speed=None, regressors=None):
        y = super().step_block(M, wind_speed, regressors)    # (R, k, n, n)
        mask = np.asarray(self.ctx.grid.mask, dtype=bool).ravel()   # the valid points
        index = None if mask.all() else torch.as_tensor(np.flatnonzero(mask), device=y.device)
        self._rms = piston_removed_rms(y, index)             # (R, k) rad
        return y

    def extra_outputs(self):
        return {"prediction_rms": self._rms}
