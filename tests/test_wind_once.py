"""The stochastic wind of a run is drawn once: the plan draws every realisation's ARTFIMA wind
to find the highest speed, and the chunks run in the same process interpolate those draws
(mcengine.wind.series._artfima_draws) — the same numbers as drawing them again."""
from collections import OrderedDict

import numpy as np
import pytest
import torch

import mcengine.wind.series as series
from mcengine.config import SCHEMA, parse_config
from mcengine.engine import run_chunk
from mcengine.plan import build_plan
from mcengine.wind import wind_series
from mcengine.wind.artfima import ARTFIMA

DOC = {"name": "gusty", "system": {"n": 6, "delay": 2},
       "wind": {"model": "artfima", "mean": [8.0, 10.0], "std": 2.0, "duration": 0.06},
       "ensemble": {"realisations": 3, "seed": 5, "chunk": 2},
       "predictors": [{"name": "classical", "kind": "classical", "spatial": 1,
                       "temporal": 1, "train": 0.01},
                      {"name": "ideal", "kind": "ideal", "spatial": 1, "temporal": 1,
                       "speed_step": 1.0}],
       "analysis": {"window": [0.01, 0.06]},
       "runtime": {"threads": 1, "progress": False}}

WIND = {"model": "artfima", "mean": 6.0, "std": 3.0}


@pytest.fixture
def cold(monkeypatch):
    """No draw kept from before; rows drawn counted."""
    monkeypatch.setattr(series, "_DRAWS", OrderedDict(), raising=False)
    monkeypatch.setattr(series, "_DRAWS_HELD", [0], raising=False)
    drawn = []
    real = ARTFIMA.simulate

    def counting(self, n, realisations=1, seed=0):
        drawn.append(realisations)
        return real(self, n, realisations, seed)
    monkeypatch.setattr(ARTFIMA, "simulate", counting)
    return drawn


def _wind(keys, dtype=torch.float64):
    section = {k: f.default for k, f in SCHEMA["wind"].items()}
    section.update(WIND)
    return wind_series(section, 1000.0, 300, keys, dtype=dtype)


def test_the_plan_and_its_chunks_draw_each_realisation_once(cold):
    plan = build_plan(parse_config(DOC))
    assert sum(cold) == 2 * 3            # the plan: both cases, every realisation
    warm = {(c, r): run_chunk(plan.cases[c], r) for c, r in plan.chunks}
    assert sum(cold) == 2 * 3            # the chunks drew nothing more
    series._DRAWS.clear()
    series._DRAWS_HELD[0] = 0
    again = {(c, r): run_chunk(plan.cases[c], r) for c, r in plan.chunks}
    assert sum(cold) == 2 * 3 * 2        # drawn afresh ...
    for key in warm:                     # ... to the same numbers, bit for bit
        for name, a in warm[key].items():
            np.testing.assert_array_equal(a, again[key][name], err_msg=name)


def test_a_kept_draw_is_the_draw(cold):
    keys = [(1, 0, r) for r in range(5)]
    full = _wind(keys)
    f32 = _wind(keys, torch.float32)          # kept draws, interpolated in float32
    assert sum(cold) == 5
    series._DRAWS.clear()
    series._DRAWS_HELD[0] = 0
    part = _wind([keys[3], keys[1]])          # drawn afresh, two of them alone
    assert sum(cold) == 7
    assert torch.equal(part, full[[3, 1]])
    series._DRAWS.clear()
    series._DRAWS_HELD[0] = 0
    assert torch.equal(_wind(keys, torch.float32), f32)


def test_the_kept_draws_stay_in_their_budget(cold, monkeypatch):
    keys = [(2, 0, r) for r in range(6)]
    full = _wind(keys)
    row = next(iter(series._DRAWS.values())).nbytes
    assert series._DRAWS_HELD[0] == 6 * row
    monkeypatch.setattr(series, "DRAW_CACHE_BYTES", 2 * row)
    assert torch.equal(_wind(keys[:3]), full[:3])        # kept ones reused, then trimmed
    assert series._DRAWS_HELD[0] == 2 * row and len(series._DRAWS) == 2
    assert [k[1] for k in series._DRAWS] == [(2, 0, 1), (2, 0, 2)]     # the newest stay
    assert torch.equal(_wind(keys), full)                # evicted ones drawn again, alike
    assert sum(cold) == 6 + 4
