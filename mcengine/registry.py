"""Registries: name -> component, one per model family, built-ins and plugins alike.

A leaf (it imports :mod:`mcengine.schema` and :mod:`mcengine.errors` only). Components
register into a :class:`Registry` when their module is imported; the configuration and the
plan look a name up here and never import the components themselves: a registry imports its
family's built-in package (by name, :attr:`Registry.providers`) on the first look-up, the way
xarray finds its own backends through the same mechanism as external ones.

Every family takes plugins the same way: :func:`resolve` finds the class behind a name — a
registered name, a ``module:Class`` path, or an entry point of the family's group
(``mcengine.predictors``, ``mcengine.wind_models``, ``mcengine.direction_models``,
``mcengine.screens``) — and
:func:`declared_parameters` gives its keys as :class:`~mcengine.schema.Field` declarations
(each class's ``parameters``). :func:`resolve_kind` is :func:`resolve` for predictor kinds.
"""
from __future__ import annotations

import dataclasses
import difflib
import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import os
import sys
from typing import Iterator, Mapping

from .errors import InputError
from .schema import Field

__all__ = ["Registry", "BuiltinParameters", "predictor_kinds", "wind_models", "direction_models",
           "screen_backends", "SCREEN_DECLARATIONS",
           "ENTRY_POINT_GROUP", "PluginError", "resolve", "resolve_kind", "builtin_names",
           "declared_parameters", "register_class", "is_plugin", "plugin_identity",
           "plugin_identities", "entry_point_kinds", "plugin_search_dir", "is_named_plugin"]


class Registry(Mapping):
    """Name -> component of one family, in registration order.

    Parameters
    ----------
    family : str
        What the entries are, for messages ("predictor kind").
    providers : tuple of str
        Modules that register the built-in entries when imported; imported (by name) on the
        first look-up, so whoever looks up never imports them itself.
    """

    def __init__(self, family: str, providers: tuple = (), group: str | None = None,
                 check=None):
        self.family = family
        self.providers = tuple(providers)
        #: the entry-point group through which installed packages add entries by name
        self.group = group
        #: ``check(cls, what) -> cls``: refuses a plugin class that cannot serve the family
        self.check = check
        #: name -> component; filled by :meth:`register`
        self.entries: dict = {}
        self._loaded = False

    def register(self, name: str, component):
        """Add ``component`` under ``name`` (a later registration of a name replaces it)."""
        self.entries[name] = component
        return component

    def load(self) -> "Registry":
        """Import the providers once (a provider importing itself meanwhile is fine)."""
        if not self._loaded:
            self._loaded = True
            try:
                for module in self.providers:
                    importlib.import_module(module)
            except BaseException:
                self._loaded = False
                raise
        return self

    def __getitem__(self, name):
        return self.load().entries[name]

    def __iter__(self) -> Iterator:
        return iter(self.load().entries)

    def __len__(self) -> int:
        return len(self.load().entries)

    def __repr__(self):
        return f"Registry({self.family!r}, {list(self.entries)})"


class BuiltinParameters(Mapping):
    """Built-in kind -> its declared parameters (:func:`declared_parameters`), a read-only
    view of a registry's entries that come from mcengine itself, in registration order."""

    def __init__(self, kinds: Registry):
        self._kinds = kinds

    def _builtins(self) -> dict:
        return {k: c for k, c in self._kinds.items() if not is_plugin(c)}

    def __getitem__(self, kind):
        return declared_parameters(self._builtins()[kind])

    def __iter__(self) -> Iterator:
        return iter(self._builtins())

    def __len__(self) -> int:
        return len(self._builtins())


#: The entry-point group through which installed packages register predictor kinds by name.
ENTRY_POINT_GROUP = "mcengine.predictors"


class PluginError(InputError):
    """A plugin that cannot be imported, built or run, in one line naming it."""


def _check_fields(cls, what, common=(), field="mcengine.schema.Field"):
    params = declared_parameters(cls)
    if not isinstance(params, dict) or not all(isinstance(f, Field) for f in params.values()):
        raise PluginError(f"expected {what}.parameters to be a dict of {field}, got {params!r}")
    clash = set(common) & set(params)
    if clash:
        raise PluginError(f"expected {what}.parameters to leave out the common keys, got "
                          f"{', '.join(sorted(clash))}")
    return cls


