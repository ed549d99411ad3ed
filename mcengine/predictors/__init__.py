"""The batched LMMSE predictor family (paper Sect. 3.2–3.4).

Every kind shares one interface (:class:`Predictor`): ``reset()``, ``step(m)``,
``step_block(M)``, ``coefficients`` (R, S, n_reg), ``extra_outputs()``; they are registered by
kind in :data:`PREDICTORS` and built from a configuration entry with :func:`build_predictor`.

Kinds: ``batch``, ``classical``, ``rls`` (recursive and forgetting LMMSE), ``reset_batch``,
``ideal`` (oracle table at the true speed) and ``analytic`` (optimal at a design speed).
The low-level batched filter is :class:`RLS`; regressor layout in
:mod:`mcengine.predictors.regressors`; the analytic covariance builder is
:func:`analytic_covariances` / :func:`analytic_predictor`.
"""
from .base import PREDICTORS, Predictor, PredictorContext, build_predictor, register
from .regressors import (FrameHistory, availability, own_index, regressor_block, regressor_index,
                         tap_block)
from .rls import RLS, RLSPredictor
from .batch import BatchPredictor, ClassicalPredictor, ResetBatchPredictor
from .analytic import (AnalyticPredictor, PatternClasses, analytic_covariances,
                       analytic_predictor, pattern_index, solve_psd)
from .ideal import IdealPredictor, SpeedTable
from .pooled import PooledMoments, PooledPredictor, ScheduledPredictor

__all__ = [
    "PREDICTORS",
    "Predictor",
    "PredictorContext",
    "build_predictor",
    "register",
    "RLS",
    "RLSPredictor",
    "BatchPredictor",
    "ClassicalPredictor",
    "ResetBatchPredictor",
    "AnalyticPredictor",
    "IdealPredictor",
    "SpeedTable",
    "PooledPredictor",
    "ScheduledPredictor",
    "PooledMoments",
    "analytic_covariances",
    "analytic_predictor",
    "solve_psd",
    "pattern_index",
    "PatternClasses",
    "regressor_block",
    "tap_block",
    "regressor_index",
    "own_index",
    "availability",
    "FrameHistory",
]
