"""Each predictor of a figure gets its own colour: the declared ones (the paper's), and spares
that never repeat a colour another predictor declares (pooled after the integrator drew both
orange in contrast_nights' figures)."""
import numpy as np
import xarray as xr

from mcengine.plots import _colours


def _ds(kinds):
    names = [f"p{i}" for i in range(len(kinds))]
    return xr.Dataset({"predictor_kind": ("predictor", np.array(kinds, dtype=object)),
                       "spatial_order": ("predictor", np.array([3] * len(kinds))),
                       "temporal_order": ("predictor", np.array([5] * len(kinds)))},
                      coords={"predictor": names})


def test_spare_colours_never_repeat_a_declared_one():
    kinds = ["hold", "integrator", "reset_batch", "rls", "pooled", "scheduled", "ideal"]
    colours = _colours(_ds(kinds))
    assert len(set(colours.values())) == len(kinds), colours
    assert colours["p6"] == "tab:blue" and colours["p1"] == "tab:orange"   # declared kept


def test_a_second_predictor_of_a_kind_gets_a_spare():
    colours = _colours(_ds(["ideal", "ideal", "pooled", "pooled"]))
    assert len(set(colours.values())) == 4, colours
