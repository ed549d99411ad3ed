"""Running a :class:`~mcengine.plan.RunPlan`: the chunks left to do, in-process or on dask
(:mod:`mcengine.runs.dask`), each saved to the chunk store (:mod:`mcengine.runs.store`) as it
finishes, then the dataset.

A case is one point of the sweep product (``ExperimentConfig.cases()``); each case runs
``ensemble.realisations`` realisations, split into chunks of ``ensemble.chunk`` (default: the
largest chunk whose estimated peak memory fits ``runtime.memory``; see :mod:`mcengine.plan`,
which resolves and checks everything before a folder is made). :func:`run_experiment` runs a
:class:`~mcengine.plan.RunPlan`: each chunk is its case's plan and realisations (a dask worker
receives the pickled :class:`~mcengine.plan.CasePlan`), and the finished chunks go to
:func:`mcengine.results.assemble` with the plan. Realisation ``r`` of case ``c`` is seeded by
``(ensemble.seed, c, r)``, so neither chunking nor the worker that runs a chunk changes its
numbers.
"""
from __future__ import annotations

import contextlib
import glob
import os
import shutil
import sys
import time

from .._reproducible import mkl_mode
from ..engine import governor, trial_plugins
from ..errors import InputError, RunError, write_failure
from ..plan import print_warnings
from . import dask as _dask
from .store import (_as_plan, _as_typed, _load_verified, _lock, _save_chunk, _unlock,
                    code_fingerprint, output_dir, prepare_folder)
from .task import _chunk_task

__all__ = ["run_experiment", "try_plugins"]


def try_plugins(plan) -> None:
    """Build every plugin predictor of every case and step it a few frames
    (:func:`mcengine.engine.trial_plugins`): ``validate``, ``plan`` and ``run`` refuse what the
    run would refuse of a plugin's constructor or output before anything starts.

    Raises
    ------
    PluginError
        One line naming the predictor, as the run would raise it.
    """

    for case in _as_plan(plan).cases:
        trial_plugins(case)


class _Progress:
    """Progress over frames of all chunks: a tqdm bar on a terminal, else a line with the ETA
    every :attr:`EVERY` seconds on stderr and in ``log`` (run.log)."""

    EVERY = 5.0

    def __init__(self, total, enabled, n_cases, log=None, kept=lambda: 0):
        self.bar = None
        self.total, self.done, self.log, self.kept = int(total), 0, log, kept
        self.enabled = bool(enabled)
        self.t0 = self.last = time.perf_counter()
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="frame", unit_scale=True,
                            desc=f"{n_cases} case(s)")

    def __call__(self, k):
        self.done += int(k)
        if self.bar is not None:
            self.bar.update(k)
            return
        now = time.perf_counter()
        if now - self.last >= self.EVERY and self.total:
            self.last = now
            self.line(now)

    def line(self, now=None):
        elapsed = (now or time.perf_counter()) - self.t0
        frac = self.done / self.total if self.total else 1.0
        eta = elapsed * (1.0 - frac) / frac if frac > 0 else float("nan")
        text = (f"mcengine: {100 * frac:.0f} % ({self.done}/{self.total} realisation-frames), "
                f"{elapsed:.0f} s elapsed, ETA {eta:.0f} s")
        if self.enabled:
            print(text, file=sys.stderr, flush=True)
        if self.log:
            _log(self.log, text, f"{self.kept()} finished chunk(s) kept in "
                 f"{os.path.dirname(self.log)}/chunks", "rerun the same command to resume")

    def describe(self, text):
        if self.bar is not None:
            self.bar.set_description(text)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_experiment(plan, out: str | None = None, components=None,
                   progress: bool | None = None, stop_after: int | None = None,
                   wait: bool = False):
    """Run (or resume) every chunk of an experiment, then assemble and write its dataset.

    Parameters
    ----------
    plan : mcengine.plan.RunPlan or ExperimentConfig
        The run plan (:func:`mcengine.plan.build_plan`); a validated experiment is planned
        here, which refuses, before any folder is made, whatever the run would refuse.
    out : str, optional
        Output folder; see :func:`output_dir`.
    components : mcengine.engine.Components, optional
        Physics factory (tests pass fakes; must be picklable for distributed runs).
    progress : bool, optional
        Show a progress bar (on a terminal only); default ``runtime.progress``.
    stop_after : int, optional
        Stop after this many newly finished chunks, leaving the run resumable (tests).
    wait : bool
        When another run holds the folder, wait for it (then resume from its chunks)
        instead of refusing.

    Returns
    -------
    (xarray.Dataset, str)
        The dataset and the path of ``<out>/<name>.nc``; the dataset is None when
        ``stop_after`` interrupted the run.
    """
    # xarray (results) is slow to import and only a run writes a dataset: `mcengine validate`
    # goes through this module (try_plugins) without it
    from .. import results

    plan = _as_plan(plan)
    cfg = plan.config
    show = cfg.runtime.progress if progress is None else progress
    print_warnings(plan)
    try_plugins(plan)             # before the folder: a plugin that cannot run leaves nothing
    folder = output_dir(cfg, out)
    try:
        created = not os.path.exists(folder)
        if not created and not os.path.isdir(folder):
            raise InputError(f"outputs.dir: expected a folder, got the file '{folder}'")
        try:
            os.makedirs(folder, exist_ok=True)
            lock = _lock(folder, wait)
        except OSError as exc:
            if created:
                shutil.rmtree(folder, ignore_errors=True)
            raise InputError(f"outputs.dir: cannot write the output folder '{folder}' "
                             f"({exc.strerror or exc})") from None
    except InputError as exc:
        raise _as_typed(exc, out) from None
    try:
        try:
            kept = prepare_folder(plan, folder)
        except InputError as exc:
            if created:
                shutil.rmtree(folder, ignore_errors=True)
            raise _as_typed(exc, out) from None
        if show:
            # after every start-up check: a refused run prints its one line and nothing else
            print(f"mcengine: {plan.describe().splitlines()[-1].strip()}", file=sys.stderr)
        try:
            return _run(plan, folder, components, progress, stop_after, results, kept)
        except InputError as exc:
            # Bad input found late (e.g. by a subsystem at build time): leave nothing behind —
            # unless chunks finished before it (a plugin failing later on): they stay
            # resumable.
            done = glob.glob(os.path.join(folder, "chunks", "*.npz"))
            if created and not done:
                shutil.rmtree(folder, ignore_errors=True)
            exc = _as_typed(exc, out)
            if done:
                raise type(exc)(f"{exc}; {len(done)} finished chunk(s) kept in '{folder}' "
                                "(run again to resume)") from None
            raise exc from None
        except RunError:
            raise           # a fault says what it kept; the folder stays reusable either way
        except Exception:
            # any other failure (a bug) before the first chunk leaves no folder either
            if created and not glob.glob(os.path.join(folder, "chunks", "*.npz")):
                shutil.rmtree(folder, ignore_errors=True)
            raise
    finally:
        _unlock(lock)


