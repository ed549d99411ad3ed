"""The ``mcengine`` command line.

Subcommands: ``validate FILE``, ``run FILE``, ``report DIR``, ``wind fit FILE``,
``wind simulate``. Bad input prints one line, ``mcengine: error: ...``, and exits with 2.
"""
from __future__ import annotations

import argparse
import sys

from .errors import InputError

__all__ = ["main", "build_parser"]


def _cmd_validate(args):
    from .config import load_config

    cfg = load_config(args.file, args.set or ())
    cases = cfg.cases()
    dims = ", ".join(f"{s.name}={list(s.values)}" for s in cfg.sweeps) or "no sweep"
    print(f"{args.file}: valid ({len(cases)} case(s): {dims}; "
          f"{len(cfg.predictors)} predictor(s): {', '.join(p.name for p in cfg.predictors)})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mcengine", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("validate", help="check an experiment YAML file")
    p.add_argument("file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key")
    p.set_defaults(func=_cmd_validate)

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
