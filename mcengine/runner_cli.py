"""``mcengine run FILE`` and ``mcengine report DIR`` (registered by :mod:`mcengine.cli`).

``run`` validates everything it can before it creates the output folder, so bad input exits
with status 2 and one line, leaving nothing behind. ``--smoke`` shrinks the run through the
same code path (see :func:`mcengine.smoke.smoke_doc`).
"""
from __future__ import annotations

import glob
import os
import time

from .errors import InputError, write_failure

__all__ = ["add_commands", "cmd_run", "cmd_report", "load_plan"]


def add_commands(subparsers) -> None:
    """Add the ``run`` and ``report`` subcommands to an argparse subparsers object."""
    p = subparsers.add_parser("run", help="run an experiment YAML file into a dataset, "
                                          "figures and a summary")
    p.add_argument("file", help="experiment YAML file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a key, e.g. --set ensemble.realisations=2 (repeatable)")
    p.add_argument("--smoke", action="store_true",
                   help="shrink the run (points, frames, realisations) to seconds")
    p.add_argument("--out", metavar="DIR", help="output folder (default outputs.dir, else "
                                               "outputs/<name>)")
    p.add_argument("--wait", action="store_true",
                   help="if another run holds the output folder, wait for it instead of "
                        "refusing")
    p.set_defaults(func=cmd_run)
    r = subparsers.add_parser("report", help="rebuild figures and summary.md from a dataset")
    r.add_argument("dir", help="a run's output folder (or its .nc file)")
    r.set_defaults(func=cmd_report)


def _load(args):
    from .config import ConfigError, load_config, parse_config
    from .smoke import smoke_doc

    cfg = load_config(args.file, args.set or ())
    if args.smoke:
        try:
            cfg = parse_config(smoke_doc(cfg), source=cfg.source)
        except ConfigError as exc:
            raise ConfigError(f"{os.path.basename(args.file)} (--smoke): {exc}") from None
    return cfg


def load_plan(args, plugins: bool = True):
    """``(cfg, plan)`` for ``validate``/``plan``/``run`` arguments (file, --set, --smoke);
    with ``plugins``, every plugin predictor is tried first (:func:`mcengine.runs.try_plugins`;
    ``run`` leaves that to :func:`~mcengine.runs.run_experiment`)."""
    from .runs import try_plugins
    from .plan import build_plan

    cfg = _load(args)
    plan = build_plan(cfg)
    if plugins:
        try_plugins(plan)
    return cfg, plan


def cmd_run(args) -> int:
    """Run an experiment; print where the dataset, figures and summary went."""
    from ._alloc import keep_freed_memory
    from .runs import run_experiment
    from .plots import make_report

    t0 = time.perf_counter()
    keep_freed_memory()
    cfg, plan = load_plan(args, plugins=False)
    ds, path = run_experiment(plan, args.out or None, wait=getattr(args, "wait", False))
    folder = os.path.dirname(path)
    try:
        paths = make_report(ds, folder)
    except OSError as exc:
        raise write_failure(exc, f"the report into {folder}", f"the dataset {path} is "
                            f"complete", folder, f"run 'mcengine report {folder}'") from None
    print(f"{cfg.name}: wrote {path} and {', '.join(os.path.basename(p) for p in paths)} "
          f"in {time.perf_counter() - t0:.1f} s")
    return 0


def _find_dataset(target: str) -> str:
    if os.path.isfile(target) and target.endswith(".nc"):
        return target
    if not os.path.isdir(target):
        why = "not a .nc file" if os.path.exists(target) else "no such folder"
        raise InputError(f"report: expected a run folder or a .nc file, got '{target}' "
                         f"({why})")
    found = [p for p in sorted(glob.glob(os.path.join(target, "*.nc")))
             if not os.path.basename(p).startswith(".tmp-")]
    if not found:
        raise InputError(f"report: expected a results dataset (*.nc) in '{target}', found none")
    name = os.path.basename(os.path.normpath(target)) + ".nc"
    for p in found:
        if os.path.basename(p) == name:
            return p
    return found[0]


#: what summarise() and make_report() read from a dataset
_REPORT_NEEDS = {"variables": ("residual_rms", "noise_rms", "wind_speed", "time", "realisation",
                               "predictor", "predictor_kind", "spatial_order",
                               "temporal_order"),
                 "attributes": ("experiment", "config", "loop_rate_hz", "delay_frames")}


def _check_report_input(ds, path) -> None:
    """Refuse (one line) a dataset that lacks what the report reads."""
    have = {"variables": ds.variables, "attributes": ds.attrs}
    missing = [f"{kind} {', '.join(n for n in names if n not in have[kind])}"
               for kind, names in _REPORT_NEEDS.items()
               if any(n not in have[kind] for n in names)]
    if missing:
        raise InputError(f"report: '{path}' is not a complete mcengine results dataset (it "
                         f"lacks the {'; '.join(missing)})")
    if ds.sizes.get("time", 0) == 0 or ds.sizes.get("realisation", 0) == 0:
        raise InputError(f"report: '{path}' holds no frames or no realisations")


def cmd_report(args) -> int:
    """Rebuild the figures and ``summary.md`` from a dataset."""
    from .plots import make_report
    from .results import open_dataset

    path = _find_dataset(args.dir)
    try:
        ds = open_dataset(path)
    except InputError as exc:
        raise InputError(f"report: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - any unreadable file is bad input here
        raise InputError(f"report: cannot read '{path}' as a results dataset ({exc})") from None
    _check_report_input(ds, path)
    from .results import summarise

    # summaries are derived from residual_rms: recompute them with this version's code
    paths = make_report(summarise(ds), os.path.dirname(os.path.abspath(path)))
    print(f"report: wrote {', '.join(paths)}")
    return 0
