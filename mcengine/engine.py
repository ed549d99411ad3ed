"""The frame loop: wind → screens → noisy measurement → every predictor → residual RMS.

One call of :func:`run_chunk` simulates a chunk of realisations of one case, streaming the
frames in blocks of ``runtime.block``; nothing keeps the phase history. All predictors see the
same phase and the same noise (common random numbers), so their differences are not Monte-Carlo
noise.

Timing (``docs/physics.md``): at frame ``t`` the measurement is
``m(t) = φ(t) + n(t)``; a predictor's output at ``t`` is its prediction ``ŷ(t+d)`` of the phase
``d`` frames later, built from ``m(t), m(t−1), …``. The residual scored at frame ``t`` is
``e(t) = φ(t) − ŷ(t)``, where ``ŷ(t)`` was produced at frame ``t − d``; the last ``d``
predictions wait in a small ring. **The first d frames have no prediction yet and their
residual is NaN** (rather than an arbitrary zero-order hold); summaries ignore NaNs and the
default analysis window starts later anyway.

The figure of merit per realisation, frame and predictor is the RMS over the valid points of
the residual with its pupil mean (piston) removed, in rad at the sensing wavelength.

With two or more threads on CPU, a kind that declares ``runs_alongside`` (the RLS) takes its
turn on a second thread, on its own copies of the block's inputs, while this thread gives the
others theirs at one torch thread and draws the next block's screens and noise, then helps
with its kernel slices (:class:`_Alongside`, docs/predictors.md): the cores stay busy instead
of idling through the single-threaded stretches of the other turns, and no number changes.

:func:`run_chunk` takes one case of the run plan (:class:`mcengine.plan.CasePlan`): frames,
snapshot frames, resolved predictors, grid, r0 and σ_n are the plan's, never re-derived here.
The physics components are reached through a :class:`Components` object, so tests can swap in
small fakes; the default one wires the real subsystems (``mcengine.turbulence``,
``mcengine.wind``, ``mcengine.predictors``) with the case's typed sections.
"""
from __future__ import annotations

import inspect
import math
from concurrent import futures
from dataclasses import replace
from typing import Callable, Mapping, Sequence

import numpy as np
from ._torch import torch

from ._threads import Governor
from .config import boiling_of
from .contrast import HaloAccumulator, window_frames
from .errors import InputError
from .predictors import Predictor, PredictorContext, build_predictor
from .predictors.base import (PluginError, is_plugin, kind_traits, plugin_search_dir,
                              resolve_kind)
from .predictors.ckernel import (SharedSlices, _pool, cache_dir, record_kernels, recording,
                                 sharing)
from .predictors.statistics import (GeneratorStatistics, TheoryStatistics,
                                    statistics_source)
from .records import (COEFFICIENTS, FRIED_PARAMETER, LAYER_WIND_DIRECTION, LAYER_WIND_SPEED,
                      PREDICTOR_EXTRA, PROBE_HALF, PROBE_MEASUREMENT, PROBE_PHASE, PROBE_SIDE,
                      RESIDUAL_RMS, WIND_SPEED)
from .registry import plugin_identity
from .turbulence import LayeredScreens, MeasurementNoise
from .turbulence.screens import screen_generator, screen_options, speed_bound
from .turbulence.seeing import phase_scale, r0_series
from .turbulence.von_karman import von_karman_variance
from .wind import (constant_direction, direction_series, layer_wind_keys, start_direction,
                   wind_series)

__all__ = ["Components", "run_chunk", "trial_plugins", "piston_removed_rms", "frame_blocks",
           "PROBE_HALF"]



def frame_blocks(T: int, block: int, cuts: Sequence[int] = ()) -> list:
    """Split frames ``0..T-1`` into ``(start, stop)`` blocks of at most ``block`` frames.

    A block also ends right after every frame in ``cuts`` (snapshot frames), so coefficients
    can be read exactly at those frames.
    """
    ends = set(range(block, T, block)) | {c + 1 for c in cuts if 0 <= c < T - 1} | {T}
    out, start = [], 0
    for end in sorted(ends):
        out.append((start, end))
        start = end
    return out


def piston_removed_rms(e: torch.Tensor, index: torch.Tensor | None) -> torch.Tensor:
    """RMS over the valid points of a residual with its pupil mean removed.

    Parameters
    ----------
    e : Tensor (R, k, n, n)
        Residual phase in rad.
    index : Tensor (V,) of int64 or None
        Row-major indices of the valid points; None means all points are valid.

    Returns
    -------
    Tensor (R, k)
        RMS in rad; NaN where ``e`` is NaN.
    """
    flat = e.reshape(*e.shape[:2], -1)
    if index is not None:
        flat = flat.index_select(-1, index)
    flat = flat - flat.mean(dim=-1, keepdim=True)
    return flat.square().mean(dim=-1).sqrt()


def _boiling_args(boil, single=False):
    """``boiling_*`` keyword arguments of the screens from each layer's boiling mapping (None:
    frozen); ``single``: scalars for one :class:`PhaseScreens`."""
    T = [None if b is None else b["timescale"] for b in boil]
    p = [0.0 if b is None else b["exponent"] for b in boil]
    k0 = [1.0 if b is None else b["reference"] for b in boil]
    if single:
        T, p, k0 = T[0], p[0], k0[0]
    return {"boiling_timescale": T, "boiling_exponent": p, "boiling_reference": k0}


