"""The ``mcengine`` command line.

Subcommands: ``validate FILE``, ``plan FILE``, ``run FILE``, ``report DIR``,
``wind fit FILE``, ``wind simulate``. Bad input prints one line, ``mcengine: error: ...``, and
exits with 2; ``validate`` and ``plan`` build the same run plan as ``run``
(:func:`mcengine.plan.build_plan`), so they refuse whatever ``run`` would refuse. A fault
during a run (disk full, a lost worker, a cluster that did not start) prints one such line naming
what failed, what was kept and what to do, and exits with 1 — with 2 when the output folder
refuses a write (its permissions, a read-only mount), the user's to fix as at the start
(``--debug`` adds the traceback). SIGINT and
SIGTERM print ``mcengine: interrupted`` and exit with 130; finished checkpoints are kept.
Warnings print as one line each, ``mcengine: warning: ...``.

Process-wide settings belong to this entry point, not to the library: the matplotlib backend
(Agg, no display needed) and the allocator tuning of :mod:`mcengine._alloc` (``run``).
"""
from __future__ import annotations

import argparse
import contextlib
import errno
import os
import signal
import sys
import traceback
import warnings

from .errors import DENIED, InputError, RunError

__all__ = ["main", "build_parser"]


def _cmd_validate(args):
    from .plan import print_warnings
    from .runner_cli import load_plan

    cfg, plan = load_plan(args)
    print_warnings(plan)
    dims = ", ".join(f"{s.name}={list(s.values)}" for s in cfg.sweeps) or "no sweep"
    print(f"{args.file}: valid ({len(plan.cases)} case(s): {dims}; "
          f"{len(cfg.predictors)} predictor(s): {', '.join(p.name for p in cfg.predictors)}; "
          f"{len(plan.chunks)} chunk(s), ~{_short(plan)})")
    return 0


def _short(plan):
    from .plan import format_bytes

    last = plan.describe().splitlines()[-1]
    return f"{format_bytes(plan.peak)} peak, {last.rsplit('wall time ~', 1)[-1]}"


def _cmd_plan(args):
    from .runs import folder_state
    from .plan import print_warnings
    from .runner_cli import load_plan

    _, plan = load_plan(args)
    print_warnings(plan)
    # the folder run would write, and whether it would resume, start afresh or refuse it
    state = folder_state(plan, args.out or None)
    print(plan.describe())
    print(f"  output folder {state}")
    return 0


DESCRIPTION = ("Monte-Carlo engine for adaptive-optics wavefront prediction under time-variant "
               "turbulence: run experiment YAML files into labelled netCDF datasets, figures "
               "and a summary; fit and simulate wind-speed series.")
EPILOG = ("Bad input prints one line 'mcengine: error: ...' and exits with status 2. "
          "Start with: mcengine run experiments/quickstart.yaml")


def _version() -> str:
    from . import __version__
    return f"mcengine {__version__}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mcengine", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=_version())
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback behind an error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("validate", help="check an experiment YAML file",
                       description="Check an experiment YAML file without running it.")
    p.add_argument("file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key")
    p.add_argument("--smoke", action="store_true", help="check the --smoke version")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("plan", help="print an experiment's run plan: cases, frames, chunks, "
                                    "estimated peak memory and wall time")
    p.add_argument("file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key")
    p.add_argument("--smoke", action="store_true", help="plan the --smoke version")
    p.add_argument("--out", metavar="DIR", help="the output folder run would use (default "
                                               "outputs.dir, else outputs/<name>): show it "
                                               "and what run would resume from it")
    p.set_defaults(func=_cmd_plan)

    # Each subsystem registers its own subcommands; absent ones are simply not offered.
    for module in ("mcengine.runner_cli", "mcengine.wind.cli"):
        try:
            mod = __import__(module, fromlist=["add_commands"])
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        mod.add_commands(sub)
    return parser


#: errors of the file system that are the machine's state, not a bug: one line
_DISK = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EIO)


def _one_line_warning(message, category, filename, lineno, line=None):
    """``mcengine: warning: ...``: no source line, no file name, no class. A formatwarning
    hook, so whoever records warnings (``warnings.catch_warnings(record=True)``) still does."""
    text = " ".join(str(message).split())
    text = text[len("mcengine: "):] if text.startswith("mcengine: ") else text
    return f"mcengine: warning: {text}\n"


@contextlib.contextmanager
def _cli_warnings():
    """Warnings as one line while a command runs; the previous format is restored after."""
    old = warnings.formatwarning
    warnings.formatwarning = _one_line_warning
    try:
        yield
    finally:
        warnings.formatwarning = old


def _terminate(signum, frame):
    raise KeyboardInterrupt          # SIGTERM ends a run the way Ctrl-C does


def main(argv=None) -> int:
    # figures are files here; an explicit MPLBACKEND of the user's still wins
    os.environ.setdefault("MPLBACKEND", "Agg")
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = getattr(args, "debug", False)
    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _terminate)
    except ValueError:               # not the main thread: leave signals alone
        pass
    try:
        with _cli_warnings():
            return int(args.func(args) or 0)
    except InputError as exc:
        _report(exc, debug)
        return 2
    except RunError as exc:
        _report(exc, debug)
        return exc.status
    except MemoryError as exc:
        _report(f"out of memory ({exc or 'an allocation failed'}); lower "
                f"ensemble.chunk or the run's size", debug)
        return 1
    except OSError as exc:
        if exc.errno not in _DISK + DENIED:
            raise
        where = f" on '{exc.filename}'" if exc.filename else ""
        if exc.errno in DENIED:
            # the user's to fix (permissions, a read-only mount): exit 2 as for bad input
            _report(f"{exc.strerror}{where}; check that you may write there", debug)
            return 2
        _report(f"{exc.strerror}{where}", debug)
        return 1
    except KeyboardInterrupt:
        print("mcengine: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _report(exc, debug) -> None:
    if debug and isinstance(exc, BaseException):
        traceback.print_exception(exc)
    print(f"mcengine: error: {exc}", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
