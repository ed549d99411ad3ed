"""Reading an experiment document: YAML 1.2 numbers, ``--set`` overrides and input paths.

:func:`yaml_load` parses YAML with YAML 1.2 numbers, :func:`apply_overrides` applies
``key.path=value`` items to a raw document, and :func:`resolve_paths` joins the relative input
paths (:data:`PATH_KEYS`) to the experiment file's folder. No key is validated here
(:func:`mcengine.config.parse_config` does that).
"""
from __future__ import annotations

import copy
import os
import re
from typing import Mapping

import yaml

from ..schema import ConfigError

__all__ = ["yaml_load", "apply_overrides", "resolve_paths", "PATH_KEYS"]


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 numbers: ``1e9``, ``4e-4``, ``.5`` are floats.

    PyYAML follows YAML 1.1, whose float pattern needs a dot and a signed exponent, so
    ``1e9`` would be the string ``'1e9'``.
    """


_Loader.yaml_implicit_resolvers = {k: list(v) for k, v in
                                   yaml.SafeLoader.yaml_implicit_resolvers.items()}
for _first in list(_Loader.yaml_implicit_resolvers):
    _Loader.yaml_implicit_resolvers[_first] = [
        (tag, rx) for tag, rx in _Loader.yaml_implicit_resolvers[_first]
        if tag != "tag:yaml.org,2002:float"]
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:\.[0-9]+|[0-9][0-9_]*(?:\.[0-9_]*)?)(?:[eE][-+]?[0-9]+)?
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def yaml_load(text):
    """Parse YAML text with YAML 1.2 numbers (see :class:`_Loader`)."""
    return yaml.load(text, Loader=_Loader)


def _parse_override(item):
    """``key.path=value`` -> (path parts, value); list indices as ``[2]`` or ``.2``."""
    if "=" not in item:
        raise ConfigError(f"--set: expected key.path=value (e.g. predictors.2.forgetting=0.99 "
                          f"or predictors[2].forgetting=0.99), got {item!r}")
    key, text = item.split("=", 1)
    parts = []
    for token in key.strip().split("."):
        if token.isdigit() and parts:
            parts.append(int(token))
            continue
        m = re.fullmatch(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)", token)
        if not m:
            raise ConfigError(f"--set {item}: expected a key path of names and list indices "
                              f"(predictors.2.forgetting or predictors[2].forgetting), "
                              f"got {key.strip()!r}")
        parts.append(m.group(1))
        parts.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    try:
        value = yaml_load(text)
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"--set {item}: expected a YAML value after '=', got invalid YAML "
                          f"{text!r} ({problem})") from None
    return parts, value


def apply_overrides(doc, overrides):
    """Apply ``key.path=value`` overrides (values parsed as YAML) to a raw document copy.

    ``predictors[1].forgetting=0.99`` and ``predictors.1.forgetting=0.99`` index lists;
    ``atmosphere.L0=[24, 80]`` makes a sweep. Values follow YAML 1.2 (``1e9`` is a float).
    """
    doc = copy.deepcopy(dict(doc)) if doc is not None else {}
    for item in overrides:
        parts, value = _parse_override(item)
        node = doc
        for i, key in enumerate(parts[:-1]):
            nxt = parts[i + 1]
            if isinstance(key, int):
                if not isinstance(node, list) or key >= len(node):
                    raise ConfigError(f"--set {item}: index [{key}] is out of range")
                node = node[key]
                continue
            if not isinstance(node, dict):
                raise ConfigError(f"--set {item}: {key!r} is not inside a mapping")
            if key not in node or node[key] is None:
                node[key] = [] if isinstance(nxt, int) else {}
            node = node[key]
        last = parts[-1]
        if isinstance(last, int):
            if not isinstance(node, list) or last >= len(node):
                raise ConfigError(f"--set {item}: index [{last}] is out of range")
        elif not isinstance(node, dict):
            raise ConfigError(f"--set {item}: {parts[-2]!r} is not a mapping")
        node[last] = value
    return doc


#: Keys holding input file paths; relative ones in a YAML file resolve against its folder
#: (and each ``atmosphere.layers[i].wind.file``).
PATH_KEYS = (("wind", "file"),)


def _joined(value, folder):
    value = os.path.expanduser(value)
    return value if not value or os.path.isabs(value) else \
        os.path.normpath(os.path.join(folder, value))


def resolve_paths(doc, folder):
    """A copy of ``doc`` with the relative input paths (:data:`PATH_KEYS`) joined to ``folder``.

    Output locations (``outputs.dir``) stay relative to the current folder, like ``--out``.
    """
    if not isinstance(doc, Mapping):
        return doc
    doc = copy.deepcopy(dict(doc))
    for sec, key in PATH_KEYS:
        node = doc.get(sec)
        if isinstance(node, Mapping) and isinstance(node.get(key), str):
            node = dict(node)
            node[key] = _joined(node[key], folder)
            doc[sec] = node
    atm = doc.get("atmosphere")
    if isinstance(atm, Mapping) and isinstance(atm.get("layers"), list):
        for layer in atm["layers"]:
            wind = layer.get("wind") if isinstance(layer, dict) else None
            if isinstance(wind, dict) and isinstance(wind.get("file"), str):
                wind["file"] = _joined(wind["file"], folder)
    return doc

