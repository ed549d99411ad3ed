"""The run plan: everything an experiment will do, resolved and checked before anything runs.

:func:`build_plan` turns a validated :class:`~mcengine.config.ExperimentConfig` into a frozen
:class:`RunPlan`: per case (:class:`CasePlan`) the duration and frame count, the analysis
window, the snapshot frames, the realisation chunks with their seed keys, every predictor's
resolved parameters, the resolved wind file, the speed range its lookup tables need, the noise
σ_n and an estimate of each chunk's peak memory and of the wall time. ``mcengine validate``,
``mcengine plan`` and ``mcengine run`` all build it, so whatever ``run`` would refuse,
``validate`` refuses too (:class:`~mcengine.errors.InputError`, one line); beyond the plan,
all three build and step every plugin predictor a few frames per case
(:func:`mcengine.runs.try_plugins`), so a constructor that raises or an output of the wrong
shape is refused by ``validate`` too.

Resolution rules (the defaults themselves live in :data:`mcengine.config.SCHEMA`):

* ``max_speed: null`` of the table kinds (``ideal``, ``scheduled``) becomes the larger of
  :data:`mcengine.predictors.ideal.DEFAULT_MAX_SPEED` (25 m/s) and the case's highest wind
  speed rounded up to the table step; a ``max_speed`` set below the highest wind speed is
  refused (the table would clamp the faster winds to its end and every ratio to the ideal
  would be wrong).
* The highest wind speed is exact: the maximum of the series every realisation will run with
  (:func:`mcengine.wind.wind_series` on the plan's seed keys; the same numbers the run uses).
  A layered case takes it over every layer's series (:func:`layer_speeds`, each layer on its
  own keys); its top-level wind gives only the run length (``wind.duration``).
* ``ensemble.chunk: null`` chooses the largest chunk whose estimated peak fits
  ``runtime.memory`` (default :func:`default_memory`, half the machine's RAM), shared between
  local dask workers; if one realisation does not fit, the plan is refused up front.

Memory model (bytes, b = 4 or 8 for float32/float64, S = n², k = ``runtime.block``,
regressor count n_reg = Q s²; docs/physics.md, "the exact strip"): the screen strip
R · n · (duration · v_max + n Δ + 2 L0)/h float32 values plus the FFT of one realisation's
periodic strip at a time; per realisation the frame block (three more with a kind that runs
alongside: its copy of the measurements, the next block's phase and measurements), the
largest regressor block
S (d + k) n_reg b (twice: built and reshaped) and the per-frame records; with
``atmosphere.r0_model`` r0(t) (T (3 · 8 + b): its innovations, series and record source, and
the scale) and the scaled frame block k S b (:func:`mcengine.turbulence.seeing.seeing_bytes`),
its record counted with the others; every predictor's
state as its kind declares it (:meth:`mcengine.predictors.Predictor.memory_bytes`, called
for 0 and 1 realisations: what a chunk holds once, what each realisation adds — each RLS
state S (n_reg + 1)² b, each batch moment S (n_reg² + n_reg) · 8 and its solve's copies, the
lookup tables; a plugin's own declaration); plus the interpreter with torch
(:data:`BASE_BYTES`) and the measured wind files (:func:`input_bytes`: rows × columns, read
and cached). It is checked against measured resident peaks (``tests/test_plan.py``; the
README gives the calibration). The ensemble gives the heap back after every chunk, so a run
of many cases does not carry one chunk's freed memory under the next.

The wall-time model (point-frames × the loop's cost plus a per-kind cost) is calibrated per
kind by ``benchmarks/bench_kinds.py`` on a quiet host (the README compares it with whole
runs). The estimate line says what it assumed (a quiet host, the run's threads;
``runtime.threads: auto`` resolved here by :mod:`mcengine._threads`); on a host other work
loads, the progress lines' ETA, measured as the run goes, is the better figure.
"""
from __future__ import annotations

import dataclasses
import functools
import inspect
import math
import os
import sys
import warnings as _warnings
from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple

from ._torch import torch
import yaml

from . import _reproducible, _threads
from .config import (ExperimentConfig, FrozenMap, PredictorConfig, _plain, boiling_of,
                     fingerprint)
from .errors import InputError
from .records import PROBE_SIDE, values_per_frame
from .predictors import ckernel
from .predictors.base import (PluginError, is_plugin, kind_traits, plugin_search_dir,
                              resolve_kind)
from .predictors.ideal import DEFAULT_MAX_SPEED
from .turbulence import PhaseGrid, noise_rms, r0_at_wavelength
from .turbulence.screens import screen_backend, screen_generator, speed_bound
from .turbulence.seeing import seeing_bytes
from .turbulence.von_karman import von_karman_variance
from .wind import layer_wind_keys, speed_model, wind_duration
from .wind.direction import constant_direction, direction_model, start_direction
from .wind.measured import read_wind_file, wind_file_layout

__all__ = [
    # the plan
    "RunPlan", "CasePlan", "Chunk", "Resources", "build_plan", "print_warnings",
    # what a case's numbers follow from (used by build_plan; public for notebooks)
    "run_duration", "n_frames", "snapshot_frames", "analysis_window", "reference_predictor",
    "check_probes", "highest_speed", "layer_speeds",
    # resources
    "estimate_memory", "input_bytes", "default_memory", "format_bytes",
    "FAST_WIND",
]

#: Wind speeds above this (m/s) are outside what ground-layer turbulence does: a warning.
FAST_WIND = 50.0
#: Resident memory of the interpreter with torch, numpy and scipy loaded, bytes.
BASE_BYTES = 400 * 2 ** 20
#: The time model (:func:`_seconds`), seconds per point-frame on the 2-core reference machine
#: (two threads, quiet host, compiled RLS kernel), from ``benchmarks/bench_kinds.py``: the
#: frame loop itself (screens, noise, residuals) ...
_SEC_LOOP = 3.5e-8
#: ... each learning kind per n_reg² (its class's ``cost_per_nreg2``) ...
#: ... and kinds that apply fixed coefficients (ideal, analytic) per n_reg; plugins too.
_SEC_PER_NREG = 1.1e-9

#: Bytes per sample (row) of a measured wind file while it is read and held
#: (:mod:`mcengine.wind.measured`, :mod:`mcengine.wind.series`), from the resident peak of
#: reading a 2-million-row, 3-column CSV on the reference machine: a read holds each of its k
#: columns twice (numpy's array and the column copies) ...
_ROW_READ = 16
#: ... and a CSV numpy cannot parse (ISO time stamps, quoting) ~115 more per column as Python
#: strings (750 MiB for that file) ...
_ROW_SLOW = 115
#: ... the Butterworth filter's temporaries, the direction's (radians, unwrap, degrees) ...
_ROW_FILTER = 8
_ROW_DIRECTION = 32
#: ... and what stays cached for the run: the time stamps and the filtered speed.
_ROW_HELD = 24

