"""``mcengine/_sections.py``: the typed configuration sections, written from the schema.

One plain frozen dataclass per section of :data:`~mcengine.config.SCHEMA`, its fields the
section's keys in schema order, so editors and type checkers see them (a class made at import
time is invisible to both). ``python -m mcengine.gen_sections`` rewrites the file;
``tests/test_gen_sections.py`` fails when the checked-in file is not what :func:`render`
gives, so it cannot fall behind the schema.
"""
from __future__ import annotations

import os
import sys
import textwrap

from .config import SCHEMA
from .docs_config import write_generated
from .schema import MISSING

__all__ = ["SECTIONS", "render", "main", "DEFAULT_PATH"]

#: The checked-in module, relative to the repository root.
DEFAULT_PATH = os.path.join("mcengine", "_sections.py")

#: section -> (class name, the docstring's first line); the wind and atmosphere sections also
#: hold a plugin's keys (``extra``: a wind model's, a screen generator's).
SECTIONS = {
    "system": ("SystemSection", "The validated ``system`` section: grid, timing and noise."),
    "atmosphere": ("AtmosphereSection",
                   "The validated ``atmosphere`` section: turbulence and its generator."),
    "wind": ("WindSection", "The validated ``wind`` section: the speed and direction model."),
    "ensemble": ("EnsembleSection",
                 "The validated ``ensemble`` section: realisations, seed, chunk."),
    "analysis": ("AnalysisSection", "The validated ``analysis`` section: window and reference."),
    "outputs": ("OutputsSection",
                "The validated ``outputs`` section: folder, probes, snapshots."),
    "runtime": ("RuntimeSection",
                "The validated ``runtime`` section: device, dtype, threads, kernel, memory."),
}
#: section -> an example of a plugin's key read as an attribute, for the docstring
_WITH_EXTRA = {"atmosphere": "atmosphere.scale", "wind": "wind.gust_period"}

#: Field kind -> the attribute's type (a swept key holds a tuple of these until
#: ``ExperimentConfig.cases`` yields its scalar cases).
_TYPES = {"int": "int", "float": "float", "str": "str", "bool": "bool", "choice": "str",
          "floats": "tuple[float, ...]", "pairs": "tuple[tuple[int, int], ...]", "date": "str",
          "any": "Any"}

_WIDTH = 99

_HEADER = '''\
"""The typed sections of a validated experiment: one frozen dataclass per schema section.

Generated from :data:`mcengine.config.SCHEMA` by ``python -m mcengine.gen_sections``; do not
edit by hand (``tests/test_gen_sections.py`` fails when this file is not what the schema
generates). :mod:`mcengine.config` re-exports the classes. No schema key has a default here:
the validator fills every one from the schema, the one place defaults live.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .schema import FrozenMap

__all__ = [
{names}]
'''

_EXTRA = '''\
    #: the keys a plugin model declares, not in the schema (read as attributes all the same)
    extra: FrozenMap = FrozenMap()

    def __getattr__(self, key):
        if key.startswith("__") or key == "extra":    # unpickling looks before extra is set
            raise AttributeError(key)
        extra = self.__dict__.get("extra") or {}
        if key in extra:
            return extra[key]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {key!r}")
'''

_HASH = '''\
    def __hash__(self):
        # hashed by the values' repr: a few values are lists of pairs or mappings
        return hash(("{section}", repr(self)))
'''


def _type(f) -> str:
    return _TYPES[f.kind] + (" | None" if f.nullable and f.kind != "any" else "")


def _doc_type(f) -> str:
    return _TYPES[f.kind] + (" or None" if f.nullable else "")


def _attribute(key, f) -> list:
    default = "" if f.default is MISSING else f" (default {f.default!r})"
    text = textwrap.wrap(f"{f.expected}{default}.", _WIDTH - 8, break_long_words=False,
                         break_on_hyphens=False)
    return [f"    {key} : {_doc_type(f)}"] + [f"        {line}" for line in text]


def _class(section: str) -> str:
    name, summary = SECTIONS[section]
    spec = SCHEMA[section]
    doc = [f'    """{summary}', "", "    Attributes", "    ----------"]
    for key, f in spec.items():
        doc += _attribute(key, f)
    if section in _WITH_EXTRA:
        doc += ["    extra : FrozenMap", "        The keys a plugin model declares (also "
                f"attributes: ``{_WITH_EXTRA[section]}``)."]
    if any("\\" in line or '"""' in line for line in doc[1:]):
        # a schema phrase or default that would end or escape the docstring
        raise RuntimeError(f"{section}: a backslash or triple quote in a docstring line")
    lines = ["", "", "@dataclass(frozen=True)", f"class {name}:", *doc, '    """', "",
             f'    __section__ = "{section}"', ""]
    lines += [f"    {key}: {_type(f)}" for key, f in spec.items()]
    body = "\n".join(lines) + "\n"
    if section in _WITH_EXTRA:
        body += _EXTRA
    return body + "\n" + _HASH.format(section=section)


def render() -> str:
    """The text of ``mcengine/_sections.py`` for this version's schema."""
    unknown = set(SCHEMA) ^ set(SECTIONS)
    if unknown:
        raise RuntimeError(f"sections without a class or classes without a section: "
                           f"{sorted(unknown)} (mcengine.gen_sections.SECTIONS)")
    names = "".join(f'    "{name}",\n' for name, _ in SECTIONS.values())
    text = _HEADER.format(names=names) + "".join(_class(s) for s in SCHEMA)
    return text


def main(argv=None) -> int:
    """Write :func:`render` to the path given (default :data:`DEFAULT_PATH`)."""
    return write_generated(render, DEFAULT_PATH, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
