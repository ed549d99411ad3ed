"""docs/configuration.md is the schema's reference: current, complete, linked from the README."""
import os

from mcengine.docs_config import render

ROOT = os.path.join(os.path.dirname(__file__), os.pardir)


def _read(*parts):
    with open(os.path.join(ROOT, *parts), encoding="utf-8") as fh:
        return fh.read()


def test_checked_in_reference_is_current():
    assert _read("docs", "configuration.md") == render(), \
        "docs/configuration.md is stale: run python -m mcengine.docs_config"


def test_every_key_has_one_sentence_and_appears():
    from mcengine.config import LAYER_KEYS, PREDICTOR_COMMON, PREDICTOR_KINDS, SCHEMA, TOP_KEYS
    from mcengine.predictors import PREDICTORS, declared_parameters

    text = render()
    specs = [("", TOP_KEYS), ("", LAYER_KEYS), ("", PREDICTOR_COMMON)]
    specs += [(f"{sec}.", spec) for sec, spec in SCHEMA.items()]
    specs += [("", declared_parameters(PREDICTORS[kind])) for kind in PREDICTOR_KINDS]
    missing = []
    for prefix, spec in specs:
        for key, f in spec.items():
            if not (len(f.doc) > 10 and f.doc.endswith(".")):
                missing.append(f"{prefix}{key}")
            assert f"| `{prefix}{key}` |" in text
    assert not missing, f"keys without a one-sentence doc: {missing}"
    for kind in PREDICTOR_KINDS:
        assert f"### kind `{kind}`" in text


def test_readme_links_the_reference():
    assert "docs/configuration.md" in _read("README.md")
