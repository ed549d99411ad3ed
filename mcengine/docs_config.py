"""``docs/configuration.md``: every key of an experiment YAML file, written from the schema.

The reference is the schema itself (:data:`~mcengine.config.SCHEMA`, the layers' and the
predictors' keys, each built-in kind's ``parameters``) rendered as tables: key, type, default,
unit, allowed values and the Field's ``doc`` sentence. ``python -m mcengine.docs_config``
rewrites the file; ``tests/test_docs_config.py`` fails when the checked-in file is not what
:func:`render` gives, so it cannot fall behind the schema.
"""
from __future__ import annotations

import os
import sys

from .config import (BOILING_KEYS, LAYER_KEYS, PREDICTOR_COMMON, PREDICTOR_KINDS,
                     R0_MODEL_KEYS, SCHEMA, TOP_KEYS, _MISSING)
from .predictors.base import PREDICTORS, declared_parameters

__all__ = ["render", "main", "DEFAULT_PATH"]

#: The checked-in reference, relative to the repository root.
DEFAULT_PATH = os.path.join("docs", "configuration.md")

_TYPES = {"int": "integer", "float": "number", "str": "string", "bool": "true/false",
          "choice": "string", "floats": "list of numbers", "pairs": "list of [row, column]",
          "date": "night preset", "any": "see allowed"}

_INTRO = """\
# Configuration reference

Every key of an experiment YAML file. Generated from the schema (`mcengine.config`: `SCHEMA`,
`LAYER_KEYS`, `R0_MODEL_KEYS`, `PREDICTOR_COMMON` and each built-in kind's parameters) by
`python -m mcengine.docs_config`; do not edit by hand (`tests/test_docs_config.py` checks that
it is current). Run `mcengine validate FILE` to check a file against it, `mcengine plan FILE`
to see what it resolves to.

- *default* `required` means the key must be given; `null` is YAML's null.
- *type* "…, sweepable": a list of values there is a sweep axis (one case per value, the
  cases the product of all axes).
- *time-like* keys (times within the run, in s) are scaled with the run by `--smoke`, so a
  shortened run keeps its shape.
- Relative `wind.file` paths are relative to the experiment file; `outputs.dir` and `--out`
  to the current folder. `--set key.path=value` overrides any key (`predictors[2].forgetting=0.99`).
"""


def _default(f) -> str:
    value = f.default
    if value is _MISSING:
        return "required"
    return _yaml(value)


def _yaml(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if isinstance(value, str):
        return value if value else '""'
    return str(value)


def _num(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _allowed(f) -> str:
    """Choices, a numeric range, or the Field's own phrase."""
    if f.kind == "choice":
        return ", ".join(f"`{c}`" for c in f.choices)
    if f.kind == "bool":
        return "`true`, `false`"
    if f.kind in ("int", "float") and (f.low is not None or f.high is not None):
        lo = "(−∞" if f.low is None else ("(" if f.low_open else "[") + _num(f.low)
        hi = "∞)" if f.high is None else _num(f.high) + (")" if f.high_open else "]")
        if f.high is None and not f.low_open and f.kind == "int":
            return f"≥ {_num(f.low)}"
        if f.high is None and f.low == 0 and f.low_open:
            return "> 0"
        if f.high is None and f.low == 0:
            return "≥ 0"
        return f"{lo}, {hi}"
    if f.kind == "float":
        return "any number"
    return f.expected


def _type(f) -> str:
    text = _TYPES[f.kind]
    if f.nullable:
        text += " or null"
    if f.sweep:
        text += ", sweepable"
    return text


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _table(spec, prefix: str) -> list:
    lines = ["| key | type | default | unit | allowed | description |",
             "|---|---|---|---|---|---|"]
    for key, f in spec.items():
        doc = f.doc + (" Time-like." if f.time_like else "")
        cells = [f"`{prefix}{key}`", _type(f), f"`{_default(f)}`", f.unit or "",
                 _allowed(f), doc]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return lines


def _first_line(cls) -> str:
    doc = (cls.__doc__ or "").strip().splitlines()
    return doc[0].replace("``", "`") if doc else ""


def render() -> str:
    """The text of ``docs/configuration.md`` for this version's schema."""

    out = [_INTRO, "## The document", ""]
    out += _table(TOP_KEYS, "")
    out += ["", "Sections: " + ", ".join(f"[`{s}`](#{s})" for s in SCHEMA)
            + ", each a mapping; a section left out takes its defaults.", ""]
    for sec, spec in SCHEMA.items():
        out += [f"## {sec}", ""]
        out += _table(spec, f"{sec}.")
        out.append("")
        if sec == "atmosphere":
            out += ["### atmosphere.layers[]", "",
                    "Each entry of `atmosphere.layers` (r0 stays the total: layer l has "
                    "r0 · fraction_l^(−3/5)):", ""]
            out += _table(LAYER_KEYS, "")
            out += ["", "`wind` takes any key of the [`wind`](#wind) section, e.g. "
                    "`{model: constant, speed: 20.0, direction: 120.0}`.", ""]
            out += ["### atmosphere.boiling", "",
                    "`atmosphere.boiling` and a layer's `boiling` (null: frozen flow; "
                    "docs/physics.md, \"Boiling\"):", ""]
            out += _table(BOILING_KEYS, "")
            out.append("")
            out += ["### atmosphere.r0_model", "",
                    "Both keys are required (no site's seeing is a default; docs/physics.md, "
                    "\"Seeing that changes\", cites typical values); atmosphere.r0 is then "
                    "the median of r0(t):", ""]
            out += _table(R0_MODEL_KEYS, "")
            out.append("")
    out += ["## predictors", "",
            "`predictors` is a list; each entry has the common keys and its kind's own. "
            "Plugins (`kind: \"module:Class\"` or an installed plugin's name) declare theirs "
            "on the class (`docs/predictors.md`).", "", "### Common keys", ""]
    out += _table(PREDICTOR_COMMON, "")
    out.append("")
    for kind in PREDICTOR_KINDS:
        cls = PREDICTORS[kind]
        out += [f"### kind `{kind}`", "", _first_line(cls), ""]
        out += _table(declared_parameters(cls), "")
        out.append("")
    text = "\n".join(out).rstrip("\n") + "\n"
    return text


def write_generated(text_of, default_path, argv=None) -> int:
    """Write ``text_of()`` to the path in ``argv`` (default ``default_path``): the command of
    each generated, checked-in file (this reference, ``mcengine/_sections.py``)."""
    argv = sys.argv[1:] if argv is None else argv
    path = argv[0] if argv else default_path
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text_of())
    print(f"wrote {path}")
    return 0


def main(argv=None) -> int:
    """Write :func:`render` to the path given (default :data:`DEFAULT_PATH`)."""
    return write_generated(render, DEFAULT_PATH, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
