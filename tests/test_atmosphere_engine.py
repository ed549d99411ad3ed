"""Config → engine for oblique, turning and layered atmospheres (tiny grids): the engine's
phase equals the screens built directly from the same keys and wind, and predictors run."""
import numpy as np
import pytest
import torch

from mcengine.config import parse_config
from mcengine.engine import run_chunk
from mcengine.plan import build_plan
from mcengine.turbulence import LayeredScreens, PhaseScreens, r0_at_wavelength
from mcengine.wind import direction_series

PRED = [{"name": "hold", "kind": "classical", "spatial": 1, "temporal": 1, "train": 0.01},
        {"name": "ideal", "kind": "ideal", "spatial": 3, "temporal": 2}]


def cfg(atmosphere=None, wind=None):
    # a layered run takes only its length from the top-level wind
    top = {"duration": 0.06} if (atmosphere or {}).get("layers") else \
        {"model": "constant", "speed": 8.0, "duration": 0.06, **(wind or {})}
    doc = {"name": "t", "system": {"n": 6}, "atmosphere": atmosphere or {}, "wind": top,
           "ensemble": {"realisations": 2, "seed": 3}, "predictors": PRED,
           "outputs": {"probes": [[3, 3]]}}
    return parse_config(doc).cases()[0].config


R0 = r0_at_wavelength(0.13, 2.2e-6)


def probe(phi):
    return phi[:, :, 2:5, 2:5].double().numpy()


@pytest.mark.parametrize("atm,wind", [({"wind_direction": 30.0}, {}),
                                      ({"wind_direction": 90.0},
                                       {"direction_model": "turn", "t_turn": 0.01,
                                        "turn_time": 0.02, "direction_end": 200.0}),
                                      ({}, {"direction_model": "wander", "direction": 45.0})])
def test_engine_phase_is_the_screens_on_the_configured_path(atm, wind):
    c = cfg(atm, wind)
    out = run_chunk(build_plan(c).cases[0], [0, 1])
    keys = [(3, 0, 0), (3, 0, 1)]
    T = out["wind_speed"].shape[1]
    th = direction_series(c.wind, c.atmosphere.wind_direction, 1000.0, T, keys)
    start = wind.get("direction", atm.get("wind_direction", 0.0))
    s = PhaseScreens(n=6, r0=R0, L0=24.0, realisations=2, seed=keys, wind_direction=start,
                     method="auto" if th is None else "spectral", duration=T / 1000,
                     max_speed=16.0)
    phi = s.steps(torch.full((2, T), 8.0), th)
    np.testing.assert_allclose(out["probe_phase"][:, :, 0], probe(phi), atol=1e-9)
    assert np.all(np.isfinite(out["residual_rms"][:, :, 2:]))
    if th is not None:
        assert float(th.max() - th.min()) > 1.0


def test_engine_layers_match_layered_screens():
    atm = {"layers": [{"fraction": 0.7, "wind": {"speed": 10.0, "direction": 0.0}},
                      {"fraction": 0.3, "L0": 40.0,
                       "wind": {"speed": 4.0, "direction": 120.0, "direction_model": "turn",
                                "t_turn": 0.0, "turn_time": 0.05, "direction_end": 170.0}}]}
    c = cfg(atm)
    out = run_chunk(build_plan(c).cases[0], [0, 1])
    keys = [(3, 0, 0), (3, 0, 1)]
    T = out["wind_speed"].shape[1]
    np.testing.assert_allclose(out["wind_speed"], 10.0)      # predictors see layer 0's speed
    lk = [(3 + 1000003, 0, 0), (3 + 1000003, 0, 1)]
    th1 = direction_series(c.atmosphere.layers[1].wind, 0.0, 1000.0, T, lk)
    from mcengine.turbulence.screens import speed_bound
    s = LayeredScreens(n=6, r0=R0, L0=(24.0, 40.0), realisations=2, seed=keys,
                       fractions=(0.7, 0.3), wind_direction=(0.0, 120.0),
                       method=("auto", "spectral"), duration=T / 1000,
                       max_speed=speed_bound(np.array([[10.0, 4.0]] * 2)))
    v = torch.tensor([10.0, 4.0], dtype=torch.float64)[None, :, None].expand(2, 2, T)
    th = torch.stack([torch.zeros_like(th1), th1], 1)
    np.testing.assert_allclose(out["probe_phase"][:, :, 0], probe(s.steps(v, th)), atol=1e-9)
    assert isinstance(s.layers[0], PhaseScreens)                # ground layer on the strip
    assert np.all(np.isfinite(out["residual_rms"][:, :, 2:]))