#: The thread count the time model's costs were measured at; one thread takes this much
#: longer (``bench_kinds.py --threads 1`` against two: 1.07× for batch to 1.8× for scheduled).
_CALIBRATED_THREADS = 2
_ONE_THREAD = 1.5

_DTYPE_BYTES = {"float64": 8, "float32": 4}


def format_bytes(x: float) -> str:
    """``1536 → '1.5 KiB'`` (binary units)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(x) < 1024 or unit == "TiB":
            return f"{x:.0f} {unit}" if unit == "B" else f"{x:.1f} {unit}"
        x /= 1024.0
    return f"{x:.1f} TiB"  # pragma: no cover


def default_memory() -> int:
    """Half of this machine's physical RAM, bytes (what ``runtime.memory: null`` allows).

    The total rather than the currently free memory, so the chunking (and with it the names
    of a resumable run's chunk files) is the same every time the experiment runs here.
    """
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
        total = 8 * 2 ** 30
    return int(total // 2)


@dataclass(frozen=True)
class Chunk:
    """One work item: ``case``, its ``realisations`` and their seed ``keys``
    ``(ensemble.seed, case, realisation)``."""

    case: int
    realisations: tuple
    keys: tuple


@dataclass(frozen=True)
class Resources:
    """Estimated peak memory of one chunk and the wall time of a case.

    Attributes
    ----------
    per_realisation, fixed : int
        Bytes: a chunk of r realisations peaks near ``fixed + r · per_realisation``.
    parts : Mapping
        Per-realisation bytes by item (``strip``, ``regressors``, ``rls``, ...).
    chunk_peak : int
        Bytes of the largest chunk of the case.
    seconds : float
        Estimated wall time of the case, all chunks one after the other.
    """

    per_realisation: int
    fixed: int
    parts: Mapping
    chunk_peak: int
    seconds: float

    def peak(self, r: int) -> int:
        """Bytes of a chunk of ``r`` realisations."""
        return int(self.fixed + r * self.per_realisation)


@dataclass(frozen=True)
class CasePlan:
    """One case of the sweep product, resolved: what :func:`mcengine.engine.run_chunk` runs.

    Attributes
    ----------
    index : int
    coords : Mapping
        {sweep axis name: value}.
    config : ExperimentConfig
        The scalar configuration of the case: typed sections, predictors with their table
        ends resolved (``doc`` is its YAML).
    seed : int
        ``ensemble.seed``; realisation r of this case is keyed ``(seed, index, r)``.
    duration : float
        s.
    frames : int
        T = round(duration · loop_rate).
    window : tuple (start, end, rule)
        Analysis window in s and the rule that chose it; never empty.
    snapshot_frames : tuple of int
    chunks : tuple of Chunk
    predictors : tuple of PredictorConfig
        Every predictor's resolved parameters (``config.predictors``).
    reference : str or None
        The predictor ratios divide by.
    wind_file : str or None
        Absolute path of the measured wind file.
    max_speed : float
        Highest wind speed of any realisation (of any layer), m/s.
    tables : Mapping
        Table kinds' name -> (0, table end, step) in m/s.
    grid : mcengine.turbulence.PhaseGrid
        The phase points and their aperture mask.
    r0 : float
        Fried parameter at the sensing wavelength, m.
    noise_rms : float
        σ_n per point, rad.
    phase_variance : float
        C(0), the phase variance at a point, rad².
    resources : Resources
    layer_speeds : tuple of float
        With ``atmosphere.layers``: each layer's highest speed, m/s (empty otherwise).
    follow_load : bool
        ``runtime.threads: auto``: ``config.runtime.threads`` is the ceiling and the chunk's
        threads follow the free cores between blocks (:class:`mcengine._threads.Governor`).
    """

    index: int
    coords: Mapping
    config: ExperimentConfig
    seed: int
    duration: float
    frames: int
    window: tuple
    snapshot_frames: tuple
    chunks: tuple
    reference: str | None
    wind_file: str | None
    max_speed: float
    tables: Mapping
    grid: Any
    r0: float
    noise_rms: float
    phase_variance: float
    resources: Resources
    doc: str = field(repr=False, default="")
    layer_speeds: tuple = ()
    follow_load: bool = False

    @property
    def predictors(self) -> tuple:
        """Every predictor's resolved parameters (``config.predictors``)."""
        return self.config.predictors

    def keys(self, realisations) -> list:
        """Seed keys ``(seed, case, r)`` of ``realisations``."""
        return [(int(self.seed), int(self.index), int(r)) for r in realisations]


@dataclass(frozen=True)
class RunPlan:
    """The whole experiment: its cases, chunks, budget and warnings.

    Attributes
    ----------
    config : ExperimentConfig
        The validated experiment (sweeps kept).
    fingerprint : str
        :func:`mcengine.config.fingerprint` of ``config``: what every chunk records.
    cases : tuple of CasePlan
    window : tuple (start, end, rule)
        The analysis window (the same in every case: they share the time axis).
    reference : str or None
        The predictor ratios divide by (``analysis.reference``, else the first ``ideal``).
    memory : int
        The budget chunks were sized to, bytes.
    memory_rule : str
        Where ``memory`` came from.
    workers : int
        Chunks that run at once (local dask workers; 1 in-process).
    assembly : int
        Estimated peak bytes of assembling and writing the dataset.
    warnings : tuple of str
        One line each (``wind.speed: 200 m/s is above ...``); recorded in the dataset.
    threads : int
        torch threads the time estimate assumes (``runtime.threads``; ``auto``: the cores the
        load average leaves free now; its chunks run with the affinity's cores as the
        ceiling and follow the live load).
    threads_rule : str
        Where ``threads`` came from (``runtime.threads``, ``auto, 1 of 2 cores free ...``).
    """

    config: ExperimentConfig
    fingerprint: str
    cases: tuple
    window: tuple
    reference: str | None
    memory: int
    memory_rule: str
    workers: int
    assembly: int
    warnings: tuple
    threads: int = 2
    threads_rule: str = "runtime.threads"

    @property
    def chunks(self) -> list:
        """``(case index, realisation tuple)`` of every chunk, in run order."""
        return [(c.case, c.realisations) for case in self.cases for c in case.chunks]

    @property
    def peak(self) -> int:
        """Estimated peak bytes of the run (the largest chunk times the chunks at once, or
        the assembly)."""
        chunk = max(c.resources.chunk_peak for c in self.cases)
        return max(chunk * self.workers, self.assembly)

    @property
    def seconds(self) -> float:
        """Estimated wall time, s."""
        return sum(c.resources.seconds for c in self.cases) / max(1, self.workers)

    def describe(self) -> str:
        """Human-readable lines: cases, frames, chunks, peak memory and wall time."""
        cfg = self.config
        lines = [f"{cfg.name}: {len(self.cases)} case(s), {len(self.chunks)} chunk(s), "
                 f"{len(cfg.predictors)} predictor(s) "
                 f"({', '.join(p.name for p in cfg.predictors)})"]
        for c in self.cases:
            where = ", ".join(f"{k}={v}" for k, v in c.coords.items()) or "single case"
            sizes = sorted({len(ch.realisations) for ch in c.chunks})
            lines.append(
                f"  case {c.index} ({where}): {c.duration:g} s = {c.frames} frames, window "
                f"{c.window[0]:g}-{c.window[1]:g} s ({c.window[2]}), "
                f"{sum(len(ch.realisations) for ch in c.chunks)} realisation(s) in "
                f"{len(c.chunks)} chunk(s) of {'/'.join(map(str, sizes))}, "
                f"v_max {c.max_speed:.3g} m/s{_layer_note(c)}, sigma_n {c.noise_rms:.3g} rad, "
                f"chunk peak ~{format_bytes(c.resources.chunk_peak)}, "
                f"~{_fmt_seconds(c.resources.seconds)}")
        lines.append(f"  estimated peak memory ~{format_bytes(self.peak)} (budget "
                     f"{format_bytes(self.memory)}, {self.memory_rule}; assembly "
                     f"~{format_bytes(self.assembly)}), wall time ~{_fmt_seconds(self.seconds)} "
                     f"({self._assumed()})")
        return "\n".join(lines)


    def _assumed(self) -> str:
        """What the time estimate takes for granted: a quiet host (the per-kind costs were
        measured on one) and the run's thread count."""
        what = f"quiet host, {self.threads} thread{'s' if self.threads != 1 else ''}"
        if self.threads_rule != "runtime.threads":
            what += f": {self.threads_rule}"
        return what


def _layer_note(c) -> str:
    """`` (layers 9.6/40 m/s)``: each layer's highest speed, for a layered case."""
    if not c.layer_speeds:
        return ""
    return f" (layers {'/'.join(f'{v:.3g}' for v in c.layer_speeds)})"


def _fmt_seconds(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


# -- what a case's numbers follow from -------------------------------------------------------

def run_duration(wind) -> float:
    """Run length in s of a wind section (:func:`mcengine.wind.wind_duration`; refused when
    nothing sets it)."""

    value = wind_duration(wind)
    if value is None:
        raise InputError(f"wind.duration: expected a positive run length in seconds for model "
                         f"'{wind.model}', got null")
    return float(value)


def n_frames(cfg: ExperimentConfig) -> int:
    """Frames of a scalar case: ``round(duration · loop_rate)``, at least ``delay + 1``.

    A layered run (``atmosphere.layers``) runs for ``wind.duration``, the one top-level wind
    key it uses."""
    if cfg.atmosphere.layers and cfg.wind.duration is None:
        raise InputError("wind.duration: expected a positive run length in seconds for a "
                         "layered run (each layer's wind is in atmosphere.layers), got null")
    T = int(round(run_duration(cfg.wind) * cfg.system.loop_rate))
    if T <= cfg.system.delay:
        raise InputError(f"wind.duration: expected a run longer than the delay of "
                         f"{cfg.system.delay} frame(s), got {T} frame(s)")
    return T


def snapshot_frames(cfg: ExperimentConfig, T: int) -> list:
    """Frame indices of ``outputs.snapshots`` (seconds → nearest frame, clipped to the run)."""
    rate = cfg.system.loop_rate
    return [min(max(int(round(s * rate)), 0), T - 1) for s in cfg.outputs.snapshots]


def check_probes(cfg: ExperimentConfig) -> None:
    """Refuse a probe point outside the n × n grid (:class:`InputError`)."""
    n = cfg.system.n
    for i, (r, c) in enumerate(cfg.outputs.probes):
        if r >= n or c >= n:
            raise InputError(f"outputs.probes[{i}]: expected a [row, column] inside the "
                             f"{n} x {n} grid, got {[r, c]}")


def reference_predictor(cfg: ExperimentConfig) -> str | None:
    """Name of the predictor ratios divide by: ``analysis.reference`` — a predictor's name,
    else the first predictor of that kind (``hold``, ``integrator``, ...) — or by default the
    first ideal; None when there is none (or the reference names nothing configured, which
    :func:`build_plan` refuses)."""
    ref = cfg.analysis.reference
    names = [p.name for p in cfg.predictors]
    if ref:
        if ref in names:
            return ref
        return next((p.name for p in cfg.predictors if p.kind == ref), None)
    for p in cfg.predictors:
        if _kind(p).oracle:
            return p.name
    return None


def _kind(p: PredictorConfig):
    """What the plan asks of a predictor entry's kind (:func:`~mcengine.predictors.base.
    kind_traits`), never its name."""
    return kind_traits(resolve_kind(p.kind))


def analysis_window(cfg: ExperimentConfig, duration: float) -> tuple:
    """The analysis window ``(start, end, rule)`` in s.

    ``analysis.window`` when given; otherwise from the end of the longest warm-up of any
    predictor in any case (:meth:`mcengine.predictors.Predictor.warmup_seconds`: a batch
    kind's training, a forgetting kind's start-up, a plugin's declaration), or from the first
    predicted frame when that is later, to the end of the run. ``rule`` says which
    predictor's warm-up set the start.
    """
    if cfg.analysis.window is not None:
        a, b = cfg.analysis.window
        return float(a), float(min(b, duration)), "analysis.window"
    first = cfg.system.delay / cfg.system.loop_rate
    longest = _longest_warmup(cfg)
    if longest is not None and longest[0] > first:
        seconds, _, p = longest
        return float(seconds), float(duration), \
            f"after the warm-up of '{p.name}' ({_warmup_why(p, seconds)}), the longest of " \
            f"the predictors'"
    return first, float(duration), "from the first predicted frame"


def _warmup_why(p: PredictorConfig, seconds: float) -> str:
    return _kind(p).warmup_reason(p.params, seconds, p.kind)


def _longest_warmup(cfg: ExperimentConfig):
    """``(seconds, index, entry)`` of the predictor with the longest warm-up over every case
    (they share one window), or None when no kind declares one."""


    best = None
    for case in cfg.cases():
        c = case.config
        for i, p in enumerate(c.predictors):
            fn = getattr(resolve_kind(p.kind, plugin_search_dir(c.source)), "warmup_seconds",
                         None)
            if fn is None:
                continue
            takes = inspect.signature(fn).parameters
            has_kw = any(v.kind == v.VAR_KEYWORD for v in takes.values())
            extra = {k: v for k, v in (("n_reg", p.temporal * p.spatial ** 2),
                                       ("delay", c.system.delay), ("temporal", p.temporal))
                     if k in takes or has_kw}
            try:
                seconds = float(fn(dict(p.params), 1.0 / c.system.loop_rate, **extra))
            except Exception as exc:  # noqa: BLE001 - a plugin's failure, in one line
                raise PluginError(f"predictors[{i}] ({p.kind}): warmup_seconds failed "
                                  f"({type(exc).__name__}: {exc})") from None
            if not math.isfinite(seconds) or seconds < 0:
                raise PluginError(f"predictors[{i}] ({p.kind}): expected warmup_seconds to "
                                  f"return a finite number of seconds >= 0, got {seconds!r}")
            if best is None or seconds > best[0]:
                best = (seconds, i, p)
    return best


# -- pieces --------------------------------------------------------------------------------

def _check_structure(cfg: ExperimentConfig) -> None:
    """Checks that need no numbers: the reference, each case's integrators, contrast and
    backend keys."""
    ref = cfg.analysis.reference
    if ref is not None and reference_predictor(cfg) is None:
        kinds = list(dict.fromkeys(p.kind for p in cfg.predictors))
        raise InputError(f"analysis.reference: expected the name or kind of a predictor of "
                         f"the experiment (names {', '.join(p.name for p in cfg.predictors)}; "
                         f"kinds {', '.join(kinds)}), got {ref!r}")
    for case in cfg.cases():
        _check_integrators(case.config)
        _check_contrast(case.config)
        a = case.config.atmosphere
        _check_screens(case.config)
        # a generator that takes no pixels per pitch would silently ignore a value there
        gens = screen_backend(a.backend, plugin_search_dir(case.config.source))
        if a.oversampling != 1 and not any("oversampling" in g.options for g in gens):
            raise InputError(f"atmosphere.oversampling: expected 1 with backend {a.backend!r} "
                             f"(it sets hcipy's pixels per pitch), got {a.oversampling}")


def _check_screens(case_cfg: ExperimentConfig) -> None:
    """Some screen generator of the backend can do what each layer asks (boiling, turning)."""
    a = case_cfg.atmosphere
    layers = a.layers or (None,)
    for l, layer in enumerate(layers):
        wind = case_cfg.wind if layer is None else layer.wind
        boil = boiling_of(a, layer)
        try:
            screen_generator(a.backend, start_direction(wind, a.wind_direction),
                             constant_direction(wind), boil is not None,
                             search_dir=plugin_search_dir(case_cfg.source))
        except ValueError as exc:
            where = "atmosphere" if layer is None or layer.boiling is None \
                else f"atmosphere.layers[{l}]"
            key, _, rest = str(exc).partition(": ")
            raise InputError(f"{where}.{key}: {rest}, got {a.backend!r} with "
                             f"{'boiling ' + repr(dict(boil)) if boil else 'a changing direction'}"
                             ) from None


def _check_integrators(case_cfg: ExperimentConfig) -> None:
    """A fixed integrator gain must keep the loop stable at the case's delay and leak."""
    for i, p in enumerate(case_cfg.predictors):
        _kind(p).check_case(p.params, delay=case_cfg.system.delay, path=f"predictors[{i}].gain")


def _check_contrast(case_cfg: ExperimentConfig) -> None:
    """The contrast curves stay within the control radius n/2 λ/D of the grid."""
    con = case_cfg.outputs.contrast
    if con is None:
        return
    n = int(case_cfg.system.n)
    lo, hi = con["separation"]
    top = n / 2
    if (hi if hi is not None else lo) > top or lo >= top:
        got = [lo, hi]
        raise InputError(f"outputs.contrast.separation: expected [lo, hi] in lambda/D within "
                         f"the control radius n/2 = {top:g} (n = {n} points), got {got}")


def _check_layer_files(case_cfg: ExperimentConfig) -> None:
    """Every layer's measured wind file exists (one line naming the layer's key)."""
    for l, layer in enumerate(case_cfg.atmosphere.layers):
        path = layer.wind.file
        if _wind_files(layer.wind) and not os.path.isfile(path):
            raise InputError(f"atmosphere.layers[{l}].wind.file: expected an existing CSV or "
                             f"netCDF wind file, got '{path}' (no such file; a relative path "
                             f"in a YAML file is relative to that file's folder)")


def _check_device(cfg: ExperimentConfig) -> None:
    if cfg.runtime.device == "cuda":

        if not torch.cuda.is_available():
            raise InputError("runtime.device: expected a device torch can use here (torch "
                             "finds no CUDA device), got 'cuda'")


def _check_kernel(cfg: ExperimentConfig) -> None:
    """``runtime.kernel: compiled`` must be able to build every RLS predictor's kernel."""
    rt = cfg.runtime
    if rt.kernel != "compiled" or rt.device != "cpu":
        return
    sizes = sorted({p.temporal * p.spatial ** 2 for p in cfg.predictors
                    if _kind(p).compiled_kernel})
    if not sizes:
        return
    for n in sizes:
        with _warnings.catch_warnings():
            # the refusal below is the one line; a rebuild's warning would be a second
            _warnings.simplefilter("ignore", RuntimeWarning)
            why = ckernel.load_problem(n, rt.dtype)
        if why:
            raise InputError(f"runtime.kernel: expected a C compiler that builds the RLS "
                             f"kernel for 'compiled', got: {why}; "
                             f"set CC to a working C compiler, or use auto (falls back to "
                             f"torch) or torch")


def highest_speed(case_cfg: ExperimentConfig, frames: int, keys) -> float:
    """The highest wind speed any of ``keys`` runs with, m/s (exact: the run's own series).

    Parameters
    ----------
    case_cfg : ExperimentConfig
        A scalar case.
    frames : int
        T.
    keys : sequence of (seed, case, realisation)
    """
    if case_cfg.atmosphere.layers:
        return max(layer_speeds(case_cfg, frames, keys))
    return _series_max(case_cfg.wind, case_cfg.system.loop_rate, frames, keys)


def layer_speeds(case_cfg: ExperimentConfig, frames: int, keys) -> tuple:
    """Each layer's highest speed over ``keys``, m/s: the series the engine draws for it
    (:func:`mcengine.wind.layer_wind_keys`). A layer's wind error names the layer."""

    out = []
    for l, layer in enumerate(case_cfg.atmosphere.layers):
        try:
            out.append(_series_max(layer.wind, case_cfg.system.loop_rate, frames,
                                   layer_wind_keys(keys, l)))
        except InputError as exc:
            text = str(exc)
            if not text.startswith("wind."):
                raise
            raise type(exc)(f"atmosphere.layers[{l}].{text}") from None
    return tuple(out)


def _series_max(wind, rate: float, frames: int, keys) -> float:
    """The highest speed of a wind section's series over ``keys``, m/s (its model's
    :meth:`~mcengine.wind.WindModel.max_speed`)."""
    return speed_model(wind).max_speed(wind, rate, frames, keys)


def _wind_files(wind) -> tuple:
    """The wind files a section's speed and direction models read."""
    return speed_model(wind).files(wind) + direction_model(wind).files(wind)


def _table_end(highest: float, step: float) -> float:
    """The table end for ``max_speed: null``: the default end
    (:data:`~mcengine.predictors.ideal.DEFAULT_MAX_SPEED`) unless the wind is faster, so
    experiments below it keep the table they always had."""

    return max(DEFAULT_MAX_SPEED, step * math.ceil(highest / step - 1e-9), step)


def _resolve_predictors(cfg: ExperimentConfig, highest: float, case_index: int):
    """Resolved predictor entries (table ends) and the tables' ranges; refuses short tables."""
    out, tables = [], {}
    for i, p in enumerate(cfg.predictors):
        params = dict(p.params)
        if _kind(p).needs_table:
            step = float(params["speed_step"])
            end = params.get("max_speed")
            if end is None:
                end = _table_end(highest, step)
            elif end < highest - 1e-9:
                where = f" in case {case_index}" if cfg.sweeps or case_index else ""
                what = " of any layer" if cfg.atmosphere.layers else ""
                raise InputError(
                    f"predictors[{i}].max_speed: expected a table end of at least the "
                    f"highest wind speed{what}{where}, {highest:.4g} m/s (or null to follow "
                    f"it), got {end:g}")
            params["max_speed"] = float(end)
            tables[p.name] = (0.0, float(end), step)
        out.append(PredictorConfig(p.name, p.kind, p.spatial, p.temporal,
                                   FrozenMap(params)))
    return tuple(out), FrozenMap(tables)


def _resolved_doc(case_cfg: ExperimentConfig, predictors) -> dict:
    doc = _plain(case_cfg.raw)
    for entry, p in zip(doc["predictors"], predictors):
        entry.update(dict(p.params))
    if doc["system"].get("noise_rms") is not None:
        # the filled-in default noise_ratio would read as both given, which parse refuses
        doc["system"].pop("noise_ratio", None)
    return doc


def _run_config(case_cfg: ExperimentConfig, predictors, threads: int) -> ExperimentConfig:
    """The case's configuration as its chunks run it: the resolved predictors (table ends) and
    the thread count, set in its validated values (the configuration of
    :func:`_resolved_doc`'s document, without parsing that again)."""
    raw = dict(case_cfg.raw)
    raw["predictors"] = [{**entry, **p.params} for entry, p in zip(raw["predictors"], predictors)]
    raw["runtime"] = {**raw["runtime"], "threads": threads}
    return dataclasses.replace(case_cfg, predictors=tuple(predictors), raw=FrozenMap(raw),
                               runtime=dataclasses.replace(case_cfg.runtime, threads=threads))


def _window(cfg: ExperimentConfig, duration: float):
    """The window of every case (``cfg`` with its sweeps: a swept forgetting factor moves
    the warm-up); refuses an empty one, naming the warm-up that fills the run."""
    a, b, rule = analysis_window(cfg, duration)
    if b - a > 0.5 / cfg.system.loop_rate:
        return (float(a), float(b), rule)
    if cfg.analysis.window is not None:
        w = list(cfg.analysis.window)
        raise InputError(f"analysis.window: expected a window that overlaps the run of "
                         f"{duration:g} s, got {w}")
    longest = _longest_warmup(cfg)
    if longest is not None:
        seconds, i, p = longest
        if _kind(p).trains(p.params):
            raise InputError(f"predictors[{i}].train: expected a training shorter than the "
                             f"run ({duration:g} s), so that the analysis window after it is "
                             f"not empty, got {p.params['train']:g}")
        if _kind(p).warmup == "forgetting":
            raise InputError(f"predictors[{i}].forgetting: expected a start-up shorter than "
                             f"the run ({duration:g} s), so that the analysis window after "
                             f"it is not empty, got {p.params['forgetting']:g} ({p.kind} "
                             f"s{p.spatial}t{p.temporal}: {seconds:.3g} s); run longer, "
                             f"or set analysis.window to include the start-up")
        raise InputError(f"predictors[{i}].kind: expected a warm-up shorter than the run "
                         f"({duration:g} s), so that the analysis window after it is not "
                         f"empty, got {seconds:.3g} s declared by {p.kind}'s warmup_seconds")
    raise InputError(f"wind.duration: expected a run longer than the first prediction "
                     f"({a:g} s), got {duration:g}")  # pragma: no cover - n_frames refuses


def estimate_memory(case_cfg: ExperimentConfig, frames: int, max_speed: float,
                    predictors, layer_speeds=None) -> tuple:
    """Estimated ``(fixed, per_realisation, parts)`` bytes of a chunk of one case.

    See the module docstring for the model; ``parts`` maps item -> per-realisation bytes.
    ``layer_speeds`` (one per layer, m/s) sizes each layer's strip from its own highest
    speed; default ``max_speed`` for every layer.
    """

    s, a, rt = case_cfg.system, case_cfg.atmosphere, case_cfg.runtime
    b = _DTYPE_BYTES[rt.dtype]
    n, S, d = int(s.n), int(s.n) ** 2, int(s.delay)
    k = max(1, min(int(rt.block), frames))
    T = frames
    duration = frames / s.loop_rate

    # Which screens the engine builds, each stating its own memory
    screens = _screen_generators(case_cfg)
    speeds = list(layer_speeds) if layer_speeds else [max_speed] * len(screens)
    parts = {"strip": 0}
    fixed = BASE_BYTES
    for (gen, L0, boil), top in zip(screens, speeds):
        once, one = gen.memory(n, s.pitch, L0, duration, top, k, a.resolution,
                               int(a.modes_per_octave), boil)
        fixed += once
        parts["strip"] += one
    P = len(predictors)
    # speed and direction, each layer's with layers
    parts["wind"] = T * (b + 8) * 2 * max(1, len(a.layers))
    # a kind alongside (Predictor.runs_alongside) adds its copy of the block's measurements
    # and the next block's phase and measurements, drawn meanwhile
    side = 3 if any(getattr(_kind(p), "runs_alongside", False) is True
                    for p in predictors) else 0
    parts["frames"] = (4 + P + side) * k * S * b + P * d * S * b + 2 * k * S * 8
    regs = [p.temporal * p.spatial ** 2 for p in predictors]
    parts["regressors"] = 2 * S * (d + k) * max(regs) * b
    # each kind states its own cost (Predictor.memory_bytes): what a chunk holds once and
    # what each realisation adds
    state = 0
    for p, nr in zip(predictors, regs):
        once, one = (_predictor_bytes(p, case_cfg, S, r, nr, b, k) for r in (0, 1))
        fixed += once
        state += one - once
    parts["predictors"] = state
    if a.r0_model is not None:
        parts["seeing"] = seeing_bytes(T, k, S, b)
    parts["records"] = T * 8 * _records(case_cfg, predictors)
    con = case_cfg.outputs.contrast
    if con is not None:
        # the float64 halo sums (P, N, N) per realisation, and one predictor's block of
        # k frames at a time in float32: the complex field's transforms, the intensity and
        # its float64 copy
        N2 = (int(con["pad"]) * n) ** 2
        parts["contrast"] = P * N2 * 8 + k * N2 * (2 * 8 + 4 + 8)
    fixed += input_bytes(case_cfg)
    return int(fixed), int(sum(parts.values())), FrozenMap(
        {k_: int(v) for k_, v in parts.items()})


def _winds(case_cfg: ExperimentConfig) -> list:
    """``(key, wind section)`` of every wind a case simulates: each layer's, or the top-level
    one."""
    layers = case_cfg.atmosphere.layers
    if layers:
        return [(f"atmosphere.layers[{l}].wind", layer.wind) for l, layer in enumerate(layers)]
    return [("wind", case_cfg.wind)]


def input_bytes(case_cfg: ExperimentConfig) -> int:
    """Bytes the measured wind files of a case take: what stays cached (time and filtered
    speed of every speed file) plus the largest single read (reads run one at a time, before
    the chunk builds its screens), sized from each file's rows and columns
    (:func:`mcengine.wind.measured.wind_file_layout`, :data:`_ROW_READ` and the others)."""
    held, reads, cached = 0, [0], set()
    for _, w in _winds(case_cfg):
        for what, model in (("speed", speed_model(w)), ("direction", direction_model(w))):
            if not model.files(w):
                continue
            rows, k, fast = _file_layout(w.file)
            read = rows * k * (_ROW_READ + (0 if fast else _ROW_SLOW))
            if what == "direction":
                reads.append(read + rows * _ROW_DIRECTION)
                continue
            reads.append(read + (rows * _ROW_FILTER if w.filter else 0))
            key = (w.file, w.filter, w.filter_cutoff, w.filter_order)
            if key not in cached:
                cached.add(key)
                held += rows * _ROW_HELD
    return int(held + max(reads))


def _predictor_bytes(p: PredictorConfig, case_cfg: ExperimentConfig, S: int, R: int,
                     n_reg: int, itemsize: int, block: int) -> int:
    """``memory_bytes`` of a predictor's kind for R realisations (a class without one: its
    coefficients); ``block`` and ``spatial`` only where the method takes them."""


    cls = resolve_kind(p.kind, plugin_search_dir(case_cfg.source))
    fn = getattr(cls, "memory_bytes", None)
    if fn is None:
        return S * R * n_reg * itemsize

    def call():
        takes = inspect.signature(fn).parameters
        extra = {k: v for k, v in (("block", block), ("spatial", p.spatial),
                                   ("delay", case_cfg.system.delay)) if k in takes}
        return int(fn(S, R, n_reg, itemsize, dict(p.params), **extra))

    if not is_plugin(cls):
        return call()
    try:
        return call()
    except Exception as exc:  # noqa: BLE001 - a plugin's failure, one line naming it
        text = str(exc).strip().splitlines()
        detail = f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
        raise PluginError(f"predictor {p.name!r} ({p.kind}): memory_bytes(points={S}, "
                          f"realisations={R}, ...) raised {detail}; expected a number of "
                          f"bytes") from None


def _records(case_cfg: ExperimentConfig, predictors) -> int:
    """float64 values kept per realisation and frame (:func:`mcengine.records.values_per_frame`):
    residual RMS and each per-frame output a kind declares (``frame_records``, P each), the
    wind (and each layer's speed and direction), r0(t), the probe neighbourhoods."""
    extras = {r for p in predictors for r in _kind(p).frame_records}
    return values_per_frame(len(predictors), len(extras), len(case_cfg.atmosphere.layers),
                            len(case_cfg.outputs.probes), PROBE_SIDE,
                            seeing=case_cfg.atmosphere.r0_model is not None)


def _seconds(case_cfg: ExperimentConfig, frames: int, R: int, predictors,
             threads: int = _CALIBRATED_THREADS) -> float:
    """Wall-time model: point-frames times the frame loop's own cost plus each predictor's
    (the class's ``cost_per_nreg2`` × n_reg² for the learning kinds, :data:`_SEC_PER_NREG` × n_reg
    for fixed-coefficient ones and plugins), plus realisation-frames times each screen
    generator's own cost beyond the loop's (:attr:`~mcengine.turbulence.screens.
    ScreenGenerator.seconds`: the spectral sum's products), on a quiet host; :data:`_ONE_THREAD`
    times that on one thread (more than two threads were not measured: no gain assumed)."""
    S = case_cfg.system.n ** 2
    work = _SEC_LOOP + _screen_seconds(case_cfg) / S
    search = 0.0
    for p in predictors:
        nr = p.temporal * p.spatial ** 2
        per2 = _kind(p).cost_per_nreg2
        work += per2 * nr * nr if per2 is not None else _SEC_PER_NREG * nr
        extra = _kind(p).extra_seconds
        takes = inspect.signature(extra).parameters
        search += extra(p.params, frames, case_cfg.system.loop_rate,
                        **({"n_reg": nr} if "n_reg" in takes else {}))
    if threads < _CALIBRATED_THREADS:
        work *= _ONE_THREAD
        search *= _ONE_THREAD
    return float(R * frames * S * work + R * S * search)


def _screen_generators(case_cfg: ExperimentConfig) -> list:
    """``(generator, L0, boiling)`` of every screen the engine builds for a case, one per layer
    (or the one screen): :func:`~mcengine.turbulence.screens.screen_generator`'s choice."""
    a = case_cfg.atmosphere
    layers = a.layers or (None,)
    sections = ([(l.wind, a.L0 if l.L0 is None else l.L0) for l in a.layers]
                or [(case_cfg.wind, a.L0)])
    out = []
    for (wind, L0), layer in zip(sections, layers):
        boil = boiling_of(a, layer)
        gen = screen_generator(a.backend, start_direction(wind, a.wind_direction),
                               constant_direction(wind), boil is not None,
                               search_dir=plugin_search_dir(case_cfg.source))
        out.append((gen, L0, boil))
    return out


def _screen_seconds(case_cfg: ExperimentConfig) -> float:
    """Seconds per realisation-frame the case's screens add to the frame loop's own, as each
    generator states it."""
    n, mpo = int(case_cfg.system.n), int(case_cfg.atmosphere.modes_per_octave)
    return sum(float(gen.seconds(n, L0, mpo, boil is not None))
               for gen, L0, boil in _screen_generators(case_cfg) if gen.seconds is not None)


def _memory_budget(cfg: ExperimentConfig, memory):
    if memory is not None:
        return int(memory), "given"
    if cfg.runtime.memory is not None:
        return int(cfg.runtime.memory * 2 ** 30), "runtime.memory"
    return default_memory(), "half of this machine's RAM; set runtime.memory to change it"


def _workers(cfg: ExperimentConfig) -> int:
    dist = cfg.runtime.distributed
    if dist is None or "local_workers" not in dist:
        return 1
    return int(dist["local_workers"])


def _turbulence(case_cfg: ExperimentConfig):
    """``(grid, r0, σ_n, C(0))`` of a scalar case: the phase points, the Fried parameter at
    the sensing wavelength, the per-point noise RMS and the phase variance."""

    s, a = case_cfg.system, case_cfg.atmosphere
    grid = PhaseGrid(s.n, s.pitch, s.aperture, s.diameter, s.obstruction, s.sampling)
    r0 = float(r0_at_wavelength(a.r0, s.wavelength, a.r0_wavelength))
    return grid, r0, float(noise_rms(s, r0, a.L0, grid)), float(von_karman_variance(r0, a.L0))


def _warn_speed(cfg, c):
    """One line per wind (each layer's, when layered) faster than :data:`FAST_WIND`."""
    where = f" (case {c.index})" if cfg.sweeps else ""
    winds = ([(f"atmosphere.layers[{l}].wind", v) for l, v in enumerate(c.layer_speeds)]
             or [("wind", c.max_speed)])
    return [f"{key}: the highest speed{where} is {v:.4g} m/s, above {FAST_WIND:g} m/s, "
            f"faster than ground-layer winds" for key, v in winds if v > FAST_WIND]


def _warn_direction(cfg, c):
    """Likely mistakes in a direction path: a turn the run never reaches (or never finishes)
    and a measured direction column that looks like radians."""
    where = f" (case {c.index})" if cfg.sweeps else ""
    out = []
    last = (c.frames - 1) / c.config.system.loop_rate      # frame k is at k / loop_rate
    for key, w in _winds(c.config):
        out += direction_model(w).warnings(w, key, last, where)
        if direction_model(w).files(w):
            lo, hi = _direction_range(w.file)
            if lo is not None and -2 * math.pi <= lo and hi <= 2 * math.pi:
                out.append(f"{key}.file: every direction in {os.path.basename(w.file)} lies "
                           f"within +-2 pi ({lo:.3g} to {hi:.3g}); directions are read in "
                           f"degrees: were radians given? (degrees = radians x 180/pi)")
    return out


def _stamp(path):
    try:
        return os.stat(path).st_mtime_ns
    except OSError:
        return None


def _file_layout(path) -> tuple:
    """:func:`mcengine.wind.measured.wind_file_layout`, once per file version (every case of
    a sweep sizes the same file)."""
    return _file_layout_cached(os.fspath(path), _stamp(path))


@functools.lru_cache(maxsize=8)
def _file_layout_cached(path, stamp):
    return wind_file_layout(path)


def _direction_range(path) -> tuple:
    """``(min, max)`` of a wind file's direction column, or ``(None, None)`` without one."""
    return _direction_range_cached(os.fspath(path), _stamp(path))


@functools.lru_cache(maxsize=4)
def _direction_range_cached(path, stamp):
    d = read_wind_file(path).direction
    return (None, None) if d is None else (float(d.min()), float(d.max()))


def _warn_noise(cfg, c):
    if c.noise_rms ** 2 > c.phase_variance:
        where = f" (case {c.index})" if cfg.sweeps else ""
        key = "system.noise_rms" if cfg.system.noise_rms is not None else "system.noise_ratio"
        return (f"{key}: the noise variance{where} {c.noise_rms ** 2:.4g} rad^2 is above the "
                f"phase variance C(0) = {c.phase_variance:.4g} rad^2; the measurements are "
                f"mostly noise")
    return None


# -- the plan ------------------------------------------------------------------------------

class _Staged(NamedTuple):
    """A case as :func:`build_plan` resolves it before the whole dataset's memory is known."""

    case: Any                  # mcengine.config.Case
    config: ExperimentConfig   # the case's scalar configuration
    frames: int                # T
    duration: float            # s
    window: tuple              # (start, end, rule), the same for every case
    wind_file: Any             # absolute path of a measured wind, or None
    max_speed: float           # the case's highest wind speed (of any layer), m/s
    predictors: tuple          # PredictorConfig, table ends resolved
    tables: FrozenMap          # name -> (start, end, step) m/s
    chunks: tuple              # Chunk
    resources: Resources
    layer_speeds: tuple        # each layer's highest speed, m/s; () without layers


def build_plan(cfg: ExperimentConfig, memory: int | None = None) -> RunPlan:
    """Resolve and check an experiment; size its chunks to the memory budget.

    Parameters
    ----------
    cfg : ExperimentConfig
        The validated experiment (sweeps kept).
    memory : int, optional
        Budget in bytes; default ``runtime.memory``, else :func:`default_memory`.

    Returns
    -------
    RunPlan

    Raises
    ------
    InputError
        One line for anything the run would refuse: a missing wind file, a probe outside the
        grid, a run too short for its delay or its training, a table that stops below the
        wind, a compiled kernel without a compiler, a realisation that does not fit in memory.
    """
    _check_structure(cfg)
    _check_device(cfg)
    # what the time estimate assumes (auto: the cores the load average leaves free now); an
    # auto run's chunks get every core of the affinity as their ceiling instead: the governor
    # (mcengine._threads) decides from the live load, which the 1-minute average lags
    threads, threads_rule = _threads.resolve(cfg.runtime.threads)
    ceiling = _threads.ceiling(cfg.runtime.threads)
    budget, rule = _memory_budget(cfg, memory)
    workers = _workers(cfg)
    per_worker = budget // workers
    R = int(cfg.ensemble.realisations)
    seed = int(cfg.ensemble.seed)
    cases = []
    staged = []
    for case in cfg.cases():
        c = case.config
        check_probes(c)
        T = n_frames(c)
        duration = T / c.system.loop_rate
        if not staged:                 # one window for every case: the longest warm-up of all
            window = _window(cfg, duration)
        wind_file = None
        if _wind_files(c.wind):
            wind_file = os.path.abspath(c.wind.file)
            if not os.path.isfile(wind_file):
                raise InputError(f"wind.file: expected an existing CSV or netCDF wind file, "
                                 f"got '{c.wind.file}' (no such file; a relative path in a "
                                 f"YAML file is relative to that file's folder)")
        _check_layer_files(c)
        keys = [(seed, case.index, r) for r in range(R)]
        lspeeds = layer_speeds(c, T, keys) if c.atmosphere.layers else ()
        top = max(lspeeds) if lspeeds else highest_speed(c, T, keys)
        preds, tables = _resolve_predictors(c, top, case.index)
        fixed, per_real, parts = estimate_memory(c, T, top, preds, lspeeds or None)
        if c.ensemble.chunk is not None:
            size = min(int(c.ensemble.chunk), R)
            if fixed + size * per_real > per_worker:
                raise InputError(
                    f"ensemble.chunk: expected a chunk that fits runtime.memory "
                    f"({format_bytes(per_worker)} per worker, {rule}), got {size} "
                    f"realisation(s) needing ~{format_bytes(fixed + size * per_real)}; "
                    f"use a smaller chunk or null")
        else:
            size = int((per_worker - fixed) // max(per_real, 1))
            if size < 1:
                big = ", ".join(f"{k_} {format_bytes(v)}" for k_, v in
                                sorted(parts.items(), key=lambda kv: -kv[1])[:3])
                raise InputError(
                    f"runtime.memory: expected room for one realisation of case {case.index} "
                    f"(~{format_bytes(fixed + per_real)}: {big}, fixed "
                    f"{format_bytes(fixed)}), got {format_bytes(per_worker)}"
                    f"{' per worker' if workers > 1 else ''} ({rule}); shrink system.n or "
                    f"wind.duration, or raise runtime.memory")
            size = min(size, R)
            if workers > 1:             # keep every worker busy
                size = min(size, -(-R // workers))
        chunks = tuple(Chunk(case.index, tuple(range(a_, min(a_ + size, R))),
                             tuple(keys[a_:min(a_ + size, R)]))
                       for a_ in range(0, R, size))
        res = Resources(per_realisation=per_real, fixed=fixed, parts=parts,
                        chunk_peak=int(fixed + size * per_real),
                        seconds=_seconds(c, T, R, preds, threads))
        staged.append(_Staged(case, c, T, duration, window, wind_file, top, preds, tables,
                              chunks, res, lspeeds))
    # the dataset's per-frame records are held twice while it is assembled and written
    # (the loaded chunks and the dataset's arrays)
    assembly = BASE_BYTES + 2 * sum(_records(st.config, st.predictors) * R * st.frames * 8
                                    for st in staged)
    if assembly > budget:
        raise InputError(f"ensemble.realisations: expected an experiment whose dataset fits "
                         f"runtime.memory ({format_bytes(budget)}, {rule}), got {R} "
                         f"realisation(s) needing ~{format_bytes(assembly)} to assemble; use "
                         f"fewer realisations or a shorter wind.duration")
    _check_kernel(cfg)
    warn = []
    for st in staged:
        c = st.config
        grid, r0, sigma, var = _turbulence(c)
        resolved = _resolved_doc(c, st.predictors)
        resolved.setdefault("runtime", {})["threads"] = ceiling
        run_cfg = _run_config(c, st.predictors, ceiling)
        cp = CasePlan(index=st.case.index, coords=st.case.coords, config=run_cfg, seed=seed,
                      duration=st.duration, frames=st.frames, window=st.window,
                      snapshot_frames=tuple(snapshot_frames(c, st.frames)), chunks=st.chunks,
                      reference=reference_predictor(run_cfg),
                      wind_file=st.wind_file, max_speed=st.max_speed, tables=st.tables,
                      grid=grid, r0=r0, noise_rms=sigma, phase_variance=var,
                      resources=st.resources, doc=yaml.safe_dump(resolved, sort_keys=False),
                      layer_speeds=st.layer_speeds,
                      follow_load=cfg.runtime.threads == _threads.AUTO)
        cases.append(cp)
        for w in (*_warn_speed(cfg, cp), _warn_noise(cfg, cp), *_warn_direction(cfg, cp)):
            if w and w not in warn:
                warn.append(w)
    cnr = _reproducible.check()
    if cnr:
        warn.append(cnr)
    windows = {c.window for c in cases}
    if len(windows) > 1:     # pragma: no cover - every case has the same frames and keys
        raise InputError(f"analysis.window: expected one window for every case, got "
                         f"{sorted(windows)}")
    return RunPlan(config=cfg, fingerprint=fingerprint(cfg), cases=tuple(cases),
                   window=cases[0].window, reference=reference_predictor(cfg), memory=budget,
                   memory_rule=rule, workers=workers, assembly=int(assembly),
                   warnings=tuple(warn), threads=threads, threads_rule=threads_rule)


def print_warnings(plan: RunPlan, file=None) -> None:
    """Print the plan's warnings, one ``mcengine: warning: ...`` line each."""
    for w in plan.warnings:
        print(f"mcengine: warning: {w}", file=file or sys.stderr)