class Components:
    """Factory of the physics pieces the frame loop uses; override methods in tests.

    Every method receives the case's plan ``case`` (:class:`mcengine.plan.CasePlan`: its
    typed scalar configuration is ``case.config``) and, where a stream is drawn, the
    realisation keys ``keys`` — ``(experiment seed, case, realisation)`` tuples — so each
    realisation's streams are independent of chunking.
    """

    def grid(self, case):
        """The phase-point grid (``.mask`` (n, n) bool, ``.valid_count``): the plan's."""
        return case.grid

    def r0(self, case) -> float:
        """Fried parameter in metres at the sensing wavelength: the plan's."""
        return case.r0

    def wind(self, case, T, keys, dtype):
        """Wind speed, Tensor (R, T) in m/s, one value per frame."""
        cfg = case.config
        return wind_series(cfg.wind, loop_rate=cfg.system.loop_rate, n_frames=T, keys=keys,
                           dtype=dtype)

    def screens(self, case, grid, r0, keys, T, max_speed, dtype, device):
        """Phase screens with ``.steps(v (R, k)[, θ (R, k)]) -> (R, k, n, n)`` in rad;
        ``max_speed`` (R,) m/s bounds each realisation's own speeds. With
        ``atmosphere.layers`` a :class:`~mcengine.turbulence.LayeredScreens` whose ``steps``
        takes (R, L, k) speeds and directions and ``max_speed`` (R, L)."""
        s, a = case.config.system, case.config.atmosphere
        where = plugin_search_dir(case.config.source)
        common = dict(n=s.n, pitch=s.pitch, r0=r0, dt=1.0 / s.loop_rate,
                      realisations=len(keys), seed=keys, dtype=dtype, device=device,
                      duration=T / s.loop_rate, max_speed=max_speed, sampling=s.sampling,
                      resolution=a.resolution, modes_per_octave=int(a.modes_per_octave))
        if a.layers:
            boil = [boiling_of(a, l) for l in a.layers]
            dirs = [start_direction(l.wind, a.wind_direction) for l in a.layers]
            gens = [screen_generator(a.backend, d, constant_direction(l.wind), b is not None,
                                     search_dir=where)
                    for l, d, b in zip(a.layers, dirs, boil)]
            return LayeredScreens(
                L0=[a.L0 if l.L0 is None else l.L0 for l in a.layers],
                fractions=[l.fraction for l in a.layers], wind_direction=dirs,
                method=[g.make for g in gens], options=[screen_options(g, a) for g in gens],
                **_boiling_args(boil), **common)
        wind, boil = case.config.wind, boiling_of(a)
        theta = start_direction(wind, a.wind_direction)
        gen = screen_generator(a.backend, theta, constant_direction(wind), boil is not None,
                               search_dir=where)
        return gen.make(L0=a.L0, wind_direction=theta, **_boiling_args([boil], single=True),
                        **common, **screen_options(gen, a))

    def wind_direction(self, case, T, keys, dtype):
        """Wind direction, Tensor (R, T) degrees, or None for a constant direction."""
        cfg = case.config
        return direction_series(cfg.wind, cfg.atmosphere.wind_direction, cfg.system.loop_rate,
                                T, keys, dtype)

    def layer_winds(self, case, T, keys, dtype):
        """Each layer's speed and direction, Tensors (R, L, T) (m/s, degrees).

        Layer l draws its wind from :func:`mcengine.wind.layer_wind_keys` (the experiment seed
        offset by l · 1000003), so layers' stochastic winds are independent (night and
        measured sections stay realisation r's).
        """
        cfg = case.config
        rate, default = cfg.system.loop_rate, cfg.atmosphere.wind_direction
        speeds, dirs = [], []
        for l, layer in enumerate(cfg.atmosphere.layers):
            lk = layer_wind_keys(keys, l)
            v = wind_series(layer.wind, loop_rate=rate, n_frames=T, keys=lk, dtype=dtype)
            th = direction_series(layer.wind, default, rate, T, lk, dtype)
            speeds.append(v)
            dirs.append(torch.full_like(v, start_direction(layer.wind, default)) if th is None
                        else th)
        return torch.stack(speeds, 1), torch.stack(dirs, 1)

    def statistics(self, case, grid, r0):
        """Second-order statistics for the table and analytic kinds (None: von Kármán theory).

        ``atmosphere.statistics``: ``generator`` (``auto`` with the hcipy backend) measures the
        structure function of the configured generator itself, over a speed grid covering every
        table and design speed, with its own fixed seeds, cached on disk.
        """
        cfg = case.config
        a, s = cfg.atmosphere, cfg.system
        where = plugin_search_dir(cfg.source)
        tabled = [p for p in case.predictors
                  if kind_traits(resolve_kind(p.kind, where)).uses_statistics]
        boil = [boiling_of(a, l) for l in a.layers] if a.layers else [boiling_of(a)]
        boil = [None if b is None else (b["timescale"], b["exponent"], b["reference"])
                for b in boil]
        source = statistics_source(a, where)
        if source == "theory" and tabled and any(b is not None for b in boil):
            # boiling screens: the exact space-time covariance (docs/physics.md, "Boiling")
            return TheoryStatistics(s.pitch, r0, a.L0, 1.0 / s.loop_rate,
                                    start_direction(cfg.wind, a.wind_direction),
                                    boil if a.layers else boil[0])
        if source == "theory" or not tabled:
            return None
        top = max([float(p.params.get("max_speed", 0.0) or 0.0) for p in tabled]
                  + [float(p.params.get("speed") or 0.0) for p in tabled])
        step = float(a.statistics_step)
        speeds = np.arange(int(np.ceil(top / step - 1e-9)) + 1) * step
        frames, reals = int(a.statistics_frames), int(a.statistics_realisations)
        dt = 1.0 / s.loop_rate
        # the generator the run's (single-layer) screens come from, measured as it is built
        gen = screen_generator(a.backend, a.wind_direction, True, boil[0] is not None,
                               search_dir=where)
        extra = screen_options(gen, a)
        if boil[0] is not None:
            # the measured screens boil as the run's (single-layer) screens do
            extra.update(boiling_timescale=boil[0][0], boiling_exponent=boil[0][1],
                         boiling_reference=boil[0][2])
        index = {float(v): i for i, v in enumerate(speeds)}

        def make(v, R):
            keys = [(_STATISTICS_SEED, index[v], r) for r in range(R)]
            return gen.make(n=s.n, pitch=s.pitch, r0=r0, L0=a.L0, dt=dt, realisations=R,
                            seed=keys, wind_direction=a.wind_direction,
                            dtype=torch.float64, duration=(frames + 2) * dt,
                            max_speed=max(v, 0.5), sampling=s.sampling,
                            resolution=a.resolution, **extra)

        key = {"backend": a.backend, "oversampling": int(a.oversampling), "n": s.n,
               "pitch": s.pitch, "r0": r0, "L0": a.L0, "dt": dt, "sampling": s.sampling,
               "direction": a.wind_direction, "resolution": a.resolution,
               "seed": _STATISTICS_SEED}
        if is_plugin(gen.make):      # only then: built-in measurements keep their cache keys
            key.update({k: v for k, v in screen_options(gen, a).items() if k not in key},
                       plugin=plugin_identity(gen.make))
        if boil[0] is not None:          # only then: frozen runs keep their cached measurements
            key["boiling"] = list(boil[0])
        S = max(p.spatial for p in tabled) - 1
        L = max(p.temporal for p in tabled) - 1 + s.delay
        return GeneratorStatistics.measure(make, speeds, S, L, von_karman_variance(r0, a.L0),
                                           frames, reals, key=key,
                                           cache=cache_dir().parent / "statistics")

    def seeing(self, case, T, keys):
        """r0(t) at ``atmosphere.r0_wavelength``, ndarray (R, T) m, or None for a constant
        r0 (``atmosphere.r0_model`` null): :func:`mcengine.turbulence.seeing.r0_series`,
        each realisation from its own stream."""
        cfg = case.config
        return r0_series(cfg.atmosphere.r0_model, cfg.atmosphere.r0, 1.0 / cfg.system.loop_rate,
                         T, keys)

    def noise(self, case, sigma, keys, dtype, device):
        """Measurement noise with ``.sample(k) -> (R, k, n, n)``, its own seeded stream."""
        n = case.config.system.n
        return MeasurementNoise(shape=(n, n), rms=sigma, keys=keys, dtype=dtype, device=device)

    def predictors(self, case, grid, r0, sigma, R, dtype, device, statistics=None, keys=None):
        """One predictor per ``case.predictors`` entry, in order (``statistics``: the table
        kinds' covariance source, :meth:`statistics`; ``keys``: the realisations' seed keys,
        for the predictors' own generators)."""
        cfg = case.config
        s, rt = cfg.system, cfg.runtime
        ctx = PredictorContext(grid=grid, realisations=R, delay=s.delay, dt=1.0 / s.loop_rate,
                               r0=r0, L0=cfg.atmosphere.L0, noise_variance=sigma ** 2,
                               wind_direction=start_direction(cfg.wind,
                                                              cfg.atmosphere.wind_direction),
                               device=device, dtype=dtype, block=rt.block, kernel=rt.kernel,
                               statistics=statistics, keys=keys)
        where = plugin_search_dir(cfg.source)
        return [build_predictor(p, ctx, where) for p in case.predictors]


