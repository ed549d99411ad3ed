"""The boiling timescale as a sweep axis (experiments/beyond/boiling.yaml) and T = .inf.

``.inf`` is the paired reference of a sweep over T: the same spectral modes (same seed,
same generator) that never decorrelate, so it must be the frozen spectral screen itself, and
every other T starts from the same modes (frame 0 equal for every T).
"""
import math

import numpy as np
import pytest
import torch

from mcengine.config import ConfigError, parse_config
from mcengine.turbulence.spectral import SpectralScreens


def parse(boiling, layers=None):
    atm = {"boiling": boiling, "wind_direction": 30.0}
    if layers is not None:
        atm = {"layers": layers}
    return parse_config({"name": "t", "atmosphere": atm, "wind": {"duration": 1.0},
                         "predictors": [{"name": "a", "kind": "hold"}]})


def test_a_list_of_timescales_is_the_sweep_axis_boiling_timescale():
    cfg = parse({"timescale": [float("inf"), 1.0, 0.01], "exponent": 0.5})
    (sweep,) = cfg.sweeps
    assert sweep.name == "boiling_timescale"
    assert sweep.path == ("atmosphere", "boiling", "timescale")
    cases = cfg.cases()
    assert [c.coords["boiling_timescale"] for c in cases] == [math.inf, 1.0, 0.01]
    for c, T in zip(cases, (math.inf, 1.0, 0.01)):
        b = c.config.atmosphere.boiling
        assert b["timescale"] == T and b["exponent"] == 0.5    # the other keys kept


@pytest.mark.parametrize("boiling,message", [
    ({"timescale": [1.0, 1.0]}, "atmosphere.boiling.timescale: expected a list of distinct "
     "values to sweep, got [1.0, 1.0]"),
    ({"timescale": []}, "atmosphere.boiling.timescale: expected a positive time in seconds or "
     ".inf or a non-empty list to sweep, got []"),
    ({"timescale": [1.0, 0.0]}, "atmosphere.boiling.timescale[1]: expected a positive time in "
     "seconds or .inf, got 0"),
    ({"timescale": [1.0, [0.1]]}, "atmosphere.boiling.timescale[1]: expected a positive time "
     "in seconds or .inf, got [0.1]"),
])
def test_bad_timescale_sweeps_are_one_line(boiling, message):
    with pytest.raises(ConfigError) as err:
        parse(boiling)
    assert str(err.value).startswith(message) and "\n" not in str(err.value), str(err.value)


def test_a_layer_timescale_cannot_be_swept():
    layers = [{"fraction": 1.0, "wind": {"speed": 9.0}, "boiling": {"timescale": [1.0, 0.1]}}]
    with pytest.raises(ConfigError) as err:
        parse(None, layers=layers)
    assert str(err.value).startswith("atmosphere.layers[0].boiling.timescale: expected a "
                                     "positive time in seconds or .inf (only "
                                     "atmosphere.boiling.timescale can be swept)")


def _frames(**boiling):
    s = SpectralScreens(n=12, pitch=0.5, L0=8.0, realisations=2, seed=4, modes_per_octave=2,
                        k_max=300.0, **boiling)
    return s.steps(torch.full((2, 60), 12.0), torch.full((2, 60), 30.0)).double().numpy()


def test_infinite_timescale_is_the_frozen_screen_and_every_T_starts_from_it():
    """T = inf: alpha = 1 and no innovation, so the frames are the frozen spectral frames (up
    to the float32 GEMMs: 1e-5 rad on a ~3 rad screen); T = 0.01 s shares frame 0 and then
    departs (by far more than that rounding after 60 frames: its modes decorrelate 6 e-folds)."""
    frozen = _frames()
    inf = _frames(boiling_timescale=math.inf)
    fast = _frames(boiling_timescale=0.01)
    assert np.abs(inf - frozen).max() < 1e-4 * np.abs(frozen).max()
    assert np.abs(fast[:, 0] - frozen[:, 0]).max() < 1e-4 * np.abs(frozen).max()
    late = np.abs(fast[:, -1] - frozen[:, -1]).mean() / np.abs(frozen[:, -1]).mean()
    assert late > 0.3, late