def _check_class(cls, what):
    if not isinstance(cls, type):
        raise PluginError(f"expected {what} to be a class, got {type(cls).__name__} {cls!r}")
    if not callable(getattr(cls, "step_block", None)):    # Predictor subclasses have it
        raise PluginError(f"expected {what} to be a mcengine.predictors.Predictor subclass or "
                          f"a class with step_block(M, wind_speed), got {cls.__name__}")
    return _check_fields(cls, what, ("name", "kind", "spatial", "temporal"),
                         "mcengine.predictors.Field")


def _check_series_class(base):
    """The check of a wind family: a class with ``series`` whose keys are Fields that leave
    the section's own keys (``model``, ``duration``, ``direction_model``, ``direction``) alone."""
    def check(cls, what):
        if not isinstance(cls, type):
            raise PluginError(f"expected {what} to be a class, got {type(cls).__name__} {cls!r}")
        if not callable(getattr(cls, "series", None)):
            raise PluginError(f"expected {what} to be a {base} subclass or a class with "
                              f"series(...), got {cls.__name__}")
        return _check_fields(cls, what, ("model", "duration", "direction_model", "direction"))
    return check


#: Predictor kinds: ``kind -> Predictor subclass``; the built-ins register from
#: :mod:`mcengine.predictors` (``@register("rls")``).
predictor_kinds = Registry("predictor kind", ("mcengine.predictors",), ENTRY_POINT_GROUP,
                           _check_class)
PREDICTORS = predictor_kinds.entries

#: Wind-speed models (``wind.model``): name -> :class:`mcengine.wind.models.WindModel`
#: subclass; the built-ins register from :mod:`mcengine.wind.models`.
wind_models = Registry("wind model", ("mcengine.wind.models",), "mcengine.wind_models",
                       _check_series_class("mcengine.wind.WindModel"))

#: Wind-direction models (``wind.direction_model``): name ->
#: :class:`mcengine.wind.direction.DirectionModel` subclass, from :mod:`mcengine.wind.direction`.
direction_models = Registry("direction model", ("mcengine.wind.direction",),
                            "mcengine.direction_models",
                            _check_series_class("mcengine.wind.DirectionModel"))


#: What a screen generator class declares, besides ``steps`` and ``reset``.
SCREEN_DECLARATIONS = ("can_boil", "can_turn", "exact_for", "memory")


def _check_screen_class(cls, what):
    """A screen generator plugin: a class with ``steps`` and ``reset`` that declares what the
    plan asks of it (:data:`SCREEN_DECLARATIONS`) and whose ``parameters`` are Fields (the
    configuration refuses one that clashes with a key of the ``atmosphere`` section)."""
    if not isinstance(cls, type):
        raise PluginError(f"expected {what} to be a class, got {type(cls).__name__} {cls!r}")
    missing = [a for a in ("steps", "reset", "exact_for", "memory")
               if not callable(getattr(cls, a, None))]
    missing += [a for a in ("can_boil", "can_turn")
                if not isinstance(getattr(cls, a, None), bool)]
    if missing:
        raise PluginError(f"expected {what} to be a screen generator (steps, reset and the "
                          f"declarations {', '.join(SCREEN_DECLARATIONS)}; docs/extending.md), "
                          f"got {cls.__name__} without {', '.join(missing)}")
    return _check_fields(cls, what)


#: Screen generators (``atmosphere.backend``): backend name -> its generators in order of
#: preference (:class:`mcengine.turbulence.screens.ScreenBackend`), from
#: :mod:`mcengine.turbulence.screens`; a plugin backend is one generator class.
screen_backends = Registry("screen backend", ("mcengine.turbulence.screens",),
                           "mcengine.screens", _check_screen_class)


def builtin_names(family: Registry) -> tuple:
    """The names of a family's entries that come from mcengine itself, in registration order."""
    return tuple(k for k, c in family.items() if not is_plugin(c))


#: classes handed over from Python (``mcengine.run(predictors=[MyClass])``): kind -> class.
#: Looked up before anything is imported, so a class defined in a notebook cell or a function
#: is found under its ``module:qualname`` without being importable.
_CLASSES: dict = {}


