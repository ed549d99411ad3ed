"""The vocabulary every configuration key is declared in: :class:`Field`, its value checks,
:class:`FrozenMap` and :class:`ConfigError`.

A leaf: it imports nothing of mcengine but :mod:`mcengine.errors`, so the configuration
(:mod:`mcengine.config`) and every component (predictors declaring their parameters, wind and
turbulence models reading a validated section) can use it without importing each other.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import difflib
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from .errors import InputError

__all__ = ["ConfigError", "Field", "FrozenMap", "MISSING", "positive", "nonnegative",
           "check_scalar", "check_value", "check_entry", "fail", "unknown_key", "format_value",
           "section_key", "sweep_values"]


class ConfigError(InputError):
    """A configuration problem, worded as one line: ``key.path: expected ..., got ...``."""


#: A Field's default when the key is required.
MISSING = object()
_MISSING = MISSING


class FrozenMap(Mapping):
    """An immutable, hashable, picklable mapping (``MappingProxyType`` does not pickle, and a
    run plan travels to dask workers)."""

    __slots__ = ("_data",)

    def __init__(self, data=()):
        object.__setattr__(self, "_data", dict(data))

    def __getitem__(self, key):
        return self._data[key]

    def __iter__(self):
        return iter(self._data)

    def __len__(self):
        return len(self._data)

    def __setattr__(self, key, value):
        raise dataclasses.FrozenInstanceError("FrozenMap is immutable")

    def __reduce__(self):
        return (FrozenMap, (self._data,))

    def __hash__(self):
        return hash(tuple(sorted((str(k), repr(v)) for k, v in self._data.items())))

    def __repr__(self):
        return f"FrozenMap({self._data!r})"


@dataclass(frozen=True)
class Field:
    """Declaration of one configuration key.

    Parameters
    ----------
    kind : str
        ``int``, ``float``, ``str``, ``bool``, ``choice``, ``floats`` (list of numbers),
        ``pairs`` (list of [int, int]), ``any`` (validated by ``check``) or ``date`` (a date or
        string label, e.g. a night).
    default : object
        Value when the key is absent; ``_MISSING`` makes it required.
    expected : str
        Phrase used in error messages ("a positive number of metres").
    low, high : float, optional
        Inclusive bounds (``low_open``/``high_open`` make them strict).
    choices : tuple of str, optional
        Allowed values for ``choice`` (and for ``date``, when given).
    sweep : bool
        Whether a list here is a sweep axis.
    nullable : bool
        Whether ``null`` is accepted.
    check : callable, optional
        Extra check ``check(value, path)`` raising :class:`ConfigError`; returns the value.
    unit : str
        The value's unit (``s``, ``m``, ``m/s``, ``Hz``, ``deg``, ``GiB``, ``frames``, ...);
        empty for a plain number, a name or a flag.
    time_like : bool or None
        True for a time within the run (a moment, a length or an interval, in s): ``--smoke``
        shortens the run and scales it by the same factor, so the run keeps its shape. False
        for a time that is not one (an offset into a recorded night). None: not a time. Every
        key in seconds says which (``tests/test_config.py`` walks the schema).
    doc : str
        One sentence saying what the key does (``docs/configuration.md``).
    """

    kind: str
    default: Any = _MISSING
    expected: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple = ()
    sweep: bool = False
    nullable: bool = False
    check: Callable | None = None
    unit: str = ""
    time_like: bool | None = None
    doc: str = ""


def positive(expected, default=MISSING, **kw) -> Field:
    """A float key that must be > 0."""
    return Field("float", default, expected, low=0.0, low_open=True, **kw)


def nonnegative(expected, default=MISSING, **kw) -> Field:
    """A float key that must be >= 0."""
    return Field("float", default, expected, low=0.0, **kw)


_pos, _nonneg = positive, nonnegative


def _fmt(value):
    if isinstance(value, str):
        return repr(value)
    return repr(value) if not isinstance(value, float) else f"{value:g}"


def _fail(path, expected, value):
    raise ConfigError(f"{path}: expected {expected}, got {_fmt(value)}")


def _unknown(path, key, allowed):
    near = difflib.get_close_matches(str(key), [str(a) for a in allowed], n=1, cutoff=0.5)
    if not near:
        near = difflib.get_close_matches(str(key).lower(), [str(a).lower() for a in allowed],
                                         n=1, cutoff=0.5)
        near = [a for a in allowed if str(a).lower() in near][:1]
    hint = f"; did you mean '{near[0]}'?" if near else f"; valid keys: {', '.join(sorted(allowed))}"
    where = f"{path}.{key}" if path else str(key)
    raise ConfigError(f"{where}: unknown key{hint}")


def _known(entry, path, allowed):
    """Refuse the first key of the mapping ``entry`` that is not in ``allowed``
    (:func:`_unknown`: one line, with the nearest valid key)."""
    for key in entry:
        if key not in allowed:
            _unknown(path, key, allowed)


def _scalar(f: Field, value, path):
    """Validate one scalar value against its Field; return the normalised value."""
    if value is None:
        if f.nullable:
            return None
        _fail(path, f.expected, value)
    kind = f.kind
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                _fail(path, f.expected, value)
    elif kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(path, f.expected, value)
        value = float(value)
        if not math.isfinite(value):
            _fail(path, f.expected, value)
    elif kind == "str":
        if not isinstance(value, str) or not value:
            _fail(path, f.expected, value)
    elif kind == "bool":
        if not isinstance(value, bool):
            _fail(path, f.expected, value)
    elif kind == "choice":
        if not isinstance(value, str) or value not in f.choices:
            _fail(path, f.expected, value)
    elif kind == "date":
        if isinstance(value, (_dt.date, _dt.datetime)):
            value = value.isoformat()[:10]
        if not isinstance(value, str) or not value:
            _fail(path, f.expected, value)
        if f.choices and value not in f.choices:
            _fail(path, f.expected, value)
    elif kind == "floats":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in value):
            _fail(path, f.expected, value)
        value = tuple(float(v) for v in value)
    elif kind == "pairs":
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(p, (list, tuple)) and len(p) == 2
                and all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in p)
                for p in value):
            _fail(path, f.expected, value)
        value = tuple((int(p[0]), int(p[1])) for p in value)
    elif kind == "any":
        pass
    else:  # pragma: no cover - schema bug
        raise AssertionError(kind)
    if kind in ("int", "float"):
        if f.low is not None and (value < f.low or (f.low_open and value == f.low)):
            _fail(path, f.expected, value)
        if f.high is not None and (value > f.high or (f.high_open and value == f.high)):
            _fail(path, f.expected, value)
    if f.check is not None:
        value = f.check(value, path)
    return value


def _value(f: Field, value, path, sweeps, sweep_path):
    """Validate a value that may be a sweep list; record sweeps as (path, values)."""
    is_list = isinstance(value, (list, tuple)) and f.kind not in ("floats", "pairs", "any")
    if is_list:
        if not f.sweep:
            _fail(path, f.expected + " (this key cannot be swept)", value)
        vals = sweep_values(value, path, f.expected, lambda v, p: _scalar(f, v, p))
        sweeps.append((sweep_path, vals))
        return vals
    return _scalar(f, value, path)


def sweep_values(value, path, expected, check) -> tuple:
    """The values of a sweep list, each validated by ``check(value, path)``: a non-empty list
    of distinct values, or a one-line ConfigError naming ``path``."""
    if len(value) == 0:
        _fail(path, expected + " or a non-empty list to sweep", value)
    vals = tuple(check(v, f"{path}[{i}]") for i, v in enumerate(value))
    if len(set(vals)) != len(vals):
        _fail(path, "a list of distinct values to sweep", list(value))
    return vals


def _entry_values(entry, spec, path, sweeps, where):
    """Validate a section or predictor entry against its keys' Fields; defaults filled in.

    ``path`` prefixes error messages (``system``, ``predictors[2]``); ``where`` prefixes the
    sweep paths (``("system",)``, ``("predictors", 2)``).
    """
    _known(entry, path, spec)
    values = {}
    for key, f in spec.items():
        if key in entry:
            values[key] = _value(f, entry[key], f"{path}.{key}", sweeps, (*where, key))
        elif f.default is _MISSING:
            raise ConfigError(f"{path}.{key}: required key is missing ({f.expected})")
        else:
            values[key] = f.default
    return values


#: public names of the checks (config keeps its private ones)
format_value, fail, unknown_key = _fmt, _fail, _unknown
check_scalar, check_value, check_entry = _scalar, _value, _entry_values


def section_key(section, name: str, key: str):
    """``key`` of a validated ``name`` section (a typed section's attribute), or of a plain
    mapping that holds every key read (a component never fills in schema defaults itself:
    :mod:`mcengine.config` owns them)."""
    if isinstance(section, Mapping):
        if key not in section:
            raise ConfigError(f"{name}.{key}: required key is missing (give the validated "
                              f"section, e.g. parse_config(doc).{name}, or every key)")
        return section[key]
    return getattr(section, key)
