"""A run parses and validates its document once: the cases of a sweep and the configuration
each case runs with are made from the validated values, and equal what parsing their own
documents would give."""
import argparse
import copy

import pytest
import yaml

import mcengine.config as config
from _engine_fakes import FakeComponents
from mcengine.config import _plain, load_config, parse_config
from mcengine.plan import build_plan
from mcengine.runner_cli import load_plan
from mcengine.runs import run_experiment

SWEPT = {"name": "swept", "system": {"n": 6, "delay": 2, "noise_ratio": [0.02, 0.05]},
         "atmosphere": {"L0": [24.0, 80.0]},
         "wind": {"model": "constant", "speed": 8.0, "duration": 0.03},
         "ensemble": {"realisations": 2, "seed": 1, "chunk": 1},
         "predictors": [{"name": "classical", "kind": "classical", "spatial": 1,
                         "temporal": 1, "train": 0.005},
                        {"name": "ideal", "kind": "ideal", "spatial": 1, "temporal": 1,
                         "speed_step": 1.0},
                        {"name": "rls", "kind": "rls", "spatial": 1, "temporal": 1,
                         "forgetting": [0.99, 0.999]}],
         "analysis": {"window": [0.005, 0.03]},
         "runtime": {"threads": 1, "progress": False}}


@pytest.fixture
def validations(monkeypatch):
    """How many documents have been validated: ``parse_config`` validates the predictor list
    of each exactly once, wherever it is called from."""
    count = [0]
    real = config._predictors

    def counting(*a, **k):
        count[0] += 1
        return real(*a, **k)
    monkeypatch.setattr(config, "_predictors", counting)
    return count


def test_a_run_validates_its_document_once(tmp_path, validations):
    cfg = parse_config(SWEPT)
    plan = build_plan(cfg)
    assert len(plan.cases) == 8
    ds, _ = run_experiment(plan, str(tmp_path / "run"), components=FakeComponents())
    assert {"noise_ratio", "L0", "rls.forgetting"} <= set(ds.dims)
    assert validations[0] == 1


@pytest.mark.parametrize("smoke,expected", [(False, 1), (True, 2)])
def test_the_command_line_validates_the_file_once(tmp_path, validations, smoke, expected):
    """``validate``/``plan``/``run`` read the file (and, with --smoke, its smoke form) once."""
    path = tmp_path / "swept.yaml"
    path.write_text(yaml.safe_dump(SWEPT))
    cfg, plan = load_plan(argparse.Namespace(file=str(path), set=[], smoke=smoke))
    assert len(plan.cases) == 8
    assert validations[0] == expected


@pytest.mark.parametrize("smoke,expected", [(False, 1), (True, 2)])
def test_mcengine_run_validates_the_file_once(tmp_path, validations, smoke, expected):
    import mcengine

    path = tmp_path / "swept.yaml"
    path.write_text(yaml.safe_dump(SWEPT))
    ds = mcengine.run(path, components=FakeComponents(), smoke=smoke)
    assert {"noise_ratio", "L0", "rls.forgetting"} <= set(ds.dims)
    assert validations[0] == expected


def _parsed_case(cfg, case):
    """A case as parsing its own document gives it (what ``cases()`` did before)."""
    doc = copy.deepcopy(_plain(cfg.raw))
    for sweep in cfg.sweeps:
        node = doc
        for key in sweep.path[:-1]:
            node = node[key]
        node[sweep.path[-1]] = case.coords[sweep.name]
    return parse_config(doc, cfg.source)


@pytest.mark.parametrize("source,overrides", [
    ("swept", ()), ("experiments/paper/table2.yaml", ()),
    ("experiments/beyond/layers.yaml", ["atmosphere.L0=[24, 80]", "atmosphere.r0=[0.1, 0.15]"])])
def test_cases_and_run_configs_equal_their_parsed_documents(source, overrides):
    cfg = parse_config(SWEPT) if source == "swept" else load_config(source, overrides)
    cases = cfg.cases()
    assert len(cases) >= 4
    for case in cases:
        parsed = _parsed_case(cfg, case) if cfg.sweeps else cfg
        assert case.config == parsed and repr(case.config) == repr(parsed)
    if source == "swept":
        for cp in build_plan(cfg).cases:
            parsed = parse_config(yaml.safe_load(cp.doc), cfg.source)
            assert cp.config == parsed and repr(cp.config) == repr(parsed)


def test_a_sweep_beside_a_given_noise_rms_makes_its_cases():
    """Re-parsing each case's document (every key written out) read noise_rms beside the
    filled-in noise_ratio as both given, and refused every sweep of such an experiment."""
    doc = {**SWEPT, "system": {"n": 6, "delay": 2, "noise_rms": 0.1}}
    cfg = parse_config(doc)
    assert [c.config.system.noise_rms for c in cfg.cases()] == [0.1] * 4
    assert [c.coords["L0"] for c in cfg.cases()] == [24.0, 24.0, 80.0, 80.0]


def test_a_case_still_gets_the_checks_that_join_keys(monkeypatch):
    """A case's values go through the joined checks again (what a case alone would refuse)."""
    seen = []
    real = config._joined_checks

    def spy(name, description, sections, *a):
        seen.append(sections["atmosphere"]["L0"])
        return real(name, description, sections, *a)
    monkeypatch.setattr(config, "_joined_checks", spy)
    parse_config(SWEPT).cases()
    assert seen[0] == (24.0, 80.0) and sorted(set(seen[1:])) == [24.0, 80.0]
