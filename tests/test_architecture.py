"""The shape of the house: no import cycle anywhere in the package (function-level imports
included), function-level imports only where listed with a reason, a leaf schema, config
without physics and physics without config, data flow plan -> engine -> results, typed
sections, a picklable plan, and subpackage ``__all__`` lists that are what users call."""
import ast
import dataclasses
import os
import pickle

import numpy as np
import pytest

import mcengine
from mcengine.config import SCHEMA, SECTION_TYPES, Layer, parse_config
from mcengine.engine import run_chunk
from mcengine.plan import build_plan

PACKAGE = os.path.dirname(os.path.abspath(mcengine.__file__))
ROOT = os.path.dirname(PACKAGE)


def module_graph(package_dir: str):
    """The import graph of the package in ``package_dir``, read from its source with ``ast``.

    Returns
    -------
    modules : dict
        Dotted module name -> file path, for every ``*.py`` below ``package_dir``.
    edges : dict
        Module -> the package's modules it imports anywhere in its code (module level or inside
        a function). ``from pkg import name`` counts as importing ``pkg.name`` when that is a
        module, else ``pkg``; a module's own parent packages, which Python runs first, are not
        edges (every submodule would otherwise be in a cycle with an ``__init__`` that imports
        it).
    lazy : list of (module, line, imported)
        The import statements inside a function, ``imported`` the dotted name they import
        (for ``from x import y``: ``x``, or ``x.y`` when that is one of the package's modules).
    """
    base = os.path.dirname(os.path.abspath(package_dir))
    modules = {}
    for folder, _, files in os.walk(package_dir):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                parts = os.path.relpath(path, base)[:-3].split(os.sep)
                if parts[-1] == "__init__":
                    parts = parts[:-1]
                modules[".".join(parts)] = path

    def owner(name):          # the longest prefix of ``name`` that is one of the modules
        parts = name.split(".")
        while parts and ".".join(parts) not in modules:
            parts = parts[:-1]
        return ".".join(parts) or None

    edges = {m: set() for m in modules}
    lazy = []
    for mod, path in modules.items():
        with open(path, encoding="utf-8") as fh:
            tree = ast.parse(fh.read(), path)
        is_pkg = path.endswith("__init__.py")
        in_function = {id(node) for fn in ast.walk(tree)
                       if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef))
                       for node in ast.walk(fn)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    here = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    here = here[:len(here) - (node.level - 1)]
                    src = ".".join(here + ([node.module] if node.module else []))
                else:
                    src = node.module
                subs = [f"{src}.{a.name}" for a in node.names if f"{src}.{a.name}" in modules]
                names = subs + ([src] if len(subs) < len(node.names) else [])
            else:
                continue
            for name in names:
                target = owner(name)
                if target is not None and target != mod:
                    edges[mod].add(target)
                if id(node) in in_function:
                    lazy.append((mod, node.lineno, name))
    return modules, edges, lazy


def import_cycles(edges) -> list:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


MODULES, EDGES, LAZY = module_graph(PACKAGE)

#: Third-party modules that may be imported inside a function, and why: each is optional (a
#: run without it never needs it) or slow to import and needed by one path only.
LAZY_EXTERNAL = {
    "hcipy": "optional: only atmosphere.backend hcipy",
    "distributed": "optional: only runtime.distributed",
    "matplotlib": "optional for a run without figures, and slow to import",
    "netCDF4": "optional netCDF engine: only to read or write a .nc file",
    "xarray": "slow to import: mcengine.wind loads it only to read a netCDF wind file",
    "tqdm": "optional: the progress bar on a terminal",
    "fcntl": "POSIX only: file locks (a Windows import of the module must not fail)",
}

