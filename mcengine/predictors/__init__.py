"""The batched LMMSE predictor family (paper Sect. 3.2–3.4).

Every kind shares one interface (:class:`Predictor`): ``reset()``, ``step(m)``,
``step_block(M)``, ``coefficients`` (R, S, n_reg), ``extra_outputs()``; they are registered by
kind in :data:`PREDICTORS` and built from a configuration entry with :func:`build_predictor`.

Plugins (``docs/predictors.md``): a subclass of :class:`Predictor` (or any class with the
same ``step_block``) named in YAML by ``kind: "module:Class"``, by an entry point of the group
``mcengine.predictors``, or handed to :func:`mcengine.run`; it declares its keys in
``parameters`` with :class:`Field`, as the built-ins do.

Kinds: ``batch``, ``classical``, ``rls`` (recursive and forgetting LMMSE), ``reset_batch``,
``ideal`` (oracle table at the true speed) and ``analytic`` (optimal at a design speed).
The low-level batched filter is :class:`RLS`; regressor layout in
:mod:`mcengine.predictors.regressors`; the analytic covariance builder is
:func:`analytic_covariances` / :func:`analytic_predictor`.
"""
from .base import (ENTRY_POINT_GROUP, PREDICTORS, Field, PluginError, Predictor,
                   PredictorContext, apply_coefficients, build_predictor, declared_parameters,
                   entry_point_kinds, register, register_class, resolve_kind)
from .regressors import (FrameHistory, availability, own_index, regressor_block, regressor_index,
                         tap_block)
from .rls import RLS, RLSPredictor
from .batch import BatchPredictor, ClassicalPredictor, ResetBatchPredictor
from .analytic import (AnalyticPredictor, PatternClasses, analytic_covariances,
                       analytic_predictor, pattern_index, solve_psd)
from .ideal import IdealPredictor, SpeedTable
from .pooled import PooledMoments, PooledPredictor, ScheduledPredictor

# The order the built-in kinds are listed in (messages, docs/configuration.md); kinds
# registered later follow in their own order.
_ORDER = ("batch", "classical", "rls", "reset_batch", "ideal", "analytic", "pooled", "scheduled")
for _kind in [*_ORDER, *(k for k in list(PREDICTORS) if k not in _ORDER)]:
    PREDICTORS[_kind] = PREDICTORS.pop(_kind)
del _kind

__all__ = [
    "PREDICTORS",
    "Predictor",
    "PredictorContext",
    "build_predictor",
    "register",
    "Field",
    "PluginError",
    "ENTRY_POINT_GROUP",
    "resolve_kind",
    "declared_parameters",
    "register_class",
    "entry_point_kinds",
    "apply_coefficients",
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