#: Seed of the screens measured for generator statistics: fixed, so the measurement (and its
#: cache) is shared by every experiment on the same generator.
_STATISTICS_SEED = 2 ** 40 + 17


def _probe_index(probes, n):
    """Flat indices (P·m²,) into an n × n frame, and the validity mask (P, m, m)."""
    off = np.arange(-PROBE_HALF, PROBE_HALF + 1)
    p = np.asarray(probes, dtype=np.int64).reshape(-1, 2)
    rr = p[:, 0, None, None] + off[None, :, None]
    cc = p[:, 1, None, None] + off[None, None, :]
    rr, cc = np.broadcast_arrays(rr, cc)
    ok = (rr >= 0) & (rr < n) & (cc >= 0) & (cc < n)
    flat = np.clip(rr, 0, n - 1) * n + np.clip(cc, 0, n - 1)
    return torch.as_tensor(flat.reshape(-1)), torch.as_tensor(ok)


def _who(pred, entry) -> str:
    return f"predictor {entry.name!r} ({entry.kind})"


def _plugin(pred) -> bool:
    return is_plugin(type(pred))


def _contract_error(pred, text):
    """A broken contract: a plugin's is bad input (one line), a built-in kind's a bug."""

    return (PluginError if _plugin(pred) else RuntimeError)(text)


def _guarded(pred, entry, what, t0, t1, call):
    """``call()``; a plugin's exception becomes one line naming it (built-ins' propagate: a
    traceback is what a bug in mcengine needs)."""

    if not _plugin(pred):
        return call()
    try:
        return call()
    except InputError as exc:
        if str(exc).startswith("predictor '"):
            raise
        raise type(exc)(f"{_who(pred, entry)}: {exc}") from None
    # SystemExit too: a plugin's sys.exit() otherwise ended the run silently, mid-chunk
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - one line naming the plugin
        text = str(exc).strip().splitlines()
        detail = f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
        raise PluginError(f"{_who(pred, entry)}: {what} raised {detail} at frames "
                          f"{t0}-{t1 - 1}") from None


def _has(pred, name) -> bool:
    """Whether a predictor has the optional member ``name`` (docs/predictors.md), without
    evaluating it: ``hasattr`` would run a property and hide an error inside it."""
    return hasattr(type(pred), name) or name in getattr(pred, "__dict__", {})


#: how a refusal names a regressor block the engine handed over
_REGRESSORS = "the regressors (process's w_update, w_predict)"