#: (module, imported) pairs of internal or otherwise unlisted function-level imports, and why.
LAZY_LISTED = {
    ("mcengine._reproducible", "torch"):
        "MKL_CBWR must be in the environment before torch loads MKL",
    ("mcengine._torch", "torch"):
        "the package's torch, imported on first use: planning a run (`mcengine validate`, "
        "tests/test_startup.py) needs no torch",
    ("mcengine.wind.artfima", "scipy.fft"):
        "scipy.fft's import is a fifth of `mcengine validate`'s time; only a night's or an "
        "ARTFIMA draw needs it",
    ("mcengine.wind.cli", "numpy"):
        "its add_commands builds part of `mcengine --help`, which loads no numerical library "
        "(tests/test_startup.py); numpy only when a wind command runs",
    ("mcengine.wind.artfima", "scipy"):
        "scipy.signal (an AR filter) and scipy.optimize (a fit) are slow to import; planning "
        "a run (`mcengine validate`, tests/test_startup.py) needs neither",
    ("mcengine.wind.artfima", "scipy.signal"):
        "scipy.signal.windows for a periodogram taper only; slow to import (as above)",
    ("mcengine.wind.direction", "scipy.signal"):
        "scipy.signal.lfilter for a wandering direction only; slow to import, and `mcengine "
        "validate` (tests/test_startup.py) plans a run without it",
    ("mcengine.turbulence.seeing", "scipy.signal"):
        "scipy.signal.lfilter for a changing r0 (atmosphere.r0_model) only; slow to import, "
        "and `mcengine validate` (tests/test_startup.py) plans a run without it",
    ("mcengine.runs.run", "mcengine.results"):
        "results imports xarray (slow); `mcengine validate` reaches runs.try_plugins, and "
        "only a run writes a dataset",
    ("mcengine.runs.store", "mcengine.results"):
        "a chunk's file mode (results.default_file_mode) when a run writes one; xarray is "
        "slow to import, and `mcengine validate` reaches runs.folder_state without it",
    ("mcengine.wind.measured", "scipy"):
        "scipy.signal filters a measured series only when its filter is asked for; slow to "
        "import, and `mcengine validate` reads wind files without it",
}

#: Modules whose function-level imports of the package itself are allowed, and why.
LAZY_MODULES = {
    "mcengine.cli": "the console script: `mcengine --help` builds its parser without "
                    "importing the runners and the physics",
    "mcengine.wind.cli": "its add_commands builds part of that parser (mcengine.cli)",
    "mcengine.turbulence.spectral": "its frames' products are compiled into the library the "
                                    "predictors' kernel module builds; importing the predictors "
                                    "package inside the turbulence package's own import would "
                                    "run the two into each other",
    "mcengine.turbulence.rotated": "its frames' products are the same compiled library's (as "
                                   "mcengine.turbulence.spectral)",
    "mcengine.runner_cli": "its add_commands builds the run/validate/report part of that "
                           "parser (mcengine.cli); the runners load when a command runs, and "
                           "`validate` loads no plotting or results code (tests/test_startup.py)",
}


def _lazy_reason(module, imported):
    if (module, imported) in LAZY_LISTED:
        return LAZY_LISTED[(module, imported)]
    top = imported.split(".")[0]
    if top == "mcengine":
        return LAZY_MODULES.get(module)
    return LAZY_EXTERNAL.get(top)


def _edges_of(module):
    return EDGES[module]


def _package(name):
    """``name`` and, when it is a package, its modules (the configuration is one)."""
    return [m for m in MODULES if m == name or m.startswith(name + ".")]


def test_the_package_has_no_import_cycle():
    assert import_cycles(EDGES) == []


def test_function_level_imports_are_only_the_listed_ones():
    unlisted = [f"{m}:{line} imports {name}" for m, line, name in LAZY
                if _lazy_reason(m, name) is None]
    assert not unlisted, "\n".join(unlisted)
    # every entry of the lists is still needed (a list that only grows hides what it allows)
    used = {(m, n) for m, _, n in LAZY}
    assert all(pair in used for pair in LAZY_LISTED)
    assert all(any(m == mod and n.startswith("mcengine") for m, n in used) for mod in LAZY_MODULES)
    assert all(any(n.split(".")[0] == top for _, n in used) for top in LAZY_EXTERNAL)


