"""The batched LMMSE predictor family (paper Sect. 3.2–3.4).

Every kind shares one interface (:class:`Predictor`): ``reset()``, ``step(m)``,
``step_block(M)``, ``coefficients`` (R, S, n_reg), ``extra_outputs()``; they are registered by
kind in :data:`PREDICTORS` and built from a configuration entry with :func:`build_predictor`.

Plugins (``docs/predictors.md``): a subclass of :class:`Predictor` (or any class with the
same ``step_block``) named in YAML by ``kind: "module:Class"``, by an entry point of the group
``mcengine.predictors``, or handed to :func:`mcengine.run`; it declares its keys in
``parameters`` with :class:`Field`, as the built-ins do.

Kinds: ``batch``, ``classical``, ``rls`` (recursive and forgetting LMMSE), ``reset_batch``,
``ideal`` (oracle table at the true speed) and ``analytic`` (optimal at a design speed); beyond the
paper ``pooled``, ``scheduled`` and the baselines ``hold`` (no prediction) and ``integrator``
(the leaky integrator of a closed loop, :mod:`mcengine.predictors.baselines`).
The low-level batched filter is :class:`RLS`; the analytic optimum :func:`analytic_predictor`.
``__all__`` is what users call; the building blocks (regressor layout, covariance builders,
solvers, tables) stay importable from their modules (:mod:`~mcengine.predictors.regressors`,
:mod:`~mcengine.predictors.analytic`, :mod:`~mcengine.predictors.ideal`, ...).
"""
from .base import (ENTRY_POINT_GROUP, PREDICTORS, Field, PluginError, Predictor,
                   PredictorContext, apply_coefficients, build_predictor, declared_parameters,
                   register, resolve_kind)
from .regressors import own_index, regressor_index
from .rls import RLS, RLSPredictor
from .batch import BatchPredictor, ClassicalPredictor, ResetBatchPredictor
from .analytic import AnalyticPredictor, analytic_predictor
from .ideal import IdealPredictor
from .pooled import PooledPredictor, ScheduledPredictor
from .baselines import HoldPredictor, IntegratorPredictor

# The order the built-in kinds are listed in (messages, docs/configuration.md); kinds
# registered later follow in their own order.
_ORDER = ("batch", "classical", "rls", "reset_batch", "ideal", "analytic", "pooled", "scheduled",
          "hold", "integrator")
for _kind in [*_ORDER, *(k for k in list(PREDICTORS) if k not in _ORDER)]:
    PREDICTORS[_kind] = PREDICTORS.pop(_kind)
del _kind

__all__ = [
    # the plugin protocol (docs/predictors.md)
    "Predictor",
    "PredictorContext",
    "Field",
    "PluginError",
    "ENTRY_POINT_GROUP",
    "apply_coefficients",
    "regressor_index",
    "own_index",
    # kinds by name, and building one
    "PREDICTORS",
    "register",
    "resolve_kind",
    "declared_parameters",
    "build_predictor",
    # the built-in kinds (each also reachable as 'mcengine.predictors.<module>:<Class>')
    "RLSPredictor",
    "BatchPredictor",
    "ClassicalPredictor",
    "ResetBatchPredictor",
    "AnalyticPredictor",
    "IdealPredictor",
    "PooledPredictor",
    "ScheduledPredictor",
    "HoldPredictor",
    "IntegratorPredictor",
    # the batched filter and the analytic optimum, used on their own
    "RLS",
    "analytic_predictor",
]