class _ReadOnly:
    """The tensors every predictor is handed (the measurements, the wind, a regressor block
    shared within a group), watched through a predictor's turn: they are the other predictors'
    inputs too, so one that changes them in place is refused.

    torch bumps a tensor's version counter, shared with all its views, on every in-place
    write, so comparing the counters before and after a turn costs a few attribute reads.
    Writes that bypass autograd's bookkeeping (``.data``, ``.numpy()`` views, C code through
    ``data_ptr``) are not seen.
    """

    def __init__(self, named):
        self.named = [(what, t) for what, t in named if t is not None]

    def start(self, extra=()):
        """The watched tensors (with ``extra`` (what, tensor) pairs) and their versions."""
        named = self.named + [(what, t) for what, t in extra]
        return named, [t._version for _, t in named]

    @staticmethod
    def check(named, before, pred, entry, t0, t1):
        """Refuse the predictor whose turn changed a watched tensor (a plugin: one line,
        :class:`PluginError`; a built-in kind: a bug, RuntimeError)."""
        for (what, t), v in zip(named, before):
            if t._version != v:
                raise _contract_error(pred, (
                    f"{_who(pred, entry)}: modified {what} in place at frames {t0}-{t1 - 1}; "
                    f"the inputs a predictor is handed are read-only (the other predictors "
                    f"see the same tensors): work on a copy, e.g. M = M.clone() "
                    f"(docs/predictors.md)"))


def _check_prediction(pred, entry, y, shape, dtype, device, t0):
    """The contract on a block's predictions: a Tensor of ``shape`` (R, k, n, n), floating
    point; cast to the run's dtype and device. Whether its values are finite is looked at
    for all predictors of a block at once (:func:`_check_finite`)."""

    if not isinstance(y, torch.Tensor):
        raise PluginError(f"{_who(pred, entry)}: step_block returned {type(y).__name__}, "
                          f"expected a Tensor of shape {shape} (R, k, n, n)")
    if tuple(y.shape) != tuple(shape):
        raise PluginError(f"{_who(pred, entry)}: step_block returned shape {tuple(y.shape)}, "
                          f"expected {tuple(shape)} (R, k, n, n) at frames {t0}-"
                          f"{t0 + shape[1] - 1}")
    if not (y.is_floating_point()):
        raise PluginError(f"{_who(pred, entry)}: step_block returned dtype {y.dtype}, "
                          f"expected a floating-point Tensor")
    return y.to(device=device, dtype=dtype)


def _check_finite(blocks, t0):
    """Refuse the first predictor whose block of predictions holds a NaN or inf.

    ``blocks`` lists (pred, entry, y) with y (R, k, n, n), every y in the run's dtype. The
    values are read back once per block for all predictors — the sum of their sums, finite
    when every value is (on an accelerator each read is a wait for the device); a sum of
    finite values that overflows is looked at in full and passes.
    """
    if not blocks:
        return
    sums = torch.stack([y.sum() for _, _, y in blocks])
    if math.isfinite(float(sums.sum())):
        return
    for pred, entry, y in blocks:
        finite = torch.isfinite(y)
        if bool(finite.all()):
            continue
        R, k = y.shape[:2]
        r, f = (int(i) for i in (~finite).reshape(R, k, -1).any(-1).nonzero()[0])
        what = "NaN" if bool(torch.isnan(y[r, f]).any()) else "inf"
        raise PluginError(f"{_who(pred, entry)}: step_block returned {what} for frame "
                          f"{t0 + f} (realisation index {r} of the chunk); expected finite "
                          f"predictions")


def run_chunk(case, realisations: Sequence[int], components: Components | None = None,
              progress: Callable[[int], None] | None = None, *, block: int | None = None
              ) -> dict:
    """Simulate a chunk of realisations of one case.

    Parameters
    ----------
    case : mcengine.plan.CasePlan
        The case as the run plan resolved it (``build_plan(cfg).cases[i]``): its typed
        configuration, frames, snapshot frames, resolved predictors, grid, r0 and σ_n.
    realisations : sequence of int
        Realisation indices of this chunk (r of them); realisation ``i`` is keyed
        ``(case.seed, case.index, i)`` and does not depend on the chunk it runs in.
    components : Components, optional
        Physics factory; the real subsystems by default.
    progress : callable, optional
        Called with the number of frames just finished (per block).
    block : int, optional
        Frames per block; default ``runtime.block`` (what the predictors' context says).

    Returns
    -------
    dict of ndarray
        ``residual_rms`` (P, r, T) rad, NaN for the first ``delay`` frames; ``wind_speed``
        (r, T) m/s; ``noise_rms`` () rad; ``realisations`` (r,); ``extra:<name>`` (P, r, T)
        per-frame predictor extras (NaN for predictors without it); with probes,
        ``probe_phase`` and ``probe_measurement`` (r, T, n_probe, m, m) rad; with layers,
        ``layer_wind_speed`` (r, L, T) m/s and ``layer_wind_direction`` (r, L, T) degrees
        (``wind_speed`` is layer 0's, the speed the predictors are given); with
        ``atmosphere.r0_model``, ``fried_parameter`` (r, T) m, r0(t) at r0_wavelength; with
        snapshots, ``coefficients:<predictor>`` (n_snapshot, n_point, r, n_reg) at the probe
        points (the centre point without probes), and ``coefficient_points`` (n_point, 2); with
        ``outputs.contrast``, ``contrast_halo`` (P, r, N, N), each predictor's
        perfect-coronagraph halo averaged over the selected frames of the analysis window
        (:mod:`mcengine.contrast`).
    """
    # The chunk runs with runtime.threads (an auto run: as many as the host leaves free, see
    # mcengine._threads) and gives the caller's setting back; the count does not change the
    # numbers. The allocator tuning of mcengine._alloc is process-wide and left to the entry
    # points (CLI, dask workers).
    threads = torch.get_num_threads()
    ceiling = int(case.config.runtime.threads)
    if getattr(case, "follow_load", False):
        gov = governor(ceiling)
        gov.start()
        progress = _governed(gov, progress, len(realisations))
    else:
        torch.set_num_threads(ceiling)
    try:
        return _run_chunk(case, realisations, components or Components(), progress, block)
    finally:
        torch.set_num_threads(threads)  # leave the caller's setting as it was


