"""The ``mcengine`` command line.

Subcommands: ``validate FILE``, ``plan FILE``, ``run FILE``, ``report DIR``,
``wind fit FILE``, ``wind simulate``. Bad input prints one line, ``mcengine: error: ...``, and
exits with 2. ``validate`` and ``plan`` build the same run plan as ``run``
(:func:`mcengine.plan.build_plan`), so they refuse whatever ``run`` would refuse.

Process-wide settings belong to this entry point, not to the library: the matplotlib backend
(Agg, no display needed) and the allocator tuning of :mod:`mcengine._alloc` (``run``).
"""
from __future__ import annotations

import argparse
import os
import sys

from .errors import InputError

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
    from .plan import print_warnings
    from .runner_cli import load_plan

    _, plan = load_plan(args)
    print_warnings(plan)
    print(plan.describe())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mcengine", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("validate", help="check an experiment YAML file")
    p.add_argument("file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key")
    p.add_argument("--smoke", action="store_true", help="check the --smoke version")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("plan", help="print an experiment's run plan: cases, frames, chunks, "
                                    "estimated peak memory and wall time")
    p.add_argument("file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key")
    p.add_argument("--smoke", action="store_true", help="plan the --smoke version")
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


def main(argv=None) -> int:
    # figures are files here; an explicit MPLBACKEND of the user's still wins
    os.environ.setdefault("MPLBACKEND", "Agg")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"mcengine: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mcengine: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