def register_class(cls) -> str:
    """Make a class usable as a kind in this process; return its kind, ``'module:qualname'``.

    Built-in classes return their registered kind name (``rls``) instead.
    """
    if not isinstance(cls, type):
        raise PluginError(f"expected a predictor class, got {cls!r}")
    if predictor_kinds.load().entries.get(getattr(cls, "kind", None)) is cls:
        return cls.kind
    kind = f"{cls.__module__}:{cls.__qualname__}"
    _CLASSES[kind] = cls
    return kind


def entry_point_kinds(group: str = ENTRY_POINT_GROUP) -> dict:
    """Names registered by installed packages in ``group``: name ->
    ``importlib.metadata.EntryPoint``."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=group)}


def _first_line(exc) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _import_module(module, search_dir):
    """``import module``; failing that, load ``<search_dir>/<module>.py`` (a file beside the
    YAML) under that name."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        top = module.split(".")[0]
        if exc.name not in (module, top) or search_dir is None:
            raise
        path = os.path.join(search_dir, *module.split(".")) + ".py"
        if not os.path.isfile(path):
            raise
        spec = importlib.util.spec_from_file_location(module, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[module] = mod
        try:
            spec.loader.exec_module(mod)
        except BaseException:
            del sys.modules[module]
            raise
        return mod


def plugin_search_dir(source: str | None) -> str | None:
    """Where a ``module:Class`` kind's ``module.py`` may lie for an experiment read from
    ``source``: that file's folder (None for a document built in memory)."""
    if not source or source.startswith("<"):
        return None
    return os.path.dirname(os.path.abspath(source))


def is_named_plugin(family: Registry, name) -> bool:
    """Whether ``name`` asks for a plugin of ``family``: a ``module:Class`` path or an installed
    entry point's name (not a registered name)."""
    if not isinstance(name, str) or name in family:
        return False
    return ":" in name or (family.group is not None and name in entry_point_kinds(family.group))


def resolve(family: Registry, name: str, search_dir: str | None = None):
    """The class behind a name of ``family``.

    Parameters
    ----------
    family : Registry
        :data:`predictor_kinds`, :data:`wind_models`, :data:`direction_models` or
        :data:`screen_backends`.
    name : str
        A registered name (``rls``, ``artfima``), a ``'module:Class'`` path (``module``
        importable, or a ``module.py`` in ``search_dir``), or the name of an entry point in
        the family's group of an installed package.
    search_dir : str, optional
        Where files named by ``module:Class`` may lie (the experiment file's folder).

    Returns
    -------
    type

    Raises
    ------
    PluginError
        One line (without the key path) saying what could not be found or imported.
    """
    if name in family:
        return family[name]
    check = family.check or (lambda cls, what: cls)
    if ":" in name:
        module, _, qualname = name.partition(":")
        if not module or not qualname:
            raise PluginError(f"expected 'module:Class', got {name!r}")
        try:
            obj = _import_module(module, search_dir)
        except Exception as exc:  # noqa: BLE001 - any failure of user code is its own line
            raise PluginError(f"cannot import module {module!r} of {name!r} "
                              f"({_first_line(exc)})") from None
        for part in qualname.split("."):
            nxt = getattr(obj, part, None)
            if nxt is None:
                names = [n for n in dir(obj) if not n.startswith("_")]
                near = difflib.get_close_matches(part, names, n=1, cutoff=0.5)
                hint = f"; did you mean '{module}:{near[0]}'?" if near else ""
                raise PluginError(f"module {module!r} has no class {qualname!r}{hint}")
            obj = nxt
        return check(obj, name)
    eps = entry_point_kinds(family.group) if family.group else {}
    if name in eps:
        try:
            cls = eps[name].load()
        except Exception as exc:  # noqa: BLE001
            raise PluginError(f"cannot load the plugin {name!r} registered as "
                              f"{eps[name].value!r} ({_first_line(exc)})") from None
        return check(cls, f"plugin {name!r} ({eps[name].value})")
    known = sorted(family) + sorted(eps)
    near = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
    hint = f"; did you mean '{near[0]}'?" if near else ""
    raise PluginError(f"expected one of {', '.join(known)}, a 'module:Class' path or an "
                      f"installed plugin's name, got {name!r}{hint}")


def resolve_kind(kind: str, search_dir: str | None = None):
    """The class behind a predictor kind: :func:`resolve` on :data:`predictor_kinds`, after
    the classes handed over from Python (:func:`register_class`)."""
    if kind not in predictor_kinds and kind in _CLASSES:
        return _CLASSES[kind]
    return resolve(predictor_kinds, kind, search_dir)


def declared_parameters(cls) -> dict:
    """The parameters a predictor class declares: name -> :class:`~mcengine.schema.Field`.

    The nearest class in the MRO that declares ``parameters`` decides; the built-in kinds'
    declarations are on their classes too (so ``rls`` and its ``module:Class`` path validate
    alike, and a subclass of a built-in inherits its keys).
    Keys a class names in ``time_parameters`` come back marked ``time_like`` (in s), as if
    their Fields said so.
    """
    params = getattr(cls, "parameters", {})
    timed = getattr(cls, "time_parameters", ())
    if not timed or not isinstance(params, dict):
        return params
    return {k: dataclasses.replace(f, unit=f.unit or "s", time_like=True)
            if k in timed and isinstance(f, Field) else f for k, f in params.items()}


def is_plugin(cls) -> bool:
    """Whether a class comes from outside the mcengine package."""
    return not (cls.__module__ == "mcengine" or cls.__module__.startswith("mcengine."))


def plugin_identity(cls) -> dict:
    """What identifies a plugin's code for the resume fingerprint.

    Returns
    -------
    dict
        ``class`` ('module:qualname'), ``version`` (the class's ``version``, else its module's
        ``__version__``, else its distribution's version, else null) and ``source`` (SHA-256
        prefix of the module file, or of the class's source when there is no file).
    """
    module = sys.modules.get(cls.__module__)
    version = getattr(cls, "version", None) or getattr(module, "__version__", None)
    if version is None:
        top = cls.__module__.split(".")[0]
        try:
            dists = importlib.metadata.packages_distributions().get(top) or []
            version = importlib.metadata.version(dists[0]) if dists else None
        except Exception:  # noqa: BLE001 - no metadata: no version
            version = None
    h = hashlib.sha256()
    try:
        with open(inspect.getsourcefile(cls), "rb") as fh:
            h.update(fh.read())
    except (TypeError, OSError):
        try:
            h.update(inspect.getsource(cls).encode())
        except (TypeError, OSError):
            h.update(cls.__qualname__.encode())   # no source anywhere: the name is all
    return {"class": f"{cls.__module__}:{cls.__qualname__}",
            "version": None if version is None else str(version),
            "source": h.hexdigest()[:16]}


def plugin_identities(cfg) -> dict:
    """Predictor name -> ``{class, version, source}`` of every plugin (non-mcengine) kind,
    ``<wind key>.model=<name>`` (``.direction_model=``) -> the same of every wind plugin, and
    ``atmosphere.backend=<name>`` -> the same of a screen generator plugin.

    Part of the fingerprint (:func:`mcengine.config.numbers_doc`): the package's own source is
    in :func:`mcengine.runs.code_fingerprint`, a plugin's is not, so editing or upgrading a plugin refuses a
    resume like a changed key.
    """
    out = {}
    where = plugin_search_dir(cfg.source)
    for p in cfg.predictors:
        cls = resolve_kind(p.kind, where)
        if is_plugin(cls):
            out[p.name] = plugin_identity(cls)
    winds = [("wind", cfg.wind)] + [(f"atmosphere.layers[{i}].wind", l.wind)
                                    for i, l in enumerate(cfg.atmosphere.layers or ())]
    for key, wind in winds:       # wind-model plugins, keyed by where they are named
        for field, family in (("model", wind_models), ("direction_model", direction_models)):
            names = getattr(wind, field)
            for name in names if isinstance(names, tuple) else (names,):
                if name not in family:
                    out[f"{key}.{field}={name}"] = plugin_identity(resolve(family, name, where))
    backend = cfg.atmosphere.backend
    if backend not in screen_backends:       # a screen generator plugin
        out[f"atmosphere.backend={backend}"] = plugin_identity(
            resolve(screen_backends, backend, where))
    return out