#: this process's governors of auto runs, by ceiling: the count they settled on and the host's
#: last sample carry over from chunk to chunk
_GOVERNORS: dict = {}


def governor(ceiling: int) -> Governor:
    """The process's :class:`~mcengine._threads.Governor` for an ``auto`` run whose plan
    allows ``ceiling`` threads."""
    if ceiling not in _GOVERNORS:
        _GOVERNORS[ceiling] = Governor(ceiling, torch.set_num_threads)
    return _GOVERNORS[ceiling]


def _governed(gov, progress, R):
    def tick(k):
        gov.tick(k * R)
        if progress is not None:
            progress(k)
    return tick


class _WhitePhase:
    """Stand-in phase screens of a trial: white Gaussian frames of the phase variance, from a
    fixed seed (``steps`` takes (R, k) or (R, L, k) speeds, like the real ones)."""

    def __init__(self, R, n, variance, dtype, device):
        self.R, self.n, self.sd = R, n, math.sqrt(variance)
        self.dtype, self.device = dtype, device
        self.gen = torch.Generator(device=device).manual_seed(0)

    def steps(self, v, theta=None):
        k = v.shape[-1]
        return self.sd * torch.randn((self.R, k, self.n, self.n), generator=self.gen,
                                     dtype=self.dtype, device=self.device)


class _TrialComponents(Components):
    """The run's grid, r0, noise and predictor context; a synthetic phase (:class:`_WhitePhase`)
    and wind (the case's highest speed, held; the start direction wherever the run varies the
    direction, so predictors that observe the wind are called as in the run)."""

    def wind(self, case, T, keys, dtype):
        return torch.full((len(keys), T), float(case.max_speed), dtype=dtype)

    def wind_direction(self, case, T, keys, dtype):
        cfg = case.config
        if constant_direction(cfg.wind):
            return None
        return torch.full((len(keys), T), start_direction(cfg.wind, cfg.atmosphere.wind_direction),
                          dtype=dtype)

    def layer_winds(self, case, T, keys, dtype):
        a = case.config.atmosphere
        R, L = len(keys), len(a.layers)
        theta = torch.tensor([start_direction(l.wind, a.wind_direction) for l in a.layers],
                             dtype=dtype)
        return (torch.full((R, L, T), float(case.max_speed), dtype=dtype),
                theta[None, :, None].expand(R, L, T).contiguous())

    def screens(self, case, grid, r0, keys, T, max_speed, dtype, device):
        return _WhitePhase(len(keys), case.config.system.n, case.phase_variance, dtype, device)

    def statistics(self, case, grid, r0):
        return None


