"""The contrast figures: written by a run (and ``mcengine report``) when the dataset holds the
contrast variables, not written without them."""
import os

import pytest

pytestmark = pytest.mark.usefixtures("one_thread")

FIGS = ("contrast.png", "halos.png", "contrast_gain.png")


def _doc(contrast):
    doc = {"name": "figs", "system": {"n": 16},
           "wind": {"model": "constant", "speed": 10.0, "duration": 0.1},
           "ensemble": {"realisations": 3, "seed": 1},
           "predictors": [{"name": "hold", "kind": "hold"},
                          {"name": "int", "kind": "integrator", "gain": 0.5}],
           "analysis": {"reference": "hold"},
           "outputs": {"figures": True},
           "runtime": {"threads": 1, "progress": False}}
    if contrast:
        doc["outputs"]["contrast"] = {"every": 5}
    return doc


@pytest.mark.parametrize("contrast", [True, False])
def test_contrast_figures_follow_the_contrast_variables(tmp_path, contrast):
    import matplotlib
    matplotlib.use("Agg")
    import mcengine
    from mcengine.plots import make_report

    out = tmp_path / "run"
    ds = mcengine.run(_doc(contrast), out=out, report=True)
    folder = next(os.path.dirname(os.path.join(r, f)) for r, _, fs in os.walk(out)
                  for f in fs if f == "summary.md")
    assert ("contrast" in ds) == contrast
    for name in FIGS:
        assert os.path.isfile(os.path.join(folder, name)) == contrast, name
    again = tmp_path / "report"                     # what `mcengine report` rebuilds
    paths = make_report(ds, str(again))
    assert sorted(os.path.basename(p) for p in paths if p.endswith(FIGS)) == (
        sorted(FIGS) if contrast else [])
    for name in FIGS:
        assert os.path.isfile(again / name) == contrast, name