def test_the_checker_sees_a_cycle_and_a_function_level_import(tmp_path):
    """The checks above can fail: a synthetic package with a cycle closed by a function-level
    import, a function-level import of a third-party module, and a clean module."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("def f():\n    from .a import x\n    return x\n")
    (pkg / "sub" / "__init__.py").write_text("from .c import g\n")
    (pkg / "sub" / "c.py").write_text("import os\n\ndef g():\n    import json\n    return json\n")
    (pkg / "d.py").write_text("from .sub import c\nfrom .sub import g\n")
    modules, edges, lazy = module_graph(str(pkg))
    assert set(modules) == {"pkg", "pkg.a", "pkg.b", "pkg.sub", "pkg.sub.c", "pkg.d"}
    assert import_cycles(edges) == [["pkg.a", "pkg.b"]]
    assert sorted((m, n) for m, _, n in lazy) == [("pkg.b", "pkg.a"), ("pkg.sub.c", "json")]
    assert edges["pkg.d"] == {"pkg.sub.c", "pkg.sub"}
    (pkg / "b.py").write_text("def f():\n    return 1\n")
    assert import_cycles(module_graph(str(pkg))[1]) == []


def test_schema_and_registry_are_leaves():
    assert _edges_of("mcengine.schema") <= {"mcengine.errors"}
    assert _edges_of("mcengine.errors") == set()
    assert _edges_of("mcengine.registry") <= {"mcengine.schema", "mcengine.errors"}
    # the generated sections (mcengine.gen_sections) sit below config, beside the schema
    assert _edges_of("mcengine._sections") <= {"mcengine.schema"}


PHYSICS = ("mcengine.turbulence", "mcengine.wind", "mcengine.predictors")
RUNNERS = {"mcengine.config", "mcengine.plan", "mcengine.engine", "mcengine.smoke",
           "mcengine.runs", "mcengine.runs.store", "mcengine.runs.task", "mcengine.runs.dask",
           "mcengine.runs.run", "mcengine.results", "mcengine.api", "mcengine.cli",
           "mcengine.runner_cli", "mcengine.plots", "mcengine"} | set(_package("mcengine.config"))


def test_config_imports_no_physics():
    """The configuration (each of its modules) reaches the components through
    mcengine.registry only."""
    assert len(_package("mcengine.config")) > 1      # the package and its sections
    bad = {t for m in _package("mcengine.config") for t in _edges_of(m) if t.startswith(PHYSICS)}
    assert not bad, bad


def test_physics_imports_no_config_and_no_runner():
    bad = {}
    for mod in MODULES:
        if mod.startswith(PHYSICS):
            allowed = {"mcengine.results"} if mod == "mcengine.wind.cli" else set()
            hit = (_edges_of(mod) & RUNNERS) - allowed
            if hit:
                bad[mod] = hit
    assert not bad, bad


def test_built_in_keys_and_defaults_agree_with_the_schema():
    """What the components hold themselves, where the schema cannot be imported."""
    from mcengine.predictors import PredictorContext
    from mcengine.wind import NIGHT_PRESETS

    ctx = PredictorContext.__dataclass_fields__
    assert ctx["block"].default == SCHEMA["runtime"]["block"].default
    assert ctx["kernel"].default == SCHEMA["runtime"]["kernel"].default
    assert SCHEMA["wind"]["night"].choices == tuple(NIGHT_PRESETS)


def _imports(module: str) -> set:
    """The mcengine top-level modules ``module`` (and, for a package, its modules) imports,
    at any depth of its code."""
    return {t.split(".")[1] if "." in t else t for m in _package(f"mcengine.{module}")
            for t in EDGES[m]}


@pytest.mark.parametrize("module,forbidden", [
    # the plan is built before anything runs: it knows the physics, never the runners
    ("plan", {"engine", "smoke", "runs", "results", "api", "cli", "runner_cli", "plots"}),
    # the frame loop takes a case plan and returns arrays
    ("engine", {"plan", "smoke", "runs", "results", "api", "cli", "runner_cli", "plots"}),
    # results take a plan and chunk arrays
    ("results", {"engine", "smoke", "runs", "plan", "api", "cli", "runner_cli", "plots"}),
    ("config", {"engine", "smoke", "runs", "results", "plan", "api", "cli", "runner_cli"}),
    # --smoke shrinks a document: it knows the configuration and the plan, nothing that runs
    ("smoke", {"engine", "runs", "results", "api", "cli", "runner_cli", "plots"}),
    # the chunk store keeps chunks; it runs none (the task does) and schedules none
    ("runs.store", {"engine", "api", "cli", "runner_cli", "plots"}),
])
def test_data_flows_one_way(module, forbidden):
    assert not (_imports(module) & forbidden), _imports(module) & forbidden


def test_the_checker_sees_the_imports():
    """The import check above can fail: the run does import engine, results and the plan."""
    assert {"engine", "results", "plan", "runs"} <= _imports("runs.run")
    assert {"config", "plan"} <= _imports("smoke")


def test_runs_are_split_by_job():
    """The store knows no scheduler, the task no folder layout beyond the record, dask no
    folder at all; only the run ties them together."""
    within = {m: {t for t in EDGES[m] if t.startswith("mcengine.runs.")}
              for m in MODULES if m.startswith("mcengine.runs.")}
    assert within == {"mcengine.runs.store": set(),
                      "mcengine.runs.task": {"mcengine.runs.store"},
                      "mcengine.runs.dask": {"mcengine.runs.task"},
                      "mcengine.runs.run": {"mcengine.runs.store", "mcengine.runs.task",
                                            "mcengine.runs.dask"}}


def test_sections_are_typed_dataclasses_with_the_schema_keys():
    cfg = parse_config({"name": "t", "predictors": [{"name": "r", "kind": "rls"}],
                        "atmosphere": {"layers": [{"fraction": 1.0, "wind": {"speed": 3.0}}]}})
    for name, cls in SECTION_TYPES.items():
        sec = getattr(cfg, name)
        assert type(sec) is cls and dataclasses.is_dataclass(sec)
        # the wind and atmosphere sections also hold the keys a plugin declares, in ``extra``
        extra = ["extra"] if name in ("wind", "atmosphere") else []
        assert [f.name for f in dataclasses.fields(sec)] == list(SCHEMA[name]) + extra
        assert not hasattr(sec, "__getitem__")      # no dict-like access any more
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(sec, next(iter(SCHEMA[name])), None)
    with pytest.raises(AttributeError):
        cfg.system.nn                                # a typo is an error, not a default
    layer = cfg.atmosphere.layers[0]
    assert isinstance(layer, Layer) and layer.wind.speed == 3.0 and layer.wind.model == "constant"
    with pytest.raises(AttributeError):
        cfg.predictors[0].forgetting                 # parameters are in .params only
    assert cfg.predictors[0].params["forgetting"] == 1.0


def test_case_plan_pickles_and_runs_the_same():
    """What a dask worker gets: the pickled CasePlan, run there without re-parsing."""
    doc = {"name": "p", "system": {"n": 8},
           "wind": {"model": "artfima", "duration": 0.05},
           "ensemble": {"realisations": 2, "seed": 4},
           "predictors": [{"name": "rls", "kind": "rls", "spatial": 3, "temporal": 2,
                           "forgetting": 0.99},
                          {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 2,
                           "speed_step": 1.0}],
           "analysis": {"window": [0.002, 0.05]},  # the RLS start-up outlasts this run
           "runtime": {"threads": 1}}
    plan = build_plan(parse_config(doc))
    back = pickle.loads(pickle.dumps(plan))
    assert back.fingerprint == plan.fingerprint and back.cases[0].tables == plan.cases[0].tables
    a = run_chunk(plan.cases[0], [0, 1])
    b = run_chunk(back.cases[0], [0, 1])
    np.testing.assert_array_equal(a["residual_rms"], b["residual_rms"])
    assert np.isfinite(a["residual_rms"][:, :, 2:]).all()


@pytest.mark.parametrize("name", ["mcengine.predictors", "mcengine.wind", "mcengine.turbulence"])
def test_subpackage_all_is_what_users_call(name):
    """Every name a subpackage exports exists and says what it is (a docstring); the
    predictors' names are each documented in docs/predictors.md, and nothing of the
    building blocks (solvers, pattern classes, tap blocks) is among them."""
    mod = __import__(name, fromlist=["__all__"])
    assert len(set(mod.__all__)) == len(mod.__all__)
    for item in mod.__all__:
        obj = getattr(mod, item)
        if callable(obj):
            assert (obj.__doc__ or "").strip(), f"{name}.{item} has no docstring"
    if name == "mcengine.predictors":
        with open(os.path.join(ROOT, "docs", "predictors.md"), encoding="utf-8") as fh:
            doc = fh.read()
        assert [n for n in mod.__all__ if f"`{n}`" not in doc] == []
        assert not {"solve_psd", "PatternClasses", "tap_block", "regressor_block",
                    "pattern_index", "FrameHistory"} & set(mod.__all__)
        from mcengine.predictors.analytic import PatternClasses, solve_psd  # noqa: F401
        from mcengine.predictors.regressors import tap_block  # noqa: F401


def test_a_component_given_a_partial_mapping_names_the_missing_key():
    """Components take validated sections (or every key they read): the schema's defaults
    live in mcengine.config, which they do not import."""
    from mcengine.config import ConfigError
    from mcengine.wind import wind_series

    with pytest.raises(ConfigError, match=r"^wind\.speed: required key is missing"):
        wind_series({"model": "constant"}, 1000.0, 10, [(0, 0, 0)])
    full = {k: f.default for k, f in SCHEMA["wind"].items()}
    assert float(wind_series(full, 1000.0, 3, [(0, 0, 0)])[0, 0]) == full["speed"]
