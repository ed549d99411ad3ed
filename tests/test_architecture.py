"""The shape of the house: data flow plan -> engine -> results, typed sections, a picklable plan."""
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


def _imports(module: str) -> set:
    """The mcengine top-level modules ``module`` imports, at any depth of its code (lazy
    imports inside functions count: they are dependencies all the same)."""
    with open(os.path.join(PACKAGE, f"{module}.py"), encoding="utf-8") as fh:
        tree = ast.parse(fh.read())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                out.add(node.module.split(".")[0])
            else:
                out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("mcengine."):
            out.add(node.module.split(".")[1])
    return out


@pytest.mark.parametrize("module,forbidden", [
    # the plan is built before anything runs: it knows the physics, never the runners
    ("plan", {"engine", "ensemble", "results", "api", "cli", "runner_cli", "plots"}),
    # the frame loop takes a case plan and returns arrays
    ("engine", {"plan", "ensemble", "results", "api", "cli", "runner_cli", "plots"}),
    # results take a plan and chunk arrays
    ("results", {"engine", "ensemble", "plan", "api", "cli", "runner_cli", "plots"}),
    ("config", {"engine", "ensemble", "results", "plan", "api", "cli", "runner_cli"}),
])
def test_data_flows_one_way(module, forbidden):
    assert not (_imports(module) & forbidden), _imports(module) & forbidden


def test_the_checker_sees_lazy_imports():
    """The import check above can fail: ensemble does import engine and results (lazily)."""
    assert {"engine", "results", "plan", "config"} <= _imports("ensemble")


def test_sections_are_typed_dataclasses_with_the_schema_keys():
    cfg = parse_config({"name": "t", "predictors": [{"name": "r", "kind": "rls"}],
                        "atmosphere": {"layers": [{"fraction": 1.0, "wind": {"speed": 3.0}}]}})
    for name, cls in SECTION_TYPES.items():
        sec = getattr(cfg, name)
        assert type(sec) is cls and dataclasses.is_dataclass(sec)
        assert [f.name for f in dataclasses.fields(sec)] == list(SCHEMA[name])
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
