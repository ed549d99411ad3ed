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

Plugins (``docs/predictors.md``): :func:`resolve_kind` finds the class behind a kind — a
registered name, a ``module:Class`` path, or an entry point of :data:`ENTRY_POINT_GROUP`;
:func:`declared_parameters` gives its keys as :class:`~mcengine.schema.Field` declarations
(both live in :mod:`mcengine.registry`, re-exported here).
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from .._torch import torch

from ..errors import InputError
from ..registry import (ENTRY_POINT_GROUP, PluginError, _first_line, declared_parameters,
                        entry_point_kinds, is_plugin, plugin_identities, plugin_identity,
                        plugin_search_dir, predictor_kinds, register_class, resolve_kind)
from ..schema import Field
from ..seeding import torch_generator
from .ckernel import matvec
from .regressors import FrameHistory, availability, own_index, regressor_block

__all__ = ["PredictorContext", "Predictor", "PREDICTORS", "register", "build_predictor",
           "apply_coefficients", "Field", "PluginError", "ENTRY_POINT_GROUP", "resolve_kind",
           "declared_parameters", "register_class", "is_plugin", "plugin_identity",
           "entry_point_kinds", "plugin_identities", "plugin_search_dir"]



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
    B = 5476 × 6, n_reg = 45 (``vecdot`` forms the elementwise product first), and compiled
    (:func:`~.ckernel.matvec`, the same bits) faster again.
    """
    fast = matvec(w, a)
    return torch.bmm(w, a.unsqueeze(2)).squeeze(2) if fast is None else fast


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
    dtype: Any = field(default_factory=lambda: torch.float64)
    # the schema's runtime.block and runtime.kernel defaults (tests/test_architecture.py)
    block: int = 32
    kernel: str = "auto"
    statistics: Any = None
    #: the realisations' seed keys ``(experiment seed, case, realisation)``, R of them
    #: (:meth:`Predictor.generators`); None outside an ensemble run
    keys: Any = None


#: kind -> Predictor subclass (the registry's entries: :data:`mcengine.registry.predictor_kinds`)
PREDICTORS = predictor_kinds.entries


def register(kind):
    """Class decorator: register a Predictor subclass under ``kind``."""
    def deco(cls):
        cls.kind = kind
        return predictor_kinds.register(kind, cls)
    return deco


def build_predictor(cfg, context: PredictorContext, search_dir: str | None = None) -> "Predictor":
    """Build the predictor a :class:`~mcengine.config.PredictorConfig` describes.

    Parameters
    ----------
    cfg : PredictorConfig
        ``name``, ``kind``, ``spatial``, ``temporal`` and the kind's ``params``.
    context : PredictorContext
    search_dir : str, optional
        Where a ``module:Class`` kind's file may lie (:func:`plugin_search_dir`); a process
        that did not parse the experiment (a dask worker given the plan) imports it from
        there.

    Returns
    -------
    Predictor

    Raises
    ------
    PluginError
        When a plugin's kind cannot be resolved or its constructor raises: one line naming
        the predictor.
    """
    try:
        cls = resolve_kind(cfg.kind, search_dir)
    except PluginError as exc:
        raise PluginError(f"predictor {cfg.name!r}: {exc}") from None
    if not is_plugin(cls):
        return cls(cfg.name, cfg.spatial, cfg.temporal, context, **dict(cfg.params))
    try:
        return cls(cfg.name, cfg.spatial, cfg.temporal, context, **dict(cfg.params))
    except InputError as exc:
        if str(exc).startswith("predictor '"):
            raise
        raise type(exc)(f"predictor {cfg.name!r} ({cfg.kind}): {exc}") from None
    # SystemExit too: a constructor's sys.exit() would otherwise end the process silently
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - a plugin's failure, in one line
        raise PluginError(f"predictor {cfg.name!r} ({cfg.kind}): failed to build "
                          f"({_first_line(exc)})") from None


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

    Subclasses implement :meth:`process`, :meth:`reset_state` and
    :meth:`current_coefficients` and, if they change behaviour at given frames,
    :meth:`boundaries` (the protocol: ``docs/predictors.md``). The built-in kinds implement
    the same hooks under underscore names, which the public ones call by default.
    """

    kind = None
    #: whether the kind consumes the point-major block of :meth:`regressors` (the engine only
    #: shares it between kinds that do)
    shares_regressors = True
    #: whether :meth:`process` gets the point-major regressor blocks; a kind that predicts and
    #: learns from the frames themselves (the batch kinds) sets False and gets None for
    #: ``w_update`` and ``w_predict``, its chunk's frames being ``y``
    gathers_regressors = True
    #: the kind's own configuration keys, name -> :class:`~mcengine.schema.Field` (built-ins and
    #: plugins alike; :func:`declared_parameters`)
    parameters: dict = {}

    # What the run needs to know of a kind, asked by the plan, the engine, the plots and the
    # reconciliation, which never compare its name; the defaults are a plugin's.
    #: whether it interpolates a speed table (``speed_step``, ``max_speed``)
    needs_table = False
    #: whether it reads the turbulence statistics (a table or a design speed of its own)
    uses_statistics = False
    #: whether it knows the true wind: the default reference is the first such predictor
    oracle = False
    #: whether it runs the RLS kernel that ``runtime.kernel: compiled`` must build
    compiled_kernel = False
    #: whether its ``step_block`` may run on a second thread while the engine's thread gives
    #: the other predictors their turns: it then gets its own copy of the block's inputs, and
    #: its slices of kernel work (``ckernel._over_slices``) are shared with the engine's thread
    #: once that thread's own turns are done (``docs/predictors.md``). Worth it for a kind
    #: whose work is such slices; one that only calls torch operators would run them on one
    #: thread there.
    runs_alongside = False
    #: what its warm-up is: ``"fill"`` (the regressor fill), ``"training"`` or
    #: ``"first training"`` (``train`` seconds of batch training), ``"forgetting"`` (the
    #: start-up of a forgetting memory, ``forgetting``), None (whatever
    #: :meth:`warmup_seconds` declares)
    warmup = None
    #: the time model's seconds per point-frame per n_reg² of its learning on the reference
    #: machine (``benchmarks/bench_kinds.py``); None: fixed coefficients, per n_reg
    cost_per_nreg2 = None
    #: matplotlib colour of its curves (None: the plot's next colour)
    colour = None
    #: whether it converges to the LMMSE predictor (the paper's conclusion 2 compares those)
    lmmse = False
    #: per-frame records it writes beside the residual (names of
    #: :data:`mcengine.records.PREDICTOR_EXTRAS`)
    frame_records: tuple = ()

    @classmethod
    def trains(cls, params) -> bool:
        """Whether its warm-up is a training of ``train`` seconds (a run must outlast it)."""
        return cls.warmup in ("training", "first training")

    @classmethod
    def warmup_reason(cls, params, seconds: float, kind: str | None = None) -> str:
        """Why its warm-up lasts ``seconds`` s, for the analysis-window rule (``kind``: the
        name the experiment gave it, a plugin's ``module:Class``)."""
        kind = kind or cls.kind
        if cls.warmup in ("training", "first training"):
            return f"{kind}: its {cls.warmup}"
        if cls.warmup == "fill":
            return f"{kind}: its regressor fill"
        return f"{kind}: {seconds:.3g} s declared by its warmup_seconds"

    @classmethod
    def check_case(cls, params, *, delay: int, path: str) -> None:
        """Refuse parameters that cannot work at the case's ``delay`` (one line naming
        ``path``, the entry's key path); the default accepts any."""

    @classmethod
    def extra_seconds(cls, params, frames: int, loop_rate: float) -> float:
        """Seconds per realisation-point beyond the per-frame cost (a gain search, the
        trainings' solves); the plan passes ``n_reg=`` too where the method takes it."""
        return 0.0

    @classmethod
    def plot_colour(cls, spatial: int, temporal: int):
        """The colour of its curves at these orders (:attr:`colour` by default)."""
        return cls.colour

    @classmethod
    def paper_role(cls, spatial: int, temporal: int, params) -> str:
        """The predictor's column in the paper's Table 2 (``classical``, ``batch``,
        ``forgetting``: :data:`mcengine.results.PAPER_TABLE2`) at these orders and
        parameters, or None (the default)."""
        return None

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
        # the grid's mask is read-only (shared by every predictor): the tensor gets its own copy
        self.mask = torch.tensor(mask, dtype=self.dtype, device=self.device)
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
        self.reset_state()

    # The plugin hooks. The built-ins implement the underscore names (kept so their modules
    # need not change); a plugin overrides the public ones.
    def reset_state(self):
        """Forget what was learned (called by :meth:`reset`; frames are forgotten by the base)."""
        self._reset_state()

    def current_coefficients(self) -> torch.Tensor:
        """Tensor (R·S, n_reg): the coefficients of the latest prediction, realisation-major."""
        return self._coefficients()

    def process(self, w_update, y, w_predict, learn, t0, wind_speed):
        """Update (if ``learn``) and predict a chunk of uniform behaviour; see :meth:`_process`."""
        return self._process(w_update, y, w_predict, learn, t0, wind_speed)

    def boundaries(self, t0, t1):
        """Frame indices in (t0, t1) at which the kind's behaviour changes; see
        :meth:`_boundaries`."""
        return self._boundaries(t0, t1)

    def generators(self, device=None) -> list:
        """One seeded ``torch.Generator`` per realisation of this chunk, R of them.

        Seeded from the realisation's key and the predictor's name, so its draws do not
        depend on chunking or on the other predictors; draw realisation by realisation (row
        r from ``generators()[r]``) to keep that. Without keys (a predictor built outside an
        ensemble run) realisation r is keyed ``(0, 0, r)``.
        """

        keys = self.ctx.keys or [(0, 0, r) for r in range(self.R)]
        tag = zlib.crc32(self.name.encode())
        return [torch_generator(*k, tag, stream="predictor",
                                device=device or self.device) for k in keys]

    @classmethod
    def memory_bytes(cls, points: int, realisations: int, n_reg: int, itemsize: int,
                     params=None, *, block: int = 32, spatial: int | None = None) -> int:
        """Bytes of state one predictor of this kind holds (for the run plan).

        Parameters
        ----------
        points : int
            S, phase points per realisation.
        realisations : int
            R, realisations run at once.
        n_reg : int
            Q·s², regressors per point.
        itemsize : int
            Bytes per value (8 for float64).
        params : Mapping, optional
            The kind's validated parameters.
        block : int
            Frames per block update (``runtime.block``).
        spatial : int, optional
            s (n_reg = Q s²).

        The plan calls it with ``realisations`` 0 and 1: the first is what a chunk holds
        once (tables), the difference what each realisation adds. The default counts the
        coefficients (R·S·n_reg); kinds with larger state (moment or P matrices,
        R·S·n_reg²) override it. ``block`` and ``spatial`` are passed only to overrides
        that take them.
        """
        return int(points) * int(realisations) * int(n_reg) * int(itemsize)

    @classmethod
    def warmup_seconds(cls, params, dt: float, *, n_reg: int = 1, delay: int = 0,
                       temporal: int = 1) -> float:
        """Seconds of start-up to leave out of the default analysis window (the run plan).

        Parameters
        ----------
        params : Mapping
            The kind's validated parameters.
        dt : float
            Frame interval, s.
        n_reg, delay, temporal : int
            Q·s², d and Q; passed only to methods that take them.

        The default is the regressor fill, d + Q − 1 frames: before it a regressor reaches
        into the zero history before the first frame. Kinds that learn declare how long
        they take to forget their start (a training, a few memory lengths); the default
        window starts after the longest of all predictors'.
        """
        return (int(delay) + int(temporal) - 1) * float(dt)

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
        return self.current_coefficients().reshape(self.R, self.S, self.n_reg)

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
        for b in (self.first_update, *self.boundaries(self.t, self.t + k)):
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
        if W is None and self.gathers_regressors:
            W = regressor_block(frames, self.s, self.Q)    # (R, S, d + k, n_reg)
        B = self.R * self.S
        w_update = w_predict = None
        if W is not None:
            W = W.reshape(B, self.d + k, self.n_reg)
            w_update, w_predict = W[:, :k], W[:, self.d:]
        y = (M * self.mask).reshape(self.R, k, self.S).transpose(1, 2).reshape(B, k)
        learn = self.t >= self.first_update
        t0 = self.t
        yhat = self.process(w_update, y, w_predict, learn, t0, wind_speed)   # (B, k)
        if not isinstance(yhat, torch.Tensor) or tuple(yhat.shape) != (B, k):
            got = tuple(yhat.shape) if isinstance(yhat, torch.Tensor) else type(yhat).__name__
            raise PluginError(f"process returned {got}, expected shape ({B}, {k}) (B = R·S "
                              f"filters, k frames) at frames {t0}-{t0 + k - 1}")
        if not yhat.is_floating_point():     # the mask product below would hide a truncation
            raise PluginError(f"process returned dtype {yhat.dtype}, expected a floating-point "
                              f"Tensor at frames {t0}-{t0 + k - 1}")
        self.t += k
        out = yhat.reshape(self.R, self.S, k).transpose(1, 2).reshape(self.R, k, self.n, self.n)
        return out * self.mask

    def _frames_of(self, y):
        """The chunk's masked frames (R, k, n, n) from its targets ``y`` (B, k), for kinds that
        work from the frames (:attr:`gathers_regressors` False)."""
        k = y.shape[1]
        return y.reshape(self.R, self.S, k).transpose(1, 2).reshape(self.R, k, self.n, self.n)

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


class _Traits:
    """A plugin class that is not a :class:`Predictor` subclass (only ``step_block``), read
    with the Predictor's defaults for what it does not declare."""

    def __init__(self, cls):
        self._cls = cls

    def __getattr__(self, name):
        if hasattr(self._cls, name):
            return getattr(self._cls, name)
        value = getattr(Predictor, name)
        # the defaults' classmethods, as if the plugin had inherited them
        return value.__func__.__get__(self) if hasattr(value, "__func__") else value


def kind_traits(cls):
    """What the run asks a predictor class (``needs_table``, ``warmup``, ``trains``, ...):
    the class itself, or for a class outside the Predictor hierarchy the same questions with
    the Predictor's answers where it gives none."""
    return cls if isinstance(cls, type) and issubclass(cls, Predictor) else _Traits(cls)