def trial_plugins(case) -> None:
    """Build every plugin predictor of a case and run it for a few frames, so that what the
    run would refuse of a plugin (a constructor that raises, an output of the wrong shape, a
    write into its inputs) is refused before anything starts, with the same one line.

    The trial is :func:`run_chunk` itself (the same guards and contract checks) with the
    case's grid, noise and predictor context, on the first two realisations of its first
    chunk, for ``max(4, d + Q + 1)`` frames (Q: the plugins' largest temporal order; at most
    the run's frames) in two blocks, so that the learning path and a second call run; the
    phase is synthetic (:class:`_TrialComponents`) and ``context.statistics`` is None. The
    built-in kinds are left out: mcengine's own tested code, whose set-up (speed tables,
    generator statistics) takes seconds.

    Parameters
    ----------
    case : mcengine.plan.CasePlan

    Raises
    ------
    PluginError
        One line naming the predictor, as the run would raise it.
    """


    cfg = case.config
    where = plugin_search_dir(cfg.source)
    plugins = tuple(p for p in case.predictors if is_plugin(resolve_kind(p.kind, where)))
    if not plugins:
        return
    K = min(case.frames, max(4, cfg.system.delay + max(p.temporal for p in plugins) + 1))
    # one thread: tiny kernels gain nothing from more, and on a busy machine OpenMP workers
    # spin against other processes (smoke_doc says the same)
    trial = replace(case, config=replace(cfg, predictors=plugins,
                                         runtime=replace(cfg.runtime, threads=1)),
                    frames=K, snapshot_frames=(K - 1,) if case.snapshot_frames else ())
    run_chunk(trial, case.chunks[0].realisations[:2], _TrialComponents(), block=-(-K // 2))


def _winds(case, comp, keys, T, dtype, device):
    """``(v, vl, theta, own_max)``: the speed the predictors see (R, T); each layer's speed
    (R, L, T) or None; the direction ((R, T), (R, L, T) with layers, or None when constant);
    each realisation's (each layer's) highest speed, ndarray (R,) or (R, L)."""
    R = len(keys)
    if case.config.atmosphere.layers:
        # the predictors see layer 0's speed (the "wind speed" of a layered case)
        vl, theta = comp.layer_winds(case, T, keys, dtype)
        vl, theta = vl.to(device=device, dtype=dtype), theta.to(device=device, dtype=dtype)
        return vl[:, 0], vl, theta, vl.max(dim=2).values.cpu().double().numpy()
    v = comp.wind(case, T, keys, dtype).to(device=device, dtype=dtype)
    if tuple(v.shape) != (R, T):
        raise RuntimeError(f"wind series: expected shape {(R, T)}, got {tuple(v.shape)}")
    theta = comp.wind_direction(case, T, keys, dtype)
    if theta is not None:
        theta = theta.to(device)
    own_max = v.max(dim=1).values.cpu().double().numpy() if T else np.zeros(R)
    return v, None, theta, own_max


def _regressor_groups(preds) -> list:
    """For each predictor, the indices of those that build the same regressors (same sNtM
    order, package classes only): they are built once per block (for table2's three s3t5
    kinds that was 30 % of the run). Any other object with ``step_block`` builds its own."""

    order = [(p.s, p.Q) if isinstance(p, Predictor) and p.shares_regressors else ("own", i)
             for i, p in enumerate(preds)]
    return [[i for i, o in enumerate(order) if o == order[j]] for j in range(len(preds))]


def _handed_regressors(preds, groups) -> list:
    """Whether the engine builds predictor j's regressor block and hands it over: in a group
    of two or more, and for a plugin subclass of Predictor whose ``step_block`` takes
    ``regressors`` even alone, so its block is watched as read-only (:class:`_ReadOnly`)
    whichever kinds run beside it (the same values as its own block)."""


    def takes(p):
        try:
            return "regressors" in inspect.signature(p.step_block).parameters
        except (TypeError, ValueError):
            return False

    return [len(g) > 1 or (_plugin(p) and isinstance(p, Predictor) and p.shares_regressors
                           and takes(p)) for p, g in zip(preds, groups)]


def _alongside(preds, handed, device) -> tuple:
    """The indices of the predictors whose turns may run on a second thread
    (:attr:`~.predictors.base.Predictor.runs_alongside`; on CPU, and never one handed a
    shared regressor block), where at least one other predictor takes its turn on the
    engine's thread meanwhile; () otherwise."""
    if device.type != "cpu":
        return ()
    side = tuple(j for j, p in enumerate(preds)
                 if getattr(type(p), "runs_alongside", False) is True and not handed[j])
    return side if len(side) < len(preds) else ()


def _step(pred, entry, m, vk, th, vl, layered, t0, t1, W=None):
    """One predictor's turn on a block: the true wind to an oracle where the direction is
    simulated (``th``, with layers each layer's ``vl`` and the ``layered`` fractions and outer
    scales), then ``step_block`` (with the group's regressor block ``W`` where handed one).
    Returns its predictions."""
    if th is not None and _has(pred, "observe_wind"):
        _guarded(pred, entry, "observe_wind", t0, t1,
                 (lambda: pred.observe_wind(vl, th, *layered)) if layered is not None
                 else (lambda: pred.observe_wind(vk, th)))
    return _guarded(pred, entry, "step_block", t0, t1,
                    (lambda: pred.step_block(m, wind_speed=vk)) if W is None
                    else (lambda: pred.step_block(m, wind_speed=vk, regressors=W)))


def _side_turn(pred, entry, m, vk, theta, vl, layered, t0, t1):
    """Predictor ``pred``'s turn for a second thread: on its own copies of the block's
    inputs, taken now (nothing it does reaches the tensors the others are handed, nor they
    its), watched as a turn on the engine's thread is. Returns ``turn()`` -> its predictions.
    """
    m, vk = m.clone(), vk.clone()
    th = None if theta is None else theta[..., t0:t1].clone()
    vl = None if vl is None else vl[:, :, t0:t1].clone()

    def turn():
        watched, before = _ReadOnly([("the measurements M", m), ("the wind speed", vk),
                                     ("the wind direction", th),
                                     ("the layers' wind speeds", vl)]).start()
        y = _step(pred, entry, m, vk, th, vl, layered, t0, t1)
        _ReadOnly.check(watched, before, pred, entry, t0, t1)
        return y

    return turn


#: the most second threads: one per chunk in flight, as a dask worker with several threads
#: runs chunks side by side (a pool makes them as needed, so this only caps a pathological
#: count)
_SECOND_THREADS = 64


class _Alongside:
    """One block's turns of the predictors that run alongside, on the second thread, and the
    kernel slices they share (:class:`~.predictors.ckernel.SharedSlices`).

    While they run, this thread's torch operators use one thread: of the T threads of the
    run, the second thread and T − 2 pool threads take the slices, this one its own turns
    and then slices too (:meth:`join`), so T cores stay busy without a spinning OpenMP
    worker among them. A thread count changes no number (:mod:`mcengine._threads`), so the
    bits are a serial run's.
    """

    def __init__(self, turns):
        self.threads = torch.get_num_threads()
        self.shared = SharedSlices(extra=self.threads - 2)
        used = recording()       # a chunk's record of kernels includes the second thread's
        torch.set_num_threads(1)
        self.future = _pool(_SECOND_THREADS, "mcengine-side").submit(self._run, turns, used)

    def _run(self, turns, used):
        torch.set_num_threads(1)
        try:
            with record_kernels(used), sharing(self.shared):
                return [turn() for turn in turns]
        finally:
            self.shared.close()

    def join(self) -> list:
        """Help with the slices until the turns are done; their predictions, in order (what
        a turn raised is raised here). This thread has its threads back after it."""
        try:
            self.shared.help()
            return self.future.result()
        finally:
            torch.set_num_threads(self.threads)

    def wait(self) -> None:
        """Wait for the turns to end (they must not run on past the block, whatever this
        thread raised) and give this thread its threads back."""
        try:
            futures.wait([self.future])
        finally:
            torch.set_num_threads(self.threads)


class _Records:
    """What a chunk keeps per frame: residual RMS, predictor extras, probe neighbourhoods,
    coefficient snapshots; :meth:`arrays` gives them as run_chunk returns them."""

    def __init__(self, case, entries, R, T, device, mask):
        n = case.config.system.n
        self.entries, self.R, self.T, self.n = entries, R, T, n
        P = len(entries)
        # Kept where the run computes and copied to the host once, at the end: on an
        # accelerator a copy per block and predictor is a wait for the device.
        self.device = device
        self.rms = torch.full((P, R, T), math.nan, dtype=torch.float64, device=device)
        self.extras: dict = {}
        self.probes = case.config.outputs.probes
        if self.probes:
            pidx, pok = _probe_index(self.probes, n)
            self.pidx, self.pok, self.pnan = pidx.to(device), pok, (~pok).to(device)
            m_side = PROBE_SIDE
            shape = (R, T, len(self.probes), m_side, m_side)
            self.probe_phase = torch.full(shape, math.nan, dtype=torch.float64, device=device)
            self.probe_meas = torch.full(shape, math.nan, dtype=torch.float64, device=device)
        self.snaps = list(case.snapshot_frames)
        # Coefficients are kept at the probe points, or at the centre point without probes.
        self.points = list(self.probes) or [(n // 2, n // 2)]
        self.snap_points = [r * n + c for r, c in self.points]
        self.snap_index = torch.tensor(self.snap_points, dtype=torch.long, device=device)
        self.coefs = [[None] * len(self.snaps) for _ in entries]
        self.halo = None
        con = case.config.outputs.contrast
        if con is not None:
            s = case.config.system
            frames = window_frames(T, s.loop_rate, case.window, s.delay, con["every"])
            self.halo = HaloAccumulator(P, R, n, con["pad"], mask, frames, device)

    def frames(self, t0, t1, phi, m):
        """The probe neighbourhoods of the true phase and the measurement, frames t0..t1-1."""
        if not self.probes:
            return
        R, k, n = self.R, t1 - t0, self.n
        for out, x in ((self.probe_phase, phi), (self.probe_meas, m)):
            x = x.reshape(R, k, n * n).index_select(-1, self.pidx).reshape(R, k,
                                                                           *self.pok.shape)
            out[:, t0:t1] = x.masked_fill(self.pnan, math.nan)

    def predictor(self, j, pred, t0, t1, residual, index):
        """Predictor j's RMS of frames t0..t1-1 (``residual`` (R, k, n, n) rad, ``index`` the
        valid points or None), its halo (``outputs.contrast``), its extras and, at snapshot
        frames, its coefficients (both optional members: NaN for a predictor without them)."""
        entry, R, k = self.entries[j], self.R, t1 - t0
        self.rms[j, :, t0:t1] = piston_removed_rms(residual, index)
        if self.halo is not None:
            self.halo.add(j, t0, t1, residual)
        extras = (_guarded(pred, entry, "extra_outputs", t0, t1, pred.extra_outputs)
                  if _has(pred, "extra_outputs") else None)
        if extras is None:
            extras = {}
        if not isinstance(extras, Mapping):
            raise _contract_error(pred, f"{_who(pred, entry)}: extra_outputs returned "
                                        f"{type(extras).__name__}, expected a dict name -> "
                                        f"Tensor (R, k) = ({R}, {k}) at frames {t0}-{t1 - 1}")
        for name, val in extras.items():
            arr = self.extras.setdefault(name, torch.full((len(self.entries), R, self.T),
                                                          math.nan, dtype=torch.float64,
                                                          device=self.device))
            arr[j, :, t0:t1] = _guarded(
                pred, entry, f"extra output {name!r} (expected R x k = {R} x {k} values)",
                t0, t1, lambda: torch.as_tensor(val, device=self.device).reshape(R, k)
                .to(torch.float64))
        for i, f in enumerate(self.snaps):
            if f == t1 - 1:
                self.coefs[j][i] = self._coefficients(pred, entry, t0, t1)

    def _coefficients(self, pred, entry, t0, t1):
        """ndarray (n_point, R, n_reg): the snapshot points' coefficients (NaN without a
        ``coefficients`` member)."""
        R, S = self.R, self.n * self.n
        if not _has(pred, "coefficients"):
            return np.full((len(self.snap_points), R, entry.temporal * entry.spatial ** 2),
                           np.nan)
        c = _guarded(pred, entry, "coefficients", t0, t1, lambda: pred.coefficients)
        if not isinstance(c, torch.Tensor) or c.ndim != 3 or tuple(c.shape[:2]) != (R, S):
            got = tuple(c.shape) if isinstance(c, torch.Tensor) else type(c).__name__
            raise _contract_error(pred, f"{_who(pred, entry)}: coefficients returned {got}, "
                                        f"expected a Tensor of shape ({R}, {S}, n_reg) "
                                        f"(R, S, n_reg) at frame {t1 - 1}")
        return c.index_select(1, self.snap_index.to(c.device)).permute(1, 0, 2).cpu().double(
        ).numpy()

    def arrays(self) -> dict:
        host = lambda t: t.cpu().numpy()       # noqa: E731
        out = {RESIDUAL_RMS.key(): host(self.rms)}
        if self.halo is not None:
            out["contrast_halo"] = self.halo.mean()
        for name, arr in self.extras.items():
            out[PREDICTOR_EXTRA.key(name)] = host(arr)
        if self.probes:
            out[PROBE_PHASE.key()] = host(self.probe_phase)
            out[PROBE_MEASUREMENT.key()] = host(self.probe_meas)
        if self.snaps:
            for j, p in enumerate(self.entries):
                out[COEFFICIENTS.key(p.name)] = np.stack(self.coefs[j])
            out["coefficient_points"] = np.asarray(self.points, dtype=np.int64).reshape(-1, 2)
        return out


def _run_chunk(case, realisations, comp, progress, block=None):
    cfg = case.config
    rt, s = cfg.runtime, cfg.system
    dtype, device = getattr(torch, rt.dtype), torch.device(rt.device)   # float64 or float32
    keys = case.keys(realisations)
    R, n, d = len(keys), s.n, s.delay
    T = case.frames

    grid = comp.grid(case)
    mask = np.asarray(grid.mask, dtype=bool)
    # Indexing costs a copy per block; skip it when every point is valid (the paper's square).
    index = None if mask.all() else torch.as_tensor(np.flatnonzero(mask.reshape(-1)),
                                                    device=device)
    r0 = comp.r0(case)
    v, vl, theta, own_max = _winds(case, comp, keys, T, dtype, device)
    # Each realisation's strip is sized from its own speeds only (never the chunk's maximum),
    # so its screen does not depend on the realisations it shares a chunk with.
    screens = comp.screens(case, grid, r0, keys, T, speed_bound(own_max), dtype, device)
    sigma = case.noise_rms
    noise = comp.noise(case, sigma, keys, dtype, device)
    # r0(t): every frame's phase times (r0(t)/r0)^(−5/6); the noise stays at the median r0
    r0_t = comp.seeing(case, T, keys)
    seeing = None if r0_t is None else phase_scale(r0_t, cfg.atmosphere.r0, dtype, device)
    statistics = comp.statistics(case, grid, r0)
    preds = comp.predictors(case, grid, r0, sigma, R, dtype, device, statistics=statistics,
                            keys=keys)
    entries = list(case.predictors)
    groups = _regressor_groups(preds)
    handed = _handed_regressors(preds, groups)
    records = _Records(case, entries, R, T, device, mask)
    layers = cfg.atmosphere.layers
    if layers:
        # tuples: handed to every predictor, so none can change them for the others
        fractions = tuple(l.fraction for l in layers)
        outer = tuple(cfg.atmosphere.L0 if l.L0 is None else l.L0 for l in layers)
    # The ring holds the predictions made for the next d frames; NaN = none made yet.
    ring = [torch.full((R, d, n, n), math.nan, dtype=dtype, device=device) for _ in preds]
    block = int(rt.block) if block is None else int(block)

    def inputs(t0, t1):
        """The block's phase screens and measurements, (R, k, n, n) each."""
        if layers:
            phi = screens.steps(vl[:, :, t0:t1], theta[:, :, t0:t1])
        elif theta is not None:
            phi = screens.steps(v[:, t0:t1], theta[:, t0:t1])
        else:
            phi = screens.steps(v[:, t0:t1])
        if seeing is not None:
            phi = phi * seeing[:, t0:t1, None, None]
        return phi, phi + noise.sample(t1 - t0)

    layered = (fractions, outer) if layers else None
    alongside = _alongside(preds, handed, device)
    blocks = frame_blocks(T, block, records.snaps)
    ahead = None
    for b, (t0, t1) in enumerate(blocks):
        k = t1 - t0
        vk = v[:, t0:t1]
        phi, m = inputs(t0, t1) if ahead is None else ahead
        ahead = None
        records.frames(t0, t1, phi, m)
        inputs_of = _ReadOnly([("the measurements M", m), ("the wind speed", v),
                               ("the wind direction", theta), ("the layers' wind speeds", vl)])
        shared, made = {}, {}

        def settle(j, y):
            """Predictor j's block of predictions into the ring and the records."""
            y = _check_prediction(preds[j], entries[j], y, (R, k, n, n), dtype, device, t0)
            # Predictions for frames t0 .. t1-1+d: the ring's d, then this block's k.
            every = torch.cat([ring[j], y], dim=1)
            ring[j] = every[:, k:]
            made[j] = (preds[j], entries[j], every[:, d:])
            records.predictor(j, preds[j], t0, t1, phi - every[:, :k], index)

        # With two or more threads the kinds that run alongside take their turns on a second
        # thread, on their own copies of the inputs, while this one takes the others' (and
        # draws the next block's frames), then helps with their kernel slices.
        side = alongside if torch.get_num_threads() > 1 else ()
        job = None
        if side:
            job = _Alongside([_side_turn(preds[j], entries[j], m, vk, theta, vl, layered, t0,
                                         t1) for j in side])
        try:
            for j, pred in enumerate(preds):
                if j in side:
                    continue
                entry = entries[j]
                watched, before = inputs_of.start((_REGRESSORS, W) for W in shared.values())
                W = None
                if handed[j]:
                    if groups[j][0] == j:
                        shared[j] = W = _guarded(pred, entry, "regressors", t0, t1,
                                                 lambda: pred.regressors(m))
                        watched.append((_REGRESSORS, W))
                        before.append(W._version)
                    W = shared[groups[j][0]]
                # the oracle follows the true wind vector (each layer's, when layered)
                y = _step(pred, entry, m, vk, None if theta is None else theta[..., t0:t1],
                          None if vl is None else vl[:, :, t0:t1], layered, t0, t1, W)
                settle(j, y)
                _ReadOnly.check(watched, before, pred, entry, t0, t1)
                if handed[j] and groups[j][-1] == j:
                    del shared[groups[j][0]]           # free it as soon as the group is done
            if job is not None:
                if b + 1 < len(blocks):
                    ahead = inputs(*blocks[b + 1])
                for j, y in zip(side, job.join()):
                    settle(j, y)
        finally:
            if job is not None:
                job.wait()
        _check_finite([made[j] for j in sorted(made)], t0)
        if progress is not None:
            progress(k)

    winds = {}
    if layers:      # the wind actually simulated: every layer's speed and direction
        winds = {LAYER_WIND_SPEED.key(): vl.cpu().double().numpy(),
                 LAYER_WIND_DIRECTION.key(): theta.cpu().double().numpy()}
    if r0_t is not None:
        winds[FRIED_PARAMETER.key()] = np.asarray(r0_t, dtype=np.float64)
    return {
        **winds,
        "statistics_max_relative_se": np.asarray(
            statistics.describe()["statistics_max_relative_se"] if statistics is not None
            else 0.0),
        WIND_SPEED.key(): v.cpu().double().numpy(),
        "noise_rms": np.asarray(float(sigma)),
        "realisations": np.asarray(list(realisations), dtype=np.int64),
        **records.arrays(),
    }