def _run(plan, folder, components, progress, stop_after, results, kept):
    cfg = plan.config
    todo = [(c, r) for c, r in plan.chunks if (c, r) not in kept]
    cases = plan.cases
    frames = {c.index: c.frames for c in cases}
    total = sum(frames[c] * len(r) for c, r in todo)
    done = 0
    bar = _Progress(total, cfg.runtime.progress if progress is None else progress, len(cases),
                    log=os.path.join(folder, "run.log"), kept=lambda: len(kept) + done)
    kernel = [next(iter(kept.values()))["kernel"]] if kept else []
    code = code_fingerprint()
    # an auto run's threads, in this process (dask workers have their own)
    gov = (governor(int(cases[0].config.runtime.threads))
           if todo and cases[0].follow_load and cfg.runtime.distributed is None else None)
    if gov is not None:
        gov.frames.clear()    # it outlives a run (a notebook runs many): count this one's
    t_start = time.perf_counter()
    try:
        dist = cfg.runtime.distributed
        if dist is None or not todo:
            for case, reals in todo:
                bar.describe(f"case {case + 1}/{len(cases)}")
                arrays = _chunk_task(cases[case], reals, plan.fingerprint, components,
                                     progress=lambda k, n=len(reals): bar(k * n))
                _save_chunk(folder, case, reals, arrays, kernel, len(kept) + done, code)
                done += 1
                if stop_after is not None and done >= stop_after:
                    return None, None
        else:
            finished = _dask.chunks(dict(dist), cases, todo, plan.fingerprint, components,
                                    folder, kept=lambda: len(kept) + done)
            with contextlib.closing(finished):
                for case, reals, arrays in finished:
                    _save_chunk(folder, case, reals, arrays, kernel, len(kept) + done, code)
                    bar(frames[case] * len(reals))
                    done += 1
                    if stop_after is not None and done >= stop_after:
                        return None, None      # closing ``finished`` cancels the rest
    finally:
        bar.close()
    elapsed = time.perf_counter() - t_start
    parts, records = _load_verified(folder, plan)
    ds = results.assemble(plan, parts)
    # One kernel per dataset (_check_chunks, _save_chunk): the one every chunk records.
    ds.attrs["rls_kernel"] = "; ".join(sorted({r["kernel"] for r in records.values()}))
    ds.attrs["rls_kernel_compiler"] = "; ".join(sorted({r["compiler"] for r in records.values()
                                                        if r["compiler"]}))
    ds.attrs["mkl_cbwr"] = mkl_mode()       # the same in every chunk: code_fingerprint has it
    # an auto run resumed on a busier host may have chunks of another thread count: say so
    counts = sorted({int(r.get("threads", plan.threads)) for r in records.values()})
    if len(counts) > 1:
        ds.attrs["threads"] = "; ".join(map(str, counts))
    # what the plan warned about travels with the numbers
    ds.attrs["warnings"] = "\n".join(plan.warnings)
    # Wall time varies run to run, so it goes to run.log, not into the (reproducible) dataset.
    path = os.path.join(folder, f"{cfg.name}.nc")
    try:
        results.write_dataset(ds, path)
    except (OSError, RuntimeError) as exc:   # netCDF4 reports a full disk as RuntimeError
        raise write_failure(exc, f"the dataset {path}", f"all {len(parts)} chunk(s) kept in "
                            f"{folder}/chunks", folder, "rerun the same command: it "
                            "assembles them without recomputing") from None
    ran = f"ran {len(todo)} chunk(s) in {elapsed:.1f} s"
    if gov is not None:
        # which counts the auto run took as the host's load changed: wall-time facts, kept
        # out of the (reproducible) dataset like the time itself
        ran += f" on {gov.summary()} of the realisation-frames"
    _log(os.path.join(folder, "run.log"), ran,
         f"the dataset {path} is complete", "rerun the same command: it recomputes nothing")
    return ds, path


def _log(path, text, kept, then):
    """Append a time-stamped line to ``run.log``; a refused write is one line
    (:func:`~mcengine.errors.write_failure`) saying what is kept."""
    try:
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} {text}\n")
    except OSError as exc:
        raise write_failure(exc, path, kept, os.path.dirname(path), then) from None
